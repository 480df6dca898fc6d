"""The ``World``: a bounded 2-D room with walls, obstacles, a start pose and a goal sequence.

It is pure data plus an exact, vectorized signed distance (eq. (10) of the paper) used as
ground truth by the simulator, the Oracle baseline and the tests. Nothing here imports pymunk,
matplotlib or Gymnasium at import time.

Each obstacle shape (:class:`Circle`, :class:`Box`, :class:`Polygon`, subclasses of
:class:`Shape`) answers for itself what the simulator, the ray caster, the drawing, the world
files and the generator need of it, so no caller dispatches on the shape's type.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, Sequence, Union

import numpy as np

__all__ = [
    "Shape",
    "Circle",
    "Box",
    "Polygon",
    "Obstacle",
    "World",
    "JACKAL_FOOTPRINT",
    "JACKAL_RADIUS",
]

#: Jackal footprint (length, width) in metres.
JACKAL_FOOTPRINT: tuple[float, float] = (0.508, 0.430)
#: Radius of the disk circumscribing the footprint: the robot body in simulation and the
#: inflation the filter uses, so "clearance ≥ 0" for the disk implies it for the real box.
JACKAL_RADIUS: float = float(np.hypot(*JACKAL_FOOTPRINT) / 2.0)


def _finite_pair(value, what: str) -> None:
    if len(value) != 2 or not all(np.isfinite(float(c)) for c in value):
        raise ValueError(f"{what} must be two finite numbers, got {value!r}")


def _counter_clockwise(v: np.ndarray) -> np.ndarray:
    area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    return v if area > 0 else v[::-1].copy()


def _ring_samples(v: np.ndarray, step: float) -> np.ndarray:
    """Points along the closed ring ``v`` at most ``step`` apart, the vertices included."""
    e = np.roll(v, -1, axis=0) - v
    out = []
    for a, d in zip(v, e):
        n = max(1, int(np.ceil(np.linalg.norm(d) / step)))
        out.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * d)
    return np.concatenate(out)


class Shape(abc.ABC):
    """An obstacle shape: what every part that reads a world asks of an obstacle.

    A new shape subclasses it (as a frozen dataclass) and implements the abstract methods; the
    world, the simulator, the ray caster, the drawing, the world files and the generator then
    take it. Its world-file ``type`` must also be known to ``world_from_dict`` to be read back.
    """

    @abc.abstractmethod
    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance from points ``p`` (..., 2) to the shape, m (negative inside)."""

    @abc.abstractmethod
    def vertices(self) -> np.ndarray:
        """The outline as (n, 2) points (a polygon's own; a circle's, sampled)."""

    @abc.abstractmethod
    def bounding_box(self) -> np.ndarray:
        """``[[xmin, ymin], [xmax, ymax]]``: the axis-aligned box holding the shape."""

    @abc.abstractmethod
    def boundary_points(self, step: float) -> np.ndarray:
        """Points on the boundary at most about ``step`` m apart, (n, 2)."""

    @abc.abstractmethod
    def disk_bounds(self) -> tuple[np.ndarray, float, float]:
        """``(centre, inner radius, outer radius)``: the shape holds the inner disk and lies in the outer one."""

    @abc.abstractmethod
    def cast_geometry(self) -> tuple[list[tuple[np.ndarray, float]], list[np.ndarray]]:
        """The exact primitives a ray caster intersects: ``(disks, rings)``, disks as
        ``(centre, radius)``, rings as counter-clockwise (n, 2) vertex arrays."""

    @abc.abstractmethod
    def pymunk_shapes(self, body: Any) -> list:
        """The shape as pymunk shapes on the static ``body`` (imports pymunk)."""

    @abc.abstractmethod
    def patch(self, **style: Any) -> Any:
        """The shape as a matplotlib patch drawn with ``style`` (imports matplotlib)."""

    @abc.abstractmethod
    def to_dict(self) -> dict:
        """The shape as a world-file entry (``type`` and its fields; ``world_from_dict`` reads it back)."""

    @abc.abstractmethod
    def with_python_floats(self) -> "Shape":
        """The same shape with Python floats (numpy scalars do not go into a YAML world file)."""


@dataclass(frozen=True)
class Circle(Shape):
    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        _finite_pair(self.center, "Circle.center")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"Circle.radius must be a positive finite number, got {self.radius!r}")

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(self.center), axis=-1) - self.radius

    def vertices(self, n: int = 48) -> np.ndarray:
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        return np.asarray(self.center) + self.radius * np.stack([np.cos(t), np.sin(t)], -1)

    def bounding_box(self) -> np.ndarray:
        return np.asarray(self.center) + self.radius * np.array([[-1.0, -1.0], [1.0, 1.0]])

    def boundary_points(self, step: float) -> np.ndarray:
        return self.vertices(max(16, int(np.ceil(2 * np.pi * self.radius / step))))

    def disk_bounds(self) -> tuple[np.ndarray, float, float]:
        return np.asarray(self.center, float), self.radius, self.radius

    def cast_geometry(self) -> tuple[list[tuple[np.ndarray, float]], list[np.ndarray]]:
        return [(np.asarray(self.center, float), self.radius)], []

    def pymunk_shapes(self, body: Any) -> list:
        import pymunk

        return [pymunk.Circle(body, self.radius, offset=tuple(map(float, self.center)))]

    def patch(self, **style: Any) -> Any:
        import matplotlib.patches as mpatches

        return mpatches.Circle(self.center, self.radius, **style)

    def to_dict(self) -> dict:
        return {"type": "circle", "center": list(self.center), "radius": self.radius}

    def with_python_floats(self) -> "Circle":
        return Circle((float(self.center[0]), float(self.center[1])), float(self.radius))


class _PolygonalShape(Shape):
    """What a shape with a vertex ring shares: the box, the boundary samples, the ray-cast ring
    and the drawing."""

    def bounding_box(self) -> np.ndarray:
        v = self.vertices()
        return np.stack([v.min(axis=0), v.max(axis=0)])

    def boundary_points(self, step: float) -> np.ndarray:
        return _ring_samples(self.vertices(), step)

    def cast_geometry(self) -> tuple[list[tuple[np.ndarray, float]], list[np.ndarray]]:
        return [], [_counter_clockwise(self.vertices())]

    def patch(self, **style: Any) -> Any:
        import matplotlib.patches as mpatches

        return mpatches.Polygon(self.vertices(), closed=True, **style)


@dataclass(frozen=True)
class Polygon(_PolygonalShape):
    """A simple polygon (vertices in order, either orientation). Need not be convex for SDF."""

    points: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        v = np.asarray(self.points, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or not np.all(np.isfinite(v)):
            raise ValueError(f"Polygon.points must be finite (x, y) points, got {self.points!r}")
        # a ring written closed (first vertex repeated last) or with repeated vertices: drop them
        keep = np.ones(len(v), bool)
        keep[1:] = np.any(v[1:] != v[:-1], axis=1)
        v2 = v[keep]
        if len(v2) > 1 and np.array_equal(v2[-1], v2[0]):
            v2 = v2[:-1]
        if len(v2) != len(v):
            v = v2
            object.__setattr__(self, "points", tuple((float(x), float(y)) for x, y in v))
        if len(v) < 3:
            raise ValueError(f"Polygon.points must be at least 3 distinct (x, y) points, got {self.points!r}")
        w = np.roll(v, -1, axis=0)
        if abs(0.5 * np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1])) < 1e-12:
            raise ValueError("Polygon.points has zero area")
        crossing = _self_intersection(v)
        if crossing is not None:
            raise ValueError(f"Polygon.points is not a simple polygon: edges {crossing[0]} and {crossing[1]} cross "
                             "(the simulator and the signed distance would disagree about its inside)")

    def vertices(self) -> np.ndarray:
        return np.asarray(self.points, dtype=float)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        return _polygon_sdf(p, self.vertices())

    def disk_bounds(self) -> tuple[np.ndarray, float, float]:
        v = self.vertices()
        c = v.mean(axis=0)
        return c, max(0.0, -float(self.signed_distance(c))), float(np.linalg.norm(v - c, axis=1).max())

    def pymunk_shapes(self, body: Any) -> list:
        import pymunk

        # pymunk takes convex pieces only
        v = _counter_clockwise(self.vertices())
        ring = [tuple(p) for p in v.tolist()] + [tuple(v[0].tolist())]
        return [pymunk.Poly(body, [tuple(p) for p in piece]) for piece in pymunk.autogeometry.convex_decomposition(ring, 0.0)]

    def to_dict(self) -> dict:
        return {"type": "polygon", "points": [list(p) for p in self.points]}

    def with_python_floats(self) -> "Polygon":
        return Polygon(tuple((float(x), float(y)) for x, y in self.points))


@dataclass(frozen=True)
class Box(_PolygonalShape):
    center: tuple[float, float]
    size: tuple[float, float]
    angle: float = 0.0

    def __post_init__(self) -> None:
        _finite_pair(self.center, "Box.center")
        if len(self.size) != 2 or not all(np.isfinite(float(c)) and float(c) > 0 for c in self.size):
            raise ValueError(f"Box.size must be two positive finite numbers, got {self.size!r}")
        if not np.isfinite(self.angle):
            raise ValueError(f"Box.angle must be finite, got {self.angle!r}")

    def vertices(self) -> np.ndarray:
        w, h = self.size[0] / 2.0, self.size[1] / 2.0
        local = np.array([[-w, -h], [w, -h], [w, h], [-w, h]])
        c, s = np.cos(self.angle), np.sin(self.angle)
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.asarray(self.center)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        d = p - np.asarray(self.center)
        local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
        q = np.abs(local) - np.asarray(self.size) / 2.0
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def disk_bounds(self) -> tuple[np.ndarray, float, float]:
        return np.asarray(self.center, float), min(self.size) / 2.0, float(np.hypot(*self.size)) / 2.0

    def pymunk_shapes(self, body: Any) -> list:
        import pymunk

        return [pymunk.Poly(body, [tuple(v) for v in self.vertices().tolist()])]

    def to_dict(self) -> dict:
        return {"type": "box", "center": list(self.center), "size": list(self.size), "angle": self.angle}

    def with_python_floats(self) -> "Box":
        return Box((float(self.center[0]), float(self.center[1])), (float(self.size[0]), float(self.size[1])),
                   float(self.angle))


Obstacle = Union[Circle, Box, Polygon]


def _self_intersection(v: np.ndarray):
    """The first pair of non-adjacent edges of the closed polyline ``v`` that touch or cross, else None."""
    n = len(v)

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on_segment(a, b, c):  # c collinear with ab: within its box
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or (i + 1) % n == j:
                continue  # adjacent edges share a vertex
            c, d = v[j], v[(j + 1) % n]
            o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
            if ((o1 > 0) != (o2 > 0) and o1 != 0 and o2 != 0) and ((o3 > 0) != (o4 > 0) and o3 != 0 and o4 != 0):
                return i, j
            if (o1 == 0 and on_segment(a, b, c)) or (o2 == 0 and on_segment(a, b, d)) or \
                    (o3 == 0 and on_segment(c, d, a)) or (o4 == 0 and on_segment(c, d, b)):
                return i, j
    return None


def _polygon_sdf(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exact signed distance to a simple polygon: negative inside (even-odd rule)."""
    p = np.asarray(p, dtype=float)
    shape = p.shape[:-1]
    p = p.reshape(-1, 2)
    a = v
    b = np.roll(v, -1, axis=0)
    e = b - a  # (M, 2)
    w = p[:, None, :] - a[None, :, :]  # (N, M, 2)
    t = np.clip(np.sum(w * e, -1) / np.maximum(np.sum(e * e, -1), 1e-300), 0.0, 1.0)
    dist = np.linalg.norm(w - t[..., None] * e, axis=-1).min(axis=1)
    # even-odd crossing test
    ay, by = a[None, :, 1], b[None, :, 1]
    py = p[:, None, 1]
    cond = (ay > py) != (by > py)
    xint = a[None, :, 0] + (py - ay) * (b[None, :, 0] - a[None, :, 0]) / np.where(by - ay == 0, 1e-300, by - ay)
    inside = np.sum(cond & (p[:, None, 0] < xint), axis=1) % 2 == 1
    return np.where(inside, -dist, dist).reshape(shape)


@dataclass(frozen=True)
class World:
    """A navigation world.

    :param name: short identifier.
    :param bounds: ``(xmin, ymin, xmax, ymax)`` in metres; walls stand on this boundary.
    :param start: start pose ``(x, y, θ)``.
    :param goals: the goal sequence, ``((x, y), ...)``.
    :param obstacles: circles, boxes and polygons inside the bounds.
    :param goal_radius: a goal counts as reached within this distance of the robot centre.
    """

    name: str
    bounds: tuple[float, float, float, float]
    start: tuple[float, float, float]
    goals: tuple[tuple[float, float], ...]
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    goal_radius: float = 0.3

    def __post_init__(self) -> None:
        """Checks what the file loader checks, so a World built in code cannot carry NaN, a
        start/goal outside the room or a start inside an obstacle either (a goal inside one is
        rejected by the file loader; code may build such worlds as pure geometry)."""
        if len(self.bounds) != 4 or not all(np.isfinite(float(b)) for b in self.bounds):
            raise ValueError(f"world {self.name!r}: bounds must be 4 finite numbers, got {self.bounds!r}")
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"world {self.name!r}: bounds must satisfy xmax > xmin and ymax > ymin, got {self.bounds}")
        if len(self.start) != 3 or not all(np.isfinite(float(c)) for c in self.start):
            raise ValueError(f"world {self.name!r}: start must be three finite numbers (x, y, theta), got {self.start}")
        if len(self.goals) == 0:
            raise ValueError(f"world {self.name!r}: at least one goal is required")
        if not (np.isfinite(self.goal_radius) and self.goal_radius > 0):
            raise ValueError(f"world {self.name!r}: goal_radius must be a positive finite number, got {self.goal_radius!r}")
        for ob in self.obstacles:
            if not isinstance(ob, Shape):
                raise TypeError(f"world {self.name!r}: obstacles must be Circle, Box or Polygon (a Shape), got {type(ob).__name__}")
        for what, p in [("start", tuple(self.start[:2]))] + [(f"goals[{i}]", tuple(g)) for i, g in enumerate(self.goals)]:
            _finite_pair(p, f"world {self.name!r}: {what}")
            if not (xmin < p[0] < xmax and ymin < p[1] < ymax):
                raise ValueError(f"world {self.name!r}: {what} = {list(p)} lies outside the bounds {list(self.bounds)}")
        if self.obstacles and float(self.signed_distance(np.asarray(self.start[:2], float), include_walls=False)) <= 0.0:
            raise ValueError(f"world {self.name!r}: start = {list(self.start[:2])} lies inside an obstacle")

    @property
    def size(self) -> tuple[float, float]:
        xmin, ymin, xmax, ymax = self.bounds
        return xmax - xmin, ymax - ymin

    def wall_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance to the boundary walls: positive inside the room."""
        p = np.asarray(p, dtype=float)
        xmin, ymin, xmax, ymax = self.bounds
        return np.minimum.reduce([p[..., 0] - xmin, xmax - p[..., 0], p[..., 1] - ymin, ymax - p[..., 1]])

    def signed_distance(self, p: np.ndarray, include_walls: bool = True) -> np.ndarray:
        """Exact signed distance from points to the nearest obstacle surface (eq. (10)).

        Positive in free space, negative inside obstacles (and outside the walls).
        """
        p = np.asarray(p, dtype=float)
        d = self.wall_distance(p) if include_walls else np.full(p.shape[:-1], np.inf)
        for ob in self.obstacles:
            d = np.minimum(d, ob.signed_distance(p))
        return d

    def clearance(self, p: np.ndarray, radius: float = JACKAL_RADIUS) -> np.ndarray:
        """Clearance of a disk robot of ``radius`` centred at ``p``."""
        return self.signed_distance(p) - radius

    def with_goals(self, goals: Sequence[Sequence[float]]) -> "World":
        from dataclasses import replace

        return replace(self, goals=tuple(tuple(map(float, g)) for g in goals))
