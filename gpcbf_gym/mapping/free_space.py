"""A clearance bound from the space the beams have seen through: :class:`FreeSpaceMapper`.

The GP-SDF's bound is measured to the q = τ contour of a BHM whose basis is 0.5 m apart, which
the RBFs smooth back from obstacles thinner than that (docs/soundness.md, "Where the gap is"): in
a field of 0.15 m poles it certifies nothing closer than about 0.4 m to the truth. This bound is
read from the beams directly.

One scan, beams sorted by angle. Beam i is free up to

    ρ_i = r_i − k·σ            (a return: its range less ``noise_sigmas`` range-noise stds)
    ρ_i = min(range_max, carve_range)   (no return within the sensor's range_max)

and a beam marked without a return short of ``range_max`` is not free at all. The sector between
beams i and i+1, Δθ_i apart, is then free up to ``min(ρ_i, ρ_{i+1}, R_i) · (1 − corner_share·Δθ_i)``
with ``R_i = min(carve_range, min_obstacle_width / Δθ_i)``, the range within which an obstacle
``min_obstacle_width`` wide cannot pass between the two beams unseen: an obstacle inside the
sector would have to fit between them, and a corner poking in across its arc without touching
either beam reaches at most half the beam gap in (a right angle; ``corner_share`` 1 covers
corners down to about 53°). A sector wider than 1.5 median gaps (dropped beams, the blind side of
a sensor with less than 360° of view) is not free.

On a fine grid (``fine_resolution``, aligned with the output grid) a node is *carved* when its
whole cell (the disk of half a cell diagonal around it) lies in the scan's free sectors; carved
nodes accumulate over scans. With ``hit_sigmas`` set, a node within that many σ (plus half a
fine cell) of any return so far is never free; it is off by default, because the union of
every scan's noisy returns reaches about 3σ in front of the surface and would cost that much of
the bound everywhere, while a beam whose noise carries its free end past the surface carves at
most the noise beyond k·σ into it, inside the two half-cell margins below at σ ≤ 0.1 m with
k = 2 (the soundness sweep measures it). The bound is then

    ℓ_sdf(x) = min(EDT to the nearest non-free fine node − half a fine cell diagonal, distance_cap) − radius

on the output grid's nodes (which are fine nodes), negative where x is not carved. With the
monotone rule (Assumption 2) a node keeps ``max(new, old)`` once ``old ≥ monotone_floor``.

What it assumes, stated: every obstacle is at least ``min_obstacle_width`` across where a beam
could pass it, its corners are no sharper than about 53°, and the range noise beyond k·σ (k = 2)
stays inside the grid's half-cell margins. The soundness sweep checks it against the exact
geometry.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import numpy as np
from scipy import ndimage

from .._checks import _as_float, check_number
from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from .base import Mapper, MapUpdate, bilinear, changed_box, parse_scan
from .cells import union_box

__all__ = ["FreeSpaceConfig", "FreeSpaceMapper"]

#: the widest angular window (in beams) searched around a node for the sectors its cell touches;
#: nodes nearer to the origin than that covers take the smallest sector of the whole scan
_MAX_WINDOW = 24


@dataclass(frozen=True)
class FreeSpaceConfig:
    """Settings of :class:`FreeSpaceMapper` (lengths in m).

    :param fine_resolution: the carving grid's largest spacing (the output grid's cells split
        evenly, so its nodes are carving nodes).
    :param carve_range: beams are free at most this far (no return: up to here).
    :param min_obstacle_width: the assumed least width of an obstacle; beams carve only as far
        as two neighbours are closer together than this.
    :param noise_sigmas: k: a return is free up to k range-noise stds short of it.
    :param hit_sigmas: nodes within this many range-noise stds of any return are never free
        (None, the default: no such marks; see the module docstring).
    :param corner_share: the share of the beam gap a sector stops short of its nearer beam.
    :param distance_cap: clearances saturate here.
    :param monotone: Assumption 2 (the safe set only grows).
    :param monotone_floor: where the previous ℓ was at least this, the new one is
        ``max(new, old)`` (≤ 0; 0 for the disk).
    """

    fine_resolution: float = 0.05
    carve_range: float = 8.0
    min_obstacle_width: float = 0.15
    noise_sigmas: float = 2.0
    hit_sigmas: float | None = None
    corner_share: float = 1.0
    distance_cap: float = 1.5
    monotone: bool = True
    monotone_floor: float = 0.0

    @classmethod
    def alongside(cls, gp_config, **overrides) -> "FreeSpaceConfig":
        """The defaults with a GP-SDF config's distance cap and monotone rule (its ``monotone``
        and ``monotone_floor``), for a free-space mapper joined with that GP mapper or checked
        on its trajectories."""
        return cls(**{"distance_cap": gp_config.distance_cap, "monotone": gp_config.monotone,
                      "monotone_floor": gp_config.monotone_floor, **overrides})

    @classmethod
    def paper(cls, **overrides) -> "FreeSpaceConfig":
        """The defaults (the paper has no such bound; the name is the config sections' common
        constructor)."""
        return cls(**overrides)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            name = f"FreeSpaceConfig.{f.name}"
            if f.name == "monotone":
                if not isinstance(v, (bool, np.bool_)):
                    raise TypeError(f"{name} must be a bool, got {v!r}")
            elif f.name == "monotone_floor":
                x = math.nan if isinstance(v, (bool, np.bool_)) else _as_float(v)
                if not (math.isfinite(x) and x <= 0.0):
                    raise ValueError(f"{name} must be a finite number <= 0 m, got {v!r}")
            elif f.name == "hit_sigmas" and v is None:
                continue
            elif f.name in ("noise_sigmas", "corner_share", "hit_sigmas"):
                check_number(name, v)
                if v < 0:
                    raise ValueError(f"{name} must be >= 0, got {v}")
            else:
                check_number(name, v, positive=True)


class FreeSpaceMapper(Mapper):
    """ℓ_sdf from the space the beams have crossed (the module docstring says how).

    :param grid: the output grid (its nodes are carving nodes: each cell is split evenly until
        the carving spacing is at most ``config.fine_resolution``).
    :param config: a :class:`FreeSpaceConfig` (None: the defaults).
    :param robot_radius: subtracted from the clearance, m.
    """

    def __init__(self, grid: Grid2D, config: FreeSpaceConfig | None = None, robot_radius: float = JACKAL_RADIUS) -> None:
        self.config = c = config if config is not None else FreeSpaceConfig()
        self.grid = grid
        self.robot_radius = float(robot_radius)
        # each output cell split in k per axis, k the least with spacing / k ≤ fine_resolution
        self._step = tuple(max(1, int(math.ceil(sp / c.fine_resolution - 1e-9))) for sp in grid.spacing)
        shape = tuple((n - 1) * k + 1 for n, k in zip(grid.shape, self._step))
        self.fine = Grid2D(tuple(grid.lo), tuple(grid.hi), shape)
        self._half_diag = 0.5 * math.hypot(*self.fine.spacing)
        self._points = self.fine.points()
        self.reset()

    def reset(self) -> None:
        """Nothing carved, no returns: ℓ_sdf is −cap − radius everywhere."""
        self._carved = np.zeros(self.fine.shape, bool)
        self._near_hit = np.zeros(self.fine.shape, bool)
        self._sdf = np.full(self.grid.shape, -self.config.distance_cap - self.robot_radius)
        self.observed = np.zeros(self.grid.shape, bool)
        self._n_hits = 0

    @property
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on the output grid's nodes."""
        return self._sdf

    def query(self, points: np.ndarray) -> np.ndarray:
        """Bilinear ℓ_sdf at ``points`` (..., 2); off the grid −cap − radius."""
        return bilinear(self.grid, self._sdf, points, -self.config.distance_cap - self.robot_radius)

    # --- one scan ------------------------------------------------------------------------------
    def _sector_floors(self, ang: np.ndarray, r: np.ndarray, hit: np.ndarray, noise: float, range_max: float):
        """Sorted beam angles, the free range of the sector after each beam (to the next), the
        farthest of them, and the smallest gap between neighbouring beams."""
        c = self.config
        # a return: free up to k noise stds short of it; none within range_max: free up to range_max
        # (less the same margin: a return clipped to range_max reads as none); a beam marked without a
        # return short of range_max (an unreadable one): not free
        no_return = r >= range_max - 1e-9
        rho = np.where(hit, r - c.noise_sigmas * noise,
                       np.where(no_return, min(range_max - c.noise_sigmas * noise, c.carve_range), 0.0))
        order = np.argsort(ang)
        ang, rho = ang[order], rho[order]
        # beams nearly on top of one another (a repeated last beam) are one, at the nearer range
        gaps = np.diff(np.concatenate([ang, ang[:1] + 2.0 * math.pi]))
        close = gaps < 0.25 * float(np.median(gaps))
        if close.any() and not close.all():
            keep = np.ones(len(ang), bool)
            for i in np.flatnonzero(close):
                j = (i + 1) % len(ang)
                rho[i] = min(rho[i], rho[j])
                keep[j] = False
            ang, rho = ang[keep], rho[keep]
            gaps = np.diff(np.concatenate([ang, ang[:1] + 2.0 * math.pi]))
        # each sector only as far as an obstacle min_obstacle_width across cannot pass between its beams
        reach = np.minimum(c.carve_range, c.min_obstacle_width / np.maximum(gaps, 1e-9))
        near = np.minimum(rho, np.roll(rho, -1))
        floor = np.minimum(near, reach) * (1.0 - c.corner_share * gaps)
        floor[gaps > 1.5 * float(np.median(gaps))] = 0.0  # beams dropped, or the blind side of the sensor
        floor = np.maximum(floor, 0.0)
        return ang, floor, float(floor.max()), float(max(gaps.min(), 1e-9))

    def _carve(self, origin: np.ndarray, ang: np.ndarray, floor: np.ndarray, reach: float,
               step: float) -> tuple[int, int, int, int] | None:
        """Mark the fine nodes whose cells lie in the scan's free sectors; the box of the newly
        marked ones (None: none)."""
        f = self.fine
        h = self._half_diag
        lo, sp = np.asarray(f.lo), np.asarray(f.spacing)
        i0 = max(int(math.floor((origin[0] - reach - lo[0]) / sp[0])), 0)
        i1 = min(int(math.ceil((origin[0] + reach - lo[0]) / sp[0])) + 1, f.shape[0])
        j0 = max(int(math.floor((origin[1] - reach - lo[1]) / sp[1])), 0)
        j1 = min(int(math.ceil((origin[1] + reach - lo[1]) / sp[1])) + 1, f.shape[1])
        if i0 >= i1 or j0 >= j1:
            return None
        pts = self._points[i0:i1, j0:j1]
        d = pts - origin[:2]
        dist = np.hypot(d[..., 0], d[..., 1])
        inside = dist + h <= reach
        if not inside.any():
            return None
        phi = np.arctan2(d[..., 1], d[..., 0])
        n = len(ang)
        # the sector a node's angle falls in: after beam k (sorted, wrapping past the last)
        k = (np.searchsorted(ang, phi, side="right") - 1) % n
        # the sectors the node's cell touches: the angular half-width asin(h/dist) in beams
        half = np.arcsin(np.clip(h / np.maximum(dist, 1e-9), 0.0, 1.0))
        w = np.ceil(half / step).astype(int) + 1  # step: the smallest gap, so no sector is skipped
        # sliding minima of the floors over windows of ±w sectors, for each w used
        lowest = np.full(dist.shape, np.inf)
        wide = w > _MAX_WINDOW
        lowest[wide] = floor.min()
        window = floor.copy()
        for width in range(0, min(int(w[~wide].max(initial=0)), _MAX_WINDOW) + 1):
            if width > 0:  # min over floor[k − width .. k + width]
                window = np.minimum(window, np.minimum(np.roll(floor, width), np.roll(floor, -width)))
            sel = (w == width) & ~wide
            if sel.any():
                lowest[sel] = window[k[sel]]
        new = inside & (dist + h <= lowest) & ~self._carved[i0:i1, j0:j1]
        if not new.any():
            return None
        self._carved[i0:i1, j0:j1] |= new
        ii, jj = np.nonzero(new)
        return i0 + int(ii.min()), i0 + int(ii.max()) + 1, j0 + int(jj.min()), j0 + int(jj.max()) + 1

    def _stamp_hits(self, hits: np.ndarray, noise: float) -> tuple[int, int, int, int] | None:
        """Nodes within ``hit_sigmas``·σ + half a fine cell of a return are never free; the box of
        the newly marked ones (None: none)."""
        if not len(hits) or self.config.hit_sigmas is None:
            return None
        f = self.fine
        rad = self.config.hit_sigmas * noise + self._half_diag
        lo, sp = np.asarray(f.lo), np.asarray(f.spacing)
        ri, rj = int(math.ceil(rad / sp[0])) + 1, int(math.ceil(rad / sp[1])) + 1
        di, dj = np.meshgrid(np.arange(-ri, ri + 1), np.arange(-rj, rj + 1), indexing="ij")
        base = np.floor((hits - lo) / sp).astype(int)
        ii = base[:, 0:1] + di.ravel()[None, :]
        jj = base[:, 1:2] + dj.ravel()[None, :]
        ok = (ii >= 0) & (ii < f.shape[0]) & (jj >= 0) & (jj < f.shape[1])
        px = lo[0] + ii * sp[0]
        py = lo[1] + jj * sp[1]
        close = ok & (np.hypot(px - hits[:, 0:1], py - hits[:, 1:2]) <= rad)
        self._n_hits += len(hits)
        ii, jj = ii[close], jj[close]
        fresh = ~self._near_hit[ii, jj]
        if not fresh.any():
            return None
        ii, jj = ii[fresh], jj[fresh]
        self._near_hit[ii, jj] = True
        return int(ii.min()), int(ii.max()) + 1, int(jj.min()), int(jj.max()) + 1

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        """Carve one scan, mark its returns and rebuild ℓ_sdf.

        :param scan: the env's ``info["scan"]`` (see :func:`~gpcbf_gym.mapping.base.parse_scan`);
            ``noise_std`` is its range noise std (0 when missing).
        :param state: the robot state (the pose when the scan has no ``origin``).
        """
        t0 = time.perf_counter()
        n, origin, ang, r, hit = parse_scan(scan, state)
        noise = float(scan.get("noise_std", 0.0) or 0.0) if isinstance(scan, dict) else 0.0
        noise = noise if math.isfinite(noise) and noise > 0 else 0.0
        if len(ang) < 3:
            return MapUpdate(None, n, n - len(ang), self._n_hits, time.perf_counter() - t0)
        ang = (ang + math.pi) % (2.0 * math.pi) - math.pi
        hits = origin[:2] + r[hit, None] * np.stack([np.cos(ang[hit]), np.sin(ang[hit])], -1)
        box = self._stamp_hits(hits, noise)
        rmax = float(scan.get("range_max", np.inf)) if isinstance(scan, dict) and scan.get("range_max") is not None else np.inf
        sorted_ang, floor, reach, step = self._sector_floors(ang, r, hit, noise, rmax)
        box = union_box(box, self._carve(origin, sorted_ang, floor, reach, step) if reach > 0 else None)
        if box is None:  # nothing newly carved or marked: the bound is as it was
            return MapUpdate(None, n, n - int(hit.sum()), self._n_hits, time.perf_counter() - t0)
        (o0, o1, p0, p1), new, cap = self._bound(box)
        old = self._sdf[o0:o1, p0:p1]
        if self.config.monotone:
            new = np.where(old >= self.config.monotone_floor, np.maximum(new, old), new)
        new = np.minimum(new, cap)  # the returns bound everything, the kept values too
        sub = changed_box(old, new)
        self._sdf[o0:o1, p0:p1] = new
        self.observed[o0:o1, p0:p1] |= new > -self.config.distance_cap - self.robot_radius
        dirty = None if sub is None else (o0 + sub[0], o0 + sub[1], p0 + sub[2], p0 + sub[3])
        return MapUpdate(dirty, n, n - int(hit.sum()), self._n_hits, time.perf_counter() - t0)

    def _bound(self, box: tuple[int, int, int, int]):
        """The bound and the returns' cap (with ``hit_sigmas``) on the output nodes that fine nodes changed in ``box``
        can reach (within the distance cap): ``((i0, i1, j0, j1) of those output nodes, bound, cap)``.

        The distance transforms run on that region padded by the cap again, framed by non-free
        nodes: beyond the frame nothing is nearer than the cap, and off the grid is unknown.
        """
        c = self.config
        si, sj = self._step
        nx, ny = self.fine.shape
        sp = self.fine.spacing
        pi_, pj = (int(math.ceil((c.distance_cap + self._half_diag) / d)) + 1 for d in sp)
        # the output nodes the change reaches, in output indices, and their fine window
        o0, o1 = max(-(-(box[0] - pi_) // si), 0), min((box[1] - 1 + pi_) // si + 1, self.grid.shape[0])
        p0, p1 = max(-(-(box[2] - pj) // sj), 0), min((box[3] - 1 + pj) // sj + 1, self.grid.shape[1])
        a0, a1 = max(o0 * si - pi_, 0), min((o1 - 1) * si + pi_ + 1, nx)
        b0, b1 = max(p0 * sj - pj, 0), min((p1 - 1) * sj + pj + 1, ny)
        free = np.zeros((a1 - a0 + 2, b1 - b0 + 2), bool)
        free[1:-1, 1:-1] = self._carved[a0:a1, b0:b1] & ~self._near_hit[a0:a1, b0:b1]
        rows = slice(o0 * si - a0 + 1, (o1 - 1) * si - a0 + 2, si)
        cols = slice(p0 * sj - b0 + 1, (p1 - 1) * sj - b0 + 2, sj)
        edt = ndimage.distance_transform_edt(free, sampling=sp)[rows, cols]
        bound = np.where(free[rows, cols], np.minimum(edt - self._half_diag, c.distance_cap), -c.distance_cap)
        hit = np.ones(free.shape, bool)
        hit[1:-1, 1:-1] = ~self._near_hit[a0:a1, b0:b1]
        if not hit[1:-1, 1:-1].all():
            to_hit = ndimage.distance_transform_edt(hit, sampling=sp)[rows, cols]
            cap = np.where(hit[rows, cols], np.minimum(to_hit - self._half_diag, c.distance_cap), -c.distance_cap)
        else:
            cap = np.full(bound.shape, c.distance_cap)
        return (o0, o1, p0, p1), bound - self.robot_radius, cap - self.robot_radius
