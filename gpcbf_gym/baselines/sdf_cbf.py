"""The SDF-CBF ("No GP") baseline (paper section V, baseline 3): GP-CBF with the GP-SDF replaced
by a Euclidean distance transform of a binary occupancy grid of the raw noisy hits
(:class:`~gpcbf_gym.mapping.occupancy.OccupancyMapper`), refined by the same engine (eq. 18)
and filtered by the same QP (eq. 20). No confidence bounds."""
from __future__ import annotations

from typing import Any

from ..filters.config import take_fields
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["SDFCBF", "occupancy_mapper", "occupancy_keys"]


def occupancy_keys(flat: dict) -> Any:
    """The mapper section of SDF-CBF's config: ``OccupancyConfig.paper()`` (or a whole
    ``occupancy_config``) with its fields of ``flat`` replaced; they are removed from ``flat``.

    :param flat: the flat config keys.
    """
    from ..mapping.occupancy import OccupancyConfig

    return take_fields(OccupancyConfig, flat, flat.pop("occupancy_config", None))


def occupancy_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
    """The occupancy + distance-transform mapper on ``grid``.

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param mapper_config: its ``OccupancyConfig``.
    """
    from ..mapping.occupancy import OccupancyMapper

    return OccupancyMapper(grid, mapper_config)


class SDFCBF(ConfiguredFilterWrapper):
    """``SDFCBF(env, **config)``: OccupancyMapper (EDT) → RefinedBarrier → CBF-QP.

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig` (its ``mapper`` an
        ``OccupancyConfig``), or flat keys: fields of ``OccupancyConfig``, ``RefineConfig``, ``FilterConfig``,
        ``SchedulerConfig`` and ``map_resolution`` (m). Unknown keys raise ``TypeError``.
    """

    _parts = {"make_mapper": occupancy_mapper, "mapper_keys": occupancy_keys}
