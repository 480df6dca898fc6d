"""A planning nominal policy: a map from the scans (any :class:`~gpcbf_gym.mapping.Mapper`; by
default an occupancy map), D* Lite on a coarse grid, pure-pursuit-like tracking of the path, and
stall recovery.

It reads only the env's ``info`` (``state``, ``scan``, ``goal``, ``goal_index``,
``goals_reached``, ``sim_time``), the contract that both ``NavEnv`` and the ROS 2 env provide,
so it runs alone, in front of any safety filter, and on the robot. Safety is the filter's job:
the planner keeps clearance only so that the filter has less to correct.

Map: by default the mapping package's :class:`~gpcbf_gym.mapping.OccupancyMapper` on the planning
grid over the world bounds (:meth:`~gpcbf_gym.mapping.OccupancyConfig.navigation`: the bounds are
walls, a cell is occupied once ``hit_threshold`` map updates had a LiDAR return in it and stays so
— the worlds are static, and a filter covers what the map misses —, unseen space is traversable,
every ``seen_beam_stride``-th ray marks the cells it crosses as seen up to ``seen_range``). Any
other mapper can be given (``mapper=``): its ℓ_sdf is read at the planning grid's nodes. With c
the clearance ℓ_sdf of a cell (robot disk to obstacle), cells with c < ``block_margin`` are
blocked, and the planner's per-metre extra cost is ``clearance_weight · (1 − (c −
block_margin)/clearance_band)²`` inside the band, plus ``unknown_cost`` on cells never seen,
where the mapper keeps track of them (unseen space is traversable, so the robot heads for goals
it cannot see yet, e.g. behind shelving).

Planning: :class:`~gpcbf_gym.planning.DStarLitePlanner` from the goal's cell, restarted when
the goal changes and repaired incrementally otherwise. A replan happens when a newly blocked
cell lies on the remaining path, and at most every ``replan_period_s`` to take in the rest of
the map (never more often than ``min_replan_interval_s``).

Local planning (``local_planner``; the policy ``rollout``): :class:`~gpcbf_gym.policies.rollout.RolloutPlanner`
rolls the unicycle forward under a fan of candidate inputs, each held and then braked to a stop,
and takes the one that goes furthest along the path while keeping the robot disk
``rollout_clearance_min`` from the last scans' hits and, behind a filter (``safety_filter=``), the
filter's own h above what the filter's decay condition ḣ ≥ −γh allows, so that it plans where
the filter lets it go. The tracker below gives the remaining path length (the stall check reads
it), and drives alone with ``local_planner=False`` (the default, the policy ``planner``).

Tracking: the robot heads for the path point ``lookahead`` m ahead of its nearest path point;
the speed target is ``v_gain`` × the remaining path length, clipped to ``[v_floor, v_max]``,
scaled by the cosine of the heading error, at most ``v_max`` × the cosine of the bearing of the
path point ``preview`` m ahead (but not below ``v_turn``: it slows before a sharp turn), and zero
(turn in place) beyond ``turn_in_place`` rad, and slower within ``slow_clearance`` of an
obstacle; a = k_v (v_des − v), ω = k_ω · heading error (the PD law of the paper's controller).

Stall: when the remaining path has not shortened by ``stall_distance_m`` within
``stall_time_s`` (held still, or circling in front of a door), the policy replans and drives
carefully for ``careful_time_s``: it turns in place until aligned with the path, then goes at
``v_turn`` (a filter lets a slow, aligned robot through where it steers a fast one away). At a
second stall for the same goal the next ``stall_mark_length`` m of the path (and the spot just
in front of the robot) are marked blocked for that goal and the path is replanned around them;
if the marks leave no path, they are dropped. The Jackal cannot reverse (v ≥ 0), so backing off
is not available.
"""
from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass, fields
from typing import Any, Optional

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .._checks import check_integer, check_number
from ..filters.safety_filter import SafetyFilter
from ..grid2d import Grid2D
from ..mapping.base import Mapper
from ..mapping.occupancy import OccupancyConfig, OccupancyMapper
from ..planning import DStarLitePlanner, nearest_reachable
from .rollout import RolloutPlanner
from ..worlds.world import JACKAL_RADIUS

__all__ = ["PlannerConfig", "PlannerPolicy"]

_MAY_BE_ZERO = ("block_margin", "clearance_weight", "unknown_cost", "rollout_clearance_min", "rollout_h_min",
                "rollout_heading_ahead", "rollout_h_decay_share", "rollout_w_progress", "rollout_w_lateral", "rollout_w_heading",
                "rollout_w_speed", "rollout_w_clearance", "rollout_w_h")
_INTEGERS = ("hit_threshold", "seen_beam_stride", "replan_new_cells", "rollout_scans")
_BOOLS = ("replan_on_map_change", "local_planner")


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of :class:`PlannerPolicy` (lengths in m, times in s of ``info["sim_time"]``).

    :param resolution: planning grid spacing (coarse keeps D* Lite cheap).
    :param robot_radius: the robot disk's radius (for an env with a polygon footprint and no
        config given: the footprint's :meth:`~gpcbf_gym.footprint.Footprint.planning_radius`).
    :param block_margin: cells closer than ``robot_radius + block_margin`` to an occupied cell
        are blocked.
    :param clearance_band: width beyond the blocked distance over which the clearance cost
        falls to zero.
    :param clearance_weight: extra cost per metre right at the blocked distance.
    :param unknown_cost: extra cost per metre through cells never seen by a ray.
    :param hit_threshold: map updates with a LiDAR return in a cell that make it occupied (the
        default map; a given mapper has its own settings).
    :param seen_range: rays mark cells as seen up to this range (the default map).
    :param seen_beam_stride: every n-th beam marks seen cells, hits always count (the default map).
    :param map_hz: map updates per second.
    :param replan_period_s: the longest time between replans while the map changes.
    :param min_replan_interval_s: the shortest time between replans for new obstacles on the path.
    :param replan_new_cells: newly occupied cells (off the path) that call for a periodic replan
        (fewer are LiDAR noise on known surfaces); with a given mapper, new surface points
        (``MapUpdate.n_surface_points``).
    :param replan_on_map_change: also replan periodically after any map update that changed the
        map (cells freed by newly observed space included), not only after new obstacles.
    :param lookahead: distance along the path to the tracked point.
    :param v_max: cruise speed, m/s. :param v_floor: smallest speed target while driving, m/s.
    :param v_gain: speed target per metre of remaining path (slows down at the goal), 1/s.
    :param k_v: speed gain, 1/s. :param k_omega: heading gain, 1/s.
    :param turn_in_place: heading error beyond which the speed target is zero, rad.
    :param preview: distance along the path to the point whose bearing sets the turn speed, m.
    :param v_turn: speed target when that bearing is 90° or more off the heading, and at an
        obstacle, m/s.
    :param slow_clearance: below this clearance (robot disk to the nearest occupied cell, at the
        robot, the tracked point or the preview point) the speed target falls linearly to
        ``v_turn``, m.
    :param stall_time_s: the window in which no progress means a stall (``inf``: never).
    :param stall_distance_m: the least shortening of the remaining path counted as progress.
    :param careful_time_s: after a stall, drive carefully this long: align with the path
        within ``careful_align`` rad before moving, at most ``v_turn``.
    :param careful_align: the heading error allowed before moving in careful mode, rad.
    :param stall_mark_length: at a second stall for the same goal, the next this-many metres of
        the path are marked.
    :param stall_mark_radius: cells within this distance of the marked path stretch (and of
        the point just ahead of the robot) are blocked for the current goal.
    :param new_episode_jump_m: a position jump beyond this between calls means a new episode.
    :param local_planner: choose the input by rollouts (:mod:`~gpcbf_gym.policies.rollout`; the
        policy ``rollout``); False (the default): the path tracker alone.
    :param rollout_hold_s: each candidate input is held this long, s.
    :param rollout_brake_s: then the rollout brakes at full deceleration, at most this long, s.
    :param rollout_step_s: the rollouts' integration step, s.
    :param rollout_accels: candidate accelerations, evenly across the input box.
    :param rollout_omegas: candidate turn rates, evenly across the input box.
    :param rollout_clearance_min: an admissible rollout keeps the robot disk this far from every
        hit of the last ``rollout_scans`` scans, m.
    :param rollout_clearance_band: below this clearance a rollout's score falls, m.
    :param rollout_scans: the scans whose hits the rollouts are checked against.
    :param rollout_h_min: behind a filter, an admissible rollout keeps h at or above this, and at
        or above ``rollout_h_decay_share`` of h(now)·exp(−γt), the filter's decay bound, while it
        holds its input.
    :param rollout_h_decay_share: see above (1: the filter's bound itself; less leaves slack for
        the interpolation).
    :param rollout_h_band: below this h a rollout's score falls.
    :param rollout_path_window: path points past the robot's nearest one the rollouts are
        projected on.
    :param rollout_heading_ahead: the heading error is to the path point this far past a
        rollout's projection, m.
    :param rollout_w_progress: score per metre of progress along the path.
    :param rollout_w_lateral: score lost per metre from the path.
    :param rollout_w_heading: score lost per radian of heading error.
    :param rollout_w_speed: score at top speed (0 at rest).
    :param rollout_w_clearance: score lost at zero clearance (falling to 0 at the band).
    :param rollout_w_h: score lost at h = 0 (falling to 0 at the band).
    """

    resolution: float = 0.2
    robot_radius: float = JACKAL_RADIUS
    block_margin: float = 0.05
    clearance_band: float = 0.6
    clearance_weight: float = 3.0
    unknown_cost: float = 0.5
    hit_threshold: int = 2
    seen_range: float = 8.0
    seen_beam_stride: int = 8
    map_hz: float = 4.0
    replan_period_s: float = 3.0
    replan_new_cells: int = 10
    replan_on_map_change: bool = False
    min_replan_interval_s: float = 0.25
    lookahead: float = 0.7
    v_max: float = 1.0
    v_floor: float = 0.1
    v_gain: float = 0.4
    k_v: float = 1.0
    k_omega: float = 2.0
    turn_in_place: float = 1.0
    preview: float = 2.0
    v_turn: float = 0.3
    slow_clearance: float = 1.0
    stall_time_s: float = 4.0
    stall_distance_m: float = 0.25
    careful_time_s: float = 6.0
    careful_align: float = 0.3
    stall_mark_length: float = 1.5
    stall_mark_radius: float = 0.35
    new_episode_jump_m: float = 1.0
    local_planner: bool = False
    rollout_hold_s: float = 1.0
    rollout_brake_s: float = 2.0
    rollout_step_s: float = 0.1
    rollout_accels: int = 5
    rollout_omegas: int = 15
    rollout_clearance_min: float = 0.03
    rollout_clearance_band: float = 0.3
    rollout_scans: int = 2
    rollout_h_min: float = 0.0
    rollout_h_band: float = 0.1
    rollout_h_decay_share: float = 0.9
    rollout_path_window: int = 30
    rollout_heading_ahead: float = 0.6
    rollout_w_progress: float = 1.0
    rollout_w_lateral: float = 0.8
    rollout_w_heading: float = 0.4
    rollout_w_speed: float = 0.3
    rollout_w_clearance: float = 0.5
    rollout_w_h: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            name, value = f"PlannerConfig.{f.name}", getattr(self, f.name)
            if f.name in _INTEGERS:
                check_integer(name, value, 1)
            elif f.name in ("rollout_accels", "rollout_omegas", "rollout_path_window"):
                check_integer(name, value, 2)  # both ends of the input box; a segment of the path
            elif f.name in _BOOLS:
                if not isinstance(value, (bool, np.bool_)):
                    raise TypeError(f"{name} must be a bool, got {value!r}")
            elif f.name == "stall_time_s":
                if not (isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0):
                    raise ValueError(f"{name} must be a positive number (inf: never), got {value!r}")
            else:
                check_number(name, value, positive=f.name not in _MAY_BE_ZERO)
        if self.v_floor > self.v_max:
            raise ValueError(f"PlannerConfig.v_floor ({self.v_floor}) must not exceed v_max ({self.v_max})")


class PlannerPolicy:
    """``action = policy(obs, info)``: a nominal policy that plans around what it has seen.

    :param env: the (possibly wrapped) env; its ``unwrapped`` is a
        :class:`~gpcbf_gym.envs.base.RobotEnv` (checked here) that gives the input box, the action
        mapping, ``dt`` and, unless ``bounds`` is given, ``world.bounds`` (the world's own box, not
        ``map_bounds``: the planner's grid is the current world's).
    :param config: a :class:`PlannerConfig`; ``None`` takes the defaults.
    :param bounds: ``(xmin, ymin, xmax, ymax)`` of the map, m (default: the env's world bounds,
        or the given mapper's grid).
    :param mapper: the map to plan on (any :class:`~gpcbf_gym.mapping.Mapper`; None: an
        :class:`~gpcbf_gym.mapping.OccupancyMapper` on the planning grid, rebuilt for each world).
        The policy owns it: it folds in the scans, resets it with each episode and hands it a new
        world, so it must not be a filter's mapper.
    :param safety_filter: the :class:`~gpcbf_gym.filters.SafetyFilter` in front of the robot, or a
        function returning the current one (a filter wrapper rebuilds its filter for a new world),
        or None. The local planner scores its rollouts on the filter's barrier where it has a
        value grid (``has_value_grid``) and keeps to the filter's own decay rate γ of h. The
        episode loop passes the method's filter here.
    :param overrides: fields of :class:`PlannerConfig` (e.g. ``resolution=0.2``).
    :raises TypeError: the env is not a RobotEnv, ``mapper`` is not a Mapper, ``safety_filter`` is
        neither a SafetyFilter, a function nor None, or an unknown config key.
    :raises ValueError: no bounds available, or a bad config value.
    """

    def __init__(self, env: Any, config: Optional[PlannerConfig] = None,
                 bounds: Optional[tuple[float, float, float, float]] = None, mapper: Optional[Mapper] = None,
                 safety_filter: Any = None, **overrides: Any) -> None:
        cfg = config if config is not None else PlannerConfig()
        footprint = getattr(env.unwrapped, "footprint", None)
        if config is None and "robot_radius" not in overrides and footprint is not None and not footprint.is_default:
            # the width a filter certifies for the polygon along its heading, not its corners
            overrides = {**overrides, "robot_radius": footprint.planning_radius()}
        if overrides:
            unknown = set(overrides) - {f.name for f in fields(PlannerConfig)}
            if unknown:
                raise TypeError(f"PlannerPolicy got unknown config keys: {sorted(unknown)}")
            cfg = PlannerConfig(**{**{f.name: getattr(cfg, f.name) for f in fields(cfg)}, **overrides})
        from ..envs.base import check_robot_env  # here: importing the policies loads no simulator

        self.config = cfg
        self.env = env
        base = check_robot_env(env.unwrapped, "PlannerPolicy")
        self._u_lo = np.asarray(base.dynamics.u_lo, dtype=float)
        self._u_hi = np.asarray(base.dynamics.u_hi, dtype=float)
        self._to_action = base.control_to_action
        self._dt = float(base.dt)
        if mapper is not None and not isinstance(mapper, Mapper):
            raise TypeError(f"PlannerPolicy: mapper must be a gpcbf_gym.mapping.Mapper, got {type(mapper).__name__}")
        self._given_mapper = mapper
        if safety_filter is not None and not (isinstance(safety_filter, SafetyFilter) or callable(safety_filter)):
            raise TypeError(f"PlannerPolicy: safety_filter must be a gpcbf_gym.filters.SafetyFilter, a function "
                            f"returning one, or None, got {type(safety_filter).__name__}")
        self._filter = safety_filter
        v_max = float(base.dynamics.x_hi[3]) if base.dynamics.state_dim > 3 else cfg.v_max
        self._local = RolloutPlanner(self._u_lo, self._u_hi, min(v_max, cfg.v_max), cfg.robot_radius, cfg)
        if bounds is None and mapper is not None:
            bounds = (*mapper.grid.lo, *mapper.grid.hi)
        self._fixed_bounds = None if bounds is None else tuple(float(b) for b in bounds)
        self._world = None
        self.mapper: Optional[Mapper] = mapper
        self.grid: Optional[Grid2D] = None
        self.call_times_s: list[float] = []
        self.reset()

    # --- episode -------------------------------------------------------------------------------
    def _bounds(self) -> tuple[float, float, float, float]:
        if self._fixed_bounds is not None:
            return self._fixed_bounds
        world = self.env.unwrapped.world
        if world is None:
            raise ValueError("PlannerPolicy needs bounds=(xmin, ymin, xmax, ymax): the env has no world")
        return tuple(float(b) for b in world.bounds)

    def _navigation_map(self) -> OccupancyMapper:
        """The default map: occupancy on the planning grid, its distances capped beyond the
        farthest the costs and the slow-down read."""
        cfg = self.config
        cap = cfg.robot_radius + max(cfg.block_margin + cfg.clearance_band, cfg.slow_clearance) + cfg.resolution
        occ = OccupancyConfig.navigation(distance_cap=cap, hit_threshold=cfg.hit_threshold, max_range_used=cfg.seen_range,
                                         observe_beam_stride=cfg.seen_beam_stride)
        return OccupancyMapper(self.grid, occ, robot_radius=cfg.robot_radius)

    def reset(self) -> None:
        """Forget the map, the plan and the progress (call at episode start; a new episode is
        also detected from ``info``: fewer goals reached, sim time going back, a jump in position)."""
        world = self.env.unwrapped.world
        if self._given_mapper is not None and world is not None and world is not self._world and self._world is not None:
            self._given_mapper.follow_world(world)
        self._world = world
        bounds = self._bounds()
        cfg = self.config
        self.grid = Grid2D.from_bounds(bounds, cfg.resolution)
        nx, ny = self.grid.shape
        self._sp = np.asarray(self.grid.spacing)
        if self._given_mapper is None:
            self.mapper = self._navigation_map()
        else:
            self.mapper.reset()
        self._points = self.grid.points()
        self._read_map()  # the map as reset: the walls (the default map), or nothing certified
        self._n_occupied = -1
        self._stall_marks = np.zeros((nx, ny), bool)
        self.planner: Optional[DStarLitePlanner] = None
        self._plan_goal: Optional[tuple[int, int]] = None
        self._goal: Optional[np.ndarray] = None
        self._goal_cell: Optional[tuple[int, int]] = None
        self.path_xy: list[tuple[float, float]] = []
        self._path_arr, self._s_arr = np.zeros((0, 2)), np.zeros(0)
        self._path_cells: list[tuple[int, int]] = []
        self._s: list[float] = []
        self._idx = 0
        self._t_map = -math.inf
        self._t_plan = -math.inf
        self._path_hit = False
        self._new_occupied = 0
        self._map_changed = False
        self._last: Optional[tuple[float, int, float, float]] = None  # (sim time, goals reached, x, y)
        self._steps = 0
        self._stall_ref: Optional[tuple[float, float]] = None  # (since when, remaining path there)
        self._goal_stalls = 0
        self._careful_until = -math.inf
        self.replans = 0
        self.restarts = 0
        self.map_updates = 0
        self.stalls = 0
        self._scan_hits: list[np.ndarray] = []
        self._scan_seen: Any = None
        self._tree: Optional[cKDTree] = None
        self.last_rollout: Optional[dict] = None
        #: the path point the tracker heads for (``lookahead`` m on along the path; the goal
        #: without a path), set by every :meth:`control`
        self.lookahead_xy: Optional[tuple[float, float]] = None
        self.status = "idle"

    def _detect_new_episode(self, t: float, reached: int, x: float, y: float) -> None:
        if self._last is not None:
            t0, r0, x0, y0 = self._last
            if reached < r0 or t < t0 or math.hypot(x - x0, y - y0) > self.config.new_episode_jump_m:
                self.reset()
        if self.env.unwrapped.world is not self._world:
            self.reset()  # a new world (e.g. drawn at reset): new bounds, new map

    # --- map -----------------------------------------------------------------------------------
    def _update_map(self, state: np.ndarray, scan: dict) -> bool:
        """Fold a scan into the mapper; True when its map changed (always on the first update)."""
        upd = self.mapper.update(scan, state)
        self.map_updates += 1
        first = self._n_occupied < 0
        if not first and upd.dirty is None:
            return False
        n = int(upd.n_surface_points)
        self._new_occupied += 0 if first else max(n - self._n_occupied, 0)
        self._map_changed = True
        self._n_occupied = n
        self._read_map()
        return True

    def _read_map(self) -> None:
        """The clearance c at the planning grid's nodes, the blocked cells and the clearance costs."""
        cfg = self.config
        m = self.mapper
        c = np.asarray(m.sdf if m.grid == self.grid else m.query(self._points), dtype=float)
        self._clear = c
        self._blocked_map = c < cfg.block_margin
        self._clear_cost = cfg.clearance_weight * np.clip(1.0 - (c - cfg.block_margin) / cfg.clearance_band, 0.0, 1.0) ** 2

    @property
    def occupied(self) -> np.ndarray:
        """The nodes of :attr:`grid` the map puts inside an obstacle (clearance ≤ −robot radius)."""
        return self._clear <= -self.config.robot_radius

    @property
    def blocked(self) -> np.ndarray:
        """The cells the planner may not enter: inflated obstacles and stall marks (a copy)."""
        return self._blocked_map | self._stall_marks

    @property
    def remaining_path_m(self) -> float:
        """The length of the path from the robot's nearest path point on, m (inf: no path)."""
        return float(self._s[-1] - self._s[self._idx]) if self._s else math.inf

    def _costs(self) -> tuple[np.ndarray, np.ndarray]:
        seen = self.mapper.observed if self.mapper.grid == self.grid else None
        unseen = np.zeros(self.grid.shape, bool) if seen is None else ~seen
        # quantized, so that small shifts of the distance field do not touch many planner cells
        cost = np.round((self._clear_cost + self.config.unknown_cost * unseen) * 8.0) / 8.0
        return self._blocked_map | self._stall_marks, cost

    # --- planning ------------------------------------------------------------------------------
    def _cell(self, xy: np.ndarray) -> tuple[int, int]:
        ij = self.grid.index_of(xy)
        return int(ij[0]), int(ij[1])

    def _nearest_free(self, ij: tuple[int, int], blocked: np.ndarray) -> tuple[int, int]:
        if not blocked[ij]:
            return ij
        # distance transform of the free cells: the nearest free cell's index, vectorized
        if blocked.all():
            return ij
        _, inds = ndimage.distance_transform_edt(blocked, return_indices=True)
        return int(inds[0][ij]), int(inds[1][ij])

    def _replan(self, xy: np.ndarray, t: float) -> None:
        blocked, cost = self._costs()
        start = self._nearest_free(self._cell(xy), blocked)
        goal = self._nearest_free(self._goal_cell, blocked)
        if self.planner is None or goal != self._plan_goal:
            self.planner = DStarLitePlanner(blocked, start, goal, spacing=float(min(self._sp)), cell_cost=cost)
            self._plan_goal = goal
            self.restarts += 1
        else:
            self.planner.move_start(start)
            self.planner.set_blocked(blocked, cost)
        if math.isinf(self.planner.plan()):
            if self._stall_marks.any():
                self._stall_marks[:] = False  # the marks cut the last way through: drop them
                self.planner.set_blocked(*self._costs())
            if math.isinf(self.planner.plan()):
                sub = nearest_reachable(blocked, start, goal)
                if sub is not None and sub != goal:
                    self.planner = DStarLitePlanner(blocked, start, sub, spacing=float(min(self._sp)), cell_cost=cost)
                    self._plan_goal = sub
                    self.restarts += 1
                    self.planner.plan()
        cells = self.planner.path()
        self._set_path(cells, xy)
        if self._stall_ref is not None:  # progress counts along the new path, in the same window
            self._stall_ref = (self._stall_ref[0], self._s[-1] if self._s else math.inf)
        self._t_plan = t
        self._path_hit = False
        self._new_occupied = 0
        self._map_changed = False
        self.replans += 1

    def _set_path(self, cells: list[tuple[int, int]], xy: np.ndarray) -> None:
        self._path_cells = cells
        lo, sp = self.grid.lo, self.grid.spacing
        pts = [(lo[0] + i * sp[0], lo[1] + j * sp[1]) for i, j in cells]
        if pts and self._plan_goal == self._goal_cell:
            pts[-1] = (float(self._goal[0]), float(self._goal[1]))  # the true goal, not its node
        if pts:
            pts[0] = (float(xy[0]), float(xy[1]))
        s = [0.0]
        for a, b in zip(pts, pts[1:]):
            s.append(s[-1] + math.hypot(b[0] - a[0], b[1] - a[1]))
        self.path_xy, self._s, self._idx = pts, s, 0
        self._path_arr, self._s_arr = np.asarray(pts, dtype=float).reshape(-1, 2), np.asarray(s, dtype=float)

    def _path_blocked(self) -> bool:
        if not self._path_cells:
            return True
        cells = self._path_cells[self._idx:]
        if not cells:
            return False
        ij = np.asarray(cells).T
        return bool(np.any(self._blocked_map[ij[0], ij[1]]))

    # --- tracking ------------------------------------------------------------------------------
    def _track(self, state: np.ndarray, careful: bool) -> tuple[np.ndarray, float]:
        """Physical input toward the lookahead point, and the remaining path length; ``careful``
        (after a stall): align with the path first, then drive at ``v_turn``."""
        cfg = self.config
        px, py, th, v = (float(s) for s in state[:4])
        pts, s = self.path_xy, self._s
        if len(pts) < 2:
            self.lookahead_xy = (float(self._goal[0]), float(self._goal[1])) if len(pts) == 0 else tuple(pts[-1])
            a = max(-cfg.k_v * v, float(self._u_lo[0]))
            return np.array([a, 0.0]), (math.hypot(self._goal[0] - px, self._goal[1] - py) if len(pts) == 0 else 0.0)
        # nearest path point, searched forward from the last one (monotone progress)
        best, best_d = self._idx, math.inf
        for k in range(self._idx, min(len(pts), self._idx + 12)):
            d = math.hypot(pts[k][0] - px, pts[k][1] - py)
            if d < best_d:
                best, best_d = k, d
        self._idx = best
        remaining = s[-1] - s[best] + best_d
        target_s = s[best] + cfg.lookahead
        k = min(bisect.bisect_left(s, target_s), len(pts) - 1)
        tx, ty = pts[k]
        if math.hypot(tx - px, ty - py) < 1e-6:
            tx, ty = pts[-1]
        self.lookahead_xy = (float(tx), float(ty))
        err = math.atan2(ty - py, tx - px) - th
        err = (err + math.pi) % (2.0 * math.pi) - math.pi
        # the turn ahead: bearing of the path point ``preview`` m on, relative to the heading
        k2 = min(bisect.bisect_left(s, s[best] + cfg.preview), len(pts) - 1)
        fx, fy = pts[k2]
        err_far = math.atan2(fy - py, fx - px) - th
        err_far = (err_far + math.pi) % (2.0 * math.pi) - math.pi
        if abs(err) > (cfg.careful_align if careful else cfg.turn_in_place):
            v_des = 0.0
        else:
            v_des = min(cfg.v_max, max(cfg.v_floor, cfg.v_gain * remaining)) * max(math.cos(err), 0.0)
            v_des = min(v_des, max(cfg.v_turn, cfg.v_max * math.cos(min(abs(err_far), 0.5 * math.pi))))
            # near obstacles (here, at the tracked point, at the preview point) slower: a filter
            # lets a slow robot turn close to a wall, a fast one it steers away
            field, lo, sp = self._clear, self.grid.lo, self.grid.spacing
            clear = math.inf
            nx, ny = self.grid.shape
            for qx, qy in ((px, py), (tx, ty), (fx, fy)):
                i = min(max(int(round((qx - lo[0]) / sp[0])), 0), nx - 1)
                j = min(max(int(round((qy - lo[1]) / sp[1])), 0), ny - 1)
                clear = min(clear, float(field[i, j]))
            v_des = min(v_des, cfg.v_turn + (cfg.v_max - cfg.v_turn) * min(max(clear / cfg.slow_clearance, 0.0), 1.0) ** 2)
            if careful:
                v_des = min(v_des, cfg.v_turn)
        a = min(max(cfg.k_v * (v_des - v), float(self._u_lo[0])), float(self._u_hi[0]))
        omega = min(max(cfg.k_omega * err, float(self._u_lo[1])), float(self._u_hi[1]))
        return np.array([a, omega]), remaining

    def _check_stall(self, xy: np.ndarray, th: float, t: float, remaining: float) -> None:
        cfg = self.config
        ref = self._stall_ref
        if ref is None or remaining <= ref[1] - cfg.stall_distance_m:
            self._stall_ref = (t, remaining)
            return
        if t - ref[0] < cfg.stall_time_s:
            return
        self.stalls += 1
        self._goal_stalls += 1
        self._careful_until = t + cfg.careful_time_s
        self.status = "stall_recovery"
        if self._goal_stalls >= 2:
            # careful driving did not get through: the way ahead is blocked, mark it
            # (not the robot's own surroundings: it must still be able to turn and leave)
            gap = cfg.robot_radius + cfg.stall_mark_radius
            ahead = [xy + gap * np.array([math.cos(th), math.sin(th)])]
            s0 = self._s[self._idx] if self._s else 0.0
            ahead += [np.asarray(p) for p, s in zip(self.path_xy[self._idx:], self._s[self._idx:])
                      if gap <= s - s0 <= gap + cfg.stall_mark_length]
            pts = self._points
            mark = np.zeros(self.grid.shape, bool)
            for c in ahead:
                mark |= np.sum((pts - c) ** 2, axis=-1) <= cfg.stall_mark_radius ** 2
            mark &= np.sum((pts - xy) ** 2, axis=-1) > cfg.robot_radius ** 2
            mark[self._goal_cell] = False
            self._stall_marks |= mark
        self._replan(xy, t)
        self._stall_ref = (t, self._s[-1] if self._s else math.inf)

    # --- local planning ------------------------------------------------------------------------
    def _note_scan(self, scan: Optional[dict]) -> None:
        """Keep the hits of the last ``rollout_scans`` scans (world frame) and their KD-tree."""
        if scan is None or scan is self._scan_seen:
            return
        self._scan_seen = scan
        pts = np.asarray(scan.get("points", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
        hit = np.asarray(scan.get("hit", np.ones(len(pts), bool)), dtype=bool).reshape(-1)
        pts = pts[hit & np.all(np.isfinite(pts), axis=1)] if len(hit) == len(pts) else pts[np.all(np.isfinite(pts), axis=1)]
        self._scan_hits.append(pts)
        del self._scan_hits[:-self.config.rollout_scans]
        allpts = np.concatenate(self._scan_hits) if self._scan_hits else np.zeros((0, 2))
        self._tree = cKDTree(allpts) if len(allpts) else None

    def _h_of(self):
        """``(h_of, v_floor, gamma)``: h at many states from the filter's value grid, the barrier's
        speed floor (below it h < 0) and the filter's γ, or ``(None, 0.0, 0.0)`` (no filter, or a
        barrier without a value grid)."""
        f = self._filter
        if f is not None and not isinstance(f, SafetyFilter):
            f = f()
        b = None if f is None else f.barrier
        if b is None or not b.has_value_grid or b.grid is None:
            return None, 0.0, 0.0
        try:
            values = b.values
        except RuntimeError:  # no values yet (before the filter's first reset)
            return None, 0.0, 0.0
        grid = b.grid
        try:
            v_floor = max(float(b.v_min), 0.0)
        except NotImplementedError:
            v_floor = 0.0
        return (lambda states: grid.interpolate(values, states)), v_floor, float(f.config.gamma)

    # --- the call ------------------------------------------------------------------------------
    def control(self, info: dict) -> np.ndarray:
        """Physical input [a, ω] for the env's ``info``."""
        cfg = self.config
        state = np.asarray(info["state"], dtype=float)
        xy = state[:2]
        goal = info["goal"]
        gx, gy = float(goal[0]), float(goal[1])
        reached = int(info.get("goals_reached", 0))
        t = float(info["sim_time"]) if "sim_time" in info else self._steps * self._dt
        x, y = float(state[0]), float(state[1])
        self._detect_new_episode(t, reached, x, y)
        self._last = (t, reached, x, y)
        self._steps += 1
        if self._goal is None or gx != self._goal[0] or gy != self._goal[1]:
            self._goal = np.array([gx, gy])
            self._goal_cell = self._cell(goal)
            self._stall_marks[:] = False
            self._stall_ref = None
            self._goal_stalls = 0
            self._careful_until = -math.inf
            self.planner = None
        if t - self._t_map >= 1.0 / cfg.map_hz - 1e-9 and info.get("scan") is not None:
            self._t_map = t
            if self._update_map(state, info["scan"]) and self._path_blocked():
                self._path_hit = True
        if self._n_occupied < 0:  # no scan yet: only the walls
            self._update_map(state, {"hit": np.zeros(0, bool), "points": np.zeros((0, 2)), "ranges": np.zeros(0),
                                     "angles": np.zeros(0), "origin": state[:3]})
        since = t - self._t_plan
        if self.planner is None or self._plan_goal is None:
            self._replan(xy, t)
        elif self._path_hit and since >= cfg.min_replan_interval_s:
            self._replan(xy, t)
        elif since >= cfg.replan_period_s and (self._new_occupied >= cfg.replan_new_cells or not self._path_cells
                                               or (cfg.replan_on_map_change and self._map_changed)):
            self._replan(xy, t)  # obstacles off the path change the clearance costs near it
        careful = t < self._careful_until
        u, remaining = self._track(state, careful)
        if cfg.local_planner and len(self.path_xy) >= 2:
            self._note_scan(info.get("scan"))
            h_of, v_floor, gamma = self._h_of()
            u, self.last_rollout = self._local.choose(
                state, self._tree, self._path_arr, self._s_arr, self._idx, h_of=h_of,
                v_floor=v_floor, gamma=gamma, v_cap=max(cfg.v_turn, v_floor) if careful else math.inf)
        self.status = "tracking" if self.path_xy else "no_path"
        self._check_stall(xy, float(state[2]), t, remaining)
        return u

    def __call__(self, obs: Any, info: dict) -> np.ndarray:
        """Normalised action in [−1, 1]² for the env's ``info`` (``obs`` is not used)."""
        t0 = time.perf_counter()
        u = self.control(info)
        action = np.asarray(self._to_action(u), dtype=np.float32)
        self.call_times_s.append(time.perf_counter() - t0)
        return action

    def call_time_stats(self) -> dict[str, float]:
        """Median and 95th percentile of the per-call wall time, µs, and the number of calls."""
        if not self.call_times_s:
            return {"calls": 0, "median_us": math.nan, "p95_us": math.nan, "mean_us": math.nan}
        a = np.asarray(self.call_times_s) * 1e6
        return {"calls": int(a.size), "median_us": float(np.median(a)), "p95_us": float(np.percentile(a, 95)),
                "mean_us": float(a.mean())}
