"""The free-space bound alone (:class:`~gpcbf_gym.mapping.free_space.FreeSpaceMapper`):
``FreeSpaceCBF`` (that bound → refineCBF → QP), the composition of GP-CBF with only the mapper
changed. GP-CBF itself joins this bound with its GP-SDF bound
(:func:`~gpcbf_gym.mapping.union.gp_free_space_mapper`)."""
from __future__ import annotations

from typing import Any

from ..filters.config import take_fields
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["FreeSpaceCBF", "free_space_keys", "free_space_mapper"]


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


class FreeSpaceCBF(ConfiguredFilterWrapper):
    """``FreeSpaceCBF(env, **config)``: FreeSpaceMapper → RefinedBarrier → CBF-QP.

    :param env: a gpcbf_gym NavEnv.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig` (its ``mapper`` a
        ``FreeSpaceConfig``), or flat keys: fields of ``FreeSpaceConfig``, ``RefineConfig``,
        ``FilterConfig``, ``SchedulerConfig`` and ``map_resolution`` (m).
    """

    _parts = {"make_mapper": free_space_mapper, "mapper_keys": free_space_keys}
