"""The iSDF baseline (paper section V, baseline 5): GP-CBF with the GP-SDF replaced by a
continually learned neural SDF (:class:`~gpcbf_gym.mapping.isdf.ISDFMapper`, after Ortiz et
al. 2022), refined by the same engine (eq. 18) and filtered by the same QP (eq. 20)."""
from __future__ import annotations

from typing import Any

from ..filters.compose import split_config
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["ISDF", "isdf_mapper"]


def isdf_mapper(base_env: Any, grid: Any, cfg: dict) -> Any:
    """The iSDF mapper on ``grid``; pops the ``ISDFConfig`` keys (or ``isdf_config``) from ``cfg``.

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param cfg: the remaining config keys.
    """
    from ..mapping.isdf import ISDFConfig, ISDFMapper

    return ISDFMapper(grid, split_config(ISDFConfig, cfg, cfg.pop("isdf_config", None)))


class ISDF(ConfiguredFilterWrapper):
    """``ISDF(env, **config)``: ISDFMapper (online MLP) → RefinedBarrier → CBF-QP.

    Each map update runs ``iterations_per_update`` Adam steps (see ``benchmarks/mapper_rate.py``
    for its cost); lower ``map_hz`` to trade map freshness for speed.

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param config: fields of ``ISDFConfig``, ``RefineConfig``,
        ``FilterConfig``, ``SchedulerConfig`` and ``map_resolution`` (m). Unknown keys raise
        ``TypeError``.
    """

    _parts = {"make_mapper": isdf_mapper}
