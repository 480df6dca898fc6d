"""Step 3 of the GP-SDF mapper: a cell's BHM → its surface points and their variances.

Section IV-A of the paper runs marching cubes on the BHM to extract the surface points p_i on
which the Log-GPIS is trained (targets y_i = 1, so r(1) = 0 on the surface), and gives each a
position variance σ_i², the weights of the softmin variance of eq. (17). Here q = P(free) is
evaluated on the cell's fine grid, marching squares (``skimage.measure.find_contours``) give the
q = τ contour, and σ_i² is the first-order level-set uncertainty var(logit)/|∇logit|² plus the
sensor noise, clipped to ``[position_std_floor², invalid_position_var]``.

Why the surface is the q = τ contour (the boundary of the CERTIFIED free set) rather than the
q = 0.5 occupancy boundary: the prior is q = 0.5, so the 0.5-contour is undefined along the
frontier of observed space. With the τ-contour the frontier is a surface too, and the distance
to it lower-bounds the clearance even to obstacles no beam has seen yet (e.g. the side of a box
viewed edge-on). Near observed obstacles the τ-contour lies on the free side of the occupancy
boundary, which is the conservative side.
"""
from __future__ import annotations

import numpy as np

from . import bhm as _bhm
from .gp_sdf_config import GPSDFConfig

__all__ = ["fine_probability", "surface_points"]


def fine_probability(lattice: _bhm.HingeLattice, state: _bhm.BHMState, geometry) -> tuple:
    """The BHM on a cell's fine grid: logit mean ``m``, variance ``v`` and ``q = P(free)``, with q
    forced to 0 on the fine nodes outside the world (nothing there is certified).

    :param lattice: the BHM hinge lattice.
    :param state: the BHM posterior.
    :param geometry: the cell's :meth:`~gpcbf_gym.mapping.cells.CellTiling.fine_geometry`.
    :returns: ``(m, v, q)``, each of the fine grid's shape.
    """
    _, _, axes, zero_rows, zero_cols = geometry
    m, v = _bhm.predict_logit_grid(lattice, state, axes)
    q = _bhm.free_probability(m, v)
    q[zero_rows, :] = 0.0
    q[:, zero_cols] = 0.0
    return m, v, q


def surface_points(config: GPSDFConfig, geometry, resolution: float, m: np.ndarray, v: np.ndarray,
                   q: np.ndarray, noise_std: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The q = τ contour of a cell's fine grid as surface points with position variances.

    :param config: ``tau``, ``max_surface_points`` and the position-variance bounds.
    :param geometry: the cell's fine geometry (its first two entries are the fine axes).
    :param resolution: the fine grid's spacing, m.
    :param m: logit mean on the fine grid (see :func:`fine_probability`).
    :param v: logit variance on the fine grid.
    :param q: P(free) on the fine grid.
    :param noise_std: the range noise std of the scans since the last refit, m.
    :returns: ``(points (n, 2), variances (n,))`` with ``n ≤ max_surface_points``, or None when
        the contour is empty.
    """
    from skimage.measure import find_contours

    c = config
    ax, ay, res = geometry[0], geometry[1], resolution
    contours = find_contours(q, c.tau)
    if not contours:
        return None
    ij = np.concatenate(contours)
    if len(ij) > c.max_surface_points:
        ij = ij[np.linspace(0, len(ij) - 1, c.max_surface_points).round().astype(int)]
    P = np.stack([ax[0] + ij[:, 0] * res, ay[0] + ij[:, 1] * res], -1)
    ii = np.minimum(np.rint(ij).astype(int), np.array(m.shape) - 1)
    g2 = _grad_at(m, ii[:, 0], ii[:, 1], 0, res) ** 2 + _grad_at(m, ii[:, 0], ii[:, 1], 1, res) ** 2
    vl = v[ii[:, 0], ii[:, 1]]
    pv = np.where(g2 > 1e-12, vl / np.maximum(g2, 1e-12), c.invalid_position_var)
    return P, np.clip(pv + noise_std**2, c.position_std_floor**2, c.invalid_position_var)


def _grad_at(f: np.ndarray, i: np.ndarray, j: np.ndarray, axis: int, h: float) -> np.ndarray:
    """``np.gradient(f, h)[axis][i, j]`` (same formulas, so the same values) evaluated only at the
    nodes (i, j): central differences inside, one-sided at the two edges; the contour needs the
    gradient at a few hundred of the fine grid's nodes."""
    n = f.shape[axis]
    k = i if axis == 0 else j
    lo = np.where(k == 0, 0, np.where(k == n - 1, n - 2, k - 1))
    hi = np.where(k == 0, 1, np.where(k == n - 1, n - 1, k + 1))
    fa = f[hi, j] if axis == 0 else f[i, hi]
    fb = f[lo, j] if axis == 0 else f[i, lo]
    inner = (k > 0) & (k < n - 1)
    return np.where(inner, (fa - fb) / (2.0 * h), (fa - fb) / h)
