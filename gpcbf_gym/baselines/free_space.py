"""Filters on the free-space bound (:class:`~gpcbf_gym.mapping.free_space.FreeSpaceMapper`):
``FreeSpaceCBF`` (that bound alone → refineCBF → QP) and ``GPCBFFreeSpace`` (GP-CBF with the
larger of its GP-SDF bound and the free-space bound, :class:`~gpcbf_gym.mapping.union.BoundUnion`).
Both are one composition of the same parts as GP-CBF; only the mapper differs."""
from __future__ import annotations

from typing import Any

from ..filters.config import sound_gp_sdf_keys, take_fields
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["FreeSpaceCBF", "GPCBFFreeSpace", "free_space_keys", "free_space_mapper", "gp_free_space_mapper"]


def free_space_keys(flat: dict) -> Any:
    """The mapper section of ``FreeSpaceCBF``: ``FreeSpaceConfig()`` (or a whole
    ``free_space_config``) with its fields of ``flat`` replaced; they are removed from ``flat``.

    :param flat: the flat config keys.
    """
    from ..mapping.free_space import FreeSpaceConfig

    return take_fields(FreeSpaceConfig, flat, flat.pop("free_space_config", None))


def free_space_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
    """The free-space mapper on ``grid``.

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param mapper_config: its ``FreeSpaceConfig``.
    """
    from ..mapping.free_space import FreeSpaceMapper

    return FreeSpaceMapper(grid, mapper_config)


def gp_free_space_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
    """The GP-SDF mapper (``mapper_config``, a ``GPSDFConfig``) joined with a free-space mapper
    of the same distance cap and monotone floor.

    :param base_env: the env (unused). :param grid: the map grid.
    :param mapper_config: the GP-SDF mapper's config.
    """
    from ..mapping import GPSDFMapper
    from ..mapping.free_space import FreeSpaceConfig, FreeSpaceMapper
    from ..mapping.union import BoundUnion

    return BoundUnion(GPSDFMapper(grid, mapper_config), FreeSpaceMapper(grid, FreeSpaceConfig.alongside(mapper_config)))


class FreeSpaceCBF(ConfiguredFilterWrapper):
    """``FreeSpaceCBF(env, **config)``: FreeSpaceMapper → RefinedBarrier → CBF-QP.

    :param env: a gpcbf_gym NavEnv.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig` (its ``mapper`` a
        ``FreeSpaceConfig``), or flat keys: fields of ``FreeSpaceConfig``, ``RefineConfig``,
        ``FilterConfig``, ``SchedulerConfig`` and ``map_resolution`` (m).
    """

    _parts = {"make_mapper": free_space_mapper, "mapper_keys": free_space_keys}


class GPCBFFreeSpace(ConfiguredFilterWrapper):
    """``GPCBFFreeSpace(env, **config)``: GP-CBF whose map is the larger of the GP-SDF bound
    (``GPSDFConfig.sound()``) and the free-space bound. Config keys as ``GPCBF``'s."""

    _parts = {"make_mapper": gp_free_space_mapper, "mapper_keys": sound_gp_sdf_keys}
