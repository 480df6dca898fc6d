"""The iSDF baseline (paper section V, baseline 5): GP-CBF with the GP-SDF replaced by a
continually learned neural SDF (:class:`~gpcbf_gym.mapping.isdf.ISDFMapper`, after Ortiz et
al. 2022), refined by the same engine (eq. 18) and filtered by the same QP (eq. 20)."""
from __future__ import annotations

from typing import Any

from ..filters.config import take_fields
from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["ISDF", "isdf_mapper", "isdf_keys"]


def isdf_keys(flat: dict) -> Any:
    """The mapper section of iSDF's config: ``ISDFConfig.paper()`` (or a whole ``isdf_config``)
    with its fields of ``flat`` replaced; they are removed from ``flat``.

    :param flat: the flat config keys.
    """
    from ..mapping.isdf import ISDFConfig

    return take_fields(ISDFConfig, flat, flat.pop("isdf_config", None))


def isdf_mapper(base_env: Any, grid: Any, mapper_config: Any) -> Any:
    """The iSDF mapper on ``grid``.

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param mapper_config: its ``ISDFConfig``.
    """
    from ..mapping.isdf import ISDFMapper

    return ISDFMapper(grid, mapper_config)


class ISDF(ConfiguredFilterWrapper):
    """``ISDF(env, **config)``: ISDFMapper (online MLP) → RefinedBarrier → CBF-QP.

    Each map update runs ``iterations_per_update`` Adam steps (see ``benchmarks/mapper_rate.py``
    for its cost); lower ``map_hz`` to trade map freshness for speed.

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig` (its ``mapper`` an
        ``ISDFConfig``), or flat keys: fields of ``ISDFConfig``, ``RefineConfig``,
        ``FilterConfig``, ``SchedulerConfig`` and ``map_resolution`` (m). Unknown keys raise
        ``TypeError``.
    """

    _parts = {"make_mapper": isdf_mapper, "mapper_keys": isdf_keys}
