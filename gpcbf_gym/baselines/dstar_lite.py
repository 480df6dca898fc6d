"""The D* Lite baseline (paper section V, baseline 4): no safety filter — an incremental planner
on an 8-connected grid derived from the GP-SDF, whose path the PD controller tracks.

Each scheduled map update (``map_hz``, simulation time, as for the filters) folds the scan into
the GP-SDF mapper; the planning grid (``plan_resolution``) is blocked where the interpolated
clearance lower bound ℓ_sdf is below ``margin`` (unobserved space is negative, so blocked), and
only the cells whose state changed go to :meth:`DStarLitePlanner.update_cells` before the replan (the
key modifier k_m absorbs the robot's motion). When the goal cell is blocked (typically:
unobserved), a flood fill from the robot picks the nearest reachable free cell to it
(:func:`~gpcbf_gym.planning.nearest_reachable`) as the planner's goal; the search restarts only
when that substitute goal moves.

Tracking: the PD law (:func:`gpcbf_gym.baselines.pd_control`) steers toward the first path cell
at least ``lookahead`` m away; its speed target uses the remaining path length (so it slows
down at the path's end, not at every waypoint). With no path, it brakes to a stop.

``info["safety_filter"]`` has the filters' schema: h = ℓ(x) = min(ℓ_sdf(px, py), v − v_min) from
the GP-SDF at the robot (:class:`~gpcbf_gym.barriers.SDFBarrier`), ``intervened``
when the planner's action differs from the nominal one, ``fallback`` False, ``safe_fraction``
the share of the (px, py) × speed grid with ℓ ≥ 0, ``status`` ``planned`` / ``no_path``, plus
``replans``, ``path_cost_m`` and ``plan_goal``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional

import numpy as np

from ..barriers import SDFBarrier
from ..filters.cbf_qp import FilterConfig
from ..filters.safety_filter import FilterInfo, check_parts, hand_over_map
from ..filters.scheduler import Algorithm1Clock, SchedulerConfig, Tick, UpdateCounters
from ..grid2d import Grid2D
from ..mapping.base import Mapper, MapUpdate
from ..planning import DStarLitePlanner
from ..planning import nearest_reachable
from ..filters.config import GRID_KEY, GridConfig, env_map_bounds, gp_sdf_keys, map_resolution, take_fields
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper
from ..policies.pd import pd_control

__all__ = ["DStarLite", "DStarLiteController", "DStarConfig", "PlanConfig"]


@dataclass(frozen=True)
class PlanConfig:
    """The planner and its tracking (flat keys of the same names).

    :param plan_resolution: the planner grid's spacing, m.
    :param margin: cells with ℓ_sdf < margin are blocked, m.
    :param lookahead: waypoint distance along the path, m.
    :param v_min: speed floor in h = min(ℓ_sdf, v − v_min) (reporting only), m/s.
    """

    plan_resolution: float = 0.2
    margin: float = 0.05
    lookahead: float = 0.5
    v_min: float = 0.1


@dataclass(frozen=True)
class DStarConfig:
    """The D* Lite baseline's settings: :meth:`from_flat` builds them from flat keys.

    :param grid: the GP-SDF map grid (:class:`~gpcbf_gym.filters.config.GridConfig`).
    :param mapper: the ``GPSDFConfig`` (the paper's). :param schedule: the map rate (``SchedulerConfig``).
    :param qp: only its ``nan_action`` matters (``FilterConfig``). :param plan: :class:`PlanConfig`.
    """

    grid: GridConfig
    mapper: Any
    schedule: SchedulerConfig
    qp: FilterConfig
    plan: PlanConfig

    @classmethod
    def from_flat(cls, env: Any, flat: Optional[Mapping[str, Any]] = None, name: str = "DStarLite") -> "DStarConfig":
        """The config that flat keys give for ``env`` (its ``map_bounds``): fields of
        ``GPSDFConfig``, ``SchedulerConfig`` and :class:`PlanConfig`, ``nan_action``,
        ``map_resolution`` (m; default :func:`~gpcbf_gym.filters.config.map_resolution`'s), or
        whole ``gp_config`` / ``scheduler_config``.

        :raises TypeError: a key none of them takes.
        """
        cfg = dict(flat or {})
        mapper = gp_sdf_keys(cfg)
        schedule = take_fields(SchedulerConfig, cfg, cfg.pop("scheduler_config", None))
        qp = FilterConfig(nan_action=cfg.pop("nan_action")) if "nan_action" in cfg else FilterConfig()
        # fixed across the env's worlds: the grids keep their shapes
        grid = GridConfig(bounds=env_map_bounds(env), resolution=map_resolution(cfg))
        cfg.pop(GRID_KEY, None)
        plan = PlanConfig(**{f.name: float(cfg.pop(f.name)) for f in fields(PlanConfig) if f.name in cfg})
        if cfg:
            raise TypeError(f"{name} got unknown config keys: {sorted(cfg)}")
        return cls(grid=grid, mapper=mapper, schedule=schedule, qp=qp, plan=plan)

    def flat(self) -> dict[str, Any]:
        """Every setting as flat keys; ``from_flat(env, config.flat())`` rebuilds it."""
        out = {f.name: getattr(self.mapper, f.name) for f in fields(self.mapper)}
        out.update({f.name: getattr(self.schedule, f.name) for f in fields(self.schedule)})
        out.update({f.name: getattr(self.plan, f.name) for f in fields(self.plan)})
        out.update(nan_action=self.qp.nan_action, **{GRID_KEY: self.grid.resolution})
        return out


class DStarLiteController(UpdateCounters):
    """The planner in the place of a safety filter: ``controller(state, u_nom) -> (u, FilterInfo)``.

    It keeps Algorithm 1's clock (:class:`~gpcbf_gym.filters.scheduler.Algorithm1Clock`: a map
    update every 1/map_hz in sim time), maps every scan at once and replans after each map
    update; ``u_nom`` is only compared against, never used. It answers the filter's calls
    (``reset``, ``observe``, ``update_map``, ``refine``, the counters), so the wrappers and the
    :class:`~gpcbf_gym.filters.ThreadedScheduler` drive it as they drive a ``SafetyFilter``.

    :param dynamics: the robot model. :param mapper: the GP-SDF mapper (any
        :class:`~gpcbf_gym.mapping.Mapper`; its map is read at once, so no pipelining or lazy map).
    :param plan_grid: the planner's grid (cells are its nodes).
    :param margin: cells with ℓ_sdf < margin are blocked, m.
    :param lookahead: waypoint distance along the path, m.
    :param v_min: speed floor in h = min(ℓ_sdf, v − v_min) (reporting only).
    :param filter_config: only ``nan_action`` matters here.
    :param scheduler_config: map rate (the refine tick does nothing).
    :param k_v: PD speed gain. :param k_omega: PD heading gain.
    """

    def __init__(self, dynamics, mapper, plan_grid: Grid2D, margin: float = PlanConfig.margin,
                 lookahead: float = PlanConfig.lookahead, v_min: float = PlanConfig.v_min, filter_config: FilterConfig = FilterConfig(),
                 scheduler_config: SchedulerConfig = SchedulerConfig(), k_v: float = 1.0, k_omega: float = 2.0) -> None:
        if lookahead <= 0:
            raise ValueError(f"lookahead must be positive, got {lookahead}")
        barrier = SDFBarrier(mapper.grid, dynamics, v_min=v_min)
        check_parts(mapper, barrier)
        self.dynamics = dynamics
        self.mapper: Mapper = mapper
        self.barrier = barrier
        self.config = filter_config
        self.schedule = scheduler_config
        self.clock = Algorithm1Clock(scheduler_config)
        self._reset_counters()
        self.plan_grid = plan_grid
        self.margin = float(margin)
        self.lookahead = float(lookahead)
        self.k_v, self.k_omega = float(k_v), float(k_omega)
        self._plan_pts = plan_grid.points()
        self._goal_world: Optional[np.ndarray] = None
        self._goal_cell: Optional[tuple[int, int]] = None
        self._reset_plan()

    def _reset_plan(self) -> None:
        self.planner: Optional[DStarLitePlanner] = None
        self.blocked = np.ones(self.plan_grid.shape, bool)
        self.plan_goal: Optional[tuple[int, int]] = None
        self.replans = 0
        self.restarts = 0
        self.path: list[tuple[int, int]] = []
        self.path_cost = math.inf
        self.plan_time_s = 0.0

    def set_goal(self, goal: np.ndarray) -> None:
        """The env's current goal (world frame, m); a new goal restarts the search."""
        goal = np.asarray(goal, dtype=float)[:2]
        if self._goal_world is None or not np.array_equal(goal, self._goal_world):
            self._goal_world = goal.copy()
            self._goal_cell = tuple(int(v) for v in self.plan_grid.index_of(goal))
            self.planner = None

    # --- Algorithm 1's schedule, with a planner in place of the refine ---------------------
    def reset(self, state: np.ndarray, scan: Optional[dict], t: float = 0.0) -> None:
        """Map the first scan and plan on it (as a filter's reset maps and converges).

        :param state: the robot state. :param scan: its scan (None: none).
        :param t: the reset's simulation time, s (the clock starts there).
        """
        self._reset_plan()
        self._reset_counters()
        self.clock.reset(t)
        self.mapper.reset()
        self.barrier.reset()
        self.update_map(state, scan)
        # the raw SDF has nothing to converge (this checks a map arrived); counted as the
        # filters count their initial convergence, so the records have the same schema
        t0 = time.perf_counter()
        if self.schedule.converge_at_reset:
            self.barrier.converge()
        else:
            self.barrier.refine(center=np.asarray(state))
        self.refine_time_s += time.perf_counter() - t0
        self.refine_updates += 1
        self._safe_fraction = float(self.barrier.safe_fraction())

    def observe(self, t: float, state: np.ndarray, scan: Optional[dict]) -> None:
        """The clock's tick after an env step at simulation time ``t``: map and replan on a map
        tick, refresh the safe share on a refine tick.

        :param t: the simulation time after the step, s. :param state: the robot state then.
        :param scan: the scan then (None: none).
        """
        tick = self.clock.advance(t)
        if tick.map_due:
            self.update_map(state, scan)
        if tick.refine_due:
            self.refine(state)

    def update_map(self, state: np.ndarray, scan: Optional[dict], pipelined: Optional[bool] = None,
                   tick: Optional[Tick] = None) -> None:
        """Map the scan at once and replan on the new map (the planner reads it now, so no
        pipelined or lazy map).

        :param state: the robot state. :param scan: the scan (None: replan on the current map).
        :param pipelined: the filter's argument, meaningless here. :param tick: likewise.
        """
        if scan is not None:
            t0 = time.perf_counter()
            upd = self.mapper.update(scan, np.asarray(state))
            self.last_map_update = upd
            hand_over_map(self.mapper, self.barrier, upd, first=self.map_updates == 0)
            self.map_time_s += time.perf_counter() - t0
            self.map_updates += 1
        self.replan(np.asarray(state, dtype=float))

    def refine(self, state: np.ndarray, pipelined: Optional[bool] = None) -> None:
        """Nothing to refine; the safe share is that of the latest map.

        :param state: not read. :param pipelined: the filter's argument, meaningless here.
        """
        self._safe_fraction = float(self.barrier.safe_fraction())

    # --- planning ----------------------------------------------------------------------------
    def _start_cell(self, p: np.ndarray) -> tuple[int, int]:
        """The robot's cell, or — when the robot's own cell is blocked (e.g. it stands within the
        margin of a wall) — the nearest free cell, so the plan leads out of it."""
        ij = tuple(int(v) for v in self.plan_grid.index_of(p))
        if not self.blocked[ij]:
            return ij
        free = np.argwhere(~self.blocked)
        if len(free) == 0:
            return ij
        k = int(np.argmin(np.sum((self._plan_pts[free[:, 0], free[:, 1]] - p) ** 2, axis=1)))
        return int(free[k, 0]), int(free[k, 1])

    def replan(self, state: np.ndarray) -> None:
        """Refresh the blocked grid from the map, pick the (substitute) goal, replan incrementally."""
        if self._goal_world is None:
            return
        t0 = time.perf_counter()
        blocked = self.mapper.query(self._plan_pts) < self.margin
        p = np.asarray(state, dtype=float)[:2]
        self.blocked = blocked
        start = self._start_cell(p)
        goal = self._goal_cell
        if blocked[goal]:
            goal = nearest_reachable(blocked, start, goal) or start
        if self.planner is None or goal != self.plan_goal:
            self.planner = DStarLitePlanner(blocked, start, goal, spacing=min(self.plan_grid.spacing))
            self.plan_goal = goal
            self.restarts += 1
        else:
            self.planner.move_start(start)
            self.planner.set_blocked(blocked)  # only the changed cells are updated
        self.path_cost = self.planner.plan()
        self.path = self.planner.path()
        self.replans += 1
        self.plan_time_s += time.perf_counter() - t0

    def _track(self, state: np.ndarray) -> tuple[np.ndarray, str]:
        p = state[:2]
        if self.planner is not None and self.path:
            # the robot moved since the last replan: follow the path from the cell nearest to it
            start = self._start_cell(p)
            if start != self.planner.start:
                self.planner.move_start(start)
                self.path_cost = self.planner.plan()
                self.path = self.planner.path()
        if not self.path:
            a = float(np.clip(-self.k_v * state[3], self.dynamics.u_lo[0], self.dynamics.u_hi[0]))
            return np.array([a, 0.0]), "no_path"
        pts = self._plan_pts[tuple(np.asarray(self.path).T)]
        if self._goal_world is not None and self.plan_goal == self._goal_cell:
            pts[-1] = self._goal_world  # the true goal, not its cell's node
        seg = np.linalg.norm(np.diff(np.vstack([p, pts]), axis=0), axis=1)
        along = np.cumsum(seg)
        k = int(np.searchsorted(along, self.lookahead))
        k = min(k, len(pts) - 1)
        remaining = float(along[-1])
        d = pts[k] - p
        dist = float(np.hypot(*d))
        if dist < 1e-9:
            target = p
        else:
            target = p + d / dist * remaining  # heading to the waypoint, speed from what is left
        u = pd_control(state, target, self.dynamics.u_lo, self.dynamics.u_hi, self.k_v, self.k_omega)
        return u, "planned"

    def _residual(self, h: float, grad: np.ndarray, state: np.ndarray, u: np.ndarray) -> float:
        # what the filters report: L_f h + L_g h·u + γh at the input sent, here not constrained
        # by any QP (negative where the tracked path breaks the CBF condition of eq. (20))
        lf, lg = self.dynamics.lie_derivatives(np.asarray(grad, dtype=float), state)
        return float(lf + np.dot(lg, u) + self.config.gamma * h)

    def __call__(self, state: np.ndarray, u_nom: np.ndarray) -> tuple[np.ndarray, FilterInfo]:
        t0 = time.perf_counter()
        state = np.asarray(state, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float).reshape(-1)
        if u_nom.shape != (self.dynamics.control_dim,):
            raise ValueError(f"u_nom must have shape ({self.dynamics.control_dim},), got {u_nom.shape}")
        if not np.all(np.isfinite(state)):
            raise ValueError(f"state must be finite, got {state}")
        h, grad = self.barrier.value_and_grad(state)
        u, status = self._track(state)
        u = np.clip(u, self.dynamics.u_lo, self.dynamics.u_hi)
        finite = bool(np.all(np.isfinite(u_nom)))
        clipped = bool(finite and (np.any(u_nom < self.dynamics.u_lo) or np.any(u_nom > self.dynamics.u_hi)))
        u_ref = np.clip(np.nan_to_num(u_nom), self.dynamics.u_lo, self.dynamics.u_hi)
        info = FilterInfo(
            u_nom=u_nom, u_safe=u, h=float(h), intervened=bool(not finite or np.max(np.abs(u - u_ref)) > 1e-9),
            fallback=False, status=status, residual=self._residual(h, grad, state, u), clipped=clipped,
            safe_fraction=self._safe_fraction, qp_time_s=0.0, filter_time_s=time.perf_counter() - t0,
            map_updates=self.map_updates, refine_updates=self.refine_updates, map_time_s=self.map_time_s,
            refine_time_s=self.plan_time_s,
        )
        return u, info


class DStarLite(ConfiguredFilterWrapper):
    """``DStarLite(env, **config)``: GP-SDF map → D* Lite path → PD waypoint tracking (no filter).

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map loop instead of the sim-time schedule.
    :param config: a :class:`DStarConfig`, or flat keys: fields of ``GPSDFConfig``,
        ``SchedulerConfig`` and :class:`PlanConfig` (``plan_resolution``, ``margin``,
        ``lookahead``, ``v_min``), ``nan_action`` and ``map_resolution`` (m, the GP-SDF grid).
        Unknown keys raise ``TypeError``.
    """

    def _build_filter(self, base_env) -> DStarLiteController:
        return build_dstar_controller(base_env, self._given_config if self._given_config is not None else self._flat)

    def _cache(self, info: dict) -> None:
        super()._cache(info)
        if "goal" in info:
            self.safety_filter.set_goal(info["goal"])

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        c = self.safety_filter
        info["safety_filter"].update(replans=c.replans, restarts=c.restarts, path_cost_m=c.path_cost,
                                     plan_goal=None if c.plan_goal is None else c._plan_pts[c.plan_goal].copy())
        return obs, reward, terminated, truncated, info


def build_dstar_controller(base_env, config: Any) -> DStarLiteController:
    """GPSDFMapper on the map grid + D* Lite on the planning grid for ``base_env``.

    :param base_env: the env. :param config: a :class:`DStarConfig` (for the env's map bounds) or flat keys.
    """
    from ..mapping import GPSDFMapper

    if not isinstance(config, DStarConfig):
        config = DStarConfig.from_flat(base_env, config)
    elif tuple(config.grid.bounds) != env_map_bounds(base_env):
        raise ValueError(f"DStarLite: config's grid spans {tuple(config.grid.bounds)}, but the env's map bounds are "
                         f"{env_map_bounds(base_env)}; build it with DStarConfig.from_flat(env, ...)")
    plan_grid = Grid2D.from_bounds(config.grid.bounds, config.plan.plan_resolution)
    return DStarLiteController(base_env.dynamics, GPSDFMapper(config.grid.build(), config.mapper), plan_grid,
                               margin=config.plan.margin, lookahead=config.plan.lookahead, v_min=config.plan.v_min,
                               filter_config=config.qp, scheduler_config=config.schedule)
