"""Bayesian Hilbert map (Senanayake & Ramos, 2017): the occupancy model of section IV-A.

Occupancy is a logistic regression on RBF features centred on a regular lattice of hinge
points. The weights have a Gaussian posterior with DIAGONAL covariance, fitted with the
Jaakkola–Jordan variational bound (mean from the full sparse precision, see bhm_update); each scan's posterior becomes the next scan's prior
(sequential Bayesian updates), so evidence accumulates over time.

The lattice is global, but every sample only touches the ``support × support`` hinges nearest
to it (the RBF is truncated there), so one update costs O(samples), whatever the size of the
world: the Warehouse costs what SimpleNav costs. Prediction on a regular grid uses the
separability of the RBF, ``logit = Aₓ · W · A_yᵀ``, which makes a 100 × 100 patch cost a pair
of small matrix products.

Convention: the BHM models ``p_occ = σ(φᵀw)``; ``q = 1 − p_occ`` is the paper's probability
that a point is FREE (``b(x) = 1``). Unobserved points keep the prior, ``q = 0.5``.

Everything here is a pure function of a :class:`BHMState`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "HingeLattice",
    "BHMState",
    "sparse_features",
    "bhm_update",
    "predict_logit",
    "predict_logit_grid",
    "GridAxes",
    "grid_axes",
    "free_probability",
]


@dataclass(frozen=True)
class HingeLattice:
    """Hinge points ``lo + (i, j)·spacing``; RBF ``φ = exp(−‖x − h‖² / (2 s²))``, ``s = rbf_scale·spacing``.

    :param support: hinges per axis a sample's feature vector keeps (even, ≥ 2).
    """

    lo: tuple[float, float]
    spacing: float
    shape: tuple[int, int]
    rbf_scale: float = 0.6
    support: int = 6

    @classmethod
    def covering(cls, lo, hi, spacing: float, rbf_scale: float = 0.6, support: int = 6) -> "HingeLattice":
        """A lattice covering the box ``[lo, hi]`` plus a margin of ``support/2`` hinges."""
        m = support // 2
        lo_h = (float(lo[0]) - m * spacing, float(lo[1]) - m * spacing)
        n = tuple(int(np.ceil((float(hi[k]) - float(lo[k])) / spacing)) + 2 * m + 1 for k in range(2))
        return cls(lo_h, float(spacing), n, float(rbf_scale), int(support))

    @property
    def gamma(self) -> float:
        return 1.0 / (2.0 * (self.rbf_scale * self.spacing) ** 2)

    def axis(self, k: int) -> np.ndarray:
        return self.lo[k] + self.spacing * np.arange(self.shape[k])


@dataclass(frozen=True)
class BHMState:
    """Posterior over hinge weights: ``mean`` and ``var`` of shape ``lattice.shape``."""

    mean: np.ndarray
    var: np.ndarray

    @classmethod
    def prior(cls, lattice: HingeLattice, prior_var: float) -> "BHMState":
        return cls(np.zeros(lattice.shape), np.full(lattice.shape, float(prior_var)))


def sparse_features(lattice: HingeLattice, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Truncated RBF features: flat hinge indices ``(S, support²)`` and values ``(S, support²)``.

    Hinges outside the lattice get index 0 and value 0.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    s = lattice.support
    u = (p - np.asarray(lattice.lo)) / lattice.spacing
    # int32 indices (a lattice has far fewer than 2³¹ hinges): the sparse Φ of bhm_update takes
    # them without a converting copy
    base = np.floor(u).astype(np.int32) - np.int32(s // 2 - 1)
    offs = np.arange(s, dtype=np.int32)
    ix = base[:, 0:1] + offs[None, :]  # (S, s)
    iy = base[:, 1:2] + offs[None, :]
    fx = np.exp(-lattice.gamma * (lattice.spacing * (ix - u[:, 0:1])) ** 2)
    fy = np.exp(-lattice.gamma * (lattice.spacing * (iy - u[:, 1:2])) ** 2)
    okx = (ix >= 0) & (ix < lattice.shape[0])
    oky = (iy >= 0) & (iy < lattice.shape[1])
    fx = np.where(okx, fx, 0.0)
    fy = np.where(oky, fy, 0.0)
    phi = (fx[:, :, None] * fy[:, None, :]).reshape(len(p), s * s)
    idx = (np.clip(ix, 0, lattice.shape[0] - 1)[:, :, None] * np.int32(lattice.shape[1])
           + np.clip(iy, 0, lattice.shape[1] - 1)[:, None, :]).reshape(len(p), s * s)
    return idx, phi


def _jj_lambda(xi: np.ndarray) -> np.ndarray:
    """Jaakkola–Jordan λ(ξ) = tanh(ξ/2)/(4ξ), with its limit 1/8 at ξ → 0."""
    xi = np.maximum(np.abs(xi), 1e-6)
    return np.tanh(xi / 2.0) / (4.0 * xi)


def bhm_update(
    state: BHMState,
    idx: np.ndarray,
    phi: np.ndarray,
    occupied: np.ndarray,
    weight: np.ndarray | None = None,
    n_iter: int = 2,
    cg_iter: int = 12,
) -> tuple[BHMState, np.ndarray]:
    """One sequential variational update (the prior is ``state``; the result is the posterior).

    Jaakkola–Jordan bound: given ξ, the Gaussian posterior has precision
    ``A = P₀ + 2 Φᵀ diag(wλ(ξ)) Φ`` and mean ``A⁻¹ (P₀ μ₀ + Φᵀ w (y − ½))``; then
    ``ξₙ² = φₙᵀ Σ φₙ + (φₙᵀ μ)²``. The mean is solved with the FULL sparse precision
    (Jacobi-preconditioned conjugate gradients, warm-started at the prior mean): dropping the
    off-diagonal terms in the mean, as the "fast" diagonal BHM does, turns the regression into a
    kernel smoother of the labels that bleeds free evidence ~one RBF width into obstacles (we
    measured it). The covariance kept for the next prior is the diagonal ``Σ = diag(A)⁻¹``.

    :param occupied: (S,) bool labels (True: a hit).
    :param weight: optional (S,) sample weights (a weight w counts as w identical samples).
    :returns: the posterior and the flat indices of the hinges it changed.
    """
    if idx.size == 0:
        return state, np.zeros(0, dtype=np.int64)
    import scipy.sparse as sp

    w = np.ones(len(idx)) if weight is None else np.asarray(weight, dtype=float)
    y = np.asarray(occupied, dtype=float)
    S, F = idx.shape
    N = state.mean.size
    # Φ as a sparse (S, N) CSR matrix over the WHOLE lattice, F = support² entries per row:
    # untouched hinges have zero rows in Φᵀ, so CG leaves them at the prior exactly, and no
    # re-indexing is needed. The truncation (φ ≤ 1e-6 dropped) is done by zeroing, not by
    # compressing: an explicit zero adds nothing to a mat-vec's sums, and the fixed row length
    # skips the boolean compress of the index and value arrays (features clipped at the
    # lattice edge share the edge index with value 0: duplicates that the mat-vecs just add).
    # Φᵀ is the CSC view of the same arrays (no transposed copy); Φ∘Φ shares the index arrays.
    cols = idx.reshape(-1)
    if cols.dtype != np.int32:
        cols = cols.astype(np.int32)
    vals = np.asarray(phi, dtype=float).reshape(-1)
    vals = np.where(vals > 1e-6, vals, 0.0)
    indptr = np.arange(0, S * F + 1, F, dtype=np.int32)
    Phi = sp.csr_matrix((vals, cols, indptr), shape=(S, N))
    Phi2 = sp.csr_matrix((vals * vals, cols, indptr), shape=(S, N))
    PhiT = Phi.T
    Phi2T = Phi2.T
    mu0 = state.mean.ravel()
    var0 = state.var.ravel()
    prec0 = 1.0 / var0

    def Av(v, c, Phi_v=None):  # (P₀ + 2ΦᵀCΦ) v; Phi_v: Φ v if already known
        return prec0 * v + 2.0 * (PhiT @ (c * (Phi @ v if Phi_v is None else Phi_v)))

    b = prec0 * mu0 + PhiT @ (w * (y - 0.5))
    Phi_mu = Phi @ mu0  # shared by ξ and the first residual (one mat-vec fewer, same values)
    xi = np.sqrt(Phi2 @ var0 + Phi_mu**2)
    mu = mu0.copy()
    var = var0
    touched = np.flatnonzero(Phi2T @ np.ones(S)) if n_iter < 1 else None
    for it in range(n_iter):
        cw = w * _jj_lambda(xi)
        d = Phi2T @ cw
        if it == 0:
            # the touched hinges, for free: every kept φ² > 1e-12 and every cw > 0, so this sum is
            # positive exactly on the hinges some sample touches
            touched = np.flatnonzero(d)
        diag = prec0 + 2.0 * d
        var = 1.0 / diag
        # preconditioned CG on A mu = b (only touched hinges have a nonzero residual)
        r = b - Av(mu, cw, Phi_mu)
        z = r * var
        p = z.copy()
        rz = r @ z
        for _ in range(cg_iter):
            Ap = Av(p, cw)
            a = rz / max(p @ Ap, 1e-300)
            mu = mu + a * p
            r = r - a * Ap
            z = r * var
            rz_new = r @ z
            if rz_new < 1e-12 * len(touched):
                break
            p = z + (rz_new / rz) * p
            rz = rz_new
        if it + 1 < n_iter:  # the last ξ would be unused
            Phi_mu = Phi @ mu
            xi = np.sqrt(Phi2 @ var + Phi_mu**2)
    return BHMState(mu.reshape(state.mean.shape), var.reshape(state.var.shape)), touched


def predict_logit(lattice: HingeLattice, state: BHMState, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy logit mean and variance at arbitrary points (truncated features)."""
    p = np.asarray(points, dtype=float)
    idx, phi = sparse_features(lattice, p.reshape(-1, 2))
    m = np.sum(phi * state.mean.ravel()[idx], axis=1)
    v = np.sum(phi * phi * state.var.ravel()[idx], axis=1)
    return m.reshape(p.shape[:-1]), v.reshape(p.shape[:-1])


def _axis_matrix(lattice: HingeLattice, k: int, xs: np.ndarray) -> tuple[np.ndarray, slice]:
    """RBF matrix between coordinates ``xs`` and the hinges of axis k within reach."""
    h = lattice.axis(k)
    reach = (lattice.support // 2) * lattice.spacing
    i0 = max(int(np.searchsorted(h, xs.min() - reach)), 0)
    i1 = min(int(np.searchsorted(h, xs.max() + reach, side="right")), lattice.shape[k])
    A = np.exp(-lattice.gamma * (xs[:, None] - h[None, i0:i1]) ** 2)
    return A, slice(i0, i1)


@dataclass(frozen=True)
class GridAxes:
    """The RBF axis matrices of a tensor grid ``xs × ys`` (see :func:`grid_axes`): build them once
    for a grid that is predicted on repeatedly (the exponentials are most of the cost)."""

    ax: np.ndarray  # (len(xs), hinges) RBF values
    ax2: np.ndarray  # its square (for the variance)
    sx: slice
    ayt: np.ndarray  # (hinges, len(ys)), transposed
    ay2t: np.ndarray
    sy: slice


def grid_axes(lattice: HingeLattice, xs: np.ndarray, ys: np.ndarray) -> GridAxes:
    """Precompute the axis matrices :func:`predict_logit_grid` uses for ``xs × ys``."""
    Ax, sx = _axis_matrix(lattice, 0, np.asarray(xs, float))
    Ay, sy = _axis_matrix(lattice, 1, np.asarray(ys, float))
    return GridAxes(Ax, Ax * Ax, sx, np.ascontiguousarray(Ay.T), np.ascontiguousarray((Ay * Ay).T), sy)


def predict_logit_grid(
    lattice: HingeLattice, state: BHMState, xs: np.ndarray | GridAxes, ys: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Logit mean and variance on the tensor grid ``xs × ys`` (ij indexing), via separability.

    :param xs: the x coordinates, or a :class:`GridAxes` from :func:`grid_axes` (then ``ys`` is
        not used): same values, without recomputing the RBF matrices.
    """
    g = xs if isinstance(xs, GridAxes) else grid_axes(lattice, xs, ys)
    m = g.ax @ state.mean[g.sx, g.sy] @ g.ayt
    v = g.ax2 @ state.var[g.sx, g.sy] @ g.ay2t
    return m, v


def free_probability(logit_mean: np.ndarray, logit_var: np.ndarray) -> np.ndarray:
    """``q = P(free)`` with the probit (MacKay) moderation of the logit by its variance."""
    kappa = 1.0 / np.sqrt(1.0 + np.pi * np.asarray(logit_var) / 8.0)
    return 1.0 / (1.0 + np.exp(np.clip(np.asarray(logit_mean) * kappa, -60.0, 60.0)))
