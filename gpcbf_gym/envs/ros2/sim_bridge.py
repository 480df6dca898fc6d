"""``SimBridge``: the pymunk NavEnv simulation as a ROS 2 node that looks like a Clearpath Jackal.

It publishes what the robot publishes — a ``sensor_msgs/LaserScan`` (best-effort, sensor-data
QoS, like an Ouster) and ``nav_msgs/Odometry`` on the Clearpath topics — and consumes velocity
commands (``TwistStamped`` on Jazzy, ``Twist`` on Humble). Like the Jackal's base controller it
tracks the commanded forward speed within the model's acceleration limit (eq. (21): v̇ = a,
|a| ≤ 0.5 m/s²) and stops when commands stop arriving (``cmd_timeout_s``, the base's 0.5 s).
It steps in real time (40 Hz by default, ``real_time_factor`` to run faster or slower), and
publishes the simulator's true clearance on ``sim/clearance`` (``std_msgs/Float64``) so a test
or a rehearsal can check for collisions; the odometry frame is the world frame.

Run it with ``gpcbf-gym sim-bridge --world simple_nav_hw`` or ``python -m gpcbf_gym.envs.ros2.sim_bridge``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ...worlds.world import World
from .backend import RosConfig
from .conversions import command_from_twist, laserscan_msg, odometry_msg

__all__ = ["SimBridge", "add_bridge_arguments", "bridge_from_args", "main"]


class SimBridge:
    """A NavEnv behind Jackal topics.

    :param world: World, built-in name or world file.
    :param config: topics, namespace, frames, command type and domain (``RosConfig``).
    :param rate_hz: timer rate, Hz; each tick runs the simulation steps (dt = 0.025 s) that are due.
    :param real_time_factor: simulated seconds per wall-clock second.
    :param scan_hz: LaserScan rate, Hz (an Ouster / 2-D LiDAR: 10 Hz); odometry goes out every step.
    :param lidar_beams: beams per scan. :param lidar_range: range, m. :param lidar_noise_std: σ, m.
    :param seed: LiDAR noise seed. :param cmd_timeout_s: stop when no command came for this long, s.
    :param max_catch_up: most simulation steps per tick when the timer runs late.
    :param footprint: the simulated robot's body, NavEnv's ``footprint`` (None: the 0.3328 m disk;
        ``"jackal"``: the real robot's 0.508 × 0.430 m box); the published clearance is its.
    """

    def __init__(
        self,
        world: World | str | Path,
        config: RosConfig = RosConfig(),
        rate_hz: float = 40.0,
        real_time_factor: float = 1.0,
        scan_hz: float = 10.0,
        lidar_beams: int = 360,
        lidar_range: float = 30.0,
        lidar_noise_std: float = 0.05,
        seed: int = 0,
        cmd_timeout_s: float = 0.5,
        max_catch_up: int = 8,
        footprint: Any = None,
    ) -> None:
        from ..nav_env import NavEnv
        from ._deps import require_rclpy, ros_messages
        from .runtime import NodeRuntime

        rclpy = require_rclpy()
        msgs = ros_messages()
        for name, value in (("rate_hz", rate_hz), ("real_time_factor", real_time_factor), ("scan_hz", scan_hz), ("cmd_timeout_s", cmd_timeout_s)):
            if not (value > 0 and np.isfinite(value)):
                raise ValueError(f"SimBridge {name} must be positive, got {value}")
        self.config = config
        self.env = NavEnv(world, lidar_range=lidar_range, lidar_noise_std=lidar_noise_std, lidar_beams=lidar_beams, terminate_on_collision=False,
                          footprint=footprint)
        _, info = self.env.reset(seed=seed)
        self.world = self.env.world
        self.rate_hz, self.rtf, self.scan_hz = float(rate_hz), float(real_time_factor), float(scan_hz)
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.max_catch_up = int(max_catch_up)
        self._lock = threading.Lock()
        self._v_cmd = 0.0
        self._w_cmd = 0.0
        self._t_cmd: Optional[float] = None
        self._omega = 0.0
        self.steps = 0
        self.commands_received = 0
        self.min_clearance = float(info["clearance"])
        self.collision_steps = int(info["collision"])
        self._info = info
        self._next_scan_t = 0.0

        self.runtime = NodeRuntime("jackal_sim_bridge", namespace=config.namespace, domain_id=config.domain_id)
        node = self.runtime.node
        self._scan_pub = node.create_publisher(msgs.LaserScan, config.topic("scan"), rclpy.qos.qos_profile_sensor_data)
        self._odom_pub = node.create_publisher(msgs.Odometry, config.topic("odom"), 10)
        self._clear_pub = node.create_publisher(msgs.Float64, "sim/clearance", 50)
        self._Float64 = msgs.Float64
        cmd_type = msgs.TwistStamped if config.twist_stamped else msgs.Twist
        node.create_subscription(cmd_type, config.topic("cmd"), self._on_cmd, 10)
        self._t0: Optional[float] = None
        node.create_timer(1.0 / self.rate_hz, self._on_timer)

    def _on_cmd(self, msg: Any) -> None:
        v, w = command_from_twist(msg)
        with self._lock:
            self._v_cmd, self._w_cmd = v, w
            self._t_cmd = time.monotonic()
            self.commands_received += 1

    def _control(self) -> np.ndarray:
        """[a, ω]: track the commanded speed within the acceleration box (the base controller)."""
        dyn = self.env.dynamics
        with self._lock:
            fresh = self._t_cmd is not None and time.monotonic() - self._t_cmd <= self.cmd_timeout_s
            v_cmd, w_cmd = (self._v_cmd, self._w_cmd) if fresh else (0.0, 0.0)
        v = float(self.env.state[3])
        a = float(np.clip((v_cmd - v) / self.env.dt, dyn.u_lo[0], dyn.u_hi[0]))
        w = float(np.clip(w_cmd, dyn.u_lo[1], dyn.u_hi[1]))
        return np.array([a, w])

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
            self._publish(self._info)
            return
        due = int((now - self._t0) * self.rtf / self.env.dt) - self.steps
        for _ in range(max(0, min(due, self.max_catch_up))):
            u = self._control()
            _, _, _, _, info = self.env.step(self.env.control_to_action(u))
            self._omega = float(u[1])
            self.steps += 1
            self.min_clearance = min(self.min_clearance, float(info["clearance"]))
            self.collision_steps += int(info["collision"])
            self._info = info
            self._publish(info)
        if due > self.max_catch_up:  # fell behind for good: drop the backlog rather than sprint
            self.steps = int((now - self._t0) * self.rtf / self.env.dt)

    def _publish(self, info: dict) -> None:
        c = self.config
        stamp = self.runtime.now_ns()
        # odometry before the scan of the same instant, so a listener pairs the scan with its pose
        self._odom_pub.publish(odometry_msg(info["state"], stamp, c.odom_frame, c.base_frame, self._omega))
        self._clear_pub.publish(self._Float64(data=float(info["clearance"])))
        if info["sim_time"] + 1e-9 >= self._next_scan_t:
            self._next_scan_t += 1.0 / self.scan_hz
            self._scan_pub.publish(laserscan_msg(info["scan"], stamp, c.laser_frame, 0.0, 1.0 / self.scan_hz))

    def summary(self) -> dict:
        """Steps run, commands received, the minimum true clearance (m) and collision steps."""
        return {
            "world": self.world.name,
            "steps": self.steps,
            "sim_time_s": self.steps * self.env.dt,
            "commands_received": self.commands_received,
            "min_clearance_m": self.min_clearance,
            "collision_steps": self.collision_steps,
            "state": [float(v) for v in self.env.state],
        }

    def start(self) -> None:
        """Start publishing (background executor thread)."""
        self.runtime.start()

    def shutdown(self) -> None:
        self.runtime.shutdown()
        self.env.close()


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    """The sim bridge's command-line options (shared by ``gpcbf-gym sim-bridge`` and ``python -m``)."""
    d = RosConfig()
    parser.add_argument("--world", required=True, help="built-in world name or world file (YAML/JSON/map_server)")
    parser.add_argument("--namespace", default=d.namespace, help="robot namespace")
    parser.add_argument("--scan-topic", default=d.scan_topic, help="LaserScan topic (relative: under --namespace)")
    parser.add_argument("--odom-topic", default=d.odom_topic, help="Odometry topic (relative: under --namespace)")
    parser.add_argument("--cmd-topic", default=d.cmd_topic, help="velocity command topic (relative: under --namespace)")
    parser.add_argument("--twist", action="store_true", help="take plain Twist commands (Humble) instead of TwistStamped (Jazzy)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (None: the environment's)")
    parser.add_argument("--rate", type=float, default=40.0, help="simulation timer rate, Hz")
    parser.add_argument("--real-time-factor", type=float, default=1.0, help="simulated seconds per wall second")
    parser.add_argument("--scan-hz", type=float, default=10.0, help="LaserScan publish rate, Hz")
    parser.add_argument("--lidar-beams", type=int, default=360, help="LiDAR beams per scan")
    parser.add_argument("--lidar-range", type=float, default=30.0, help="LiDAR range, m")
    parser.add_argument("--lidar-noise-std", type=float, default=0.05, help="LiDAR range noise σ, m")
    parser.add_argument("--seed", type=int, default=0, help="seed of the LiDAR noise")
    parser.add_argument("--cmd-timeout", type=float, default=0.5, help="stop after this long without a command, s")
    parser.add_argument("--footprint", default=None, metavar="disk|jackal|RADIUS",
                        help="the simulated robot's body (default: the 0.3328 m disk; jackal: the 0.508 x 0.430 m box)")
    parser.add_argument("--duration", type=float, default=None, help="exit after this many wall seconds (None: run until Ctrl-C)")


def bridge_from_args(args: argparse.Namespace) -> SimBridge:
    config = RosConfig(
        namespace=args.namespace, scan_topic=args.scan_topic, odom_topic=args.odom_topic, cmd_topic=args.cmd_topic,
        twist_stamped=not args.twist, domain_id=args.domain_id,
    )
    return SimBridge(
        args.world, config, rate_hz=args.rate, real_time_factor=args.real_time_factor, scan_hz=args.scan_hz,
        lidar_beams=args.lidar_beams, lidar_range=args.lidar_range, lidar_noise_std=args.lidar_noise_std,
        seed=args.seed, cmd_timeout_s=args.cmd_timeout, footprint=getattr(args, "footprint", None),
    )


def run_bridge(args: argparse.Namespace) -> int:
    """Run until ``--duration`` passes, SIGINT or SIGTERM; print a JSON summary line at exit."""
    bridge = bridge_from_args(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bridge.start()
    c = bridge.config
    print(f"sim-bridge ready: world {bridge.world.name}, scan {c.topic('scan')}, odom {c.topic('odom')}, "
          f"cmd {c.topic('cmd')} ({'TwistStamped' if c.twist_stamped else 'Twist'})", flush=True)
    stop.wait(args.duration)
    summary = bridge.summary()
    bridge.shutdown()
    print(json.dumps(summary), flush=True)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    from gymnasium.error import DependencyNotInstalled

    prog = "python -m gpcbf_gym.envs.ros2.sim_bridge"
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_bridge_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_bridge(args)
    except DependencyNotInstalled as exc:  # the ROS extra is missing: one line naming it (gpcbf-gym's own report)
        if os.environ.get("GPCBF_DEBUG"):
            raise
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
