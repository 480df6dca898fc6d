"""Steps 3–4 of the GP-SDF mapper: the local Log-GPIS of every cell, refitted when its surface moves.

Section IV-A of the paper fits a Log-GPIS s(·) ~ GP(0, k_s), Matérn 3/2 with scale √3/λ, on the
surface points with targets y_i = 1, and reads the distance as r(s) = −ln(s)/λ; eq. (15) bounds
it with β·σ. One such GP per local domain (cell), kept here:

* A cell the BHM update reached re-evaluates q on its fine grid; only if its certified mask
  q ≥ τ changed is its surface re-extracted (``surface.py``) and its GP refitted, so a scan that
  confirms what is known costs no kernel.
* A refitted GP's bound is dispatched (``field_kernel.py``) on the nodes of its influence box that
  q certifies now; eq. (15) is −cap elsewhere whatever the distance. A node that q certifies only
  later is filled when a neighbouring cell's nodes are recomputed (:meth:`LocalGPs.prepare`).
* The GP weights (K + σ²I)⁻¹ 1 that a direct, float64 evaluation of eq. (15) needs
  (``GPSDFMapper.query_model``) are computed on demand.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import bhm as _bhm
from . import log_gpis as _lg
from .cells import CellTiling
from .field_kernel import CellField
from .gp_sdf_config import GPSDFConfig
from .surface import fine_probability, surface_points

__all__ = ["LocalGPs"]


class LocalGPs:
    """The cells' certified masks, surface points, fields and GP weights.

    The kernel steps are the caller's, passed to each call: ``evaluate(cell, points, point_var)``
    fits a GP and returns its :class:`CellField` (e.g. :meth:`new_field`), and ``dispatch(cell,
    points, point_var, sel)`` dispatches a GP's bound on its influence-box nodes ``sel``.

    :param cells: the tiling the GPs live on.
    :param config: ``tau``, ``lam``, ``noise_var`` and the surface settings.
    """

    def __init__(self, cells: CellTiling, config: GPSDFConfig) -> None:
        self.cells, self.config = cells, config
        self.reset()

    def reset(self) -> None:
        """No GP anywhere."""
        self.mask: dict = {}  # cell → its certified fine mask q ≥ τ at its last refresh
        self.gp: dict = {}  # cell → (surface points (n,2), position variances (n,))
        self.field: dict = {}  # cell → CellField
        self._alpha: dict = {}  # cell → GP weights

    def surface_points(self) -> np.ndarray:
        """Every cell's surface points, ``(n, 2)``."""
        pts = [p for p, _ in self.gp.values() if len(p)]
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    def refresh(self, cell, state: _bhm.BHMState, noise_std: float, evaluate: Callable) -> bool:
        """Re-evaluate q on the cell's fine grid; refit its GP if the certified mask changed.

        :param cell: the cell ``(a, b)``.
        :param state: the BHM posterior.
        :param noise_std: the range noise std of the scans since the last build, m.
        :param evaluate: builds the refitted GP's field (see the class docstring).
        :returns: whether the mask changed (the GP was refitted or removed).
        """
        geo = self.cells.fine_geometry(cell)
        m, v, q = fine_probability(self.cells.lattice, state, geo)
        mask = q >= self.config.tau
        old = self.mask.get(cell)
        if old is not None and np.array_equal(old, mask):
            return False
        self.mask[cell] = mask
        gp = surface_points(self.config, geo, self.cells.fine_res, m, v, q, noise_std) if mask.any() else None
        if gp is None:
            for store in (self.gp, self.field, self._alpha):
                store.pop(cell, None)
            return True
        self.gp[cell] = gp
        self.field[cell] = evaluate(cell, *gp)
        return True

    def new_field(self, cell, points: np.ndarray, point_var: np.ndarray, state: _bhm.BHMState,
                  dispatch: Callable) -> CellField:
        """A new GP's field: its bound dispatched on the influence-box nodes q certifies now.

        :param cell: the cell ``(a, b)``.
        :param points: its surface points, ``(n, 2)``.
        :param point_var: their position variances, ``(n,)``.
        :param state: the BHM posterior.
        :param dispatch: dispatches the kernel (see the class docstring).
        """
        k0, k1, l0, l1 = self.cells.infl[cell]
        m, v = _bhm.predict_logit_grid(self.cells.lattice, state, self.cells.box_axes("infl", cell))
        need = np.flatnonzero(_bhm.free_probability(m, v) >= self.config.tau)
        self._alpha.pop(cell, None)
        field = CellField((k1 - k0) * (l1 - l0))
        if need.size:
            field.pending.append((need, dispatch(cell, points, point_var, need)))
            field.evaluated[need] = True
        return field

    def overlaps(self, cell) -> list:
        """``(neighbour with a GP, overlap of its influence box with the cell's own box)``."""
        return [(nb, box) for nb, box in self.cells.reaching(cell) if self.field.get(nb) is not None]

    def prepare(self, cell, state: _bhm.BHMState, dispatch: Callable) -> np.ndarray | None:
        """Which of the cell's own nodes q certifies (None for an empty box), with the kernels
        dispatched for those that a reaching GP has not been evaluated on (eq. (15) needs the
        distance there now).

        :param cell: the cell ``(a, b)``.
        :param state: the BHM posterior.
        :param dispatch: dispatches the kernel (see the class docstring).
        """
        i0, i1, j0, j1 = self.cells.own[cell]
        if i1 <= i0 or j1 <= j0:
            return None
        m, v = _bhm.predict_logit_grid(self.cells.lattice, state, self.cells.box_axes("own", cell))
        free = _bhm.free_probability(m, v) >= self.config.tau
        for nb, (x0, x1, y0, y1) in self.overlaps(cell):
            k0, k1, l0, l1 = self.cells.infl[nb]
            done = self.field[nb].evaluated.reshape(k1 - k0, l1 - l0)[x0 - k0 : x1 - k0, y0 - l0 : y1 - l0]
            miss = free[x0 - i0 : x1 - i0, y0 - j0 : y1 - j0] & ~done
            if miss.any():
                mi, mj = np.nonzero(miss)
                self._fill(nb, (mi + (x0 - k0)) * (l1 - l0) + (mj + (y0 - l0)), dispatch)
        return free

    def _fill(self, cell, sel: np.ndarray, dispatch: Callable) -> None:
        """Dispatch the cell's bound on its (not yet evaluated) influence-box nodes ``sel``."""
        P, pv = self.gp[cell]
        field = self.field[cell]
        field.evaluated[sel] = True
        m_pad = self.cells.m_pad
        for s0 in range(0, len(sel), m_pad):
            part = sel[s0 : s0 + m_pad]
            field.pending.append((part, dispatch(cell, P, pv, part)))

    def field_of(self, cell) -> np.ndarray | None:
        """The cell's bound on its influence box, 2-D (NaN where not evaluated), or None; waits
        for its kernels."""
        field = self.field.get(cell)
        if field is None:
            return None
        k0, k1, l0, l1 = self.cells.infl[cell]
        return field.collect().reshape(k1 - k0, l1 - l0)

    def alpha_of(self, cell) -> np.ndarray:
        """The cell's GP weights (K + σ²I)⁻¹ 1 (float64), computed on first use."""
        a = self._alpha.get(cell)
        if a is None:
            P, _ = self.gp[cell]
            a = _lg.fit(P, np.zeros(len(P)), self.config.lam, self.config.noise_var).alpha
            self._alpha[cell] = a
        return a
