"""The SDF-CBF ("No GP") baseline (paper section V, baseline 3): GP-CBF with the GP-SDF replaced
by a Euclidean distance transform of a binary occupancy grid of the raw noisy hits
(:class:`~gpcbf_gym.mapping.occupancy.OccupancyMapper`), refined by the same engine (eq. 18)
and filtered by the same QP (eq. 20). No confidence bounds."""
from __future__ import annotations

from typing import Any

from ..filters.compose import split_config
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["SDFCBF", "occupancy_mapper"]


def occupancy_mapper(base_env: Any, grid: Any, cfg: dict) -> Any:
    """The occupancy + distance-transform mapper on ``grid``; pops the ``OccupancyConfig`` keys
    (or ``occupancy_config``) from ``cfg``.

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param cfg: the remaining config keys.
    """
    from ..mapping.occupancy import OccupancyConfig, OccupancyMapper

    return OccupancyMapper(grid, split_config(OccupancyConfig, cfg, cfg.pop("occupancy_config", None)))


class SDFCBF(ConfiguredFilterWrapper):
    """``SDFCBF(env, **config)``: OccupancyMapper (EDT) → RefinedBarrier → CBF-QP.

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param config: fields of ``OccupancyConfig``, ``RefineConfig``, ``FilterConfig``,
        ``SchedulerConfig`` and ``map_resolution`` (m). Unknown keys raise ``TypeError``.
    """

    _parts = {"make_mapper": occupancy_mapper}
