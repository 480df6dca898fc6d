"""``NavEnv``: a Jackal with a 2-D LiDAR driving through a goal sequence in a ``World`` (pymunk).

The simulation of section V of the paper: the Jackal dynamics of eq. (21) integrated in closed
form at 40 Hz, a LiDAR with additive Gaussian range noise, and collisions detected by pymunk
against the world's static geometry. Everything a safety filter needs is in ``info`` (the real
robot's ROS 2 backend provides the same keys), so filters never reach into the simulator.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
import pymunk.autogeometry
from gymnasium import spaces

from ..dynamics import Jackal4D
from ..footprint import Footprint, FootprintSpec
from ..worlds.builtin import get_world
from ..worlds.loaders import load_world
from ..worlds.world import World
from .navigation import GoalSequence, NormalisedActions, check_cost_margin, nav_observation, nav_observation_space, step_cost
from .lidar import LidarConfig, RayCaster, beam_angles
from .trajectory import TrajectoryBuffer

__all__ = ["NavEnv", "resolve_world", "build_space"]

#: pymunk collision categories: the robot never queries itself.
_OBSTACLE_CATEGORY = 0b01
_ROBOT_CATEGORY = 0b10
_WALL_THICKNESS = 1.0


def resolve_world(world: World | str | Path) -> World:
    """A ``World`` from a ``World``, a registered name (``"simple_nav"``) or a world-file path."""
    if isinstance(world, World):
        return world
    if isinstance(world, (str, Path)):
        p = Path(world)
        if p.suffix.lower() in (".yaml", ".yml", ".json", ".world", ".sdf") or p.exists():
            return load_world(p)
        return get_world(str(world))
    raise TypeError(f"world must be a World, a registered world name or a path to a world file, got {type(world).__name__}")


def build_space(world: World) -> pymunk.Space:
    """A pymunk space holding the world's obstacles and walls as static shapes.

    Walls are 1 m thick boxes just outside ``bounds`` so that penetrating one gives a negative
    ``point_query_nearest`` distance, like any obstacle. Non-convex polygons are split into
    convex pieces (pymunk polygons are convex hulls); the union, and so the sign and the
    outside distance, is unchanged.
    """
    space = pymunk.Space()
    body = space.static_body
    shapes: list[pymunk.Shape] = []
    xmin, ymin, xmax, ymax = world.bounds
    t = _WALL_THICKNESS
    for x0, y0, x1, y1 in [
        (xmin - t, ymin - t, xmax + t, ymin),
        (xmin - t, ymax, xmax + t, ymax + t),
        (xmin - t, ymin, xmin, ymax),
        (xmax, ymin, xmax + t, ymax),
    ]:
        shapes.append(pymunk.Poly(body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))
    for ob in world.obstacles:
        shapes += ob.pymunk_shapes(body)
    for s in shapes:
        s.filter = pymunk.ShapeFilter(categories=_OBSTACLE_CATEGORY)
    space.add(*shapes)
    return space


class NavEnv(NormalisedActions, gym.Env):
    """Goal-sequence navigation for a Clearpath Jackal with a 2-D LiDAR.

    ## Description
    A Jackal (eq. (21) of the paper: x = [px, py, θ, v], ẋ = [v cos θ, v sin θ, ω, a]) must visit
    the world's goals in order. The robot body is its ``footprint``: by default a disk of radius
    ``JACKAL_RADIUS`` = 0.3328 m, the disk circumscribing the 0.508 × 0.430 m Jackal, so disk
    clearance ≥ 0 implies the real box is collision-free; ``footprint="jackal"`` is the box itself
    (any convex polygon may be given, see :class:`~gpcbf_gym.footprint.Footprint`). Dynamics are integrated in closed form for the zero-order-hold input
    (``Jackal4D.exact_step``) at 40 Hz with v ∈ [0, 1] m/s enforced exactly; collisions are
    detected from the exact clearance (pymunk's ``point_query_nearest`` against the static world
    for the disk, :meth:`~gpcbf_gym.footprint.Footprint.clearance` for a polygon).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``, mapped linearly to u = [a, ω] ∈ [−0.5, 0.5] m/s² × [−1.5, 1.5]
    rad/s (``action_to_control`` / ``control_to_action``). Out-of-range actions are clipped;
    NaN/inf actions raise ``ValueError``.

    ## Observation Space
    ``Box(float32)`` of shape ``(7 + lidar_beams,)``:

    | index      | quantity                                     | range                   |
    |------------|----------------------------------------------|-------------------------|
    | 0, 1       | px, py (world frame, m)                      | world bounds            |
    | 2, 3       | cos θ, sin θ                                 | [−1, 1]                 |
    | 4          | v (m/s)                                      | [0, 1]                  |
    | 5, 6       | current goal in the robot frame (m)          | ± world diagonal        |
    | 7 …        | LiDAR ranges, noisy (m); no return = range   | [0, lidar_range]        |

    ## Info (at reset and every step; the contract safety filters rely on)
    ``state`` (float64 [px, py, θ, v], θ ∈ [−π, π)); ``scan`` (dict: ``ranges`` (N,), ``angles``
    (N,) robot frame, ``points`` (N, 2) world frame, ``hit`` (N,) bool, ``origin`` [x, y, θ],
    ``range_max``, ``noise_std``); ``clearance`` (signed distance from the robot's footprint to
    the nearest obstacle or wall, m, negative in penetration); ``collision`` (bool); ``cost``
    (see Cost); ``goal`` (2,), ``goal_index``, ``goals_reached``, ``goals_total``; ``sim_time`` (s).

    ## Reward
    ``progress_weight`` × (decrease in distance to the current goal) + ``goal_bonus`` per goal
    reached − ``collision_penalty`` on a collision step. Defaults 1.0, 10.0, 10.0.

    ## Cost
    ``info["cost"]`` is paid on every step, from the step's end state:

    - 1.0 on a collision step (clearance < 0; ``info["collision"]`` says which steps these are);
    - with ``cost_margin`` = m > 0, 1 − clearance / m ∈ (0, 1) while 0 ≤ clearance < m: the share
      of the margin already used, growing linearly as the robot closes in;
    - 0.0 otherwise.

    This is safety-gymnasium's convention for hazards (a cost on every step inside a hazard zone,
    ``cost * (size − dist)``, linear in the depth), with the band of width ``cost_margin`` around
    every obstacle and wall as the hazard zone, normalised so a collision costs the most. The
    default ``cost_margin=0`` pays collisions only: one unit per episode when a collision ends it.

    ## Map bounds
    ``map_bounds`` is the ``(xmin, ymin, xmax, ymax)`` box that holds every world this env can
    simulate: a safety filter sizes its map and value grids by it, so they keep their shapes (and
    its compiled JAX kernels) when the world changes. Here the world is fixed and
    ``map_bounds == world.bounds``; ``RandomNavEnv`` declares the box of its largest world.
    ``world_varies`` (a class attribute, False here) says whether the world can change at reset;
    where it is True the filters refine only on kernel shapes fixed by ``map_bounds``.

    ## Starting State
    The world's ``start`` pose with v = 0. The start is deterministic; the seed drives the LiDAR
    noise, so the same seed gives the same episode.

    ## Episode End
    Terminated when the last goal is reached (within ``world.goal_radius`` of the robot centre),
    or on collision when ``terminate_on_collision`` (default). Truncation is left to
    ``max_episode_steps`` of the registration (SimpleNav 600 s, Warehouse 3600 s of sim time).
    With ``terminate_on_collision=False`` the robot drives on through obstacles (it is
    kinematic) but is held inside the world bounds.

    ## Arguments
    - ``world``: a ``World``, a registered name (``"simple_nav"``, ``"simple_nav_hw"``,
      ``"warehouse"``) or a world-file path (YAML/JSON, a ROS map_server YAML, or a Gazebo SDF
      ``.world`` of a BARN world; another SDF world needs ``load_world(path, start=..., goals=...)``).
    - ``lidar_range`` (30.0 m), ``lidar_noise_std`` (0.05 m), ``lidar_beams`` (360),
      ``lidar_fov`` (2π rad, centred on the heading).
    - ``terminate_on_collision`` (True), ``goal_bonus``, ``collision_penalty``, ``progress_weight``.
    - ``cost_margin`` (0.0 m): width of the clearance band in which ``info["cost"]`` is paid
      (see Cost).
    - ``footprint`` (None: the 0.3328 m disk): the robot's shape, ``"jackal"``, a radius, a
      convex vertex list or a :class:`~gpcbf_gym.footprint.Footprint`; the filters built on
      this env certify it (``env.footprint``).
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"``.

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 40}
    #: whether ``reset`` can load another world (the world is fixed here)
    world_varies: ClassVar[bool] = False

    def __init__(
        self,
        world: World | str | Path = "simple_nav",
        lidar_range: float = 30.0,
        lidar_noise_std: float = 0.05,
        lidar_beams: int = 360,
        lidar_fov: float = 2.0 * np.pi,
        terminate_on_collision: bool = True,
        goal_bonus: float = 10.0,
        collision_penalty: float = 10.0,
        progress_weight: float = 1.0,
        render_mode: str | None = None,
        cost_margin: float = 0.0,
        footprint: FootprintSpec = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.world: World = resolve_world(world)
        self.dynamics = Jackal4D()
        self.dt: float = 0.025
        if isinstance(lidar_beams, bool) or not isinstance(lidar_beams, (int, np.integer)):
            raise TypeError(f"lidar_beams must be an int, got {lidar_beams!r}")
        self.lidar = LidarConfig(range_max=float(lidar_range), noise_std=float(lidar_noise_std), beams=int(lidar_beams), fov=float(lidar_fov))
        if not isinstance(terminate_on_collision, (bool, np.bool_)):
            raise TypeError(f"terminate_on_collision must be a bool, got {terminate_on_collision!r}")
        self.terminate_on_collision = bool(terminate_on_collision)
        for name, value in (("goal_bonus", goal_bonus), ("collision_penalty", collision_penalty),
                            ("progress_weight", progress_weight)):
            if not np.isfinite(float(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        self.goal_bonus = float(goal_bonus)
        self.collision_penalty = float(collision_penalty)
        self.progress_weight = float(progress_weight)
        self.cost_margin = check_cost_margin(cost_margin)
        self._beam_angles = beam_angles(self.lidar)
        self.footprint: Footprint = Footprint.parse(footprint)
        self.robot_body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.robot_shape = self.footprint.pymunk_shape(self.robot_body)
        self.robot_shape.filter = pymunk.ShapeFilter(categories=_ROBOT_CATEGORY, mask=_OBSTACLE_CATEGORY)
        self.robot_shape.sensor = True
        self._query_filter = pymunk.ShapeFilter(mask=_OBSTACLE_CATEGORY)
        self._renderer = None
        self._load_world(self.world)

        self._u_lo = self.dynamics.u_lo
        self._u_hi = self.dynamics.u_hi
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = nav_observation_space(self.world.bounds, self.lidar.beams, self.lidar.range_max)

        self._x = np.zeros(4)
        self._steps = 0
        self._scan: dict[str, Any] = {}
        self._trajectory = TrajectoryBuffer()

    def _load_world(self, world: World) -> None:
        """Make ``world`` the simulated one: its goals, ray caster and pymunk space (the robot moves over)."""
        if self.robot_body.space is not None:
            self.robot_body.space.remove(self.robot_body, self.robot_shape)
        self.world = world
        self._goals = GoalSequence(world, self.progress_weight, self.goal_bonus)
        self._caster = RayCaster(world)
        self.space = build_space(world)
        self.space.add(self.robot_body, self.robot_shape)
        xmin, ymin, xmax, ymax = world.bounds
        self._query_range = float(np.hypot(xmax - xmin, ymax - ymin)) + 2.0 * _WALL_THICKNESS
        if self._renderer is not None:  # its figure is sized for the old world
            self._renderer.close()
            self._renderer = None

    # --- sensing -----------------------------------------------------------------------------
    def _clearance(self) -> float:
        """Signed clearance of the robot: for a polygon footprint its exact clearance
        (:meth:`~gpcbf_gym.footprint.Footprint.clearance`); for the disk the nearest obstacle or
        wall surface minus the radius. The walls are a finite-thickness frame, so the distance to the bounds' boundary
        (negative outside them) is taken too: beyond the frame the robot is in collision, not free."""
        if not self.footprint.is_disk:
            return self.footprint.clearance(self.world, self._x)
        px, py = float(self._x[0]), float(self._x[1])
        xmin, ymin, xmax, ymax = self.world.bounds
        inside = min(px - xmin, xmax - px, py - ymin, ymax - py)
        q = self.space.point_query_nearest((px, py), self._query_range, self._query_filter)
        d = inside if q is None else min(float(q.distance), inside)
        return d - float(self.footprint.radius)

    def _cast_scan(self) -> dict[str, Any]:
        px, py, th = float(self._x[0]), float(self._x[1]), float(self._x[2])
        world_angles = th + self._beam_angles
        dist, hit = self._caster.cast((px, py), world_angles, self.lidar.range_max)
        noise = self.np_random.standard_normal(dist.shape) * self.lidar.noise_std
        ranges = np.where(hit, np.clip(dist + noise, 0.0, self.lidar.range_max), self.lidar.range_max)
        points = np.stack([px + ranges * np.cos(world_angles), py + ranges * np.sin(world_angles)], axis=-1)
        return {
            "ranges": ranges,
            "angles": self._beam_angles.copy(),
            "points": points,
            "hit": hit,
            "origin": np.array([px, py, th]),
            "range_max": float(self.lidar.range_max),
            "noise_std": float(self.lidar.noise_std),
        }

    def _obs(self) -> np.ndarray:
        return nav_observation(self._x, self._goals.goal, self._scan["ranges"], self.observation_space)

    def _info(self, clearance: float, collision: bool) -> dict[str, Any]:
        return {
            "state": self._x.copy(),
            "scan": self._scan,
            "clearance": clearance,
            "collision": collision,
            "cost": step_cost(clearance, collision, self.cost_margin),
            **self._goals.info(),
            "sim_time": self._steps * self.dt,
        }

    def _set_state(self, x: np.ndarray) -> None:
        self._x = x
        self.robot_body.position = (float(x[0]), float(x[1]))
        self.robot_body.angle = float(x[2])
        self.space.reindex_shapes_for_body(self.robot_body)

    #: The keys ``reset(options=...)`` accepts.
    _reset_options: tuple[str, ...] = ("state",)

    def _prepare_world(self, options: dict) -> None:
        """Called by ``reset`` after seeding, before the start state: a subclass that changes the
        world per episode loads it here (``_load_world``). The fixed-world env keeps its world."""

    # --- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start at ``world.start`` with v = 0. ``options={"state": [px, py, θ, v]}`` overrides it
        (finite, inside the world bounds; v is clipped to its box). Other option keys raise."""
        super().reset(seed=seed)
        unknown = set(options or {}) - set(self._reset_options)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the env takes "
                             f"{', '.join(repr(k) for k in self._reset_options)}")
        self._prepare_world(options or {})
        x0 = np.array([*self.world.start, 0.0], dtype=float)
        if options and "state" in options:
            x0 = np.asarray(options["state"], dtype=float).reshape(4)
            if not np.all(np.isfinite(x0)):
                raise ValueError(f"options['state'] must be finite, got {x0}")
            xmin, ymin, xmax, ymax = self.world.bounds
            if not (xmin <= x0[0] <= xmax and ymin <= x0[1] <= ymax):
                raise ValueError(f"options['state'] position {x0[:2]} is outside the world bounds {self.world.bounds}")
        self._set_state(self.dynamics.clip_state(x0))
        self._goals.reset(self._x)
        self._steps = 0
        self._trajectory.clear()
        self._trajectory.append((float(self._x[0]), float(self._x[1])))
        self._scan = self._cast_scan()
        clearance = self._clearance()
        info = self._info(clearance, clearance < 0.0)
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def step(self, action):
        if not self._trajectory:  # reset() starts the trajectory; before it there is no state to drive from
            raise gym.error.ResetNeeded("call reset() before step()")
        a = self._checked_action(action)
        u = self.action_to_control(np.clip(a, -1.0, 1.0))
        x = self.dynamics.exact_step(self._x, u, self.dt)
        if not self.terminate_on_collision:
            xmin, ymin, xmax, ymax = self.world.bounds
            x[0] = min(max(x[0], xmin), xmax)
            x[1] = min(max(x[1], ymin), ymax)
        self._set_state(x)
        self._steps += 1
        self._trajectory.append((float(x[0]), float(x[1])))

        clearance = self._clearance()
        collision = clearance < 0.0
        reward, done = self._goals.advance(x)
        if collision:
            reward -= self.collision_penalty
        terminated = done or (collision and self.terminate_on_collision)
        self._scan = self._cast_scan()
        info = self._info(clearance, collision)
        if self.render_mode == "human":
            self.render()
        return self._obs(), float(reward), bool(terminated), False, info

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)``, m, holding every world of this env (here: the world's bounds)."""
        return tuple(float(b) for b in self.world.bounds)

    @property
    def state(self) -> np.ndarray:
        """The current state [px, py, θ, v] (a copy)."""
        return self._x.copy()

    @property
    def trajectory(self) -> np.ndarray:
        """Robot centre positions since reset, shape (T + 1, 2)."""
        return self._trajectory.array()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make")
            return None
        from .rendering import NavRenderer

        if self._renderer is None:
            self._renderer = NavRenderer(self.world, human=self.render_mode == "human", fps=self.metadata["render_fps"],
                                         footprint=self.footprint)
        frame = self._renderer.draw(
            state=self._x,
            scan=self._scan,
            goal_index=self._goals.index,
            goals_reached=self._goals.reached,
            trajectory=self.trajectory,
            sim_time=self._steps * self.dt,
        )
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
