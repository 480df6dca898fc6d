"""D* Lite (Koenig & Likhachev, "D* Lite", AAAI 2002) on an 8-connected occupancy grid, and the
flood-fill goal substitution of the paper's D* Lite baseline (section V, baseline 4).

The search runs backward from the goal, so when the robot moves only the key modifier k_m grows
(no re-keying of the queue), and when cells change only the affected vertices are updated
(:meth:`DStarLitePlanner.update_cells`) before ``compute_shortest_path`` repairs g — the
incremental replan of the paper's Fig. 3 ("D* Lite", the basic version), not a search from scratch.

Graph: nodes are the cells (i, j) of a boolean ``blocked`` array; a cell has up to 8 neighbours.
A move costs ``spacing`` (straight) or ``spacing·√2`` (diagonal), times
``1 + (c[a] + c[b]) / 2`` when a non-negative per-cell ``cell_cost`` c is given (an extra cost
per metre, e.g. for clearance or unexplored space); any move into or out of a blocked cell costs
∞, and a diagonal move is ∞ unless both cells it cuts past are free (no corner cutting through an
obstacle's corner). The heuristic is the octile distance, consistent for these costs (the factor
is ≥ 1). Ties in the path extraction go to the lowest neighbour index.
"""
from __future__ import annotations

import heapq
import math
from collections import deque
from typing import Iterable, Optional

import numpy as np

__all__ = ["DStarLitePlanner", "nearest_reachable", "NEIGHBOURS"]

#: the 8 neighbour offsets (di, dj), straight moves first
NEIGHBOURS: tuple[tuple[int, int], ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
_INF = math.inf
_SQRT2 = math.sqrt(2.0)


class DStarLitePlanner:
    """Incremental shortest paths from a moving start to a fixed goal on an 8-connected grid.

    :param blocked: boolean array (nx, ny); True cells cannot be entered or left.
    :param start: start cell (i, j). :param goal: goal cell (i, j).
    :param spacing: side length of a cell, m (path costs are in metres).
    :param cell_cost: optional finite, non-negative array (nx, ny): extra cost per metre of a
        move touching the cell (the move's length is scaled by ``1 + (c[a] + c[b]) / 2``);
        ``None`` means all zero.
    :raises ValueError: a cell outside the grid, a non-2-D ``blocked``, or a bad ``cell_cost``.
    """

    def __init__(self, blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int], spacing: float = 1.0,
                 cell_cost: Optional[np.ndarray] = None) -> None:
        blocked = np.asarray(blocked, dtype=bool)
        if blocked.ndim != 2:
            raise ValueError(f"blocked must be 2-D, got shape {blocked.shape}")
        if not spacing > 0:
            raise ValueError(f"spacing must be positive, got {spacing}")
        self.blocked = blocked.copy()
        self.shape = blocked.shape
        self.cell_cost: Optional[np.ndarray] = None if cell_cost is None else self._checked_costs(cell_cost)
        # nested-list mirrors of the arrays: element access from Python is several times faster
        # than numpy scalar indexing, and cost() runs for every neighbour of every update
        self._blk: list[list[bool]] = self.blocked.tolist()
        self._nb: dict[tuple[int, int], list[tuple[int, int]]] = {}
        self._cc: Optional[list[list[float]]] = None if self.cell_cost is None else self.cell_cost.tolist()
        self.spacing = float(spacing)
        self.start = self._check(start)
        self.goal = self._check(goal)
        self.last = self.start
        self.k_m = 0.0
        self.g: dict[tuple[int, int], float] = {}
        self.rhs: dict[tuple[int, int], float] = {self.goal: 0.0}
        self._queue: list[tuple[tuple[float, float], tuple[int, int]]] = []
        self._in_queue: dict[tuple[int, int], tuple[float, float]] = {}
        self._push(self.goal, self._key(self.goal))
        self.expansions = 0

    # --- graph -----------------------------------------------------------------------------
    def _check(self, cell) -> tuple[int, int]:
        i, j = int(cell[0]), int(cell[1])
        if not (0 <= i < self.shape[0] and 0 <= j < self.shape[1]):
            raise ValueError(f"cell {cell} outside the grid {self.shape}")
        return i, j

    def _checked_costs(self, cell_cost) -> np.ndarray:
        c = np.asarray(cell_cost, dtype=float)
        if c.shape != self.shape:
            raise ValueError(f"cell_cost has shape {c.shape}, the planner's grid is {self.shape}")
        if not (np.all(np.isfinite(c)) and np.all(c >= 0)):
            raise ValueError("cell_cost must be finite and non-negative (block a cell instead of an infinite cost)")
        return c.copy()

    def cost(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Cost of the move a → b between neighbouring cells (∞ if blocked or cutting a corner)."""
        blk = self._blk
        if blk[a[0]][a[1]] or blk[b[0]][b[1]]:
            return _INF
        di, dj = b[0] - a[0], b[1] - a[1]
        if di and dj:
            if blk[a[0] + di][a[1]] or blk[a[0]][a[1] + dj]:
                return _INF
            length = self.spacing * _SQRT2
        else:
            length = self.spacing
        cc = self._cc
        if cc is not None:
            return length * (1.0 + 0.5 * (cc[a[0]][a[1]] + cc[b[0]][b[1]]))
        return length

    def neighbours(self, s: tuple[int, int]) -> list[tuple[int, int]]:
        """The in-grid neighbours of ``s``, in ``NEIGHBOURS`` order (cached per cell)."""
        out = self._nb.get(s)
        if out is None:
            nx, ny = self.shape
            out = [(s[0] + di, s[1] + dj) for di, dj in NEIGHBOURS if 0 <= s[0] + di < nx and 0 <= s[1] + dj < ny]
            self._nb[s] = out
        return out

    def heuristic(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Octile distance, m (admissible and consistent for the move costs)."""
        dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
        return self.spacing * (max(dx, dy) + (_SQRT2 - 1.0) * min(dx, dy))

    # --- the algorithm (Koenig & Likhachev, Fig. 3) ---------------------------------------
    def _key(self, s) -> tuple[float, float]:
        # Keys are sums of 1- and √2-steps taken in different orders, so equal keys differ by
        # round-off; the heap would then order them by that noise instead of by the second
        # component and the search would stop early (we saw a stale, too-short path). Rounding to
        # 1e-9 m makes equal keys equal.
        m = min(self.g.get(s, _INF), self.rhs.get(s, _INF))
        if m == _INF:
            return (_INF, _INF)
        return (round(m + self.heuristic(self.start, s) + self.k_m, 9), round(m, 9))

    def _push(self, s, key) -> None:
        self._in_queue[s] = key
        heapq.heappush(self._queue, (key, s))

    def _top(self):
        while self._queue:
            key, s = self._queue[0]
            if self._in_queue.get(s) == key:
                return key, s
            heapq.heappop(self._queue)  # stale entry (lazy deletion)
        return (_INF, _INF), None

    def _update_vertex(self, u) -> None:
        if u != self.goal:
            best = _INF
            g = self.g
            blk, cc = self._blk, self._cc
            ui, uj = u
            if not blk[ui][uj]:  # from a blocked cell every move costs ∞
                straight, diagonal = self.spacing, self.spacing * _SQRT2
                cu = cc[ui][uj] if cc is not None else 0.0
                # self.cost(u, s), inlined: this loop is most of a replan's time
                for s in self.neighbours(u):
                    gs = g.get(s, _INF)
                    if gs < best:  # a move costs > 0, so only such a neighbour can improve best
                        si, sj = s
                        if blk[si][sj]:
                            continue
                        if si != ui and sj != uj:
                            if blk[si][uj] or blk[ui][sj]:
                                continue
                            length = diagonal
                        else:
                            length = straight
                        c = length * (1.0 + 0.5 * (cu + cc[si][sj])) if cc is not None else length
                        if c + gs < best:
                            best = c + gs
            self.rhs[u] = best
        self._in_queue.pop(u, None)
        if self.g.get(u, _INF) != self.rhs.get(u, _INF):
            self._push(u, self._key(u))

    def compute_shortest_path(self) -> None:
        """Expand vertices until the start is locally consistent with the smallest key."""
        while True:
            k_old, u = self._top()
            if u is None:
                break
            start_key = self._key(self.start)
            if not (k_old < start_key or self.rhs.get(self.start, _INF) != self.g.get(self.start, _INF)):
                break
            heapq.heappop(self._queue)
            del self._in_queue[u]
            self.expansions += 1
            k_new = self._key(u)
            if k_old < k_new:
                self._push(u, k_new)
            elif self.g.get(u, _INF) > self.rhs.get(u, _INF):
                self.g[u] = self.rhs[u]
                for s in self.neighbours(u):
                    self._update_vertex(s)
            else:
                self.g[u] = _INF
                self._update_vertex(u)
                for s in self.neighbours(u):
                    self._update_vertex(s)

    def move_start(self, start: tuple[int, int]) -> None:
        """The robot is now at ``start``: k_m += h(last, start) (no re-keying of the queue)."""
        start = self._check(start)
        if start != self.start:
            self.start = start
            self.k_m += self.heuristic(self.last, self.start)
            self.last = self.start

    def update_cells(self, cells: Iterable[tuple[int, int]], blocked: Iterable[bool],
                     costs: Optional[Iterable[float]] = None) -> int:
        """Change the blocked state (and, with ``costs``, the cell cost) of ``cells``; returns how
        many actually changed.

        Every edge incident to a changed cell (and, for the corner rule, the diagonals that cut
        past it) changes cost, so the cell and its 8 neighbours are updated. Call
        :meth:`compute_shortest_path` (or :meth:`plan`) afterwards.
        """
        cells = list(cells)
        blocked = list(blocked)
        cost_list = None if costs is None else [float(c) for c in costs]
        if cost_list is not None:
            if len(cost_list) != len(cells):
                raise ValueError(f"costs has {len(cost_list)} entries for {len(cells)} cells")
            if not all(math.isfinite(c) and c >= 0 for c in cost_list):
                raise ValueError("costs must be finite and non-negative")
            if self.cell_cost is None:
                self.cell_cost = np.zeros(self.shape)
                self._cc = self.cell_cost.tolist()
        touched = set()
        n = 0
        for k, (cell, b) in enumerate(zip(cells, blocked)):
            cell = self._check(cell)
            same = bool(self.blocked[cell]) == bool(b)
            if cost_list is not None and self._cc[cell[0]][cell[1]] != cost_list[k]:
                self.cell_cost[cell] = cost_list[k]
                self._cc[cell[0]][cell[1]] = cost_list[k]
                same = False
            if same:
                continue
            self.blocked[cell] = bool(b)
            self._blk[cell[0]][cell[1]] = bool(b)
            n += 1
            touched.add(cell)
            touched.update(self.neighbours(cell))
        for u in touched:
            self._update_vertex(u)
        return n

    def set_blocked(self, blocked: np.ndarray, cell_cost: Optional[np.ndarray] = None) -> int:
        """Replace the whole map by ``blocked`` (and ``cell_cost``; same shape), updating only the
        changed cells."""
        blocked = np.asarray(blocked, dtype=bool)
        if blocked.shape != self.shape:
            raise ValueError(f"blocked has shape {blocked.shape}, the planner's grid is {self.shape}")
        if cell_cost is None:
            changed = np.argwhere(blocked != self.blocked)
            return self.update_cells(map(tuple, changed), blocked[tuple(changed.T)] if len(changed) else [])
        cell_cost = self._checked_costs(cell_cost)
        old = self.cell_cost if self.cell_cost is not None else np.zeros(self.shape)
        changed = np.argwhere((blocked != self.blocked) | (cell_cost != old))
        idx = tuple(changed.T)
        return self.update_cells(map(tuple, changed), blocked[idx] if len(changed) else [],
                                 cell_cost[idx] if len(changed) else [])

    # --- results ---------------------------------------------------------------------------
    def plan(self, start: Optional[tuple[int, int]] = None) -> float:
        """(Re)plan from ``start`` (default: the current start); returns the path cost (∞: none)."""
        if start is not None:
            self.move_start(start)
        self.compute_shortest_path()
        return self.path_cost()

    def path_cost(self) -> float:
        """Cost of the shortest start → goal path, m (∞ when none exists)."""
        return self.rhs.get(self.start, _INF) if self.start != self.goal else 0.0

    def path(self, max_len: Optional[int] = None) -> list[tuple[int, int]]:
        """The cells start → goal along argmin (c + g); empty when there is no path."""
        if self.path_cost() == _INF:
            return []
        s = self.start
        out = [s]
        limit = max_len or self.shape[0] * self.shape[1]
        while s != self.goal and len(out) <= limit:
            best, nxt = _INF, None
            for t in self.neighbours(s):
                c = self.cost(s, t)
                if c < _INF:
                    v = c + self.g.get(t, _INF)
                    if v < best:
                        best, nxt = v, t
            if nxt is None:
                return []
            s = nxt
            out.append(s)
        return out


def nearest_reachable(blocked: np.ndarray, start: tuple[int, int], target: tuple[int, int]) -> Optional[tuple[int, int]]:
    """Flood fill from ``start`` over free cells (same 8-connectivity and corner rule as
    :class:`DStarLitePlanner`); the reached cell nearest (Euclidean, ties: first reached) to ``target``.

    This is the baseline's goal substitution when the goal lies in unobserved (blocked) space.
    Returns ``None`` if ``start`` itself is blocked.
    """
    blocked = np.asarray(blocked, dtype=bool)
    nx, ny = blocked.shape
    s = (int(start[0]), int(start[1]))
    if blocked[s]:
        return None
    seen = np.zeros_like(blocked)
    seen[s] = True
    queue = deque([s])
    best, best_d = s, (s[0] - target[0]) ** 2 + (s[1] - target[1]) ** 2
    while queue:
        a = queue.popleft()
        for di, dj in NEIGHBOURS:
            i, j = a[0] + di, a[1] + dj
            if not (0 <= i < nx and 0 <= j < ny) or seen[i, j] or blocked[i, j]:
                continue
            if di and dj and (blocked[a[0] + di, a[1]] or blocked[a[0], a[1] + dj]):
                continue
            seen[i, j] = True
            d = (i - target[0]) ** 2 + (j - target[1]) ** 2
            if d < best_d:
                best, best_d = (i, j), d
            queue.append((i, j))
    return best

