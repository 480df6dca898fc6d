"""The paper's composition of a :class:`~gpcbf_gym.filters.SafetyFilter` from its typed config
(:class:`~gpcbf_gym.filters.config.GPCBFConfig`): GPSDFMapper → RefinedBarrier → CBF-QP, with a
part swapped in by the baselines.

It holds no Gymnasium code: the wrappers (``gpcbf_gym.wrappers``), the method registry
(``gpcbf_gym.methods``) and bag replay build their filters here.
"""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional, Union

from ..footprint import map_floor
from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from .config import GPCBFConfig, MapperKeys, env_map_bounds, gp_sdf_keys
from .safety_filter import SafetyFilter

if TYPE_CHECKING:  # the contract's module is light, but its package loads the simulator
    from ..envs.base import RobotEnv

__all__ = ["build_gpcbf_filter", "env_map_bounds"]

#: ``build_gpcbf_filter``'s mapper_keys when none is given: GP-SDF's with the default mapper,
#: none with another (the Oracle's ground truth takes none).
_DEFAULT_KEYS: Any = object()


def build_gpcbf_filter(
    base_env: RobotEnv,
    config: Union[GPCBFConfig, Mapping[str, Any]],
    make_mapper: Optional[Callable[[Any, Grid2D, Any], Any]] = None,
    make_barrier: Optional[Callable[[Any, Grid2D, Any], Any]] = None,
    name: str = "GPCBF",
    mapper_keys: Optional[MapperKeys] = _DEFAULT_KEYS,
) -> SafetyFilter:
    """The paper's composition for ``base_env``: GPSDFMapper → RefinedBarrier → CBF-QP.

    :param base_env: the env (:class:`~gpcbf_gym.envs.base.RobotEnv`: ``dynamics``, ``dt``,
        ``world``, ``world_varies``); the grid spans its ``map_bounds``.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig`, or its flat keys
        (:meth:`~gpcbf_gym.filters.config.GPCBFConfig.from_flat` builds it).
    :param make_mapper: ``make_mapper(base_env, grid, mapper_config)`` builds another mapper from
        the config's ``mapper`` section.
    :param make_barrier: ``make_barrier(base_env, grid, refine_config)`` builds another barrier.
    :param name: labels errors.
    :param mapper_keys: the mapper's section of flat keys (default: GP-SDF's, or none with
        ``make_mapper``).
    :raises TypeError: a config key no part takes.
    :raises ValueError: a config whose grid is not the env's map bounds.
    """
    from ..barriers import RefinedBarrier
    from ..mapping import GPSDFMapper

    if mapper_keys is _DEFAULT_KEYS:
        mapper_keys = gp_sdf_keys if make_mapper is None else None
    if isinstance(config, GPCBFConfig):
        config = config.check_env(base_env, name)
    else:
        config = GPCBFConfig.from_flat(base_env, config, mapper_keys=mapper_keys, name=name)
    grid = config.grid.build()
    mapper_config = _footprint_floor(config, grid, JACKAL_RADIUS)
    mapper = GPSDFMapper(grid, mapper_config) if make_mapper is None else make_mapper(base_env, grid, mapper_config)
    map_radius = getattr(mapper, "robot_radius", JACKAL_RADIUS)
    floor = getattr(getattr(mapper, "config", None), "monotone_floor", None)
    needed = map_floor(config.footprint, grid.spacing, config.refine.n_theta, map_radius)
    if floor is not None and floor > needed + 1e-12:
        raise ValueError(f"{name}: the mapper's monotone_floor {floor} m does not cover what the footprint "
                         f"{config.footprint.name!r} reads from a map of radius {map_radius} m")
    if make_barrier is None:
        # an env whose world changes at reset: every world's convergence on the compiled shapes
        barrier = RefinedBarrier(grid, base_env.dynamics, config.refine, fixed_shapes=bool(base_env.world_varies),
                                 footprint=config.footprint,
                                 map_radius=map_radius)
    else:
        if not config.footprint.is_default:
            raise ValueError(f"{name}: this method's barrier certifies the default disk only; the footprint "
                             f"{config.footprint.name!r} needs a method with a RefinedBarrier (gpcbf, oracle, sdfcbf, "
                             "isdf), or footprint='disk'")
        barrier = make_barrier(base_env, grid, config.refine)
    return SafetyFilter(base_env.dynamics, mapper, barrier, config.qp, config.schedule)



def _footprint_floor(config: Any, grid: Grid2D, map_radius: float) -> Any:
    """The mapper config with its monotone rule reaching down to what the footprint reads (a
    config without ``monotone_floor`` as it is): the safe set of ℓ(x, y, θ) then only grows."""
    section = config.mapper
    floor = map_floor(config.footprint, grid.spacing, config.refine.n_theta, map_radius)
    if section is None or not hasattr(section, "monotone_floor") or section.monotone_floor <= floor:
        return section
    return replace(section, monotone_floor=floor)
