"""The Oracle baseline (paper section V, baseline 1): the CBVF refined online from the world's
true SDF — the offline map of a known environment — with the same refine engine (eq. 18) and
filter QP (eq. 20) as GP-CBF. The upper bound on achievable performance."""
from __future__ import annotations

from typing import Any

from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["Oracle", "ground_truth_mapper"]


def ground_truth_mapper(base_env: Any, grid: Any, mapper_config: Any = None) -> Any:
    """The world's exact SDF on ``grid`` (takes no config keys).

    :param base_env: the env (its ``world``). :param grid: the map grid.
    :param mapper_config: the config's mapper section (None: there is none).
    """
    from ..mapping import GroundTruthMapper

    return GroundTruthMapper(base_env.world, grid)


class Oracle(ConfiguredFilterWrapper):
    """``Oracle(env, **config)``: GroundTruthMapper → RefinedBarrier → CBF-QP.

    :param env: a gpcbf_gym NavEnv (its ``unwrapped.world`` supplies the true SDF).
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig` (its ``mapper`` None), or
        flat keys: fields of ``RefineConfig``, ``FilterConfig``, ``SchedulerConfig`` and
        ``map_resolution`` (m). Unknown keys raise ``TypeError``.
    """

    _parts = {"make_mapper": ground_truth_mapper}
