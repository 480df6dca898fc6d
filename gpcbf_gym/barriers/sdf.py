"""The raw-SDF barrier of the GP-SDF baseline: h(x) = ℓ(x) = min(ℓ_sdf(px, py), v − v_min), used
directly in the QP of eq. (20) with no reachability refinement (paper section V, "GP-SDF").

ℓ_sdf is read from the mapper's grid by bilinear interpolation, its gradient is the gradient of
that interpolant (piecewise linear, exact on each cell). ∇h is the gradient of the ACTIVE branch
of the min (ties go to the SDF branch): either ``[∂ℓ_sdf/∂px, ∂ℓ_sdf/∂py, 0, 0]`` or
``[0, 0, 0, 1]``. The candidate h is not a CBF for the Jackal: with the SDF branch active,
L_g h = ∇h · g(x) = 0 (the position is not directly actuated), so the filter row does not
depend on u — see :class:`gpcbf_gym.baselines.GPSDF` for what the filter then does.

It implements the :class:`~gpcbf_gym.barriers.Barrier` contract; ``refine`` and ``converge``
do nothing (there is nothing to refine) and say so in their return values.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from ..dynamics import ControlAffineDynamics, Jackal4D
from ..grid2d import Grid2D
from .base import Barrier

__all__ = ["SDFBarrier"]


class SDFBarrier(Barrier):
    """h = min(ℓ_sdf(px, py), v − v_min), straight from the map.

    :param grid2d: the mapper's grid (ℓ_sdf arrives on its nodes).
    :param dynamics: the robot model; its state box gives the speed nodes for ``safe_fraction``.
    :param v_min: deadlock-mitigation speed floor, m/s (the paper: 0.1).
    :param n_v: speed nodes used to count the safe share of the (px, py, ·, v) grid, like the
        refined barrier's grid (θ does not enter h, so heading nodes would not change the share).
    :param speed_axis: state index of the speed (``None``: no speed constraint, h = ℓ_sdf).
    """

    #: every lookup reads ℓ: each map must reach the barrier (no lazy map)
    reads_map_at_refine = False
    #: nothing to refine, so nothing to run in the background or to converge on a region
    supports_async_refine = False
    supports_region_convergence = False
    #: values = ℓ_sdf on the map grid ``grid2d`` (no state grid: ``grid`` is None)
    has_value_grid = True

    def __init__(
        self,
        grid2d: Grid2D,
        dynamics: ControlAffineDynamics = Jackal4D(),
        v_min: float = 0.1,
        n_v: int = 11,
        speed_axis: Optional[int] = 3,
    ) -> None:
        if n_v < 2:
            raise ValueError(f"n_v must be >= 2, got {n_v}")
        self.grid2d = grid2d
        self.dynamics = dynamics
        self._v_min = float(v_min)
        self.speed_axis = speed_axis
        self._lo = np.asarray(grid2d.lo, dtype=float)
        self._dx = np.asarray(grid2d.spacing, dtype=float)
        self._n = np.asarray(grid2d.shape)
        if speed_axis is not None:
            v = np.linspace(dynamics.state_lo[speed_axis], dynamics.state_hi[speed_axis], n_v)
            self._v_safe_share = float(np.mean(v - self.v_min >= 0.0))
        else:
            self._v_safe_share = 1.0
        self.reset()

    def reset(self) -> None:
        """Forget the map (a new episode starts unmapped)."""
        self._l_sdf: Optional[np.ndarray] = None
        self._safe_share_xy = 0.0

    @property
    def v_min(self) -> float:
        """The speed floor of h, m/s."""
        return self._v_min

    @property
    def values(self) -> np.ndarray:
        """ℓ_sdf on the map grid (read-only view)."""
        self._require()
        view = self._l_sdf.view()
        view.flags.writeable = False
        return view

    def set_constraint(self, l_sdf: np.ndarray, dirty: Optional[tuple] = None) -> None:
        """Take the newest ℓ_sdf (shape ``grid2d.shape``); ``dirty`` is not needed here.

        :param l_sdf: clearance lower bound on the map nodes, negative where unknown/occupied.
        :param dirty: ignored (the whole map is read on every lookup anyway).
        """
        l_sdf = np.asarray(l_sdf, dtype=float)
        if l_sdf.shape != tuple(self.grid2d.shape):
            raise ValueError(f"ℓ_sdf has shape {l_sdf.shape}, the map grid is {self.grid2d.shape}")
        self._l_sdf = l_sdf.copy()
        self._safe_share_xy = float(np.mean(l_sdf >= 0.0))

    def refine(self, center: Optional[Sequence[float]] = None, **_: object) -> float:
        """No refinement in this baseline: returns 0.0 (nothing changed)."""
        self._require()
        return 0.0

    def converge(self, **_: object) -> tuple[int, bool]:
        """No refinement in this baseline: ``(0 substeps, converged)``."""
        self._require()
        return 0, True

    def safe_fraction(self) -> float:
        """Share of the (px, py) × speed grid with h ≥ 0 (θ does not enter h)."""
        self._require()
        return self._safe_share_xy * self._v_safe_share

    def sdf_value_and_grad(self, p: Sequence[float]) -> tuple[float, np.ndarray]:
        """ℓ_sdf and its (px, py) gradient at ``p`` by bilinear interpolation (clamped to the grid).

        :param p: position (px, py).
        """
        self._require()
        q = (np.asarray(p[:2], dtype=float) - self._lo) / self._dx
        q = np.clip(q, 0.0, self._n - 1.0)
        i, j = np.minimum(q.astype(int), self._n - 2)
        u, w = q[0] - i, q[1] - j
        s = self._l_sdf
        s00, s10, s01, s11 = s[i, j], s[i + 1, j], s[i, j + 1], s[i + 1, j + 1]
        val = (1 - u) * (1 - w) * s00 + u * (1 - w) * s10 + (1 - u) * w * s01 + u * w * s11
        gx = ((1 - w) * (s10 - s00) + w * (s11 - s01)) / self._dx[0]
        gy = ((1 - u) * (s01 - s00) + u * (s11 - s10)) / self._dx[1]
        return float(val), np.array([gx, gy])

    def value_and_grad(self, state: Sequence[float]) -> tuple[float, np.ndarray]:
        """h(x) and ∇h(x) of the active branch of the min.

        :param state: the robot state (px, py, ...).
        """
        state = np.asarray(state, dtype=float)
        l_sdf, g_xy = self.sdf_value_and_grad(state)
        grad = np.zeros(state.size)
        if self.speed_axis is not None:
            l_v = float(state[self.speed_axis]) - self.v_min
            if l_v < l_sdf:
                grad[self.speed_axis] = 1.0
                return l_v, grad
        grad[:2] = g_xy
        return l_sdf, grad

    def _require(self) -> None:
        if self._l_sdf is None:
            raise RuntimeError("no map yet: call set_constraint(l_sdf) first")
