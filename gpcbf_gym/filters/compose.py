"""The paper's composition of a :class:`~gpcbf_gym.filters.SafetyFilter` from config keys:
GPSDFMapper → RefinedBarrier → CBF-QP, with a part swapped in by the baselines.

It holds no Gymnasium code: the wrappers (``gpcbf_gym.wrappers``), the method registry
(``gpcbf_gym.methods``) and bag replay build their filters here.
"""
from __future__ import annotations

from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any, Callable, Optional

from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from .cbf_qp import FilterConfig
from .margin import clearance_margin
from .safety_filter import SafetyFilter, SchedulerConfig

if TYPE_CHECKING:  # the contract's module is light, but its package loads the simulator
    from ..envs.base import RobotEnv

__all__ = ["split_config", "build_gpcbf_filter", "env_map_bounds"]


def env_map_bounds(base_env: RobotEnv) -> tuple[float, float, float, float]:
    """The box a filter for ``base_env`` sizes its grids by: ``base_env.map_bounds``, the box
    holding every world it can simulate (so the grids and their compiled kernels survive a world
    change), as floats.

    :param base_env: the env (:class:`~gpcbf_gym.envs.base.RobotEnv`).
    """
    return tuple(float(b) for b in base_env.map_bounds)


def split_config(cls: type, overrides: dict, base: Any = None) -> Any:
    """Pop the keys of ``overrides`` that are fields of the dataclass ``cls`` and build it.

    :param cls: a config dataclass with a ``paper()`` preset (``RefineConfig``, ``GPSDFConfig``, ...).
    :param overrides: config keys; the ones ``cls`` takes are removed from it.
    :param base: the instance to start from (default ``cls.paper()``).
    :returns: ``base`` with the popped keys replaced.
    """
    names = {f.name for f in fields(cls)}
    mine = {k: overrides.pop(k) for k in list(overrides) if k in names}
    base = cls.paper() if base is None else base
    return replace(base, **mine)


def build_gpcbf_filter(
    base_env: RobotEnv,
    config: dict,
    make_mapper: Optional[Callable[[Any, Grid2D, dict], Any]] = None,
    make_barrier: Optional[Callable[[Any, Grid2D, Any], Any]] = None,
    name: str = "GPCBF",
) -> SafetyFilter:
    """The paper's composition for ``base_env``: GPSDFMapper → RefinedBarrier → CBF-QP.

    :param base_env: the env (:class:`~gpcbf_gym.envs.base.RobotEnv`: ``dynamics``, ``dt``,
        ``world``, ``world_varies``); the grid spans its ``map_bounds``.
    :param config: fields of ``RefineConfig``, ``GPSDFConfig``, ``FilterConfig`` and
        ``SchedulerConfig``, ``map_resolution`` (m), or whole configs as ``refine_config``,
        ``gp_config``, ``filter_config``, ``scheduler_config``.
    :param make_mapper: ``make_mapper(base_env, grid, cfg)`` builds another mapper and pops its
        own keys from ``cfg`` (then the GPSDFConfig keys are not accepted).
    :param make_barrier: ``make_barrier(base_env, grid, refine_config)`` builds another barrier.
    :param name: labels errors.
    :raises TypeError: a config key no part takes.
    """
    from ..mapping import GPSDFConfig, GPSDFMapper
    from ..barriers import RefinedBarrier
    from ..reachability import RefineConfig

    cfg = dict(config)
    # Derived unless the flat key says otherwise (sample_dt=None: the continuous row alone;
    # clearance_margin=0: none), also when a whole config object is given with the core's defaults,
    # so that passing refine_config= or filter_config= never drops them silently.
    margin_given = "clearance_margin" in cfg
    sample_dt_given = "sample_dt" in cfg
    refine_cfg = split_config(RefineConfig, cfg, cfg.pop("refine_config", None))
    gp_cfg = split_config(GPSDFConfig, cfg, cfg.pop("gp_config", None)) if make_mapper is None else None
    filter_cfg = split_config(FilterConfig, cfg, cfg.pop("filter_config", None))
    if not sample_dt_given and filter_cfg.sample_dt is None:  # the held input's period: the env's step
        filter_cfg = replace(filter_cfg, sample_dt=float(base_env.dt))
    sched_cfg = split_config(SchedulerConfig, cfg, cfg.pop("scheduler_config", None))
    resolution = float(cfg.pop("map_resolution", refine_cfg.xy_resolution))
    grid = Grid2D.from_bounds(env_map_bounds(base_env), resolution)
    if not margin_given and refine_cfg.clearance_margin == 0.0:
        speed = base_env.dynamics.max_speed()
        if speed is None and filter_cfg.sample_dt is not None:
            raise TypeError(f"{name}: {type(base_env.dynamics).__name__} declares no max_speed(), which the clearance "
                            "margin's motion-between-samples term needs; define it or pass clearance_margin=")
        # every env's robot is the Jackal disk (the mapper subtracts the same radius)
        refine_cfg = replace(refine_cfg, clearance_margin=clearance_margin(
            *grid.spacing, JACKAL_RADIUS, speed, filter_cfg.sample_dt)
            + (filter_cfg.sample_slack if filter_cfg.sample_dt is not None else 0.0))
    mapper = GPSDFMapper(grid, gp_cfg) if make_mapper is None else make_mapper(base_env, grid, cfg)
    if cfg:
        raise TypeError(f"{name} got unknown config keys: {sorted(cfg)}")
    if make_barrier is None:
        # an env whose world changes at reset: every world's convergence on the compiled shapes
        barrier = RefinedBarrier(grid, base_env.dynamics, refine_cfg,
                                 fixed_shapes=bool(base_env.world_varies))
    else:
        barrier = make_barrier(base_env, grid, refine_cfg)
    return SafetyFilter(base_env.dynamics, mapper, barrier, filter_cfg, sched_cfg)
