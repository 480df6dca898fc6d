"""``JackalROS2Env``: the NavEnv API on a real Clearpath Jackal (or the sim bridge) over ROS 2.

The paper's hardware experiment (section V-B) runs the GP-CBF filter on a Jackal: LiDAR scans
and EKF odometry in, velocity commands out. This env gives that robot the same Gymnasium
contract as the simulator, so ``GPCBF(env, threaded=True)`` and any policy run unchanged: the
model of eq. (21) takes u = [a, ω], the Jackal's base takes a velocity, so the commanded
acceleration is integrated into the commanded forward speed here (``CommandIntegrator``).

Link safety, independent of the filter: a watchdog in the executor thread commands zero
velocity whenever the newest scan or odometry is older than ``RosConfig.stale_after_s`` (or
the control loop stops calling ``step``), and ``info["watchdog"]`` reports it. ``reset()`` and
``close()`` command zero velocity; every published command lies inside the configured limits.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Callable, ClassVar, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ...dynamics import Jackal4D, wrap_angle
from ...footprint import Footprint, FootprintSpec
from ...worlds.world import JACKAL_FOOTPRINT, JACKAL_RADIUS, World, _polygon_sdf
from ..navigation import GoalSequence, NormalisedActions, check_cost_margin, nav_observation, nav_observation_space, step_cost
from ..trajectory import TrajectoryBuffer
from .config import RosConfig, resolve_topic
from .conversions import compose_pose, odom_to_world, odometry_msg, scan_from_laserscan, state_from_odometry, twist_msg  # noqa: F401

__all__ = ["RosConfig", "CommandIntegrator", "JackalROS2Env", "resolve_topic"]


class CommandIntegrator:
    """Turns the model's input [a, ω] into the Jackal's velocity command (v, ω).

    v ← clip(v + a·dt, v_meas − lead, v_meas + lead), then v ∈ [0, v_max] and ω ∈ [−ω_max, ω_max].
    Every clamp is reported (``last_clamped``, ``last_lead_limited``), never silent.

    :param v_max: forward speed limit, m/s. :param omega_max: yaw-rate limit, rad/s.
    :param max_lead: most |v_cmd − v_meas| may become through integration, m/s.
    """

    def __init__(self, v_max: float, omega_max: float, max_lead: float) -> None:
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)
        self.max_lead = float(max_lead)
        self.stop()

    def stop(self) -> None:
        """Command zero velocity."""
        self.v = 0.0
        self.omega = 0.0
        self.last_clamped = False
        self.last_lead_limited = False

    def step(self, a: float, omega: float, dt: float, v_measured: float) -> tuple[float, float]:
        """Integrate acceleration ``a`` over ``dt`` s and set the yaw rate; returns the new (v, ω)."""
        if not (np.isfinite(a) and np.isfinite(omega) and np.isfinite(dt) and dt >= 0):
            raise ValueError(f"CommandIntegrator.step needs finite a, ω and dt >= 0, got {a}, {omega}, {dt}")
        v = self.v + float(a) * float(dt)
        lo, hi = float(v_measured) - self.max_lead, float(v_measured) + self.max_lead
        v_led = min(max(v, lo), hi)
        self.last_lead_limited = v_led != v
        v_box = min(max(v_led, 0.0), self.v_max)
        w_box = min(max(float(omega), -self.omega_max), self.omega_max)
        self.last_clamped = (v_box != v_led) or (w_box != float(omega))
        self.v, self.omega = v_box, w_box
        return self.v, self.omega


def _footprint_hits(points_robot: np.ndarray, length: float, width: float) -> bool:
    return bool(np.any((np.abs(points_robot[:, 0]) < 0.5 * length) & (np.abs(points_robot[:, 1]) < 0.5 * width)))


def _footprint_clearance(points_robot: np.ndarray, length: float, width: float) -> float:
    """Signed distance (m) from the footprint box to the nearest LiDAR return (robot frame),
    negative for a return inside the box; +inf without returns."""
    if len(points_robot) == 0:
        return float("inf")
    d = np.abs(points_robot) - np.array([0.5 * length, 0.5 * width])
    outside = np.hypot(np.maximum(d[:, 0], 0.0), np.maximum(d[:, 1], 0.0))
    return float(np.min(outside + np.minimum(np.maximum(d[:, 0], d[:, 1]), 0.0)))


def _signed_distances(points_robot: np.ndarray, footprint: Footprint) -> np.ndarray:
    """Signed distance (m) from each robot-frame point to ``footprint``, negative inside."""
    p = np.asarray(points_robot, dtype=float).reshape(-1, 2)
    if footprint.is_disk:
        return np.linalg.norm(p, axis=1) - float(footprint.radius)
    return _polygon_sdf(p, np.asarray(footprint.vertices, dtype=float))


def _measured_body(footprint: Footprint) -> Optional[tuple[float, float]]:
    """The (length, width) box the LiDAR collision estimate measures for the default disk (the
    Jackal's box, which the disk circumscribes); None where it measures ``footprint`` itself."""
    return JACKAL_FOOTPRINT if footprint.is_disk and float(footprint.radius) == JACKAL_RADIUS else None


class JackalROS2Env(NormalisedActions, gym.Env):
    """A Clearpath Jackal driving a goal sequence, through ROS 2 (the real robot or ``sim-bridge``).

    ## Description
    The NavEnv task on hardware: the robot must visit ``world.goals`` in order. The world file
    gives the map frame (its ``bounds`` size the filter's map grid; obstacles are not used: the
    robot only knows what its LiDAR sees). Odometry is mapped into that frame by
    ``RosConfig.odom_in_world`` (or, with ``anchor_to_start``, so that the pose at the first
    reset is ``world.start``).

    ## Action Space
    ``Box(-1, 1, (2,), float32)`` ↔ u = [a, ω] ∈ [−0.5, 0.5] m/s² × [−1.5, 1.5] rad/s, exactly as
    NavEnv. a is integrated into the commanded speed (see ``CommandIntegrator``); commands are
    published at ``RosConfig.cmd_hz`` from a background thread and immediately on each step.

    ## Observation Space
    As NavEnv: ``[px, py, cos θ, sin θ, v, goal_x, goal_y]`` (goal in the robot frame) followed
    by ``lidar_beams`` ranges — the LaserScan binned to ``lidar_beams`` evenly spaced robot-frame
    angles (the nearest return per bin; ``range_max`` where none).

    ## Info (the NavEnv contract minus ``clearance``, which only a simulator knows)
    ``state`` [px, py, θ, v] (v clamped to the model's [0, 1]; ``state_measured`` is raw);
    ``scan`` (the newest LaserScan as the NavEnv scan dict, ``points`` in the world frame);
    ``collision`` (estimated: a LiDAR return inside the robot's body) and ``cost`` (NavEnv's,
    with the clearance estimated as the distance from the body to the nearest return,
    ``clearance_estimate``); the body is the ``footprint``, except for the default disk, whose
    estimate measures the 0.508 × 0.430 m Jackal box inside it (the real robot); ``goal``,
    ``goal_index``, ``goals_reached``, ``goals_total``; ``sim_time`` = ROS time since reset, s.
    Added: ``watchdog`` (``stale``, ``reason``, ``scan_age_s``, ``odom_age_s``, ``faults``),
    ``link_fault`` (bool), ``command`` (published v, ω, ``clamped``, ``lead_limited``),
    ``action_clipped``, ``scan_seq`` (count of scans received).

    ## Reward, Episode End
    As NavEnv. Terminated when the last goal is reached or (``terminate_on_collision``) on an
    estimated collision. A link fault does not end the episode: the robot is held at zero
    velocity until fresh data arrives, and ``step`` goes on reporting the fault.

    ## Arguments
    ``world`` (World, name or file), ``ros_config`` (``RosConfig``), ``control_hz`` (40: ``step``
    sleeps to this rate when ``pace``), ``lidar_beams`` (360), ``terminate_on_collision``,
    ``anchor_to_start``, ``record_bag`` (path of an MCAP bag to record scans, odometry and
    commands to), ``on_scan`` (callback ``(scan, state)`` run in the executor thread for every
    scan), reward weights, ``cost_margin`` (0.0 m, as NavEnv's), ``render_mode``, and
    ``footprint``: the robot's shape, which the filters built on this env certify
    (``env.footprint``), the collision estimate measures, the bag records and ``render`` draws.
    None (the default) is NavEnv's 0.3328 m disk circumscribing the Jackal; ``"jackal"`` is the
    real robot's 0.508 × 0.430 m box; any spelling :meth:`~gpcbf_gym.footprint.Footprint.parse`
    reads is taken.

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}
    #: the world file is fixed for the session
    world_varies: ClassVar[bool] = False

    def __init__(
        self,
        world: World | str | Path = "simple_nav_hw",
        ros_config: Optional[RosConfig] = None,
        control_hz: float = 40.0,
        lidar_beams: int = 360,
        terminate_on_collision: bool = True,
        anchor_to_start: bool = False,
        record_bag: Optional[str | Path] = None,
        on_scan: Optional[Callable[[dict, np.ndarray], None]] = None,
        pace: bool = True,
        goal_bonus: float = 10.0,
        collision_penalty: float = 10.0,
        progress_weight: float = 1.0,
        render_mode: Optional[str] = None,
        cost_margin: float = 0.0,
        footprint: FootprintSpec = None,
    ) -> None:
        from ..nav_env import resolve_world
        from ._deps import require_rclpy, ros_messages

        rclpy = require_rclpy()
        self._msgs = ros_messages()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if not (control_hz > 0 and np.isfinite(control_hz)):
            raise ValueError(f"control_hz must be positive, got {control_hz}")
        self.render_mode = render_mode
        self.world: World = resolve_world(world)
        self.config = ros_config if ros_config is not None else RosConfig()
        self.dynamics = Jackal4D()
        self.dt = 1.0 / float(control_hz)
        self.pace = bool(pace)
        self.terminate_on_collision = bool(terminate_on_collision)
        self.anchor_to_start = bool(anchor_to_start)
        self.goal_bonus, self.collision_penalty, self.progress_weight = float(goal_bonus), float(collision_penalty), float(progress_weight)
        self.cost_margin = check_cost_margin(cost_margin)
        self.footprint: Footprint = Footprint.parse(footprint)
        self._measured_box = _measured_body(self.footprint)
        self._on_scan = on_scan
        self._goals = GoalSequence(self.world, self.progress_weight, self.goal_bonus)
        self._u_lo, self._u_hi = self.dynamics.u_lo, self.dynamics.u_hi
        self.lidar_beams = int(lidar_beams)
        if self.lidar_beams < 1:
            raise ValueError(f"lidar_beams must be >= 1, got {lidar_beams}")
        self._obs_range = float(self.config.scan_range_cap or 30.0)

        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = nav_observation_space(self.world.bounds, self.lidar_beams, self._obs_range)

        c = self.config
        self.commands = CommandIntegrator(min(c.max_linear, float(self.dynamics.state_hi[3])), c.max_angular, c.max_velocity_lead)
        self._lock = threading.RLock()
        self._pub_lock = threading.Lock()
        self._odom_in_world = tuple(float(v) for v in c.odom_in_world)
        self._anchored = not self.anchor_to_start
        self._odom_raw: Optional[np.ndarray] = None  # odom-frame state of the newest message
        self._state: Optional[np.ndarray] = None
        self._scan: Optional[dict] = None
        self._scan_seq = 0
        self._scans_dropped = 0
        self._t_scan: Optional[float] = None  # monotonic receipt times
        self._t_odom: Optional[float] = None
        self._t_step: Optional[float] = None
        self._stale = False
        self._reason = ""
        self._faults = 0
        self._published = 0
        self._closed = False
        self._t_reset_ns = 0
        self._needs_reset = True
        self._trajectory = TrajectoryBuffer()
        self._renderer = None

        self.recorder = None
        if record_bag is not None:
            from .bags import BagRecorder

            self.recorder = BagRecorder(record_bag, self.config)
            self.recorder.write_meta(self.world, self.config, self._odom_in_world, footprint=self.footprint)

        from .runtime import NodeRuntime

        self.runtime = NodeRuntime(c.node_name, namespace=c.namespace, domain_id=c.domain_id)
        node = self.runtime.node
        sensor_qos = rclpy.qos.qos_profile_sensor_data
        # Best effort for odometry too: a best-effort subscription matches reliable and
        # best-effort publishers alike, and only the newest odometry matters.
        node.create_subscription(self._msgs.LaserScan, c.topic("scan"), self._on_scan_msg, sensor_qos)
        node.create_subscription(self._msgs.Odometry, c.topic("odom"), self._on_odom_msg, sensor_qos)
        self._cmd_type = self._msgs.TwistStamped if c.twist_stamped else self._msgs.Twist
        self._cmd_pub = node.create_publisher(self._cmd_type, c.topic("cmd"), 10)
        node.create_timer(1.0 / c.cmd_hz, self._on_timer)
        self.runtime.start()

    # --- executor-thread callbacks -------------------------------------------------------------
    def _on_odom_msg(self, msg: Any) -> None:
        now = time.monotonic()
        raw = state_from_odometry(msg)
        with self._lock:
            self._odom_raw = raw
            self._state = self._to_world(raw)
            self._t_odom = now
            if self.recorder is not None:
                self.recorder.write("odom", msg, self.runtime.now_ns())

    def _to_world(self, raw: np.ndarray) -> np.ndarray:
        return odom_to_world(raw, self._odom_in_world)

    def _on_scan_msg(self, msg: Any) -> None:
        now = time.monotonic()
        with self._lock:
            if self._state is None:  # no pose yet: the scan cannot be placed in the world
                self._scans_dropped += 1
                return
            state = self._state.copy()
            c = self.config
            scan = scan_from_laserscan(msg, state[:3], c.scan_range_cap, c.scan_noise_std, c.laser_offset)
            self._scan = scan
            self._scan_seq += 1
            self._t_scan = now
            if self.recorder is not None:
                self.recorder.write("scan", msg, self.runtime.now_ns())
        if self._on_scan is not None:
            self._on_scan(scan, state)

    def _check_link(self, now: float) -> tuple[bool, str]:
        """Stale when the newest scan or odometry will be older than ``stale_after_s`` before the
        next watchdog tick (one command period from now): then zero goes out in time."""
        c = self.config
        limit = c.stale_after_s - 1.0 / c.cmd_hz
        reasons = [f"{what} on {c.topic(topic)} older than {limit:.3g} s (stale_after_s {c.stale_after_s} s less one command period)"
                   for what, topic, t in (("scan", "scan", self._t_scan), ("odometry", "odom", self._t_odom))
                   if t is None or now - t > limit]
        return bool(reasons), "; ".join(reasons)

    def _on_timer(self) -> None:
        now = time.monotonic()
        with self._lock:
            stale, reason = self._check_link(now)
            self._set_fault(stale, reason)
            if stale or self._needs_reset:
                self.commands.stop()
            elif self._t_step is not None and now - self._t_step > self.config.control_timeout_s and (self.commands.v or self.commands.omega):
                # the control loop went silent: a robot must not keep driving on an old command
                self.commands.stop()
                self._faults += 1
                self._reason = f"no step() for {self.config.control_timeout_s} s"
            v, w = self.commands.v, self.commands.omega
        self._publish(v, w)

    def _set_fault(self, stale: bool, reason: str) -> None:
        if stale and not self._stale:
            self._faults += 1
        self._stale = stale
        if stale:
            self._reason = reason

    def _publish(self, v: float, omega: float) -> None:
        c = self.config
        if self._closed and (v or omega):
            raise RuntimeError("refusing to publish a non-zero command after close()")
        stamp = self.runtime.now_ns()
        msg = twist_msg(v, omega, c.twist_stamped, stamp, c.base_frame)
        with self._pub_lock:
            self._cmd_pub.publish(msg)
            self._published += 1
            if self.recorder is not None:
                self.recorder.write("cmd", msg, stamp)

    # --- observation / info --------------------------------------------------------------------
    def _binned_ranges(self, scan: dict, state: np.ndarray) -> np.ndarray:
        n = self.lidar_beams
        out = np.full(n, self._obs_range)
        hit = np.asarray(scan["hit"], bool)
        if not np.any(hit):
            return out
        # robot-frame beam angle of each return, binned like NavEnv's beams: linspace(−π, π, n, endpoint=False)
        ang = wrap_angle(scan["origin"][2] - state[2] + np.asarray(scan["angles"])[hit])
        idx = np.rint((ang + np.pi) / (2.0 * np.pi / n)).astype(int) % n
        np.minimum.at(out, idx, np.minimum(np.asarray(scan["ranges"])[hit], self._obs_range))
        return out

    def _observe(self, now: float) -> tuple[np.ndarray, dict, np.ndarray]:
        with self._lock:
            measured = self._state.copy()
            scan = self._scan
            stale, reason = self._check_link(now)
            self._set_fault(stale, reason)
            watchdog = {
                "stale": bool(self._stale),
                "reason": self._reason if self._stale else "",
                "last_reason": self._reason,
                "scan_age_s": float(now - self._t_scan) if self._t_scan is not None else float("inf"),
                "odom_age_s": float(now - self._t_odom) if self._t_odom is not None else float("inf"),
                "faults": int(self._faults),
                "scans_dropped": int(self._scans_dropped),
            }
            seq = self._scan_seq
            cmd = {"v": self.commands.v, "omega": self.commands.omega, "clamped": self.commands.last_clamped, "lead_limited": self.commands.last_lead_limited}
        state = self.dynamics.clip_state(np.array([measured[0], measured[1], float(wrap_angle(measured[2])), measured[3]]))
        obs = nav_observation(state, self._goals.goal, self._binned_ranges(scan, state), self.observation_space)
        c, s = np.cos(state[2]), np.sin(state[2])
        hits = np.asarray(scan["points"])[np.asarray(scan["hit"], bool)] - state[:2]
        local = np.stack([c * hits[:, 0] + s * hits[:, 1], -s * hits[:, 0] + c * hits[:, 1]], -1) if len(hits) else np.zeros((0, 2))
        if self._measured_box is not None:
            collision = _footprint_hits(local, *self._measured_box)
            clearance = _footprint_clearance(local, *self._measured_box)
        else:
            d = _signed_distances(local, self.footprint)
            collision = bool(np.any(d < 0.0))
            clearance = float(np.min(d)) if len(d) else float("inf")
        info = {
            "state": state,
            "state_measured": measured,
            "scan": scan,
            "collision": collision,
            "clearance_estimate": clearance,
            "cost": step_cost(clearance, collision, self.cost_margin),
            **self._goals.info(),
            "sim_time": (self.runtime.now_ns() - self._t_reset_ns) * 1e-9,
            "watchdog": watchdog,
            "link_fault": bool(watchdog["stale"]),
            "command": cmd,
            "scan_seq": seq,
        }
        return obs, info, state

    # --- gymnasium API ---------------------------------------------------------------------------
    def _wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if predicate():
                    return True
            time.sleep(0.005)
        with self._lock:
            return predicate()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Command zero velocity, wait for fresh scan + odometry and for the robot to stop, restart the goal sequence.

        ``options={"state": ...}`` raises ``ValueError``: a real robot cannot be teleported.
        Raises ``TimeoutError`` (naming the topics) when no data arrives within ``wait_for_data_s``.
        """
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("reset() after close()")
        if options and "state" in options:
            raise ValueError("JackalROS2Env cannot set the robot's state; drive it to the start pose instead")
        c = self.config
        with self._lock:
            self._needs_reset = True
            self.commands.stop()
        self._publish(0.0, 0.0)
        t_req = time.monotonic()
        ok = self._wait(lambda: self._t_scan is not None and self._t_odom is not None and self._t_scan > t_req and self._t_odom > t_req, c.wait_for_data_s)
        if not ok:
            raise TimeoutError(
                f"no fresh scan on {c.topic('scan')} and odometry on {c.topic('odom')} within {c.wait_for_data_s} s "
                f"(ROS_DOMAIN_ID, namespace and topic names must match the robot's; is the sim bridge / robot up?)"
            )
        stopped = self._wait(lambda: abs(float(self._state[3])) < c.stop_speed, c.stop_timeout_s)
        with self._lock:
            if not self._anchored:
                # the odometry origin placed so that the current pose is the world's start pose
                start = np.asarray(self.world.start, dtype=float)
                raw = self._odom_raw
                inv = compose_pose((0.0, 0.0, -raw[2]), (-raw[0], -raw[1], 0.0))
                self._odom_in_world = tuple(compose_pose(start, inv).tolist())
                self._state = self._to_world(raw)
                self._anchored = True
            self._goals.restart()  # so that _observe below reports the first goal
            self._t_reset_ns = self.runtime.now_ns()
            self._t_step = time.monotonic()
            self._needs_reset = False
        if self.recorder is not None:
            self.recorder.write_meta(self.world, self.config, self._odom_in_world, self.runtime.now_ns(), footprint=self.footprint)
        obs, info, state = self._observe(time.monotonic())
        self._goals.reset(state)
        self._trajectory.clear()
        self._trajectory.append((float(state[0]), float(state[1])))
        info["stopped"] = bool(stopped)
        info["action_clipped"] = False
        self._last_obs, self._last_info = obs, info
        return obs, info

    def step(self, action):
        if self._needs_reset or self._closed:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = self._checked_action(action)
        clipped = bool(np.any(np.abs(a) > 1.0))
        u = self.action_to_control(np.clip(a, -1.0, 1.0))
        now = time.monotonic()
        with self._lock:
            # integrate over the real elapsed time, capped: a long pause (e.g. the filter's first
            # convergence) must not turn into one huge speed jump
            dt = min(max(now - self._t_step, 0.0), 4.0 * self.dt)
            stale, reason = self._check_link(now)
            self._set_fault(stale, reason)
            if stale:
                self.commands.stop()
            else:
                self.commands.step(float(u[0]), float(u[1]), dt, float(self._state[3]))
            self._t_step = now
            v, w = self.commands.v, self.commands.omega
        self._publish(v, w)
        if self.pace:
            wait = self._t_step + self.dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        obs, info, state = self._observe(time.monotonic())
        info["action_clipped"] = clipped
        self._trajectory.append((float(state[0]), float(state[1])))
        reward, done = self._goals.advance(state)
        info.update(self._goals.info())  # the goal may have advanced since _observe
        if info["collision"]:
            reward -= self.collision_penalty
        terminated = done or (info["collision"] and self.terminate_on_collision)
        if terminated:
            # the episode is over (all goals, or a collision): the robot stops here and stays
            # stopped until reset(); the watchdog timer keeps publishing zero meanwhile
            with self._lock:
                self.commands.stop()
                self._needs_reset = True
            self._publish(0.0, 0.0)
        self._last_obs, self._last_info = obs, info
        return obs, float(reward), bool(terminated), False, info

    def stop(self) -> None:
        """Command zero velocity now (the episode goes on; the next ``step`` integrates from v = 0)."""
        with self._lock:
            self.commands.stop()
        self._publish(0.0, 0.0)

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)``, m: the world file's bounds (they size the filter's map grid)."""
        return tuple(float(b) for b in self.world.bounds)

    @property
    def trajectory(self) -> np.ndarray:
        """Robot positions (world frame) at reset and after every step, (T + 1, 2)."""
        return self._trajectory.array()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from ..rendering import NavRenderer

        if self._renderer is None:
            self._renderer = NavRenderer(self.world, human=False, fps=self.metadata["render_fps"], footprint=self.footprint)
        info = self._last_info
        return self._renderer.draw(
            state=info["state"], scan=info["scan"], goal_index=info["goal_index"], goals_reached=info["goals_reached"],
            trajectory=self.trajectory, sim_time=info["sim_time"],
        )

    def close(self):
        """Command zero velocity (a few times, so DDS delivers it), then tear the node down."""
        if self._closed:
            return
        with self._lock:
            self._needs_reset = True
            self.commands.stop()
        for _ in range(3):
            self._publish(0.0, 0.0)
            time.sleep(0.02)
        self._closed = True
        self.runtime.shutdown()
        if self.recorder is not None:
            self.recorder.close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
