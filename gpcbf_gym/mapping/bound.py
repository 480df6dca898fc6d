"""Step 5 of the GP-SDF mapper: eq. (15) on the grid nodes, the monotone rule and the hit cap.

Eq. (15) as implemented (see the paper's remark after (15)), minus the robot radius:

* free branch (q ≥ τ): ``r(μ) − β·σ̃``, σ̃ from the softmin fusion (16)–(17), the smallest over
  the ≤ 4 local GPs whose domains reach the node. The literal ``r(μ + βσ_s)`` with the GP std
  of (9b) is negative everywhere more than about an RBF width from a surface point (σ_s → 1
  there), so the paper uses the fused variance "in practice"; so do we.
* occupied branch (q < τ): ``−r(max(ε, μ − βσ_s))`` with ``ε = exp(−λ·cap)``. σ_s is bounded by
  its prior value 1 (the posterior variance never exceeds the prior), which is conservative and
  gives ``μ − β ≤ ε`` for β ≥ 1: the branch is the ε floor, ``−cap``. Unobserved space is there.

Every distance saturates at ``distance_cap``.

Monotone growth (Assumption 2, ``monotone``): where the previous ℓ was ≥ ``monotone_floor`` (0
for the disk; a polygon footprint's filter lowers it to what its cover disks read) the new ℓ is
``max(new, old)``; elsewhere it is the new value, so the safe set {ℓ ≥ 0} only grows and ℓ never
decreases on it, nor anywhere a footprint's ℓ(x, y, θ) reads it.

The hit cap (:class:`HitCap`) bounds all of it from above by the measurements themselves.
"""
from __future__ import annotations

import numpy as np

from ..grid2d import Grid2D
from . import log_gpis as _lg
from .cells import Box, union_box
from .gp_sdf_config import GPSDFConfig

__all__ = ["HitCap", "node_bound", "model_bound"]

#: the largest 3σ + snap the near hit cap's stencil covers without a step, m (σ up to ~0.14 m)
_MAX_MARGIN = 0.5


def node_bound(config: GPSDFConfig, robot_radius: float, free: np.ndarray, reaching, old: np.ndarray,
               cap: np.ndarray, entry: np.ndarray | None = None) -> np.ndarray:
    """Eq. (15) on one cell's own nodes, with the monotone rule and the hit cap.

    :param config: ``distance_cap``, ``monotone`` and ``monotone_floor``.
    :param robot_radius: subtracted from the clearance, m.
    :param free: where q certifies the nodes (q ≥ τ), the own box's shape.
    :param reaching: ``((x0, x1, y0, y1), field)`` per local GP that reaches the box: the overlap,
        in the own box's coordinates, and the GP's bound there (NaN: not evaluated).
    :param old: the nodes' previous ℓ (the monotone rule's reference).
    :param cap: the hit cap on the nodes.
    :param entry: the entry cap on the nodes (applied before the monotone rule), or None.
    :returns: the nodes' new ℓ.
    """
    c = config
    dist = np.full(free.shape, c.distance_cap)
    nan = np.zeros(dist.shape, bool)
    for (x0, x1, y0, y1), fs in reaching:
        sub = dist[x0:x1, y0:y1]
        np.fmin(sub, fs, out=sub)  # NaN (not evaluated) only where q < τ: ignored there
        nan[x0:x1, y0:y1] |= np.isnan(fs)
    # where q certifies, every reaching field was evaluated: a NaN there is a fault of the
    # field (e.g. a NaN config value), and fmin would have turned it into the cap: unsafe
    new = np.where(free & ~nan, dist, -c.distance_cap) - robot_radius
    if entry is not None:
        np.minimum(new, entry, out=new)  # a node enters the safe set only below its hits
    if c.monotone:
        new = np.where(old >= c.monotone_floor, np.maximum(new, old), new)
    np.minimum(new, cap, out=new)  # measured hits bound everything
    return new


def model_bound(config: GPSDFConfig, robot_radius: float, origin, points: np.ndarray, q: np.ndarray,
                local_gps) -> np.ndarray:
    """Eq. (15) of a model evaluated directly at points (float64 numpy; no monotone rule, no cap).

    :param config: the mapper's settings.
    :param robot_radius: subtracted from the clearance, m.
    :param origin: the grid's lower corner (cell (0, 0) starts there).
    :param points: ``(n, 2)`` query points.
    :param q: P(free) at the points.
    :param local_gps: ``((a, b), surface points, position variances, weights)`` per local GP,
        ``weights()`` returning its GP weights (K + σ²I)⁻¹ 1 (called only where it is needed).
    :returns: ``(n,)`` ℓ.
    """
    c = config
    C = c.cell_size
    dist = np.full(len(points), c.distance_cap)
    for (a, b), P, pv, alpha in local_gps:
        x0 = origin[0] + a * C - c.distance_cap
        y0 = origin[1] + b * C - c.distance_cap
        sel = np.nonzero((points[:, 0] >= x0) & (points[:, 0] <= x0 + C + 2 * c.distance_cap)
                         & (points[:, 1] >= y0) & (points[:, 1] <= y0 + C + 2 * c.distance_cap))[0]
        if sel.size == 0:
            continue
        k = _lg.matern32(points[sel], P, c.lam)
        d = _lg.distance(np.sum(k * alpha()[None, :], axis=1), c.lam, c.distance_cap)
        s = np.sqrt(_lg.softmin_variance(P, pv, points[sel], c.softmin_temperature))
        dist[sel] = np.minimum(dist[sel], np.minimum(d - c.beta * s, c.distance_cap))
    return np.where(q >= c.tau, dist, -c.distance_cap) - robot_radius


class HitCap:
    """Two bounds on ℓ_sdf from the measured hits: the cap (``cap``) and the entry cap (``entry``).

    A hit is a measured surface point: the true one lies along the beam within a few σ of it (σ
    the range noise std), and the hit is snapped to a grid node (``snap``, half a node diagonal).

    * ``cap``, ℓ(x) ≤ |x − hit| + 3σ + snap − radius: the clearance the hit allows at most. It is
      applied over eq. (15) and over the monotone rule, which may never lift a node above it: it
      removes what the BHM's RBFs smooth away (a pole thinner than the hinge spacing, hit by a
      few beams among many free samples, forms no q = τ contour, and its centre would be
      certified clear).
    * ``entry`` (``hit_cap="near"``, the default), ℓ(x) ≤ |x − hit| − k·σ − snap − radius with
      k = ``hit_cap_sigmas``: the near end of the hit's interval, applied when a node enters the
      safe set (not over the monotone rule, so Assumption 2 still holds). Where the q = τ
      contour is smoothed back from the surface (a thin wall's end, a convex corner, both within
      the RBF width) eq. (15) measures the distance to the smoothed contour, and the far cap
      would let ℓ over-estimate by up to 3σ + snap there; the entry cap keeps every newly
      certified node below the clearance its hits imply. ``hit_cap="far"`` leaves it +inf.

    Only nodes not hit before are stamped, and only nodes within ``distance_cap`` (plus the
    margin, for the entry cap) of a hit: beyond it the caps cannot bind.

    :param grid: the mapper's output grid.
    :param config: ``distance_cap``, ``hit_cap`` and ``hit_cap_sigmas``.
    :param robot_radius: subtracted from the clearance, m.
    """

    def __init__(self, grid: Grid2D, config: GPSDFConfig, robot_radius: float) -> None:
        self.grid, self.robot_radius = grid, robot_radius
        self.near = config.hit_cap == "near"
        self.near_sigmas = config.hit_cap_sigmas
        self.distance_cap = config.distance_cap
        dx, dy = grid.spacing
        self.snap = 0.5 * float(np.hypot(dx, dy))  # a hit's distance to its nearest node, at most
        # the near cap reaches distance_cap − radius only at distance_cap + margin from the hit:
        # the stencil is wide enough for a margin up to _MAX_MARGIN, so the cap has no step there
        reach = config.distance_cap + (_MAX_MARGIN if self.near else 0.0)
        ri, rj = int(np.ceil(reach / dx)), int(np.ceil(reach / dy))
        di, dj = np.meshgrid(np.arange(-ri, ri + 1), np.arange(-rj, rj + 1), indexing="ij")
        dd = np.hypot(di * dx, dj * dy)
        keep = dd <= reach + 0.5 * max(dx, dy)
        self._stencil = (di[keep], dj[keep], dd[keep], ri, rj)
        self._far = dd[keep] <= config.distance_cap + 0.5 * max(dx, dy)  # the cap's own stencil
        self.reset()

    def reset(self) -> None:
        """No hits: both caps are +inf everywhere."""
        self.cap = np.full(self.grid.shape, np.inf)
        self.entry = np.full(self.grid.shape, np.inf)
        self._hit = np.zeros(self.grid.shape, bool)
        self._box: Box | None = None  # where the cap changed since the last apply

    def stamp(self, hits: np.ndarray, noise_std: float) -> None:
        """Record a scan's hits.

        :param hits: ``(n, 2)`` hit points (those outside the grid are ignored).
        :param noise_std: the scan's range noise std, m.
        """
        if len(hits) == 0:
            return
        g = self.grid
        inside = (hits[:, 0] >= g.lo[0]) & (hits[:, 0] <= g.hi[0]) & (hits[:, 1] >= g.lo[1]) & (hits[:, 1] <= g.hi[1])
        if not inside.any():
            return
        ij = np.unique(g.index_of(hits[inside]), axis=0)
        ij = ij[~self._hit[ij[:, 0], ij[:, 1]]]
        if len(ij) == 0:
            return
        self._hit[ij[:, 0], ij[:, 1]] = True
        di, dj, dd, ri, rj = self._stencil
        nx, ny = g.shape
        ii = ij[:, 0:1] + di[None, :]
        jj = ij[:, 1:2] + dj[None, :]
        ok = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
        flat = ii * ny + jj
        far = ok & self._far[None, :]
        np.minimum.at(self.cap.reshape(-1), flat[far],
                      np.broadcast_to(dd + (3.0 * noise_std + self.snap - self.robot_radius), ii.shape)[far])
        if self.near:
            margin = self.near_sigmas * noise_std + self.snap
            # beyond distance_cap + margin the entry cap is above every ℓ (≤ distance_cap − radius)
            near = ok & (dd <= self.distance_cap + margin + 0.5 * max(g.spacing))[None, :]
            np.minimum.at(self.entry.reshape(-1), flat[near],
                          np.broadcast_to(dd - (margin + self.robot_radius), ii.shape)[near])
        box = (max(int(ij[:, 0].min()) - ri, 0), min(int(ij[:, 0].max()) + ri + 1, nx),
               max(int(ij[:, 1].min()) - rj, 0), min(int(ij[:, 1].max()) + rj + 1, ny))
        self._box = union_box(self._box, box)

    def apply(self, sdf: np.ndarray) -> Box | None:
        """Cap ``sdf`` in place where the cap changed since the last call (new hits may cap
        nodes of cells nothing else touched); returns the box of nodes it changed, or None."""
        if self._box is None:
            return None
        i0, i1, j0, j1 = self._box
        self._box = None
        sub = sdf[i0:i1, j0:j1]
        capped = np.minimum(sub, self.cap[i0:i1, j0:j1])
        if np.array_equal(capped, sub):
            return None
        sub[...] = capped
        return i0, i1, j0, j1
