"""A 2-D LiDAR: a vectorized numpy ray caster against a ``World``'s exact geometry.

The simulated sensor of section V of the paper: ``beams`` rays over a field of view, range
``range_max`` (30 m), additive Gaussian range noise N(0, σ²) with σ = 0.05 m. Rays are cast
analytically against circles (ray–circle quadratic) and line segments (box edges, polygon edges
and the room walls; ray–segment via 2-D cross products), all beams × all primitives in one
numpy expression. That is ~2× faster than pymunk's per-beam ``segment_query_first`` here and
agrees with it to round-off (``tests/test_lidar.py``).

A beam that returns nothing within ``range_max`` is flagged ``hit = False`` and reported at
``range_max`` — never faked as an obstacle hit, because a mapper that took it for one would
paint phantom walls at 30 m.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..worlds.world import World

__all__ = ["LidarConfig", "RayCaster", "beam_angles"]

#: From this many circles on, :meth:`RayCaster.cast` pairs each circle only with the beams in
#: the angle it subtends (BARN's 0.15 m cylinders: a few beams each, not all 360).
_CULL_CIRCLES = 16


@dataclass(frozen=True)
class LidarConfig:
    """LiDAR parameters.

    :param range_max: maximum range, m; beams with no return closer than this are "no return".
    :param noise_std: standard deviation σ of the additive N(0, σ²) range noise, m.
    :param beams: number of beams.
    :param fov: field of view, rad, centred on the robot heading. ``2π`` is a full ring.
    """

    range_max: float = 30.0
    noise_std: float = 0.05
    beams: int = 360
    fov: float = 2.0 * np.pi

    def __post_init__(self) -> None:
        if not (self.range_max > 0 and np.isfinite(self.range_max)):
            raise ValueError(f"LidarConfig.range_max must be a positive finite number, got {self.range_max}")
        if not (self.noise_std >= 0 and np.isfinite(self.noise_std)):
            raise ValueError(f"LidarConfig.noise_std must be >= 0, got {self.noise_std}")
        if int(self.beams) != self.beams or self.beams < 1:
            raise ValueError(f"LidarConfig.beams must be a positive integer, got {self.beams}")
        if not (0 < self.fov <= 2.0 * np.pi + 1e-12):
            raise ValueError(f"LidarConfig.fov must be in (0, 2π], got {self.fov}")

    @classmethod
    def paper(cls) -> "LidarConfig":
        """Section V of the paper: 30 m range, σ = 0.05 m (360 beams over 360°: our choice)."""
        return cls(range_max=30.0, noise_std=0.05, beams=360, fov=2.0 * np.pi)


def beam_angles(config: LidarConfig) -> np.ndarray:
    """Beam angles in the robot frame, rad, ascending.

    A full ring (fov = 2π) starts at −π and does not repeat the endpoint; a partial fov spans
    [−fov/2, fov/2] inclusive (one beam points straight ahead when ``beams`` is odd).
    """
    n = int(config.beams)
    if config.fov >= 2.0 * np.pi - 1e-12:
        return np.linspace(-np.pi, np.pi, n, endpoint=False)
    if n == 1:
        return np.zeros(1)
    return np.linspace(-config.fov / 2.0, config.fov / 2.0, n)


class RayCaster:
    """Exact ray casting against one world's obstacles and walls (numpy, vectorized).

    :param world: the world whose geometry is cast against (copied into arrays once).
    """

    def __init__(self, world: World) -> None:
        self.world = world
        # Segments are oriented so the solid side is on the right (obstacles counter-clockwise,
        # the room's walls clockwise). A ray from outside a solid enters it through a face
        # whose outward normal points back at the origin, so the other faces can be skipped;
        # that halves the work. Solids containing the origin keep all their faces.
        a, e, shape = [], [], []
        xmin, ymin, xmax, ymax = world.bounds
        walls = np.array([[xmin, ymin], [xmin, ymax], [xmax, ymax], [xmax, ymin]], dtype=float)  # clockwise
        a.append(walls)
        e.append(np.roll(walls, -1, axis=0) - walls)
        shape.append(np.full(4, -1))
        disks = []
        for ob in world.obstacles:
            round_parts, rings = ob.cast_geometry()
            disks += round_parts
            for v in rings:  # counter-clockwise
                a.append(v)
                e.append(np.roll(v, -1, axis=0) - v)
                shape.append(np.full(len(v), len(shape) - 1))
        self._a = np.concatenate(a)  # (M, 2) segment starts
        self._e = np.concatenate(e)  # (M, 2) segment vectors
        self._shape = np.concatenate(shape)  # (M,) polygon index, −1 for walls
        self._n_polys = len(shape) - 1
        self._c = np.array([c for c, _ in disks], dtype=float).reshape(-1, 2)
        self._r2 = np.array([r**2 for _, r in disks], dtype=float)
        self._r = np.sqrt(self._r2)

    def _faces(self, ox: float, oy: float) -> np.ndarray:
        """Indices of the segments a ray from (ox, oy) can hit first."""
        wx = self._a[:, 0] - ox
        wy = self._a[:, 1] - oy
        ex, ey = self._e[:, 0], self._e[:, 1]
        front = ex * wy - ey * wx > 0.0  # origin on the outward (left) side of the face
        if self._n_polys:
            # even-odd test: is the origin inside each polygon?
            by = wy + ey
            crosses = (wy > 0.0) != (by > 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                x_at = wx + (0.0 - wy) * ex / ey
            right = crosses & (x_at > 0.0) & (self._shape >= 0)
            inside = np.bincount(self._shape[right], minlength=self._n_polys) % 2 == 1
            if inside.any():
                front |= (self._shape >= 0) & inside[np.maximum(self._shape, 0)]
        return np.flatnonzero(front)

    def cast(self, origin: np.ndarray, angles: np.ndarray, range_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first surface along each ray.

        :param origin: ray origin (x, y), world frame.
        :param angles: ray directions, world frame, rad, shape (N,).
        :param range_max: rays with no surface within this distance report ``hit = False``.
        :returns: ``(dist, hit)``: true distances (``range_max`` where no hit), and the hit mask.
        """
        ox, oy = float(origin[0]), float(origin[1])
        dx, dy = np.cos(angles), np.sin(angles)  # (N,)

        # Ray–segment: o + t d = a + s e  ⇒  t = (w × e)/(d × e), s = (w × d)/(d × e), w = a − o.
        # Few, in-place (N, M) operations: at ~36 front faces × 360 beams numpy's per-call cost,
        # not arithmetic, is the price (this was 2/3 of an env step).
        idx = self._faces(ox, oy)
        wx = self._a[idx, 0] - ox
        wy = self._a[idx, 1] - oy
        ex, ey = self._e[idx, 0], self._e[idx, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.multiply.outer(dx, ey)
            t -= np.multiply.outer(dy, ex)
            np.reciprocal(t, out=t)  # 1 / (d × e)
            s = np.multiply.outer(dy, wx)
            s -= np.multiply.outer(dx, wy)
            s *= t
            t *= wx * ey - wy * ex
            # d × e = 0 (parallel) gives s = ±inf, or NaN when the ray runs along the face's
            # line: the tests are written so that both fail them (NaN compares false)
            miss = s >= 0.0
            miss &= s <= 1.0
            miss &= t >= 0.0
            np.logical_not(miss, out=miss)
        t[miss] = np.inf
        best = t.min(axis=1) if t.shape[1] else np.full(angles.shape, np.inf)

        # Ray–circle: |o + t d − c|² = r²  ⇒  t = −b − √(b² − k), b = d·(o − c), k = |o − c|² − r².
        if self._r2.size >= _CULL_CIRCLES:
            np.minimum(best, self._circles_culled(ox, oy, dx, dy, angles), out=best)
        elif self._r2.size:
            qx = ox - self._c[:, 0]
            qy = oy - self._c[:, 1]
            k = qx * qx + qy * qy - self._r2  # (C,)
            b = np.multiply.outer(dx, qx)
            b += np.multiply.outer(dy, qy)  # (N, C)
            disc = b * b
            disc -= k
            with np.errstate(invalid="ignore"):
                tc = np.sqrt(disc)
            tc += b
            np.negative(tc, out=tc)
            # An origin inside a circle sees its surface at distance 0 (it is in collision).
            inside = k <= 0.0
            if inside.any():
                tc[:, inside] = 0.0
            missc = ~(disc >= 0.0)
            missc |= tc < 0.0
            tc[missc] = np.inf
            np.minimum(best, tc.min(axis=1), out=best)

        hit = best <= range_max
        return np.where(hit, best, range_max), hit

    def _circles_culled(self, ox: float, oy: float, dx: np.ndarray, dy: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """The ray–circle distances of :meth:`cast`, computed only for the (beam, circle) pairs
        whose beam lies in the angle the circle subtends from the origin (widened by 1e-9 rad),
        so a clutter of small circles costs a few beams each, not every beam. Every other pair
        misses, and the pairs kept are computed with the dense expression's operations in its
        order: the distances are the same to the bit. A circle the origin is in, on or within
        ~1e-7 of (where arcsin's rounding could exceed the widening) is paired with every beam."""
        n = len(angles)
        qx = ox - self._c[:, 0]
        qy = oy - self._c[:, 1]
        d2 = qx * qx + qy * qy
        k = d2 - self._r2  # (C,), the dense path's k to the bit (the same operations)
        with np.errstate(divide="ignore", invalid="ignore"):
            half = np.arcsin(np.minimum(1.0, self._r / np.sqrt(d2))) + 1e-9
        two_pi = 2.0 * np.pi
        # beams sorted by angle in [0, 2π), the list repeated once shifted by 2π for the wrap
        s = np.mod(angles, two_pi)
        order = np.argsort(s, kind="stable")
        ext = np.concatenate([s[order], s[order] + two_pi])
        lo = np.mod(np.arctan2(-qy, -qx) - half, two_pi)
        i0 = np.searchsorted(ext, lo, side="left")
        i1 = np.searchsorted(ext, lo + 2.0 * half, side="right")
        # arcsin's slope is unbounded at 1: within ~1e-7 of a surface its rounding alone exceeds
        # the widening, so an origin that close (relative, 1e-10 of d²), on or inside a circle
        # (or NaN) pairs with every beam
        every = ~(k > 1e-10 * d2) | (i1 - i0 >= n)
        i0 = np.where(every, 0, i0)
        count = np.where(every, n, np.minimum(i1 - i0, n))
        ci = np.repeat(np.arange(len(k)), count)
        start = np.repeat(np.cumsum(count) - count, count)
        bi = order[(np.arange(len(ci)) - start + np.repeat(i0, count)) % n]
        b = dx[bi] * qx[ci]
        b += dy[bi] * qy[ci]
        disc = b * b
        disc -= k[ci]
        with np.errstate(invalid="ignore"):
            tc = np.sqrt(disc)
        tc += b
        np.negative(tc, out=tc)
        # An origin inside a circle sees its surface at distance 0 (it is in collision).
        inside = k[ci] <= 0.0
        tc[inside] = 0.0
        missc = ~(disc >= 0.0)
        missc |= tc < 0.0
        tc[missc] = np.inf
        out = np.full(n, np.inf)
        np.minimum.at(out, bi, tc)
        return out
