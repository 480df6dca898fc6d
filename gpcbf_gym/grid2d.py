"""The 2-D map grid shared by the mappers (which write ℓ_sdf on it) and the refine engine (whose
4-D grid has exactly these (px, py) nodes), so a mapper's output plugs into refinement without
resampling.

Nodal grid, ``indexing="ij"``: node (i, j) sits at ``(lo[0] + i·dx, lo[1] + j·dy)`` and both
boundary nodes are included.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Grid2D"]


@dataclass(frozen=True)
class Grid2D:
    """:param lo: ``(xmin, ymin)``. :param hi: ``(xmax, ymax)``. :param shape: ``(nx, ny)`` nodes."""

    lo: tuple[float, float]
    hi: tuple[float, float]
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        if self.shape[0] < 2 or self.shape[1] < 2:
            raise ValueError(f"Grid2D needs at least 2 nodes per axis, got {self.shape}")
        if not (self.hi[0] > self.lo[0] and self.hi[1] > self.lo[1]):
            raise ValueError(f"Grid2D needs hi > lo, got lo={self.lo} hi={self.hi}")

    @classmethod
    def from_bounds(cls, bounds: tuple[float, float, float, float], resolution: float) -> "Grid2D":
        """Grid over ``(xmin, ymin, xmax, ymax)`` with spacing ≤ ``resolution`` (rounded up to fit)."""
        xmin, ymin, xmax, ymax = map(float, bounds)
        resolution = float(resolution)
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive finite number, got {resolution!r}")
        if not (np.all(np.isfinite([xmin, ymin, xmax, ymax])) and xmax > xmin and ymax > ymin):
            raise ValueError(f"bounds must be finite with xmax > xmin and ymax > ymin, got {bounds!r}")
        nx = int(np.ceil((xmax - xmin) / resolution - 1e-9)) + 1
        ny = int(np.ceil((ymax - ymin) / resolution - 1e-9)) + 1
        return cls((xmin, ymin), (xmax, ymax), (nx, ny))

    @property
    def spacing(self) -> tuple[float, float]:
        return (
            (self.hi[0] - self.lo[0]) / (self.shape[0] - 1),
            (self.hi[1] - self.lo[1]) / (self.shape[1] - 1),
        )

    @property
    def xs(self) -> np.ndarray:
        return np.linspace(self.lo[0], self.hi[0], self.shape[0])

    @property
    def ys(self) -> np.ndarray:
        return np.linspace(self.lo[1], self.hi[1], self.shape[1])

    def points(self) -> np.ndarray:
        """All nodes, shape ``(nx, ny, 2)``."""
        X, Y = np.meshgrid(self.xs, self.ys, indexing="ij")
        return np.stack([X, Y], axis=-1)

    def index_of(self, p: np.ndarray) -> np.ndarray:
        """Nearest node index (clamped) of points ``p`` (..., 2) → int (..., 2)."""
        p = np.asarray(p, dtype=float)
        if not np.all(np.isfinite(p)):
            raise ValueError("index_of: points must be finite")
        ij = np.rint((p - np.asarray(self.lo)) / np.asarray(self.spacing))
        return np.clip(ij, 0, np.asarray(self.shape) - 1).astype(int)

    def node_box_bounds(self, i0: int, i1: int, j0: int, j1: int) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` in m of the nodes ``[i0, i1) × [j0, j1)`` (a mapper's
        ``MapUpdate.dirty`` as a barrier's dirty box); one node per axis is allowed."""
        dx, dy = self.spacing
        return (self.lo[0] + i0 * dx, self.lo[1] + j0 * dy, self.lo[0] + (i1 - 1) * dx, self.lo[1] + (j1 - 1) * dy)

    def subgrid(self, i0: int, i1: int, j0: int, j1: int) -> "Grid2D":
        """The nodes ``[i0, i1) × [j0, j1)`` as a grid of their own."""
        dx, dy = self.spacing
        return Grid2D(
            (self.lo[0] + i0 * dx, self.lo[1] + j0 * dy),
            (self.lo[0] + (i1 - 1) * dx, self.lo[1] + (j1 - 1) * dy),
            (i1 - i0, j1 - j0),
        )
