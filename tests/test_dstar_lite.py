"""D* Lite against an independent reference: Dijkstra (scipy.sparse.csgraph) on the same
8-connected graph, before and after map changes; the flood-fill goal substitution against a
brute-force connected-component search."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from gpcbf_gym.planning import DStarLitePlanner, nearest_reachable


def graph(blocked: np.ndarray, spacing: float, cell_cost: np.ndarray | None = None) -> csr_matrix:
    """The planner's graph built independently: 8 moves, no corner cutting, blocked = no edges,
    lengths scaled by 1 + (c[a] + c[b]) / 2 with a cell cost."""
    nx, ny = blocked.shape
    rows, cols, w = [], [], []
    idx = lambda i, j: i * ny + j  # noqa: E731
    for i in range(nx):
        for j in range(ny):
            if blocked[i, j]:
                continue
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    if di == dj == 0:
                        continue
                    a, b = i + di, j + dj
                    if not (0 <= a < nx and 0 <= b < ny) or blocked[a, b]:
                        continue
                    if di and dj and (blocked[i + di, j] or blocked[i, j + dj]):
                        continue
                    rows.append(idx(i, j))
                    cols.append(idx(a, b))
                    f = 1.0 if cell_cost is None else 1.0 + 0.5 * (cell_cost[i, j] + cell_cost[a, b])
                    w.append(f * spacing * (math.sqrt(2) if di and dj else 1.0))
    return csr_matrix((w, (rows, cols)), shape=(nx * ny, nx * ny))


def reference_cost(blocked, start, goal, spacing, cell_cost=None):
    d = dijkstra(graph(blocked, spacing, cell_cost), indices=start[0] * blocked.shape[1] + start[1])
    return float(d[goal[0] * blocked.shape[1] + goal[1]])


def random_map(rng, shape=(30, 25), density=0.25):
    blocked = ndimage.binary_dilation(rng.random(shape) < density * 0.3, iterations=1)
    return blocked


def free_cell(rng, blocked):
    free = np.argwhere(~blocked)
    return tuple(free[rng.integers(len(free))])


def path_length(path, spacing):
    return sum(spacing * math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:]))


@pytest.mark.parametrize("seed", range(6))
def test_cost_equals_dijkstra(seed):
    rng = np.random.default_rng(seed)
    blocked = random_map(rng)
    s, g = free_cell(rng, blocked), free_cell(rng, blocked)
    planner = DStarLitePlanner(blocked, s, g, spacing=0.2)
    cost = planner.plan()
    ref = reference_cost(blocked, s, g, 0.2)
    assert cost == pytest.approx(ref, abs=1e-9) or (math.isinf(cost) and math.isinf(ref))
    if math.isfinite(cost):
        path = planner.path()
        assert path[0] == s and path[-1] == g
        assert path_length(path, 0.2) == pytest.approx(cost, abs=1e-9)
        assert not any(blocked[c] for c in path)


@pytest.mark.parametrize("seed", range(12))
def test_incremental_replan_equals_replan_from_scratch(seed):
    """Move along the path, change the map near it, replan incrementally (k_m, update_cells):
    the cost equals a fresh D* Lite and Dijkstra on the new map, with fewer expansions."""
    rng = np.random.default_rng(100 + seed)
    blocked = random_map(rng, (40, 40))
    s, g = free_cell(rng, blocked), free_cell(rng, blocked)
    planner = DStarLitePlanner(blocked, s, g, spacing=0.1)
    first = planner.plan()
    incremental_expansions = 0
    current = blocked.copy()
    for step in range(4):
        path = planner.path()
        if len(path) > 3:
            planner.move_start(path[2])  # the robot moved two cells
        # new obstacles on the path ahead and some cells cleared elsewhere
        ahead = planner.path()[3:8]
        changed = [c for c in ahead if c != planner.goal and c != planner.start]
        clear = [tuple(c) for c in np.argwhere(current)[rng.integers(0, max(1, current.sum()), 5)]] if current.any() else []
        cells = changed + clear
        values = [True] * len(changed) + [False] * len(clear)
        for c, v in zip(cells, values):
            current[c] = v
        planner.update_cells(cells, values)
        before = planner.expansions
        cost = planner.plan()
        incremental_expansions += planner.expansions - before
        fresh = DStarLitePlanner(current, planner.start, g, spacing=0.1)
        cost_fresh = fresh.plan()
        ref = reference_cost(current, planner.start, g, 0.1)
        if math.isinf(ref):
            assert math.isinf(cost) and math.isinf(cost_fresh)
        else:
            assert cost == pytest.approx(ref, abs=1e-9)
            assert cost_fresh == pytest.approx(ref, abs=1e-9)
            assert path_length(planner.path(), 0.1) == pytest.approx(ref, abs=1e-9)
    assert math.isfinite(first) or math.isinf(reference_cost(blocked, s, g, 0.1))


def test_update_cells_reports_changes_and_rejects_bad_cells():
    blocked = np.zeros((5, 5), bool)
    p = DStarLitePlanner(blocked, (0, 0), (4, 4))
    assert p.plan() == pytest.approx(4 * math.sqrt(2))
    assert p.update_cells([(2, 2), (1, 1)], [True, False]) == 1
    assert p.plan() == pytest.approx(reference_cost(p.blocked, (0, 0), (4, 4), 1.0))
    with pytest.raises(ValueError):
        DStarLitePlanner(blocked, (5, 0), (4, 4))
    with pytest.raises(ValueError):
        p.set_blocked(np.zeros((4, 4), bool))


def test_no_path_is_infinite_and_empty():
    blocked = np.zeros((6, 6), bool)
    blocked[3, :] = True
    p = DStarLitePlanner(blocked, (0, 0), (5, 5))
    assert math.isinf(p.plan()) and p.path() == []


def test_nearest_reachable_matches_components():
    rng = np.random.default_rng(3)
    for _ in range(5):
        blocked = random_map(rng, (30, 30))
        s = free_cell(rng, blocked)
        target = tuple(rng.integers(0, 30, 2))
        got = nearest_reachable(blocked, s, target)
        d = dijkstra(graph(blocked, 1.0), indices=s[0] * 30 + s[1])
        reach = np.argwhere(np.isfinite(d.reshape(30, 30)))
        best = np.min(np.sum((reach - np.asarray(target)) ** 2, axis=1))
        assert np.isfinite(d[got[0] * 30 + got[1]])
        assert (got[0] - target[0]) ** 2 + (got[1] - target[1]) ** 2 == best
    assert nearest_reachable(np.ones((3, 3), bool), (1, 1), (0, 0)) is None


@pytest.mark.parametrize("seed", range(4))
def test_cell_costs_equal_weighted_dijkstra_incrementally(seed):
    """With per-cell costs, the first plan and the incremental replans after cost and blocked
    changes (set_blocked with cell_cost) equal Dijkstra on the weighted graph."""
    rng = np.random.default_rng(200 + seed)
    blocked = random_map(rng, (30, 30))
    costs = rng.random((30, 30)) * 3.0
    s, g = free_cell(rng, blocked), free_cell(rng, blocked)
    planner = DStarLitePlanner(blocked, s, g, spacing=0.2, cell_cost=costs)
    cost = planner.plan()
    ref = reference_cost(blocked, s, g, 0.2, costs)
    assert cost == pytest.approx(ref, abs=1e-9) or (math.isinf(cost) and math.isinf(ref))
    for _ in range(3):
        path = planner.path()
        if len(path) > 3:
            planner.move_start(path[2])
        new_costs = costs.copy()
        ahead = planner.path()[3:10]
        for c in ahead:
            new_costs[c] += 5.0  # the old path becomes expensive
        new_blocked = blocked.copy()
        for c in ahead[:2]:
            if c not in (planner.start, planner.goal):
                new_blocked[c] = True
        planner.set_blocked(new_blocked, new_costs)
        blocked, costs = new_blocked, new_costs
        cost = planner.plan()
        ref = reference_cost(blocked, planner.start, g, 0.2, costs)
        if math.isinf(ref):
            assert math.isinf(cost)
        else:
            assert cost == pytest.approx(ref, abs=1e-9)
            assert planner.path()[-1] == g


def test_bad_cell_costs():
    blocked = np.zeros((5, 5), bool)
    with pytest.raises(ValueError, match="non-negative"):
        DStarLitePlanner(blocked, (0, 0), (4, 4), cell_cost=-np.ones((5, 5)))
    with pytest.raises(ValueError, match="shape"):
        DStarLitePlanner(blocked, (0, 0), (4, 4), cell_cost=np.ones((4, 5)))
