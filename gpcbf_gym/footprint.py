"""The robot's shape: a disk or a convex polygon in the body frame, and what every part that sees
the robot asks of it.

:class:`Footprint` is one setting shared by the envs (the physics body and the true clearance in
``info``), the filters (ℓ(x, y, θ) of the value function), the planner and the drawing. The disk
of radius :data:`~gpcbf_gym.worlds.world.JACKAL_RADIUS` (0.3328 m, the disk circumscribing the
Jackal) is the default everywhere, and the robot of the paper's tables; ``Footprint.jackal()`` is
the real 0.508 × 0.430 m body.

**The filter's bound.** A value grid certifies ℓ at its nodes (x, y, θ_k). For a polygon, ℓ is
built from a clearance lower bound L ≤ sdf at the map's (x, y) nodes (the GP-SDF's, or the exact
SDF's) so that it stays a lower bound of the footprint's clearance:

* **Cover.** The polygon lies inside the union of K disks of radius r centred at body points
  p_j on its long axis (:meth:`Footprint.cover`, :func:`filter_cover`), so at heading θ the
  footprint's clearance is at least min_j sdf(c + R(θ)p_j) − r: K disk clearances, each the
  disk robot's argument again (the interpolation margin of :mod:`gpcbf_gym.filters.margin`
  with radius r).
* **Off-node centres.** c + R(θ_k)p_j lies between map nodes. sdf is 1-Lipschitz, so
  sdf(q) ≥ L(n) − |q − n| for every node n; the bound takes the best of the four corners of
  q's cell (:func:`offset_lower_bound`). One cover serves the whole map at each heading, so
  each heading's ℓ is one function of (x, y), as the interpolation margin's argument needs.
* **Heading interpolation.** h is interpolated linearly between heading nodes Δθ apart. A
  cover turned with the body keeps holding it, its centres move at most ρ·|θ − θ_k| (ρ the
  largest |p_j|), and the linear weights have Σ wᵢ|θ − θᵢ| ≤ Δθ/2, so ℓ at the nodes is
  lowered by ρ·Δθ/2 (:func:`heading_drop`; ρ = 0.21 m for the Jackal's six disks, not its
  0.33 m circumradius).

For a disk ℓ is the map's distance bound less its radius: the map's own ℓ_sdf for the default disk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union

import numpy as np

from .worlds.world import (JACKAL_FOOTPRINT, JACKAL_RADIUS, Circle, World, _counter_clockwise, _PolygonalShape,
                           _polygon_sdf, _self_intersection)

__all__ = ["Footprint", "DiskCover", "FootprintSpec", "PRESETS", "offset_lower_bound", "footprint_constraint",
           "filter_cover", "filter_covers", "heading_drop", "map_floor", "point_speed", "polygon_clearance"]

#: The most disks a polygon's cover uses (each is a pass over the map per heading node).
MAX_COVER_DISKS = 6


@dataclass(frozen=True)
class DiskCover:
    """K disks of one radius whose union holds the footprint (body frame).

    :param centres: (K, 2) disk centres, m. :param radius: their radius, m.
    """

    centres: np.ndarray
    radius: float

    @property
    def reach(self) -> float:
        """ρ = max_j |p_j|: how fast a centre moves per radian of heading, m/rad."""
        return float(np.max(np.linalg.norm(self.centres, axis=1)))


@dataclass(frozen=True, eq=True)
class Footprint:
    """The robot's shape in the body frame (x forward, y left; the origin is the state's (px, py)
    and the centre of rotation).

    Build it with :meth:`disk`, :meth:`jackal`, :meth:`rectangle` or :meth:`polygon`, or from any
    spelling with :meth:`parse` (``"disk"``, ``"jackal"``, a radius, a vertex list).

    :param radius: the disk's radius, m (a disk footprint), else None.
    :param vertices: a convex polygon's vertices, counter-clockwise, m (a polygon footprint),
        else None. The origin lies strictly inside it.
    :param name: a short name for records and labels.
    """

    radius: Optional[float] = None
    vertices: Optional[tuple[tuple[float, float], ...]] = None
    name: str = "disk"

    def __post_init__(self) -> None:
        if (self.radius is None) == (self.vertices is None):
            raise ValueError("a Footprint is either a disk (radius=) or a polygon (vertices=), exactly one")
        if not isinstance(self.name, str):
            raise TypeError(f"Footprint name must be a str, got {self.name!r}")
        if self.radius is not None:
            object.__setattr__(self, "radius", _radius(self.radius))
            return
        v = _vertex_array(self.vertices)
        e = np.roll(v, -1, axis=0) - v
        e_next = np.roll(e, -1, axis=0)
        cross = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
        # every turn left and no edges crossing: a convex CCW ring (a star or a ring walked twice
        # turns left at every vertex too)
        if not (np.all(cross > 0) and _self_intersection(v) is None):
            raise ValueError("Footprint vertices must form a simple convex polygon, counter-clockwise, without "
                             f"repeated or collinear vertices; got {self.vertices!r}")
        if not _polygon_sdf(np.zeros((1, 2)), v)[0] < 0:
            raise ValueError(f"the body origin (the centre of rotation) must lie inside the footprint {self.vertices!r}")
        object.__setattr__(self, "vertices", tuple((float(x), float(y)) for x, y in v))

    # --- construction ------------------------------------------------------------------------
    @classmethod
    def disk(cls, radius: float = JACKAL_RADIUS) -> "Footprint":
        """A disk robot (the default: the disk circumscribing the Jackal)."""
        r = _radius(radius)
        if abs(r - JACKAL_RADIUS) < 5e-5:  # "0.3328" spells the default disk
            return cls(radius=JACKAL_RADIUS, name="disk")
        return cls(radius=r, name=f"disk({r:g})")

    def same_shape(self, other: "Footprint") -> bool:
        """Whether ``other`` is the same body (its name aside)."""
        return self.radius == other.radius and self.vertices == other.vertices

    @property
    def is_default(self) -> bool:
        """Whether this is the default disk (the Jackal's circumscribed one), which records leave out."""
        return self.is_disk and self.radius == JACKAL_RADIUS

    @classmethod
    def rectangle(cls, length: float, width: float, name: Optional[str] = None) -> "Footprint":
        """A ``length`` (along x) × ``width`` rectangle centred on the body origin."""
        a, b = float(length) / 2.0, float(width) / 2.0
        return cls(vertices=((-a, -b), (a, -b), (a, b), (-a, b)), name=name or f"rectangle({length:g}x{width:g})")

    @classmethod
    def jackal(cls) -> "Footprint":
        """The Clearpath Jackal's 0.508 × 0.430 m body."""
        return cls.rectangle(*JACKAL_FOOTPRINT, name="jackal")

    @classmethod
    def polygon(cls, vertices: Sequence[Sequence[float]], name: str = "polygon") -> "Footprint":
        """A convex polygon, vertices in either orientation: ``(n, 2)`` pairs, n ≥ 3 (a closed ring,
        last vertex equal to the first, as ROS writes footprints, is taken too).

        :raises ValueError: not a convex polygon of finite (x, y) pairs around the body origin.
        """
        v = _vertex_array(vertices, allow_ring=True)
        if np.array_equal(v[0], v[-1]):
            v = v[:-1]  # a closed ring (ROS footprints repeat the first vertex)
        v = _counter_clockwise(v)
        return cls(vertices=tuple((float(x), float(y)) for x, y in v), name=name)

    @classmethod
    def parse(cls, value: "FootprintSpec") -> "Footprint":
        """A footprint from any of its spellings: None or ``"disk"`` (the default disk),
        ``"jackal"``, a positive number (a disk radius), a vertex list, a ``Footprint``, or the
        dict of :meth:`to_dict`.

        :raises ValueError: an unknown name or a bad shape. :raises TypeError: another type.
        """
        if value is None:
            return cls.disk()
        if isinstance(value, Footprint):
            return value
        if isinstance(value, str):
            key = value.strip().lower()
            if key in PRESETS:
                return PRESETS[key]()
            try:
                radius = float(key)
            except ValueError:
                raise ValueError(f"unknown footprint {value!r}; use one of {sorted(PRESETS)} or a radius in m (in "
                                 "Python also a vertex list or a Footprint)") from None
            return cls.disk(radius)
        if isinstance(value, bool):
            raise TypeError(f"footprint must be a name, a radius or a vertex list, got {value!r}")
        if isinstance(value, (int, float, np.integer, np.floating)):
            return cls.disk(float(value))
        if isinstance(value, dict):
            if "radius" in value and value["radius"] is not None:
                return cls.disk(value["radius"])
            if "vertices" in value and value["vertices"] is not None:
                return cls.polygon(value["vertices"], name=str(value.get("name", "polygon")))
            raise ValueError(f"a footprint dict has 'radius' or 'vertices', got {sorted(value)}")
        if isinstance(value, (list, tuple, np.ndarray)):
            return cls.polygon(value)
        raise TypeError(f"footprint must be a name, a radius or a vertex list, got {type(value).__name__}")

    def to_dict(self) -> dict:
        """Its fields as plain Python (records, bags); :meth:`parse` reads it back."""
        if self.is_disk:
            return {"name": self.name, "radius": float(self.radius)}
        return {"name": self.name, "vertices": [list(v) for v in self.vertices]}

    # --- geometry ----------------------------------------------------------------------------
    @property
    def is_disk(self) -> bool:
        return self.radius is not None

    @property
    def circumradius(self) -> float:
        """The largest distance from the body origin to the footprint, m."""
        if self.is_disk:
            return float(self.radius)
        return float(np.max(np.linalg.norm(np.asarray(self.vertices), axis=1)))

    @property
    def inradius(self) -> float:
        """The largest disk about the body origin inside the footprint, m."""
        if self.is_disk:
            return float(self.radius)
        return float(-_polygon_sdf(np.zeros((1, 2)), np.asarray(self.vertices))[0])

    def body_vertices(self, n_disk: int = 48) -> np.ndarray:
        """(n, 2) counter-clockwise outline in the body frame (a disk: ``n_disk`` points on it)."""
        if self.is_disk:
            t = np.linspace(0.0, 2.0 * np.pi, n_disk, endpoint=False)
            return float(self.radius) * np.stack([np.cos(t), np.sin(t)], -1)
        return np.asarray(self.vertices, dtype=float)

    def world_vertices(self, state: Sequence[float], n_disk: int = 48) -> np.ndarray:
        """The outline at pose ``state`` = (px, py, θ, ...), world frame."""
        return _to_world(self.body_vertices(n_disk), state)

    def cover(self, dtheta: float = 2.0 * np.pi / 24, dx: float = 0.1, n_disks: Optional[int] = None) -> DiskCover:
        """K disks of one radius r along the polygon's long axis whose union holds it.

        With ``n_disks`` None, K ∈ [1, 6] minimises what the filter loses to the cover at a map
        spacing ``dx`` and a heading spacing ``dtheta``: r (the reach across the long axis),
        ρ·dtheta/2 (the heading term) and dx²/(4r) (the interpolation margin at both axes'
        spacing ``dx``). A disk footprint is its own cover.
        """
        if self.is_disk:
            return DiskCover(np.zeros((1, 2)), float(self.radius))
        v = np.asarray(self.vertices, dtype=float)
        best: Optional[tuple[float, DiskCover]] = None
        ks = range(1, MAX_COVER_DISKS + 1) if n_disks is None else (int(n_disks),)
        for axis in _candidate_axes(v):
            for k in ks:
                cov = _axis_cover(v, axis, k)
                cost = cov.radius + cov.reach * float(dtheta) / 2.0 + dx * dx / (4.0 * cov.radius)
                if best is None or cost < best[0] - 1e-12:
                    best = (cost, cov)
        assert best is not None
        return best[1]

    def planning_radius(self, n_theta: int = 24, dx: float = 0.1) -> float:
        """The half-width the default filter certifies along the heading: the cover's radius plus
        its heading term (:func:`heading_drop`; the disk: its radius), m. A planner that inflates obstacles by it
        keeps the passages the filter can certify open."""
        if self.is_disk:
            return float(self.radius)
        return heading_drop(filter_cover(self, (dx, dx), n_theta), n_theta)

    def clearance(self, world: World, state: Sequence[float]) -> float:
        """The exact signed clearance of the footprint at pose ``state`` in ``world``: the distance
        from the footprint to the nearest obstacle or wall, negative when they overlap.

        For a polygon: to a circle, its centre's signed distance to the polygon less its radius;
        to a polygonal obstacle, the least of the vertex–edge distances both ways (exact for
        disjoint polygons), and a negative value when an edge crosses one of the footprint's;
        to the walls, the least vertex distance (the room is convex).
        """
        if self.is_disk:
            return float(world.clearance(np.asarray(state[:2], dtype=float), float(self.radius)))
        return float(polygon_clearance(world, self.world_vertices(state)))

    def pymunk_shape(self, body: Any) -> Any:
        """The physics shape on ``body`` (a pymunk Circle or Poly)."""
        import pymunk

        if self.is_disk:
            return pymunk.Circle(body, float(self.radius))
        return pymunk.Poly(body, [tuple(map(float, p)) for p in self.vertices])

    def patch(self, state: Sequence[float], **style: Any) -> Any:
        """A matplotlib patch of the footprint at ``state``."""
        import matplotlib.patches as mpatches

        if self.is_disk:
            return mpatches.Circle((float(state[0]), float(state[1])), float(self.radius), **style)
        return mpatches.Polygon(self.world_vertices(state), closed=True, **style)


FootprintSpec = Union[None, str, float, Sequence[Sequence[float]], Footprint, dict]

#: Named footprints (``Footprint.parse`` and the ``footprint=`` settings read them).
PRESETS = {"disk": Footprint.disk, "jackal": Footprint.jackal}


# --- geometry helpers ------------------------------------------------------------------------
def _radius(value: Any) -> float:
    """A disk radius as a float. :raises TypeError: not a real number. :raises ValueError: ≤ 0 or not finite."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"Footprint radius must be a number in m, got {value!r}")
    r = float(value)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"Footprint radius must be a positive finite number of m, got {value!r}")
    return r


def _vertex_array(vertices: Any, allow_ring: bool = False) -> np.ndarray:
    """``vertices`` as an (n, 2) float array, n ≥ 3 (4 for a closed ring).

    :raises TypeError: not a sequence of number pairs. :raises ValueError: another shape, or not finite.
    """
    if vertices is None or isinstance(vertices, (str, bytes, dict)):
        raise TypeError(f"Footprint vertices must be a sequence of (x, y) pairs, got {vertices!r}")
    try:
        rows = [tuple(p) for p in vertices]
    except TypeError:
        raise TypeError(f"Footprint vertices must be a sequence of (x, y) pairs, got {vertices!r}") from None
    if any(len(p) != 2 for p in rows):
        raise ValueError(f"Footprint vertices must be (x, y) pairs, got {vertices!r}")
    if any(isinstance(c, (bool, np.bool_, str, bytes)) or not isinstance(c, (int, float, np.integer, np.floating))
           for p in rows for c in p):
        raise TypeError(f"Footprint vertex coordinates must be numbers in m, got {vertices!r}")
    v = np.array(rows, dtype=float).reshape(-1, 2)
    closed = allow_ring and len(v) > 3 and np.array_equal(v[0], v[-1])
    if len(v) - int(closed) < 3:
        raise ValueError(f"Footprint needs at least 3 vertices, got {vertices!r}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"Footprint vertices must be finite, got {vertices!r}")
    return v


def _to_world(body: np.ndarray, state: Sequence[float]) -> np.ndarray:
    c, s = math.cos(float(state[2])), math.sin(float(state[2]))
    return body @ np.array([[c, s], [-s, c]]) + np.array([float(state[0]), float(state[1])])


def _segments_cross(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> bool:
    """Whether any segment a0[i]–a1[i] properly crosses any b0[j]–b1[j]."""
    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    A0, A1 = a0[:, None], a1[:, None]
    B0, B1 = b0[None], b1[None]
    d1, d2 = orient(A0, A1, B0), orient(A0, A1, B1)
    d3, d4 = orient(B0, B1, A0), orient(B0, B1, A1)
    return bool(np.any((d1 * d2 < 0) & (d3 * d4 < 0)))


def polygon_clearance(world: World, verts: np.ndarray) -> float:
    """The signed clearance of the convex CCW polygon ``verts`` (world frame) in ``world``."""
    verts = np.asarray(verts, dtype=float)
    best = float(np.min(world.wall_distance(verts)))
    circles = [ob for ob in world.obstacles if isinstance(ob, Circle)]
    if circles:
        centres = np.array([ob.center for ob in circles], dtype=float)
        radii = np.array([ob.radius for ob in circles], dtype=float)
        best = min(best, float(np.min(_polygon_sdf(centres, verts) - radii)))
    ring0, ring1 = verts, np.roll(verts, -1, axis=0)
    for ob in world.obstacles:
        if isinstance(ob, Circle):
            continue
        if not isinstance(ob, _PolygonalShape):
            raise TypeError(f"a polygon footprint's clearance to a {type(ob).__name__} is not implemented (circles, "
                            "boxes and polygons are)")
        w = np.asarray(ob.vertices(), dtype=float)
        d = min(float(np.min(ob.signed_distance(verts))), float(np.min(_polygon_sdf(w, verts))))
        if d > 0.0 and _segments_cross(ring0, ring1, w, np.roll(w, -1, axis=0)):
            d = -1e-9  # edges cross with no vertex inside either: overlap of unknown depth
        best = min(best, d)
    return best


def _candidate_axes(v: np.ndarray) -> list[np.ndarray]:
    """Unit directions of the polygon's edges (the long axis of a rectangle is one of them)."""
    dirs = []
    for d in list(np.roll(v, -1, axis=0) - v):
        n = float(np.linalg.norm(d))
        if n > 0:
            u = d / n
            if not any(abs(abs(float(u @ w)) - 1.0) < 1e-9 for w in dirs):
                dirs.append(u)
    return dirs


def _clip(v: np.ndarray, axis: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The convex polygon ``v`` cut to lo ≤ s ≤ hi, s the coordinate along ``axis``."""
    for sign, bound in ((1.0, lo), (-1.0, -hi)):
        out = []
        s = sign * (v @ axis) - bound
        for i in range(len(v)):
            j = (i + 1) % len(v)
            if s[i] >= 0:
                out.append(v[i])
            if (s[i] >= 0) != (s[j] >= 0):
                t = s[i] / (s[i] - s[j])
                out.append(v[i] + t * (v[j] - v[i]))
        v = np.asarray(out) if out else np.zeros((0, 2))
    return v


def _axis_cover(v: np.ndarray, axis: np.ndarray, k: int) -> DiskCover:
    """K disks centred on the line through the origin along ``axis``, one per equal slice of the
    polygon's extent along it; the radius reaches every slice's farthest vertex."""
    normal = np.array([-axis[1], axis[0]])
    s = v @ axis
    lo, hi = float(s.min()), float(s.max())
    # the line along the axis midway across the polygon's extent (the origin's, for a centred body)
    off = 0.5 * (float((v @ normal).min()) + float((v @ normal).max()))
    edges = np.linspace(lo, hi, k + 1)
    centres, radius = [], 0.0
    for i in range(k):
        c = 0.5 * (edges[i] + edges[i + 1]) * axis + off * normal
        piece = _clip(v, axis, edges[i], edges[i + 1])
        if len(piece):
            radius = max(radius, float(np.max(np.linalg.norm(piece - c, axis=1))))
        centres.append(c)
    return DiskCover(np.asarray(centres), radius * (1.0 + 1e-9) + 1e-12)


# --- the filter's bound ----------------------------------------------------------------------
def _padded(bound: np.ndarray, spacing: Sequence[float], pad: int) -> np.ndarray:
    """``bound`` grown by ``pad`` nodes each side with edge values less the distance to the edge
    node: a lower bound there too (sdf is 1-Lipschitz)."""
    dx, dy = float(spacing[0]), float(spacing[1])
    nx, ny = bound.shape
    ix = np.arange(-pad, nx + pad)
    iy = np.arange(-pad, ny + pad)
    ddx = dx * np.maximum(np.maximum(-ix, ix - (nx - 1)), 0)
    ddy = dy * np.maximum(np.maximum(-iy, iy - (ny - 1)), 0)
    dist = np.sqrt(ddx[:, None] ** 2 + ddy[None, :] ** 2)
    return (np.pad(bound, pad, mode="edge") - dist).astype(bound.dtype)


def _offset_bound(big: np.ndarray, pad: int, shape: tuple[int, int], spacing: Sequence[float],
                  offset: Sequence[float]) -> np.ndarray:
    """A lower bound of sdf(c + offset) at every node c from the padded bound ``big``: the best
    over the four corners n of the cell holding c + offset of bound(n) − |c + offset − n|. The
    corners are the same shift for every node, so each is a slice."""
    nx, ny = shape
    dx, dy = float(spacing[0]), float(spacing[1])
    ox, oy = float(offset[0]), float(offset[1])
    fi, fj = math.floor(ox / dx + 1e-9), math.floor(oy / dy + 1e-9)
    rx, ry = ox - fi * dx, oy - fj * dy
    out = None
    for a in (0, 1):
        for b in (0, 1):
            d = big.dtype.type(math.hypot(rx - a * dx, ry - b * dy))
            i0, j0 = pad + fi + a, pad + fj + b
            cand = big[i0:i0 + nx, j0:j0 + ny] - d
            out = cand if out is None else np.maximum(out, cand)
    return out


def offset_lower_bound(bound: np.ndarray, spacing: Sequence[float], offset: Sequence[float]) -> np.ndarray:
    """A lower bound of sdf(c + offset) at every node c of a 2-D grid, from ``bound`` ≤ sdf at
    the nodes (sdf 1-Lipschitz): max over the four corners n of the cell holding c + offset of
    bound(n) − |c + offset − n|; beyond the grid, the edge's bound less the distance to it.

    :param bound: (nx, ny) lower bound of the signed distance at the grid nodes.
    :param spacing: (dx, dy), m. :param offset: (ox, oy), m.
    """
    bound = np.asarray(bound)
    pad = int(math.ceil(max(abs(float(o)) for o in offset) / min(map(float, spacing)))) + 2
    return _offset_bound(_padded(bound, spacing, pad), pad, bound.shape, spacing, offset)


def footprint_constraint(bound: np.ndarray, spacing: Sequence[float], covers: Sequence[DiskCover],
                         drop: float) -> np.ndarray:
    """ℓ(x, y, θ_k) ≤ the footprint's clearance at each node: at heading k, the least over the
    disks of ``covers[k]`` of :func:`offset_lower_bound` at the disk's centre (a world-frame
    offset), less ``drop`` (:func:`heading_drop`: the radius and the heading term), shape
    (nx, ny, len(covers)).

    :param bound: (nx, ny) lower bound of the signed distance at the map nodes.
    :param spacing: the map's (dx, dy). :param covers: one :class:`DiskCover` per heading node.
    """
    bound = np.asarray(bound)
    reach = max((c.reach for c in covers), default=0.0)
    pad = int(math.ceil(reach / min(map(float, spacing)))) + 2
    big = _padded(bound, spacing, pad)
    out = np.empty(bound.shape + (len(covers),), dtype=bound.dtype)
    for k, cov in enumerate(covers):
        layer = None
        for off in cov.centres:
            lb = _offset_bound(big, pad, bound.shape, spacing, off)
            layer = lb if layer is None else np.minimum(layer, lb)
        out[..., k] = layer - bound.dtype.type(drop)
    return out


def filter_cover(footprint: Footprint, spacing: Sequence[float], n_theta: int) -> DiskCover:
    """The body-frame cover a filter uses for ``footprint`` on a map of ``spacing`` with
    ``n_theta`` heading nodes (:meth:`Footprint.cover`, chosen for that spacing and Δθ; a disk:
    itself)."""
    if footprint.is_disk:
        return DiskCover(np.zeros((1, 2)), float(footprint.radius))
    return footprint.cover(dtheta=2.0 * np.pi / int(n_theta), dx=float(max(spacing)))


def filter_covers(footprint: Footprint, spacing: Sequence[float], n_theta: int) -> tuple[DiskCover, ...]:
    """:func:`filter_cover` turned to each heading node θ_k = −π + 2πk/n_θ (world frame). One cover
    turned with the body keeps each heading's ℓ one function of (x, y), which the interpolation
    margin's argument needs."""
    body = filter_cover(footprint, spacing, n_theta)
    out = []
    for th in -np.pi + 2.0 * np.pi * np.arange(int(n_theta)) / int(n_theta):
        c, s_ = math.cos(th), math.sin(th)
        out.append(DiskCover(body.centres @ np.array([[c, s_], [-s_, c]]), body.radius))
    return tuple(out)


def map_floor(footprint: Footprint, spacing: Sequence[float], n_theta: int, map_radius: float) -> float:
    """The lowest map ℓ_sdf (the distance bound less ``map_radius``) that can take part in a
    certified ℓ of ``footprint``, m (≤ 0): its cover disks' radius less the map's, 0 for the
    map's own disk or a larger one. The mapper's monotone rule must reach down to it."""
    return min(0.0, filter_cover(footprint, spacing, n_theta).radius - float(map_radius))


def heading_drop(cover: DiskCover, n_theta: int) -> float:
    """What ℓ loses to the cover: its radius r plus ρ·Δθ/2 for the linear interpolation between
    heading nodes (ρ its reach), m."""
    return float(cover.radius + cover.reach * (2.0 * np.pi / int(n_theta)) / 2.0)


def point_speed(footprint: Footprint, spacing: Sequence[float], n_theta: int, max_speed: float,
                max_turn_rate: float) -> float:
    """The largest speed of a cover disk's centre: v_max + ω_max·ρ (the disk's centre moves with
    the robot only), m/s; what the margin's motion-between-samples term takes."""
    return float(max_speed) + float(max_turn_rate) * filter_cover(footprint, spacing, n_theta).reach
