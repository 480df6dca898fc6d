"""The ``Mapper`` protocol every map source implements, and the ground-truth mapper.

A mapper turns LiDAR scans into ``ℓ_sdf`` on a :class:`~gpcbf_gym.grid2d.Grid2D`: a lower bound
on the clearance of the ROBOT DISK (distance to the nearest obstacle minus the robot radius),
negative where nothing certifies the space as free. The refine engine reads ``sdf`` and
re-solves only inside ``MapUpdate.dirty``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS, World

__all__ = ["Mapper", "MapUpdate", "GroundTruthMapper", "ScanError", "parse_scan", "changed_box", "bilinear"]


class ScanError(ValueError):
    """A scan dict that cannot be read at all (wrong type or missing ranges)."""


def parse_scan(scan: dict, state: np.ndarray | None = None):
    """The usable beams of a scan dict (the env's ``info["scan"]``), shared by every mapper.

    A beam is usable when its range is finite and non-negative and its world angle finite.
    Beam angles come from ``angles`` (robot frame) or, without them, from ``points`` and the
    origin. ``hit`` is False for beams with no return within ``range_max``.

    :param scan: dict with ``ranges``, ``angles`` or ``points``, and ``origin`` [x, y, θ] (or,
        without ``origin``, the pose is taken from ``state``); optional ``hit`` and ``range_max``.
    :param state: fallback pose [px, py, θ, ...] (``None``: the origin).
    :returns: ``(n_beams, origin (3,), world angles (k,), ranges (k,), hit (k,))`` for the k
        usable beams; k = 0 (every beam dropped) when the origin or the angles are unusable.
    :raises ScanError: the scan is not a dict or has no ``ranges``.
    """
    if not isinstance(scan, dict):
        raise ScanError(f"scan must be a dict with 'ranges', 'angles', 'origin', got {type(scan).__name__}")
    if "ranges" not in scan:
        raise ScanError(f"scan dict has no 'ranges' (keys: {sorted(scan)})")
    ranges = np.asarray(scan["ranges"], dtype=float).ravel()
    n = ranges.size
    origin = scan.get("origin")
    if origin is None:
        origin = np.zeros(3) if state is None else np.asarray(state, dtype=float).ravel()[:3]
    origin = np.asarray(origin, dtype=float).ravel()
    none = (n, np.zeros(3), np.zeros(0), np.zeros(0), np.zeros(0, bool))
    if origin.size < 3 or not np.all(np.isfinite(origin[:3])):
        return none
    angles = scan.get("angles")
    if angles is not None and np.size(angles) == n:
        world_ang = np.asarray(angles, dtype=float).ravel() + origin[2]
    elif scan.get("points") is not None and np.shape(scan["points"]) == (n, 2):
        d = np.asarray(scan["points"], dtype=float) - origin[:2]
        world_ang = np.arctan2(d[:, 1], d[:, 0])
    else:
        return none
    rmax = scan.get("range_max", np.inf)
    try:
        rmax = float(np.inf if rmax is None else rmax)
    except (TypeError, ValueError):
        raise ScanError(f"scan['range_max'] must be a number, got {rmax!r}") from None
    if np.isnan(rmax) or rmax <= 0:
        raise ScanError(f"scan['range_max'] must be positive, got {rmax}")
    hit = scan.get("hit")
    hit = np.ones(n, bool) if hit is None or np.size(hit) != n else np.asarray(hit, bool).ravel()
    hit = hit & (ranges < rmax)
    ok = np.isfinite(ranges) & (ranges >= 0) & np.isfinite(world_ang)
    return n, origin[:3].copy(), world_ang[ok], ranges[ok], hit[ok]


def changed_box(old: np.ndarray, new: np.ndarray) -> tuple[int, int, int, int] | None:
    """The half-open node box ``(i0, i1, j0, j1)`` bounding where ``new`` differs from ``old``
    (``MapUpdate.dirty``); ``None`` if they are equal."""
    changed = np.argwhere(new != old)
    if not len(changed):
        return None
    (i0, j0), (i1, j1) = changed.min(0), changed.max(0) + 1
    return int(i0), int(i1), int(j0), int(j1)


def bilinear(grid: Grid2D, field: np.ndarray, points: np.ndarray, outside: float) -> np.ndarray:
    """Bilinear interpolation of a nodal ``field`` on ``grid`` at ``points`` (..., 2); ``outside``
    beyond the grid (every mapper's ``query``)."""
    p = np.asarray(points, dtype=float)
    flat = p.reshape(-1, 2)
    dx, dy = grid.spacing
    u = (flat[:, 0] - grid.lo[0]) / dx
    w = (flat[:, 1] - grid.lo[1]) / dy
    inside = (u >= 0) & (u <= grid.shape[0] - 1) & (w >= 0) & (w <= grid.shape[1] - 1)
    i = np.clip(np.floor(u).astype(int), 0, grid.shape[0] - 2)
    j = np.clip(np.floor(w).astype(int), 0, grid.shape[1] - 2)
    fu = np.clip(u - i, 0, 1)
    fw = np.clip(w - j, 0, 1)
    s = field
    val = ((1 - fu) * (1 - fw) * s[i, j] + fu * (1 - fw) * s[i + 1, j]
           + (1 - fu) * fw * s[i, j + 1] + fu * fw * s[i + 1, j + 1])
    return np.where(inside, val, outside).reshape(p.shape[:-1])


@dataclass(frozen=True)
class MapUpdate:
    """What one :meth:`Mapper.update` did.

    :param dirty: node box ``(i0, i1, j0, j1)``, half-open, on ``mapper.grid`` where ``sdf``
        may have changed; ``None`` if nothing changed.
    :param n_beams: beams in the scan. :param n_dropped: beams discarded (NaN/inf/negative
        range, no return, malformed). :param n_surface_points: surface points in the map now.
    :param wall_time_s: time the update took. :param n_refit: local GPs refitted.
    """

    dirty: tuple[int, int, int, int] | None
    n_beams: int
    n_dropped: int
    n_surface_points: int
    wall_time_s: float
    n_refit: int = 0


@runtime_checkable
class Mapper(Protocol):
    grid: Grid2D

    def reset(self) -> None: ...

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate: ...

    @property
    def sdf(self) -> np.ndarray: ...

    def query(self, points: np.ndarray) -> np.ndarray: ...


class GroundTruthMapper:
    """The exact world SDF minus the robot radius (the Oracle baseline's offline map).

    :param world: the world whose obstacles are known. :param grid: the output grid.
    :param robot_radius: radius of the robot disk.
    """

    def __init__(self, world: World, grid: Grid2D, robot_radius: float = JACKAL_RADIUS) -> None:
        self.world = world
        self.grid = grid
        self.robot_radius = float(robot_radius)
        self._sdf = world.signed_distance(grid.points()) - self.robot_radius
        self._fresh = True

    def reset(self) -> None:
        self._fresh = True

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        t0 = time.perf_counter()
        dirty = (0, self.grid.shape[0], 0, self.grid.shape[1]) if self._fresh else None
        self._fresh = False
        n = int(np.size(scan.get("ranges", ()))) if isinstance(scan, dict) else 0
        return MapUpdate(dirty, n, 0, 0, time.perf_counter() - t0)

    @property
    def sdf(self) -> np.ndarray:
        return self._sdf

    def query(self, points: np.ndarray) -> np.ndarray:
        """Exact clearance at ``points``; a non-finite point gets the unsafe value −radius − 1 (as
        the learned mappers answer outside their grid), never NaN."""
        p = np.asarray(points, dtype=float)
        ok = np.all(np.isfinite(p), axis=-1)
        out = np.full(p.shape[:-1], -self.robot_radius - 1.0)
        out[ok] = self.world.signed_distance(p[ok]) - self.robot_radius
        return out
