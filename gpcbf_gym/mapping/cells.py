"""The GP-SDF mapper's local domains: the world's grid tiled into square cells.

Section IV-A of the paper fits one local Log-GPIS per local domain; here a local domain is a
cell of side ``2·cell_half_width``. This module implements no equation: it holds the geometry
the other stages work on, and decides which cells an update revisits.

* A cell's **own box**: the grid nodes it writes ℓ_sdf on (the own boxes partition the grid).
* Its **influence box**: the nodes within ``distance_cap`` of the cell, on which its local GP is
  evaluated; for a node, those of the ≤ 9 cells around it reach it. ``distance_cap ≤
  cell_half_width`` makes that exact: a surface in any other cell is farther than the cap.
* Its **fine grid** (step ``surface_resolution``), on which q = P(free) is contoured.
* The **cells reached** by the BHM hinges an update changed: those whose fine grid lies within
  a hinge's RBF reach (``support/2`` hinges per axis), a box of cells per hinge.
"""
from __future__ import annotations

from itertools import product

import numpy as np

from ..grid2d import Grid2D
from . import bhm as _bhm
from .gp_sdf_config import GPSDFConfig

__all__ = ["Box", "CellTiling", "union_box"]

Box = tuple[int, int, int, int]  # a half-open node box (i0, i1, j0, j1)


def union_box(a: Box | None, b: Box | None) -> Box | None:
    """The smallest node box holding both; None stands for the empty box."""
    if a is None or b is None:
        return b if a is None else a
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


class CellTiling:
    """The cells of ``grid``, their node boxes, fine grids and the BHM axis matrices on them.

    :param grid: the mapper's output grid.
    :param config: the mapper's settings (cell size, distance cap, surface resolution).
    :param lattice: the BHM hinge lattice (its RBF reach decides which cells a hinge reaches).
    :param node_chunk: the GP kernel's node chunk: influence boxes are padded to whole chunks.
    """

    def __init__(self, grid: Grid2D, config: GPSDFConfig, lattice: _bhm.HingeLattice, node_chunk: int) -> None:
        self.grid, self.lattice = grid, lattice
        C = self.cell_size = config.cell_size
        W, H = grid.hi[0] - grid.lo[0], grid.hi[1] - grid.lo[1]
        self.shape = (max(1, int(np.ceil(W / C - 1e-9))), max(1, int(np.ceil(H / C - 1e-9))))
        self.fine_n = int(round(C / config.surface_resolution)) + 1
        self.fine_res = C / (self.fine_n - 1)
        self.own: dict = {}  # cell → own node box
        self.infl: dict = {}  # cell → influence node box
        (dx, dy), (nx, ny), cap = grid.spacing, grid.shape, config.distance_cap
        for a, b in product(range(self.shape[0]), range(self.shape[1])):
            x0, y0 = grid.lo[0] + a * C, grid.lo[1] + b * C
            i0 = int(np.ceil((x0 - grid.lo[0]) / dx - 1e-9))
            i1 = nx if a == self.shape[0] - 1 else int(np.ceil((x0 + C - grid.lo[0]) / dx - 1e-9))
            j0 = int(np.ceil((y0 - grid.lo[1]) / dy - 1e-9))
            j1 = ny if b == self.shape[1] - 1 else int(np.ceil((y0 + C - grid.lo[1]) / dy - 1e-9))
            self.own[a, b] = (min(i0, nx), min(i1, nx), min(j0, ny), min(j1, ny))
            k0 = max(0, int(np.ceil((x0 - cap - grid.lo[0]) / dx - 1e-9)))
            k1 = min(nx, int(np.floor((x0 + C + cap - grid.lo[0]) / dx + 1e-9)) + 1)
            l0 = max(0, int(np.ceil((y0 - cap - grid.lo[1]) / dy - 1e-9)))
            l1 = min(ny, int(np.floor((y0 + C + cap - grid.lo[1]) / dy + 1e-9)) + 1)
            self.infl[a, b] = (k0, k1, l0, l1)
        m_pad = max((k1 - k0) * (l1 - l0) for k0, k1, l0, l1 in self.infl.values())
        self.m_pad = -(-m_pad // node_chunk) * node_chunk  # influence-box nodes, in whole kernel chunks
        self._fine: dict = {}  # cell → fine-grid geometry (lazy)
        self._axes: dict = {}  # (kind, cell) → BHM axis matrices of a node box (lazy)
        self._nodes: dict = {}  # cell → (1, m_pad, 2) float32 influence-box node coordinates (lazy)
        self._reaching: dict = {}  # cell → [(neighbour, overlap box)] (lazy)

    def neighbours(self, cell) -> list:
        """The cell and the ≤ 8 cells around it."""
        a, b = cell
        return [(a + da, b + db) for da in (-1, 0, 1) for db in (-1, 0, 1)
                if 0 <= a + da < self.shape[0] and 0 <= b + db < self.shape[1]]

    def reaching(self, cell) -> list:
        """``(neighbour, box)`` for each neighbour whose influence box overlaps the cell's own
        box, ``box`` the overlap: the local GPs that eq. (15) combines on the cell's nodes."""
        out = self._reaching.get(cell)
        if out is None:
            i0, i1, j0, j1 = self.own[cell]
            out = []
            for nb in self.neighbours(cell):
                k0, k1, l0, l1 = self.infl[nb]
                x0, x1, y0, y1 = max(i0, k0), min(i1, k1), max(j0, l0), min(j1, l1)
                if x1 > x0 and y1 > y0:
                    out.append((nb, (x0, x1, y0, y1)))
            self._reaching[cell] = out
        return out

    def reached(self, hinges: np.ndarray) -> list:
        """The cells whose fine field depends on one of ``hinges`` (flat lattice indices), sorted.

        A hinge reaches ``support/2`` hinge spacings along each axis; the cells of its reach's
        corners span a box of cells, and every cell of that box is reached. With fewer than
        ``support`` hinges per cell a reach is wider than a cell, and the box has a middle row or
        column that no corner lies in."""
        lat, C = self.lattice, self.cell_size
        hi_, hj_ = np.unravel_index(hinges, lat.shape)
        hx = lat.lo[0] + hi_ * lat.spacing
        hy = lat.lo[1] + hj_ * lat.spacing
        reach = (lat.support // 2) * lat.spacing

        def index(v, lo, n):
            return np.clip(np.floor((v - lo) / C).astype(int), 0, n - 1)

        boxes = np.unique(np.stack([index(hx - reach, self.grid.lo[0], self.shape[0]),
                                    index(hx + reach, self.grid.lo[0], self.shape[0]),
                                    index(hy - reach, self.grid.lo[1], self.shape[1]),
                                    index(hy + reach, self.grid.lo[1], self.shape[1])], -1), axis=0)
        cells = set()
        for a0, a1, b0, b1 in boxes.tolist():
            cells.update(product(range(a0, a1 + 1), range(b0, b1 + 1)))
        return sorted(cells)

    def fine_geometry(self, cell):
        """The cell's fine grid, cached: ``(xs, ys, BHM axis matrices, rows, columns)``; the
        axes include a one-node ring of zero q around border cells, and ``rows``/``columns`` are
        the fine nodes forced to q = 0."""
        geo = self._fine.get(cell)
        if geo is None:
            res, grid = self.fine_res, self.grid
            ax = grid.lo[0] + cell[0] * self.cell_size + res * np.arange(self.fine_n)
            ay = grid.lo[1] + cell[1] * self.cell_size + res * np.arange(self.fine_n)
            pad = ((1 if cell[0] == 0 else 0, 1 if ax[-1] >= grid.hi[0] - 1e-9 else 0),
                   (1 if cell[1] == 0 else 0, 1 if ay[-1] >= grid.hi[1] - 1e-9 else 0))
            # m, v on the ring are edge copies: predict there at the edge coordinates
            pax = np.concatenate([np.full(pad[0][0], ax[0]), ax, np.full(pad[0][1], ax[-1])])
            pay = np.concatenate([np.full(pad[1][0], ay[0]), ay, np.full(pad[1][1], ay[-1])])
            ax = np.concatenate([ax[0] - res * np.arange(pad[0][0], 0, -1), ax, ax[-1] + res * np.arange(1, pad[0][1] + 1)])
            ay = np.concatenate([ay[0] - res * np.arange(pad[1][0], 0, -1), ay, ay[-1] + res * np.arange(1, pad[1][1] + 1)])
            # Nothing outside the grid is certified: beyond it stand the walls or the unknown.
            # Zeroing q there (and on the ring) makes the grid edge a surface.
            zx = ax > grid.hi[0] + 1e-9
            zy = ay > grid.hi[1] + 1e-9
            zx[: pad[0][0]] = True
            zx[len(zx) - pad[0][1]:] = True
            zy[: pad[1][0]] = True
            zy[len(zy) - pad[1][1]:] = True
            geo = (ax, ay, _bhm.grid_axes(self.lattice, pax, pay), np.flatnonzero(zx), np.flatnonzero(zy))
            self._fine[cell] = geo
        return geo

    def box_axes(self, kind: str, cell) -> _bhm.GridAxes:
        """BHM axis matrices of the cell's own (``"own"``) or influence (``"infl"``) node box."""
        g = self._axes.get((kind, cell))
        if g is None:
            i0, i1, j0, j1 = (self.own if kind == "own" else self.infl)[cell]
            g = _bhm.grid_axes(self.lattice, self.grid.xs[i0:i1], self.grid.ys[j0:j1])
            self._axes[kind, cell] = g
        return g

    def nodes(self, cell) -> np.ndarray:
        """The cell's influence-box node coordinates, ``(1, m_pad, 2)`` float32, padded with
        copies of a real node."""
        nodes = self._nodes.get(cell)
        if nodes is None:
            k0, k1, l0, l1 = self.infl[cell]
            X, Y = np.meshgrid(self.grid.xs[k0:k1], self.grid.ys[l0:l1], indexing="ij")
            nodes = np.zeros((1, self.m_pad, 2), np.float32)
            nodes[0, :, 0], nodes[0, :, 1] = X.flat[0], Y.flat[0]
            nodes[0, : X.size, 0] = X.ravel()
            nodes[0, : X.size, 1] = Y.ravel()
            self._nodes[cell] = nodes
        return nodes
