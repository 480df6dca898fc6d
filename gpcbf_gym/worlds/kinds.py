"""World kinds: what a generated world is made of (``WorldGenConfig``, the ``WorldKind`` entry, the
registry ``WORLD_KINDS``) and the built-in kinds registered in it: ``forest``, ``rooms``, ``maze``
and ``warehouse``. ``generator.generate_world`` reads the registry; a new kind is one
``register_world_kind`` call.

Each built-in layout keeps every gap at least ``min_passage`` wide, so the free space inflated by
the robot is connected by construction: the forest's obstacles and the warehouse's shelves and
pillars are pairwise (and from the walls) ``min_passage`` apart; rooms open the doors of a
random spanning tree of the rooms, and the maze's corridors form one (a perfect maze), each door
and corridor at least ``min_passage`` wide. ``generator.generate_world`` checks it anyway.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping, Optional

import numpy as np

from .._checks import check_integer, check_number
from .world import JACKAL_RADIUS, Box, Circle, Obstacle, Polygon

__all__ = ["WorldGenConfig", "WorldKind", "Layout", "WORLD_KINDS", "WorldGenerationError", "register_world_kind",
           "kind_entry", "forest", "rooms", "maze", "warehouse"]


class WorldGenerationError(ValueError):
    """No feasible world within ``max_tries`` layouts (the setting is too tight to be sampled)."""


@dataclass(frozen=True)
class WorldGenConfig:
    """What a generated world looks like. ``world_config(kind, difficulty)`` fills it in per kind.

    :param size: ``(W, H)``, m; the world's bounds are ``(0, 0, W, H)``.
    :param density: clutter in [0, 1]; what it scales is the kind's (see ``WORLD_KINDS[k].description``).
    :param min_passage: narrowest gap the layout leaves (door, corridor, aisle, between trees), m.
    :param n_goals: number of goals.
    :param margin: clearance beyond ``JACKAL_RADIUS`` a cell needs to count as passable, m.
    :param start_clearance: clearance of the start, m (room for the filter to certify it at reset).
    :param goal_clearance: clearance of every goal, m.
    :param goal_spacing: a goal is at least this far from the previous goal (or the start), m,
        and half of it from every other goal.
    :param goal_radius: the world's goal radius, m.
    :param resolution: cell size of the feasibility grid, m.
    :param max_tries: layouts drawn before ``WorldGenerationError``.
    """

    size: tuple[float, float] = (14.0, 14.0)
    density: float = 0.5
    min_passage: float = 1.8
    n_goals: int = 4
    margin: float = 0.15
    start_clearance: float = 0.5
    goal_clearance: float = 0.2
    goal_spacing: float = 3.0
    goal_radius: float = 0.3
    resolution: float = 0.05
    max_tries: int = 20

    def __post_init__(self) -> None:
        if len(self.size) != 2:
            raise ValueError(f"size must be (W, H), got {self.size!r}")
        object.__setattr__(self, "size", tuple(check_number("size", s, positive=True) for s in self.size))
        for name in ("margin", "start_clearance", "goal_clearance", "goal_spacing"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))
        for name in ("min_passage", "goal_radius", "resolution"):
            object.__setattr__(self, name, check_number(name, getattr(self, name), positive=True))
        density = check_number("density", self.density)
        if density > 1.0:
            raise ValueError(f"density must be in [0, 1], got {self.density!r}")
        object.__setattr__(self, "density", density)
        object.__setattr__(self, "n_goals", check_integer("n_goals", self.n_goals, 1))
        object.__setattr__(self, "max_tries", check_integer("max_tries", self.max_tries, 1))
        if self.resolution > 0.2:
            raise ValueError(f"resolution must be at most 0.2 m (the grid must resolve a passage), got {self.resolution}")
        floor = 2.0 * (JACKAL_RADIUS + self.margin + self.resolution)
        if self.min_passage < floor:
            raise ValueError(
                f"min_passage {self.min_passage} m is too narrow: the robot needs its diameter "
                f"{2 * JACKAL_RADIUS:.3f} m + 2 × margin {self.margin} m + 2 grid cells of {self.resolution} m = {floor:.3f} m")
        if self.start_clearance < self.margin:
            raise ValueError(f"start_clearance {self.start_clearance} m must be at least margin {self.margin} m")
        w, h = self.size
        if 2.0 * (JACKAL_RADIUS + self.start_clearance) > min(w, h) / 2.0:
            raise ValueError(f"start_clearance {self.start_clearance} m does not fit a {w} × {h} m world")
        if self.n_goals * np.pi * (self.goal_spacing / 2.0) ** 2 > 0.5 * w * h:
            raise ValueError(f"{self.n_goals} goals {self.goal_spacing} m apart do not fit a {w} × {h} m world; "
                             "lower n_goals or goal_spacing")


#: A kind's layout: the obstacles in ``(0, 0, W, H)`` and, if it reserves one, the start (x, y).
Layout = tuple[tuple[Obstacle, ...], Optional[tuple[float, float]]]


@dataclass(frozen=True)
class WorldKind:
    """One registered kind of world.

    :param name: the ``kind`` argument that selects it.
    :param build: ``build(config, rng) -> (obstacles, start_xy | None)``, gaps ≥ ``config.min_passage``.
    :param size_range: allowed side lengths ``(lo, hi)``, m.
    :param difficulty: ``difficulty(d) -> dict`` of ``WorldGenConfig`` fields for d ∈ [0, 1].
    :param validate: raises ``ValueError`` for a config this kind cannot lay out.
    :param description: one paragraph, including what ``density`` scales.
    """

    name: str
    build: Callable[[WorldGenConfig, np.random.Generator], Layout]
    size_range: tuple[float, float]
    difficulty: Callable[[float], dict]
    validate: Callable[[WorldGenConfig], None]
    description: str


_KINDS: dict[str, WorldKind] = {}
#: The registered kinds by name (read-only; add one with ``register_world_kind``).
WORLD_KINDS: Mapping[str, WorldKind] = MappingProxyType(_KINDS)


def register_world_kind(kind: WorldKind) -> None:
    """Add (or replace) a kind; ``generate_world(kind.name, ...)`` and RandomNav-v0 then find it."""
    if not isinstance(kind, WorldKind):
        raise TypeError(f"register_world_kind takes a WorldKind, got {type(kind).__name__}")
    _KINDS[kind.name] = kind


def kind_entry(name: str) -> WorldKind:
    """The registered kind ``name``; ``ValueError`` naming the registered kinds otherwise."""
    try:
        return _KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown world kind {name!r}; registered kinds: {', '.join(sorted(_KINDS))}") from None


# --- the built-in kinds -------------------------------------------------------------------------
_SAMPLE_STEP = 0.05  # spacing of the boundary points that measure gaps between shapes, m
_WALL = 0.15  # interior wall thickness (rooms), m
_MAZE_WALL = 0.2  # maze wall thickness, m
_JITTER = 0.1  # rooms: interior walls move by up to this share of a room side


def _lerp(a: float, b: float, t: float) -> float:
    return a + (b - a) * t


def _start_keepout(cfg: WorldGenConfig) -> float:
    """Distance obstacles keep from a reserved start: its clearance plus room to turn."""
    return JACKAL_RADIUS + cfg.start_clearance + 0.3


class _Separated:
    """Obstacles kept at least ``gap`` apart from each other and from the walls.

    Disk bounds settle most candidates: two shapes whose inner disks are closer than ``gap`` are
    too close, two whose outer disks are ``gap`` apart are fine; only the rest compare boundary
    points (``_SAMPLE_STEP`` apart) with the exact signed distance.
    """

    def __init__(self, size: tuple[float, float], gap: float, keep_clear: list[tuple[np.ndarray, float]]):
        self.size, self.gap, self.keep_clear = size, gap, keep_clear
        self.obstacles: list[Obstacle] = []
        self._samples: list[np.ndarray] = []
        self._disks: list[tuple[np.ndarray, float, float]] = []
        self._centers, self._inner = np.zeros((0, 2)), np.zeros(0)

    def free(self, c: np.ndarray) -> bool:
        """Whether a shape containing point ``c`` could still be added (a cheap necessary test)."""
        g = self.gap
        if not (g < c[0] < self.size[0] - g and g < c[1] < self.size[1] - g):
            return False
        if any(np.hypot(*(c - p)) < r for p, r in self.keep_clear):
            return False
        if not self._disks:
            return True
        if len(self._centers) != len(self._disks):
            self._centers = np.array([d[0] for d in self._disks])
            self._inner = np.array([d[1] for d in self._disks])
        return bool(np.all(np.hypot(*(self._centers - c).T) >= self._inner + g))

    def add(self, ob: Obstacle) -> None:
        """Add ``ob`` unchecked (the caller spaced it)."""
        self.obstacles.append(ob)
        self._samples.append(ob.boundary_points(_SAMPLE_STEP))
        self._disks.append(ob.disk_bounds())

    def try_add(self, ob: Obstacle, region: tuple[float, float, float, float] | None = None) -> bool:
        """Add ``ob`` if it keeps ``gap`` from the walls (or inside ``region``), every obstacle and the
        keep-clear disks."""
        x0, y0, x1, y1 = region or (0.0, 0.0, *self.size)
        g = self.gap
        c, r_in, r_out = ob.disk_bounds()
        if c[0] - r_in < x0 + g or c[0] + r_in > x1 - g or c[1] - r_in < y0 + g or c[1] + r_in > y1 - g:
            return False
        near = []
        for k, (ck, rk_in, rk_out) in enumerate(self._disks):
            d = float(np.hypot(*(c - ck)))
            if d - r_in - rk_in < g:
                return False
            if d - r_out - rk_out < g:
                near.append(k)
        b = ob.boundary_points(_SAMPLE_STEP)
        if b[:, 0].min() < x0 + g or b[:, 0].max() > x1 - g or b[:, 1].min() < y0 + g or b[:, 1].max() > y1 - g:
            return False
        for p, r in self.keep_clear:
            if ob.signed_distance(p) < r:
                return False
        for k in near:
            if ob.signed_distance(self._samples[k]).min() < g or self.obstacles[k].signed_distance(b).min() < g:
                return False
        self.obstacles.append(ob)
        self._samples.append(b)
        self._disks.append((c, r_in, r_out))
        return True


def _convex_polygon(rng: np.random.Generator, center: np.ndarray, rho: float) -> Polygon:
    from scipy.spatial import ConvexHull  # here: scipy.spatial is slow to import for `import gpcbf_gym`

    t = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(5, 9)))
    r = rho * rng.uniform(0.6, 1.0, len(t))
    pts = center + np.stack([r * np.cos(t), r * np.sin(t)], -1)
    hull = pts[ConvexHull(pts).vertices]
    return Polygon(tuple((float(x), float(y)) for x, y in np.round(hull, 4)))


# --- forest ----------------------------------------------------------------------------------
_TREE_SIZE = (0.25, 1.0)  # obstacle "radius" range, m


def _forest_cover_max(gap: float) -> float:
    """Obstacle area share a random sequential packing reaches with obstacles ``gap`` apart."""
    rho = float(np.mean(_TREE_SIZE))
    return 0.5 * (rho / (rho + gap / 2.0)) ** 2


def forest(cfg: WorldGenConfig, rng: np.random.Generator) -> Layout:
    """Random circles, boxes and convex polygons, pairwise ``min_passage`` apart."""
    w, h = cfg.size
    keep = _start_keepout(cfg)
    start = np.array([rng.uniform(keep, w - keep), rng.uniform(keep, h - keep)])
    field = _Separated((w, h), cfg.min_passage, [(start, keep)])
    target = cfg.density * _forest_cover_max(cfg.min_passage) * w * h
    cover, misses = 0.0, 0
    while cover < target and misses < 200:
        c = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        rho = rng.uniform(*_TREE_SIZE)
        shape = rng.integers(3)
        if not field.free(c):
            misses += 1
            continue
        if shape == 0:
            ob, area = Circle((float(c[0]), float(c[1])), round(float(rho), 4)), np.pi * rho**2
        elif shape == 1:
            a = 2 * rho * rng.uniform(0.7, 1.0)
            b = a * rng.uniform(0.3, 1.0)
            ob, area = Box((float(c[0]), float(c[1])), (round(a, 4), round(b, 4)), round(float(rng.uniform(0, np.pi)), 4)), a * b
        else:
            ob = _convex_polygon(rng, c, rho)
            v = ob.vertices()
            area = 0.5 * abs(float(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1))))
        if field.try_add(ob):
            cover += area
            misses = 0
        else:
            misses += 1
    return tuple(field.obstacles), (float(start[0]), float(start[1]))


def _forest_validate(cfg: WorldGenConfig) -> None:
    keep = _start_keepout(cfg)
    if min(cfg.size) < 2 * keep + 2 * cfg.min_passage:
        raise ValueError(f"a {cfg.size} m forest cannot keep {cfg.min_passage} m passages around a start area")


# --- rooms -----------------------------------------------------------------------------------
def _spanning_tree(nx: int, ny: int, rng: np.random.Generator) -> set[tuple[tuple[int, int], tuple[int, int]]]:
    """Edges of a random spanning tree of the nx × ny cell grid (randomized depth-first search)."""
    seen = {(int(rng.integers(nx)), int(rng.integers(ny)))}
    stack, edges = [next(iter(seen))], set()
    while stack:
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < nx and 0 <= j + dj < ny and (i + di, j + dj) not in seen]
        if not nbrs:
            stack.pop()
            continue
        n = nbrs[rng.integers(len(nbrs))]
        seen.add(n)
        edges.add(tuple(sorted([(i, j), n])))
        stack.append(n)
    return edges


def _runs(intervals: list[tuple[float, float]], eps: float = 1e-9) -> list[tuple[float, float]]:
    """Touching or overlapping intervals merged."""
    out: list[list[float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1] + eps:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out if b - a > eps]


def _room_lines(length: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Wall-centre coordinates 0 = X_0 < X_1 < … < X_n = length, interior ones jittered."""
    x = np.linspace(0.0, length, n + 1)
    x[1:-1] += rng.uniform(-_JITTER, _JITTER, n - 1) * length / n
    return x


def _rooms_grid(cfg: WorldGenConfig) -> tuple[int, int]:
    side = _lerp(5.0, 3.5, cfg.density)
    return tuple(max(1, int(round(s / side))) for s in cfg.size)  # type: ignore[return-value]


def rooms(cfg: WorldGenConfig, rng: np.random.Generator) -> Layout:
    """A grid of rooms; doors of random width (≥ ``min_passage``), the spanning tree's always open."""
    w, h = cfg.size
    nx, ny = _rooms_grid(cfg)
    xs, ys = _room_lines(w, nx, rng), _room_lines(h, ny, rng)
    t, g = _WALL, cfg.min_passage
    tree = _spanning_tree(nx, ny, rng)
    p_closed = 0.7 * cfg.density
    obstacles: list[Obstacle] = []

    def door(lo: float, hi: float) -> tuple[float, float]:
        width = min(rng.uniform(g, g + 0.6), hi - lo - 0.6)
        a = lo + 0.3 + width / 2
        # a door as wide as the wall allows leaves a span that rounding can make −1e-16
        c = rng.uniform(a, max(a, hi - 0.3 - width / 2))
        return c - width / 2, c + width / 2

    for k in range(1, nx):  # vertical wall lines
        gaps = []
        for j in range(ny):
            lo, hi = ys[j] + (t / 2 if j else 0.0), ys[j + 1] - (t / 2 if j < ny - 1 else 0.0)
            if tuple(sorted([(k - 1, j), (k, j)])) in tree or rng.random() >= p_closed:
                gaps.append(door(lo, hi))
        solid = _complement(gaps, 0.0, h)
        obstacles += [Box((float(xs[k]), (a + b) / 2), (t, b - a)) for a, b in solid]
    for k in range(1, ny):  # horizontal wall lines
        gaps = []
        for i in range(nx):
            lo, hi = xs[i] + (t / 2 if i else 0.0), xs[i + 1] - (t / 2 if i < nx - 1 else 0.0)
            if tuple(sorted([(i, k - 1), (i, k)])) in tree or rng.random() >= p_closed:
                gaps.append(door(lo, hi))
        solid = _complement(gaps, 0.0, w)
        obstacles += [Box(((a + b) / 2, float(ys[k])), (b - a, t)) for a, b in solid]

    si, sj = int(rng.integers(nx)), int(rng.integers(ny))
    start = np.array([(xs[si] + xs[si + 1]) / 2, (ys[sj] + ys[sj + 1]) / 2])
    keep = _start_keepout(cfg)
    for i in range(nx):  # furniture: desks and cabinets, min_passage from the walls and each other
        for j in range(ny):
            region = (xs[i] + t / 2, ys[j] + t / 2, xs[i + 1] - t / 2, ys[j + 1] - t / 2)
            room = _Separated((w, h), g, [(start, keep)])
            n = int(rng.poisson(2.0 * cfg.density))
            if min(region[2] - region[0], region[3] - region[1]) - 2 * g < 0.5:
                continue  # no desk fits min_passage from the walls
            for _ in range(n):
                for _try in range(20):
                    c = (float(rng.uniform(region[0], region[2])), float(rng.uniform(region[1], region[3])))
                    size = (round(float(rng.uniform(0.5, 1.4)), 4), round(float(rng.uniform(0.4, 0.8)), 4))
                    angle = float(rng.choice([0.0, np.pi / 2]))
                    if room.try_add(Box(c, size, angle), region):
                        break
            obstacles += room.obstacles
    return tuple(obstacles), (float(start[0]), float(start[1]))


def _complement(gaps: list[tuple[float, float]], lo: float, hi: float) -> list[tuple[float, float]]:
    """The parts of [lo, hi] outside the (disjoint) ``gaps``."""
    out, cur = [], lo
    for a, b in sorted(gaps):
        if a > cur:
            out.append((cur, a))
        cur = max(cur, b)
    if hi > cur:
        out.append((cur, hi))
    return [(a, b) for a, b in out if b - a > 1e-9]


def _rooms_validate(cfg: WorldGenConfig) -> None:
    nx, ny = _rooms_grid(cfg)
    if nx * ny < 2:
        raise ValueError(f"a {cfg.size} m world holds a single room; raise size or density")
    side = min(cfg.size[0] / nx, cfg.size[1] / ny) * (1 - 2 * _JITTER)
    need = max(cfg.min_passage + 0.6 + _WALL, 2 * _start_keepout(cfg))
    if side < need:
        raise ValueError(f"rooms of ~{side:.2f} m cannot hold a {cfg.min_passage} m door and the start area "
                         f"(need {need:.2f} m); lower min_passage or density")


# --- maze ------------------------------------------------------------------------------------
def _maze_start_width(cfg: WorldGenConfig) -> float:
    return 2.0 * (JACKAL_RADIUS + cfg.start_clearance) + 0.1


def _maze_widths(length: float, cfg: WorldGenConfig, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Corridor widths along one axis (each ≥ min_passage, one wide enough for the start) and the
    index of the start's corridor."""
    t, g = _MAZE_WALL, cfg.min_passage
    mean = g + 0.2 + 0.8 * (1.0 - cfg.density)
    n = max(2, int((length + t) // (mean + t)))
    ws = _maze_start_width(cfg)
    while n > 2 and (n - 1) * (g + t) + ws > length:
        n -= 1
    k = int(rng.integers(n))
    base = np.full(n, g)
    base[k] = max(g, ws)
    rest = length - (n - 1) * t - base.sum()
    return base + rest * rng.dirichlet(np.full(n, 2.0)), k


def maze(cfg: WorldGenConfig, rng: np.random.Generator) -> Layout:
    """A perfect maze with random-width corridors, a few extra walls removed (loops)."""
    w, h = cfg.size
    t = _MAZE_WALL
    cw, si = _maze_widths(w, cfg, rng)
    ch, sj = _maze_widths(h, cfg, rng)
    nx, ny = len(cw), len(ch)
    a = np.concatenate([[0.0], np.cumsum(cw + t)[:-1]])  # corridor starts
    b = np.concatenate([[0.0], np.cumsum(ch + t)[:-1]])
    tree = _spanning_tree(nx, ny, rng)
    p_open = 0.25 * (1.0 - cfg.density)

    def closed(c1, c2) -> bool:
        return tuple(sorted([c1, c2])) not in tree and rng.random() >= p_open

    obstacles: list[Obstacle] = []
    vclosed = {(i, j): closed((i, j), (i + 1, j)) for i in range(nx - 1) for j in range(ny)}
    hclosed = {(i, j): closed((i, j), (i, j + 1)) for i in range(nx) for j in range(ny - 1)}
    for i in range(nx - 1):  # the wall slab right of corridor column i, posts included
        x0, x1 = a[i] + cw[i], a[i + 1]
        iv = [(b[j], b[j] + ch[j]) for j in range(ny) if vclosed[i, j]]
        iv += [(b[j] + ch[j], b[j + 1]) for j in range(ny - 1)]
        obstacles += [Box(((x0 + x1) / 2, (p + q) / 2), (x1 - x0, q - p)) for p, q in _runs(iv)]
    for j in range(ny - 1):
        y0, y1 = b[j] + ch[j], b[j + 1]
        iv = [(a[i], a[i] + cw[i]) for i in range(nx) if hclosed[i, j]]
        iv += [(a[i] + cw[i], a[i + 1]) for i in range(nx - 1) if hclosed[i, j] and hclosed[i + 1, j]]
        obstacles += [Box(((p + q) / 2, (y0 + y1) / 2), (q - p, y1 - y0)) for p, q in _runs(iv)]
    start = (float(a[si] + cw[si] / 2), float(b[sj] + ch[sj] / 2))
    return tuple(obstacles), start


def _maze_validate(cfg: WorldGenConfig) -> None:
    ws = _maze_start_width(cfg)
    for s in cfg.size:
        if (cfg.min_passage + _MAZE_WALL) + ws > s:
            raise ValueError(f"a {s} m side cannot hold two corridors ({cfg.min_passage} m and the {ws:.2f} m start "
                             f"corridor) and a wall; raise size or lower min_passage")


# --- warehouse -------------------------------------------------------------------------------
def _warehouse_frame(cfg: WorldGenConfig) -> tuple[float, float]:
    """(start strip height, minimal shelf depth)."""
    return max(2.2, cfg.min_passage + 0.6, 2 * _start_keepout(cfg) - 0.2), 0.8


def warehouse(cfg: WorldGenConfig, rng: np.random.Generator) -> Layout:
    """Banks of shelving racks with aisles of random width, cross aisles, pass-throughs and pillars."""
    w, h = cfg.size
    g, dens = cfg.min_passage, cfg.density
    hb, dmin = _warehouse_frame(cfg)
    top, left, right = (rng.uniform(g, g + 1.0) for _ in range(3))
    span = h - hb - top
    nb = 1 if span < 12 else (2 if span < 22 else 3)
    cross = rng.uniform(max(g, 1.6), 2.8)
    length = (span - (nb - 1) * cross) / nb
    xs, x = [], left
    while True:
        d = rng.uniform(dmin, 1.2)
        if x + d > w - right:
            break
        xs.append((x, d))
        x += d + rng.uniform(g, g + 0.4 + 1.0 * (1.0 - dens))
    obstacles: list[Obstacle] = []
    for k in range(nb):
        y0 = hb + k * (length + cross)
        for x0, d in xs:
            pieces = [(y0, y0 + length)]
            if length > 2 * 1.5 + g and rng.random() < 0.4 * (1.0 - dens):  # a pass-through
                gap = rng.uniform(g, g + 0.5)
                a = y0 + 1.5 + gap / 2  # a shelf shorter than 3 m + gap keeps 1.5 m before it
                c = rng.uniform(a, max(a, y0 + length - 1.5 - gap / 2))
                pieces = [(y0, c - gap / 2), (c + gap / 2, y0 + length)]
            obstacles += [Box((round(x0 + d / 2, 4), round((p + q) / 2, 4)), (round(d, 4), round(q - p, 4)))
                          for p, q in pieces]
    start = np.array([rng.uniform(_start_keepout(cfg), w - _start_keepout(cfg)), hb / 2])
    field = _Separated((w, h), g, [(start, _start_keepout(cfg))])
    for ob in obstacles:
        field.add(ob)
    n_pillars = int(round(dens * w * h / 60.0))
    for _ in range(n_pillars):
        for _try in range(30):
            c = (round(float(rng.uniform(0, w)), 4), round(float(rng.uniform(0, h)), 4))
            if field.try_add(Circle(c, round(float(rng.uniform(0.2, 0.35)), 4))):
                break
    return tuple(field.obstacles), (float(start[0]), float(start[1]))


def _warehouse_validate(cfg: WorldGenConfig) -> None:
    w, h = cfg.size
    g = cfg.min_passage
    hb, dmin = _warehouse_frame(cfg)
    if w < 2 * (g + 1.0) + 2 * 1.2 + (g + 0.4 + 1.0):
        raise ValueError(f"a {w} m wide warehouse cannot hold two racks with {g} m aisles; raise size or lower min_passage")
    if h - hb - (g + 1.0) < 3.0:
        raise ValueError(f"a {h} m deep warehouse leaves no room for racks after its {hb:.1f} m start strip")


# --- registration ----------------------------------------------------------------------------
def _difficulty(lo_size: float, hi_size: float, min_density: float = 0.2) -> Callable[[float], dict]:
    def to_config(d: float) -> dict:
        return {
            "size": (round(_lerp(lo_size, hi_size, d), 2),) * 2,
            "density": round(_lerp(min_density, 1.0, d), 4),
            "min_passage": round(_lerp(2.2, 1.4, d), 4),
            "n_goals": 3 + int(round(2 * d)),
        }

    return to_config


register_world_kind(WorldKind(
    "forest", forest, (8.0, 20.0), _difficulty(12.0, 18.0, 0.3), _forest_validate,
    "Random circles, boxes and convex polygons, pairwise and from the walls at least min_passage apart. "
    "density scales the obstacle cover up to what a random packing at that gap reaches "
    "(≈ 5 % of the area at min_passage 2.2 m, ≈ 8 % at 1.4 m)."))
register_world_kind(WorldKind(
    "rooms", rooms, (8.0, 20.0), _difficulty(12.0, 18.0), _rooms_validate,
    "A grid of rooms (walls 0.15 m, positions jittered) joined by doorways min_passage to min_passage + 0.6 m "
    "wide; a random spanning tree of doors is open. density shrinks the rooms (5 m → 3.5 m), closes up to "
    "70 % of the other doors and adds furniture (up to 2·density boxes per room, where one fits "
    "min_passage from the walls)."))
register_world_kind(WorldKind(
    "maze", maze, (8.0, 20.0), _difficulty(12.0, 18.0), _maze_validate,
    "A perfect maze of corridors of random width (≥ min_passage; one start corridor wide enough for the start "
    "clearance) between 0.2 m walls. density narrows the mean corridor (min_passage + 1.0 → + 0.2 m) and "
    "removes the loops (a quarter of the walls off the tree are opened at density 0, none at 1)."))
register_world_kind(WorldKind(
    "warehouse", warehouse, (12.0, 30.0), _difficulty(20.0, 28.0), _warehouse_validate,
    "One to three banks of shelving racks (0.8–1.2 m deep) with aisles of random width ≥ min_passage, cross "
    "aisles, a start strip along the bottom wall and circular pillars min_passage from everything. density "
    "narrows the aisles, removes pass-throughs in the racks and adds pillars (density · area / 60)."))
