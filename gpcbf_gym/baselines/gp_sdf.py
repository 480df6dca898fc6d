"""The GP-SDF baseline (paper section V, baseline 2): the conservative GP-SDF ℓ used directly as
h in the QP of eq. (20), with no reachability refinement
(:class:`~gpcbf_gym.barriers.SDFBarrier`)."""
from __future__ import annotations

from typing import Any

from ..wrappers.filter_wrapper import ConfiguredFilterWrapper

__all__ = ["GPSDF", "raw_sdf_barrier"]


def raw_sdf_barrier(base_env: Any, grid: Any, refine_cfg: Any) -> Any:
    """h = min(ℓ_sdf, v − v_min) on ``grid``, no refinement.

    :param base_env: the env (its ``dynamics``). :param grid: the map grid.
    :param refine_cfg: the ``RefineConfig`` (its ``v_min`` and ``n_v``).
    """
    from ..barriers import SDFBarrier

    return SDFBarrier(grid, base_env.dynamics, v_min=refine_cfg.v_min, n_v=refine_cfg.n_v)


class GPSDF(ConfiguredFilterWrapper):
    """``GPSDF(env, **config)``: GPSDFMapper → h = min(ℓ_sdf(px, py), v − v_min) → CBF-QP.

    What the filter does with this h on the Jackal (x = [px, py, θ, v], u = [a, ω]):

    * Where the SDF branch is active (ℓ_sdf < v − v_min), ∇h = [∂ℓ/∂px, ∂ℓ/∂py, 0, 0] and
      g(x) has zero rows for px and py, so **L_g h = 0**: the QP row
      L_f h + γh ≥ 0, with L_f h = v (cos θ, sin θ)·∇ℓ_sdf, does not depend on u. Either it
      holds and u_nom passes unchanged (status ``nominal``), or no input can satisfy it: the QP
      is infeasible and the filter returns the explicit fallback u* = argmax_u L_g h·u, which
      for a zero gain is the middle of the box, **u* = [0, 0]** (coast: keep speed and heading),
      reported as ``fallback=True``, status ``infeasible``. Nothing ever brakes or steers away
      from an obstacle, so this filter cannot keep the robot safe; the paper reports it failing
      to reach goals (Table I: 4/5, 0/9) and says it "cannot guarantee control invariance".
    * Where the speed branch is active (v − v_min ≤ ℓ_sdf), ∇h = e_v, L_g h = [1, 0]: the
      filter only enforces v ≥ v_min through the acceleration (the deadlock-mitigation floor).

    This is the paper's baseline as described, not improved on; ``info["safety_filter"]``
    shows the fallbacks. So it runs the continuous-time row alone (``sample_dt=None``): the
    sampled-data condition of the safe methods would change the baseline (pass
    ``sample_dt=env.dt`` to have it).

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map loop instead of the sim-time schedule.
    :param config: a :class:`~gpcbf_gym.filters.config.GPCBFConfig`, or flat keys: fields of
        ``GPSDFConfig``, ``FilterConfig``, ``SchedulerConfig``,
        ``RefineConfig`` (only ``v_min`` and ``n_v`` matter) and ``map_resolution`` (m).
        Unknown keys raise ``TypeError``.
    """

    _parts = {"make_barrier": raw_sdf_barrier}
    _defaults = {"sample_dt": None}
