"""The D* Lite baseline (paper section V, baseline 4): no safety filter — the planning navigator
(:class:`~gpcbf_gym.policies.PlannerPolicy`, D* Lite on an 8-connected grid) on the GP-SDF map,
driving the robot in place of the nominal policy.

The navigator folds a scan into the GP-SDF mapper every 1/``map_hz`` of simulated time and reads
ℓ_sdf at the planning grid's nodes (``plan_resolution``): a cell is blocked where ℓ_sdf is below
``margin`` (unobserved space is negative, so blocked). The planner repairs its path incrementally
(only the cells whose state changed, with the key modifier k_m for the robot's motion); when the
goal cell is blocked (typically: unobserved) it plans to the nearest free cell, or, when that
cannot be reached, to the nearest reachable one. It tracks the path with the gains of the paper's
PD controller (a = k_v (v_des − v), ω = k_ω × heading error) toward the point ``lookahead`` m along
it, its speed target 0.3 × the remaining path length in [0.1, 1] m/s scaled by the cosine of the
heading error (it slows at the path's end, not at every waypoint). It replans after every map
update that changes the map. The baseline has no clearance costs and no stall recovery: those are
the planning policy's own additions (``--policy planner``). The navigator owns its mapper: it
resets it with every episode.

The wrapper takes the nominal action the episode loop gives it and drives with the navigator's;
``info["navigator"]`` reports the navigator's ``status`` (``tracking`` / ``no_path``), its
``replans``, ``restarts``, ``map_updates`` and the remaining ``path_length_m``, and
``action_nom`` (the action it was given, unused) against ``action`` (the one it sent).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping, Optional

import gymnasium as gym
import numpy as np

from ..filters.config import GRID_KEY, GridConfig, env_map_bounds, gp_sdf_keys, map_resolution
from ..policies.planner import PlannerConfig, PlannerPolicy

__all__ = ["DStarLite", "DStarConfig", "PAPER_PLAN"]

#: The navigator's settings for the paper's baseline: the planning grid and its blocking margin, PD
#: tracking toward a waypoint with the PD controller's speed law (no slowing for turns or near
#: obstacles, no turning in place), no clearance or unknown-space costs, a replan after each map
#: update that changes the map, no stall recovery, no local planner. ``map_hz`` is the filters' map rate.
PAPER_PLAN = PlannerConfig(
    resolution=0.2, block_margin=0.05, clearance_weight=0.0, unknown_cost=0.0, lookahead=0.5, map_hz=10.0,
    replan_period_s=0.1, replan_new_cells=1, replan_on_map_change=True, min_replan_interval_s=0.1, v_max=1.0,
    v_floor=0.1, v_gain=0.3, turn_in_place=math.pi, v_turn=1.0, stall_time_s=math.inf, local_planner=False,
)

#: The baseline's own names for navigator settings (flat key → ``PlannerConfig`` field).
_RENAMED = {"plan_resolution": "resolution", "margin": "block_margin"}


@dataclass(frozen=True)
class DStarConfig:
    """The D* Lite baseline's settings: :meth:`from_flat` builds them from flat keys.

    :param grid: the GP-SDF map grid (:class:`~gpcbf_gym.filters.config.GridConfig`).
    :param mapper: the ``GPSDFConfig`` (the paper's).
    :param plan: the navigator's :class:`~gpcbf_gym.policies.PlannerConfig` (default :data:`PAPER_PLAN`).
    """

    grid: GridConfig
    mapper: Any
    plan: PlannerConfig = PAPER_PLAN

    @classmethod
    def from_flat(cls, env: Any, flat: Optional[Mapping[str, Any]] = None, name: str = "DStarLite") -> "DStarConfig":
        """The config that flat keys give for ``env`` (its ``map_bounds``): fields of
        ``GPSDFConfig`` (or a whole ``gp_config``), fields of ``PlannerConfig`` (``map_hz``,
        ``lookahead``, ...; ``plan_resolution`` and ``margin`` name ``resolution`` and
        ``block_margin``) and ``map_resolution`` (m; default
        :func:`~gpcbf_gym.filters.config.map_resolution`'s).

        :raises TypeError: a key none of them takes.
        """
        cfg = dict(flat or {})
        mapper = gp_sdf_keys(cfg)
        # fixed across the env's worlds: the map grid keeps its shape
        grid = GridConfig(bounds=env_map_bounds(env), resolution=map_resolution(cfg))
        cfg.pop(GRID_KEY, None)
        names = {f.name for f in fields(PlannerConfig)}
        plan = {_RENAMED.get(k, k): cfg.pop(k) for k in list(cfg) if _RENAMED.get(k, k) in names}
        # flat keys may come as strings (KEY=VALUE); each takes its field's type
        plan = {k: type(getattr(PAPER_PLAN, k))(v) if isinstance(v, str) and not isinstance(getattr(PAPER_PLAN, k), bool)
                else v for k, v in plan.items()}
        if cfg:
            raise TypeError(f"{name} got unknown config keys: {sorted(cfg)}")
        return cls(grid=grid, mapper=mapper, plan=replace(PAPER_PLAN, **plan))

    def flat(self) -> dict[str, Any]:
        """Every setting as flat keys; ``from_flat(env, config.flat())`` rebuilds it."""
        out = {f.name: getattr(self.mapper, f.name) for f in fields(self.mapper)}
        out.update({f.name: getattr(self.plan, f.name) for f in fields(self.plan)})
        out[GRID_KEY] = self.grid.resolution
        return out


class DStarLite(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``DStarLite(env, **config)``: GP-SDF map → D* Lite path → PD waypoint tracking, no filter.

    :param env: a gpcbf_gym env (its ``unwrapped`` a :class:`~gpcbf_gym.envs.base.RobotEnv`).
    :param config: a :class:`DStarConfig` (for this env's map bounds).
    :param flat: or flat keys (:meth:`DStarConfig.from_flat`); unknown keys raise ``TypeError``.
    :raises ValueError: a config whose grid does not span the env's map bounds.
    """

    def __init__(self, env: gym.Env, config: Optional[DStarConfig] = None, **flat: Any) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, config=config, **flat)
        super().__init__(env)
        from ..envs.base import check_robot_env
        from ..mapping import GPSDFMapper

        base = check_robot_env(env.unwrapped, "DStarLite")
        if config is None:
            config = DStarConfig.from_flat(base, flat)
        elif flat:
            raise TypeError(f"DStarLite: pass config= or flat keys, not both (got {sorted(flat)})")
        elif tuple(config.grid.bounds) != env_map_bounds(base):
            raise ValueError(f"DStarLite: config's grid spans {tuple(config.grid.bounds)}, but the env's map bounds are "
                             f"{env_map_bounds(base)}; build it with DStarConfig.from_flat(env, ...)")
        self.config = config
        self.mapper = GPSDFMapper(config.grid.build(), config.mapper)
        self.navigator = PlannerPolicy(env, config=config.plan, mapper=self.mapper)
        self._last: Optional[tuple[Any, dict]] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.navigator.reset()
        self._last = (obs, info)
        info["navigator"] = self._report()
        return obs, info

    def step(self, action):
        if self._last is None:
            raise gym.error.ResetNeeded("DStarLite: call reset() before step()")
        sent = self.navigator(*self._last)
        obs, reward, terminated, truncated, info = self.env.step(sent)
        self._last = (obs, info)
        info["navigator"] = self._report(action, sent)
        return obs, reward, terminated, truncated, info

    def _report(self, action: Any = None, sent: Optional[np.ndarray] = None) -> dict[str, Any]:
        nav = self.navigator
        return {"status": nav.status, "replans": nav.replans, "restarts": nav.restarts, "map_updates": nav.map_updates,
                "path_length_m": nav.remaining_path_m, "action_nom": None if action is None else np.asarray(action),
                "action": None if sent is None else np.asarray(sent)}
