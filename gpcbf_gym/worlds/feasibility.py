"""Is a world solvable by the robot disk? A grid check on the exact signed distance.

The free space is inflated by the robot (``JACKAL_RADIUS``) plus a ``margin``: a grid cell is
passable when ``world.clearance`` at its centre is at least ``margin``. The start and every goal
must lie in one 4-connected component of passable cells (4-connectivity never steps across a
diagonal pinch, so the verdict is conservative), the start must have ``start_clearance`` and
each goal ``goal_clearance``. The generator runs this on every world it returns; it is public
so any world (a file, a built-in one) can be checked the same way.

:func:`widest_passage_radius` measures how hard a world is instead of whether it is solvable: the
radius of the widest disk that can get from the start to every goal region (a max-bottleneck
path on the exact distance sampled on a grid), so ``widest − JACKAL_RADIUS`` is the clearance to
spare that the narrowest passage leaves the robot.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._checks import check_number
from .world import JACKAL_RADIUS, World

__all__ = ["ClearanceGrid", "FeasibilityReport", "clearance_grid", "check_world", "shortest_path_lengths", "passable_components",
           "widest_passage_radius"]


@dataclass(frozen=True)
class ClearanceGrid:
    """``world.clearance`` sampled at cell centres ``(x0 + (i + ½)·res, y0 + (j + ½)·res)``.

    :param values: (nx, ny) clearance of the robot disk, m; exact up to ``cutoff``, ≥ it beyond.
    :param origin: ``(x0, y0)``, the bounds' lower corner. :param resolution: cell size, m.
    :param cutoff: clearances above it are reported as some value ≥ it.
    """

    values: np.ndarray
    origin: tuple[float, float]
    resolution: float
    cutoff: float

    def centers(self, idx: np.ndarray) -> np.ndarray:
        """World coordinates of cells ``idx`` ((K, 2) integer indices) → (K, 2)."""
        return np.asarray(self.origin) + (np.asarray(idx, float) + 0.5) * self.resolution

    def cell(self, p) -> tuple[int, int]:
        """The index of the cell holding point ``p`` (clamped to the grid)."""
        ij = np.floor((np.asarray(p[:2], float) - np.asarray(self.origin)) / self.resolution).astype(int)
        return int(np.clip(ij[0], 0, self.values.shape[0] - 1)), int(np.clip(ij[1], 0, self.values.shape[1] - 1))


def clearance_grid(world: World, resolution: float = 0.05, cutoff: float = 2.0) -> ClearanceGrid:
    """The robot disk's clearance on a grid of cell centres over ``world.bounds``.

    Each obstacle's signed distance is evaluated only within its bounding box grown by ``cutoff``;
    a point outside that window is farther than ``cutoff`` from the obstacle, so values up to
    ``cutoff`` are exactly ``world.clearance`` and larger ones are lower bounds of nothing we test.

    :param world: the world. :param resolution: cell size, m. :param cutoff: m (see above).
    """
    res = check_number("resolution", resolution, positive=True)
    cutoff = check_number("cutoff", cutoff, positive=True)
    xmin, ymin, xmax, ymax = world.bounds
    nx, ny = int(np.ceil((xmax - xmin) / res)), int(np.ceil((ymax - ymin) / res))
    xs = xmin + (np.arange(nx) + 0.5) * res
    ys = ymin + (np.arange(ny) + 0.5) * res
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1)
    sd = world.wall_distance(pts)
    reach = cutoff + JACKAL_RADIUS
    for ob in world.obstacles:
        v = ob.vertices()
        lo, hi = v.min(0) - reach, v.max(0) + reach
        i0, i1 = np.searchsorted(xs, lo[0]), np.searchsorted(xs, hi[0], side="right")
        j0, j1 = np.searchsorted(ys, lo[1]), np.searchsorted(ys, hi[1], side="right")
        if i1 > i0 and j1 > j0:
            win = sd[i0:i1, j0:j1]
            np.minimum(win, ob.signed_distance(pts[i0:i1, j0:j1]), out=win)
    return ClearanceGrid(values=sd - JACKAL_RADIUS, origin=(float(xmin), float(ymin)), resolution=res, cutoff=cutoff)


@dataclass(frozen=True)
class FeasibilityReport:
    """The verdict of ``check_world``.

    :param feasible: no problem found. :param problems: one line per problem.
    :param start_clearance: ``world.clearance`` at the start, m.
    :param goal_clearances: ``world.clearance`` at each goal, m.
    :param reachable: per goal, whether it lies in the start's passable component.
    """

    feasible: bool
    problems: tuple[str, ...]
    start_clearance: float
    goal_clearances: tuple[float, ...]
    reachable: tuple[bool, ...]


def passable_components(grid: ClearanceGrid, margin: float) -> np.ndarray:
    """Labels of the 4-connected components of cells with clearance ≥ ``margin`` (0: not passable)."""
    from scipy import ndimage  # here, not at the top: scipy.ndimage is slow to import for `import gpcbf_gym`

    labels, _ = ndimage.label(grid.values >= margin)  # 4-connected by default
    return labels


def check_world(world: World, margin: float = 0.15, start_clearance: float = 0.5, goal_clearance: float = 0.2,
                resolution: float = 0.05, grid: ClearanceGrid | None = None) -> FeasibilityReport:
    """Check that the robot disk can drive from the start through every goal.

    :param world: the world to check.
    :param margin: m of clearance beyond the robot radius that a passable cell needs.
    :param start_clearance: m of clearance the start needs (room for the filter to certify it).
    :param goal_clearance: m of clearance each goal needs.
    :param resolution: grid cell size, m.
    :param grid: a ``clearance_grid(world, resolution)`` already computed, to reuse it.
    """
    margin = check_number("margin", margin)
    start_clearance = check_number("start_clearance", start_clearance)
    goal_clearance = check_number("goal_clearance", goal_clearance)
    if grid is None:
        grid = clearance_grid(world, resolution, cutoff=max(2.0, start_clearance, goal_clearance) + 0.5)
    labels = passable_components(grid, margin)
    problems: list[str] = []
    c_start = float(world.clearance(np.asarray(world.start[:2], float)))
    if c_start < start_clearance:
        problems.append(f"start {list(world.start[:2])} has clearance {c_start:.3f} m < {start_clearance} m")
    start_label = labels[grid.cell(world.start)]
    if start_label == 0:
        problems.append(f"start {list(world.start[:2])} is not in passable space (clearance < margin {margin} m)")
    c_goals = [float(c) for c in world.clearance(np.asarray(world.goals, float))]
    reachable = []
    for i, (g, c) in enumerate(zip(world.goals, c_goals)):
        if c < goal_clearance:
            problems.append(f"goals[{i}] = {list(g)} has clearance {c:.3f} m < {goal_clearance} m")
        ok = start_label != 0 and labels[grid.cell(g)] == start_label
        reachable.append(bool(ok))
        if not ok:
            problems.append(f"goals[{i}] = {list(g)} is not connected to the start in free space inflated by "
                            f"radius + margin ({JACKAL_RADIUS:.3f} + {margin} m)")
    return FeasibilityReport(feasible=not problems, problems=tuple(problems), start_clearance=c_start,
                             goal_clearances=tuple(c_goals), reachable=tuple(reachable))


def shortest_path_lengths(world: World, margin: float = 0.15, resolution: float = 0.1) -> tuple[float, ...]:
    """Length of the shortest path of each leg (start → goal 0 → goal 1 …) through passable
    cells (8-connected, a diagonal step only where both side cells are passable), m; ``inf``
    for a leg with no path. A lower bound to scale an episode's time budget by.

    :param world: the world. :param margin: as in ``check_world``. :param resolution: cell size, m.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    grid = clearance_grid(world, resolution)
    free = grid.values >= check_number("margin", margin)
    nx, ny = free.shape
    ids = np.arange(nx * ny).reshape(nx, ny)
    a0, a1, b0, b1 = (slice(None, -1), slice(1, None), slice(None), slice(None))
    # (cells a, cells b, side cells that must be free too, step length)
    steps = [
        ((a0, b0), (a1, b1), None, 1.0),
        ((b0, a0), (b1, a1), None, 1.0),
        ((a0, a0), (a1, a1), ((a1, a0), (a0, a1)), np.sqrt(2.0)),
        ((a0, a1), (a1, a0), ((a1, a1), (a0, a0)), np.sqrt(2.0)),
    ]
    rows, cols, w = [], [], []
    for sa, sb, sides, length in steps:
        ok = free[sa] & free[sb]
        if sides is not None:  # no corner cutting
            ok &= free[sides[0]] & free[sides[1]]
        rows.append(ids[sa][ok])
        cols.append(ids[sb][ok])
        w.append(np.full(int(ok.sum()), grid.resolution * length))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    graph = coo_matrix((ww, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
    points = [world.start[:2], *world.goals]
    src = [int(np.ravel_multi_index(grid.cell(p), (nx, ny))) for p in points]
    dist = dijkstra(graph, directed=False, indices=src[:-1])
    return tuple(float(dist[k, src[k + 1]]) for k in range(len(src) - 1))


def widest_passage_radius(world: World, resolution: float = 0.05) -> float:
    """The radius of the widest disk that can travel from the start into every goal region, m:
    the max-bottleneck value of the exact distance to the nearest obstacle or wall (``world``'s
    signed distance, walls included) over 8-connected paths of grid cells, from the start's cell
    to a cell within ``world.goal_radius`` of each goal (the goal's own cell counts too).

    A disk of radius r fits where the distance is ≥ r, so the answer is the largest cell value t
    for which the start's component of {distance ≥ t} meets every goal region: a binary search
    over the sorted cell values with a connected-component labelling per probe (exact on the
    grid). As the distance is 1-Lipschitz, the grid's answer is within ``resolution · √2 / 2`` of
    the continuous one. ``result − JACKAL_RADIUS`` is the clearance the narrowest passage leaves
    the robot; a result ≤ 0 means no disk gets through (0.0 is returned then).

    :param world: the world.
    :param resolution: grid cell size, m.
    :raises ValueError: a resolution that is not a positive number.
    """
    res = check_number("resolution", resolution, positive=True)
    # clearance_grid's values are exact up to its cutoff (beyond, some value >= it), so an answer
    # below cutoff + radius is exact; a wider passage is measured again with every value exact
    # (no point lies farther than half the room's smaller side from a wall)
    answer = _widest_on_grid(world, clearance_grid(world, res, cutoff=2.0))
    if answer > 2.0 + JACKAL_RADIUS:
        answer = _widest_on_grid(world, clearance_grid(world, res, cutoff=0.5 * min(world.size) + res))
    return answer


def _widest_on_grid(world: World, grid: ClearanceGrid) -> float:
    from scipy import ndimage

    dist = grid.values + JACKAL_RADIUS
    nx, ny = dist.shape
    res = grid.resolution
    start = grid.cell(world.start)
    xs = grid.origin[0] + (np.arange(nx) + 0.5) * res
    ys = grid.origin[1] + (np.arange(ny) + 0.5) * res
    regions = []
    for goal in world.goals:
        region = (xs[:, None] - goal[0]) ** 2 + (ys[None, :] - goal[1]) ** 2 <= float(world.goal_radius) ** 2
        region[grid.cell(goal)] = True
        regions.append(region)
    eight = np.ones((3, 3), dtype=bool)

    def passes(t: float) -> bool:
        labels, _ = ndimage.label(dist >= t, structure=eight)
        own = labels[start]
        return bool(own != 0 and all(np.any(labels[r] == own) for r in regions))

    candidates = np.unique(dist[(dist > 0.0) & (dist <= dist[start])])
    if candidates.size == 0 or not passes(float(candidates[0])):
        return 0.0
    lo, hi = 0, candidates.size - 1  # passes(candidates[lo]) holds throughout
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if passes(float(candidates[mid])):
            lo = mid
        else:
            hi = mid - 1
    return float(candidates[lo])
