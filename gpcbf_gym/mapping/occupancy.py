"""The SDF-CBF ("No GP") baseline's mapper: a binary occupancy grid of the raw noisy LiDAR hits and
a Euclidean distance transform (``scipy.ndimage.distance_transform_edt``) for the SDF (paper
section V, baseline 3).

Per scan: every valid hit marks its nearest grid node OCCUPIED (sticky: nothing ever clears it);
every node a beam passes through before its hit (or up to ``max_range_used`` for a beam with no
return in range) is OBSERVED. Then

    ℓ_sdf(node) = min(EDT distance to the nearest occupied node, distance_cap) − robot_radius   if observed and not occupied
    ℓ_sdf(node) = −distance_cap − robot_radius                                                   otherwise (unobserved or occupied)

There is no confidence bound: a hit displaced by noise toward free space makes the map
over-estimate the clearance on the other side of the obstacle, and the node grid is coarser
than the obstacles' outline — which is exactly the failure the paper reports for this baseline.
Like the GP-SDF mapper, unobserved space is unsafe.

``trace_beams`` (scan → world-frame origin, unit directions, ranges, hit mask) and
``observe_beams`` (which hits count, and the nodes the beams pass through) are shared with the iSDF mapper.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from .base import Mapper, MapUpdate, ScanError, bilinear, changed_box, parse_scan

__all__ = ["OccupancyConfig", "OccupancyMapper", "trace_beams", "observed_nodes", "observe_beams", "bilinear"]


def trace_beams(scan: dict, state: np.ndarray | None = None) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read the usable beams of a scan dict (the env's ``info["scan"]``) via
    :func:`~gpcbf_gym.mapping.base.parse_scan`; beams with ``hit`` False (no return within
    ``range_max``) are usable as free evidence only.

    :param scan: dict with ``ranges``, ``angles`` (robot frame) and ``origin`` [x, y, θ] (or,
        without ``origin``, the pose is taken from ``state``); optional ``hit`` and ``range_max``.
    :param state: fallback pose [px, py, θ, ...].
    :returns: ``(n_beams, origin (2,), dirs (k, 2), ranges (k,), hit (k,))`` for the k usable beams.
    :raises ValueError: the scan is not a dict or has no ``ranges``/``angles``.
    """
    if isinstance(scan, dict) and "ranges" in scan and "angles" not in scan:
        raise ScanError(f"scan dict has no 'angles' (keys: {sorted(scan)})")
    n, origin, wa, r, hit = parse_scan(scan, state)
    dirs = np.stack([np.cos(wa), np.sin(wa)], -1)
    return n, origin[:2], dirs, r, hit


def observed_nodes(grid: Grid2D, origin: np.ndarray, dirs: np.ndarray, free_end: np.ndarray) -> np.ndarray:
    """Flat indices of the grid nodes nearest to the points of each beam in ``[0, free_end)``.

    Samples every ``min(spacing)/2`` along each beam, so no node a beam crosses near its centre is
    skipped (a grid-walk would be exact per cell; this is its sampled equivalent on the node grid).

    :param grid: the map grid. :param origin: beam origin (2,). :param dirs: unit directions (k, 2).
    :param free_end: per-beam length of the free part, m (k,).
    """
    step = 0.5 * min(grid.spacing)
    counts = np.ceil(np.maximum(free_end, 0.0) / step).astype(int)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, int)
    beam = np.repeat(np.arange(len(dirs)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    t = (np.arange(total) - first) * step
    pts = origin + t[:, None] * dirs[beam]
    lo, hi = np.asarray(grid.lo), np.asarray(grid.hi)
    inside = np.all((pts >= lo - 1e-9) & (pts <= hi + 1e-9), axis=1)
    ij = grid.index_of(pts[inside])
    return np.unique(ij[:, 0] * grid.shape[1] + ij[:, 1])


def observe_beams(grid: Grid2D, origin: np.ndarray, dirs: np.ndarray, r: np.ndarray, hit: np.ndarray,
                  max_range_used: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The free evidence of a scan: which hits are used, and the grid nodes the beams observe.

    A hit farther than ``max_range_used`` is not used; its beam (like one without a return) is
    free space up to ``max_range_used``. A used hit's beam is free up to half a cell short of it,
    so the node holding the hit is not marked free by its own beam.

    :returns: ``(used_hit (k,), flat indices of the observed nodes)``.
    """
    cap_r = np.inf if max_range_used is None else max_range_used
    used = hit & (r <= cap_r)
    free_end = np.where(used, np.maximum(r - 0.5 * max(grid.spacing), 0.0), np.minimum(r, cap_r))
    return used, observed_nodes(grid, origin, dirs, free_end)


@dataclass(frozen=True)
class OccupancyConfig:
    """Parameters of the occupancy + distance-transform mapper.

    :param distance_cap: saturation distance, m (the GP-SDF mapper's default, for a like-for-like
        comparison: the refine engine needs clearance up to about the braking distance).
    :param max_range_used: beams are used up to this range, m (``None``: the full range). A
        longer beam gives free evidence up to it and no hit (as in the GP-SDF mapper).
    """

    distance_cap: float = 1.5
    max_range_used: float | None = 8.0

    def __post_init__(self) -> None:
        if not self.distance_cap > 0:
            raise ValueError(f"distance_cap must be positive, got {self.distance_cap}")
        if self.max_range_used is not None and not self.max_range_used > 0:
            raise ValueError(f"max_range_used must be positive or None, got {self.max_range_used}")

    @classmethod
    def paper(cls, **overrides) -> "OccupancyConfig":
        """Defaults matched to the GP-SDF mapper's (the paper gives no numbers for this baseline)."""
        return replace(cls(), **overrides)


class OccupancyMapper(Mapper):
    """Binary occupancy of raw hits + EDT → ℓ_sdf on ``grid`` (a :class:`~gpcbf_gym.mapping.Mapper`).

    :param grid: the output grid. :param config: see :class:`OccupancyConfig`.
    :param robot_radius: radius of the robot disk subtracted from the distance.
    """

    #: each update rebuilds the EDT at once: nothing to pipeline or defer
    supports_pipelining = False
    supports_lazy = False

    def __init__(self, grid: Grid2D, config: OccupancyConfig | None = None, robot_radius: float = JACKAL_RADIUS) -> None:
        self.grid = grid
        self.config = config if config is not None else OccupancyConfig.paper()
        self.robot_radius = float(robot_radius)
        self.reset()

    def reset(self) -> None:
        """Forget everything: nothing observed, ℓ = −cap − radius everywhere."""
        self.occupied = np.zeros(self.grid.shape, bool)
        self.observed = np.zeros(self.grid.shape, bool)
        self.distance = np.full(self.grid.shape, np.inf)
        self._sdf = np.full(self.grid.shape, -self.config.distance_cap - self.robot_radius)
        self.n_updates = 0

    @property
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on ``grid`` (float64)."""
        return self._sdf

    def update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate:
        """Fold one scan into the occupancy grid and recompute the distance transform."""
        t0 = time.perf_counter()
        c = self.config
        n, origin, dirs, r, hit = trace_beams(scan, state)
        n_drop = n - len(r)
        if len(r) == 0:
            return MapUpdate(None, n, n_drop, int(self.occupied.sum()), time.perf_counter() - t0)
        use_hit, obs = observe_beams(self.grid, origin, dirs, r, hit, c.max_range_used)
        self.observed.flat[obs] = True
        pts = origin + r[use_hit, None] * dirs[use_hit]
        lo, hi = np.asarray(self.grid.lo), np.asarray(self.grid.hi)
        inside = np.all((pts >= lo - 0.5 * np.asarray(self.grid.spacing)) & (pts <= hi + 0.5 * np.asarray(self.grid.spacing)), axis=1)
        ij = self.grid.index_of(pts[inside])
        self.occupied[ij[:, 0], ij[:, 1]] = True
        self.n_updates += 1
        if self.occupied.any():
            self.distance = ndimage.distance_transform_edt(~self.occupied, sampling=self.grid.spacing)
        new = np.where(self.observed & ~self.occupied, np.minimum(self.distance, c.distance_cap), -c.distance_cap)
        new = new - self.robot_radius
        dirty = changed_box(self._sdf, new)
        self._sdf = new
        return MapUpdate(dirty, n, n_drop, int(self.occupied.sum()), time.perf_counter() - t0)

    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary points by bilinear interpolation of :attr:`sdf`; outside: unsafe."""
        return bilinear(self.grid, self._sdf, points, -self.config.distance_cap - self.robot_radius)
