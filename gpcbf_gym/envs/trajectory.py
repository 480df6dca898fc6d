"""The robot's positions since reset, as the envs record them for plots and records.

A list of Python float pairs costs about 100 bytes a step, which an hour-long episode at 40 Hz
turns into tens of MiB of resident memory that only grows; :class:`TrajectoryBuffer` keeps the
same values in a float64 array that doubles when full (16 bytes a step).
"""
from __future__ import annotations

import numpy as np

__all__ = ["TrajectoryBuffer"]


class TrajectoryBuffer:
    """Positions ``(x, y)`` appended one step at a time; ``len`` is the number recorded."""

    def __init__(self, capacity: int = 1024) -> None:
        self._a = np.empty((max(int(capacity), 1), 2), dtype=float)
        self._n = 0

    def clear(self) -> None:
        """Forget every position (the capacity stays)."""
        self._n = 0

    def append(self, xy) -> None:
        """Record one position."""
        if self._n == len(self._a):
            grown = np.empty((2 * len(self._a), 2), dtype=float)
            grown[: self._n] = self._a
            self._a = grown
        self._a[self._n] = xy
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self) -> np.ndarray:
        """The positions recorded, shape (n, 2) (a copy)."""
        return self._a[: self._n].copy()
