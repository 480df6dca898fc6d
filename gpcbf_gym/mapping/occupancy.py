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

The same map serves the planning policy (:class:`~gpcbf_gym.policies.PlannerPolicy`), with
:meth:`OccupancyConfig.navigation`: a node turns occupied after ``hit_threshold`` scans with a
return in it (one noisy return is not a wall), the map's bounds are walls, unobserved space is
traversable (a planner heads for goals it has not seen; a filter covers what it misses), and the
beams mark what they observe more cheaply (``observe="ray"``: every ``observe_beam_stride``-th
beam, sampled once per cell up to one cell short of its hit).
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

#: how a scan's beams mark the nodes they observe (``OccupancyConfig.observe``)
OBSERVE_MODES = ("free_end", "ray")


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
    :param max_range_used: beams are used up to this range, m (``None``: the full range). With
        ``observe="free_end"`` a longer beam gives free evidence up to it and no hit (as in the
        GP-SDF mapper); with ``"ray"`` every hit counts and this caps only how far a beam observes.
    :param hit_threshold: scans with a return in a node that make it occupied (once occupied it
        stays so).
    :param walls: the grid's border nodes are occupied from the start (the map's bounds are walls).
    :param unobserved: ``"unsafe"``: ℓ = −cap − radius on nodes no beam observed (a safety
        filter's map); ``"free"``: their EDT distance, as if observed (a planner's map).
    :param observe: ``"free_end"``: every beam observes the nodes every half cell up to half a cell
        short of its hit; ``"ray"``: every ``observe_beam_stride``-th beam observes the nodes once
        per cell up to one cell short of its hit (that point included), or at the samples short of
        ``max_range_used``.
    :param observe_beam_stride: with ``observe="ray"``, the stride over the beams.
    """

    distance_cap: float = 1.5
    max_range_used: float | None = 8.0
    hit_threshold: int = 1
    walls: bool = False
    unobserved: str = "unsafe"
    observe: str = "free_end"
    observe_beam_stride: int = 1

    def __post_init__(self) -> None:
        if not self.distance_cap > 0 or not np.isfinite(self.distance_cap):
            raise ValueError(f"distance_cap must be positive and finite, got {self.distance_cap}")
        if self.max_range_used is not None and not self.max_range_used > 0:
            raise ValueError(f"max_range_used must be positive or None, got {self.max_range_used}")
        for name in ("hit_threshold", "observe_beam_stride"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.unobserved not in ("unsafe", "free"):
            raise ValueError(f"unobserved must be 'unsafe' or 'free', got {self.unobserved!r}")
        if self.observe not in OBSERVE_MODES:
            raise ValueError(f"observe must be one of {OBSERVE_MODES}, got {self.observe!r}")

    @classmethod
    def paper(cls, **overrides) -> "OccupancyConfig":
        """Defaults matched to the GP-SDF mapper's (the paper gives no numbers for this baseline)."""
        return replace(cls(), **overrides)

    @classmethod
    def navigation(cls, **overrides) -> "OccupancyConfig":
        """A planner's map: two scans make a node occupied, the bounds are walls, unobserved
        space is traversable, every 8th beam marks what it observes up to 8 m."""
        return replace(cls(hit_threshold=2, walls=True, unobserved="free", observe="ray", observe_beam_stride=8), **overrides)


class OccupancyMapper(Mapper):
    """Occupancy of raw hits + EDT → ℓ_sdf on ``grid`` (a :class:`~gpcbf_gym.mapping.Mapper`).

    :param grid: the output grid. :param config: see :class:`OccupancyConfig`.
    :param robot_radius: radius of the robot disk subtracted from the distance.

    ``occupied``, ``observed``, ``hits`` (scans with a return, per node) and ``distance`` (the EDT
    to the nearest occupied node, m) are on ``grid``.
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
        """Forget everything: nothing observed, nothing occupied but the walls (``walls``)."""
        self.occupied = np.zeros(self.grid.shape, bool)
        if self.config.walls:
            self.occupied[0, :] = self.occupied[-1, :] = self.occupied[:, 0] = self.occupied[:, -1] = True
        self.observed = np.zeros(self.grid.shape, bool)
        self.hits = np.zeros(self.grid.shape, np.int32)
        self.distance = np.full(self.grid.shape, np.inf)
        if self.occupied.any():
            self.distance = ndimage.distance_transform_edt(~self.occupied, sampling=self.grid.spacing)
        self._sdf = self._ell()
        self.n_updates = 0

    def _ell(self) -> np.ndarray:
        c = self.config
        known = ~self.occupied if c.unobserved == "free" else self.observed & ~self.occupied
        return np.where(known, np.minimum(self.distance, c.distance_cap), -c.distance_cap) - self.robot_radius

    @property
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on ``grid`` (float64)."""
        return self._sdf

    def _flat_nearest(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Flat indices of the nodes nearest to (px, py), clamped (:meth:`Grid2D.index_of`): a point
        beyond the bounds lands on the border node."""
        ij = self.grid.index_of(np.stack([px, py], axis=-1))
        return ij[..., 0] * self.grid.shape[1] + ij[..., 1]

    def _observe_rays(self, origin: np.ndarray, dirs: np.ndarray, r: np.ndarray, hit: np.ndarray) -> None:
        c = self.config
        step = float(min(self.grid.spacing))
        reach_cap = np.inf if c.max_range_used is None else c.max_range_used
        k = slice(None, None, c.observe_beam_stride)
        reach = np.minimum(np.where(hit[k], r[k] - step, r[k]), reach_cap)
        ts = np.arange(0.0, reach_cap if np.isfinite(reach_cap) else float(np.max(r, initial=0.0)) + step, step)
        # samples past a beam's reach collapse onto its end point (observed anyway): no masking
        t = np.minimum(ts[None, :], reach[:, None])
        d = dirs[k]
        self.observed.flat[self._flat_nearest(origin[0] + t * d[:, 0, None], origin[1] + t * d[:, 1, None])] = True

    def update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate:
        """Fold one scan into the occupancy grid and recompute the distance transform."""
        t0 = time.perf_counter()
        c = self.config
        n, origin, dirs, r, hit = trace_beams(scan, state)
        n_drop = n - len(r)
        if len(r) == 0:
            return MapUpdate(None, n, n_drop, int(self.occupied.sum()), time.perf_counter() - t0)
        if c.observe == "ray":
            self._observe_rays(origin, dirs, r, hit)
            pts = origin + r[hit, None] * dirs[hit]
            cells = np.unique(self._flat_nearest(pts[:, 0], pts[:, 1]))
        else:
            use_hit, obs = observe_beams(self.grid, origin, dirs, r, hit, c.max_range_used)
            self.observed.flat[obs] = True
            pts = origin + r[use_hit, None] * dirs[use_hit]
            lo, hi = np.asarray(self.grid.lo), np.asarray(self.grid.hi)
            inside = np.all((pts >= lo - 0.5 * np.asarray(self.grid.spacing)) & (pts <= hi + 0.5 * np.asarray(self.grid.spacing)), axis=1)
            ij = self.grid.index_of(pts[inside])
            cells = np.unique(ij[:, 0] * self.grid.shape[1] + ij[:, 1])
        self.hits.flat[cells] += 1  # once per scan however many beams return from the node
        new = cells[(self.hits.flat[cells] >= c.hit_threshold) & ~self.occupied.flat[cells]]
        self.occupied.flat[new] = True
        self.n_updates += 1
        if new.size:  # the distances change only with the occupied nodes
            self.distance = ndimage.distance_transform_edt(~self.occupied, sampling=self.grid.spacing)
        ell = self._ell()
        dirty = changed_box(self._sdf, ell)
        self._sdf = ell
        return MapUpdate(dirty, n, n_drop, int(self.occupied.sum()), time.perf_counter() - t0)

    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary points by bilinear interpolation of :attr:`sdf`; outside: unsafe."""
        return bilinear(self.grid, self._sdf, points, -self.config.distance_cap - self.robot_radius)
