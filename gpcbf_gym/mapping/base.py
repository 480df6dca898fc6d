"""The ``Mapper`` contract every map source implements, and the ground-truth mapper.

A mapper turns LiDAR scans into ``ℓ_sdf`` on a :class:`~gpcbf_gym.grid2d.Grid2D`: a lower bound
on the clearance of the ROBOT DISK (distance to the nearest obstacle minus the robot radius),
negative where nothing certifies the space as free. The refine engine reads ``sdf`` and
re-solves only inside ``MapUpdate.dirty``.
"""
from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import ClassVar, Optional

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


#: capability flag → the methods a mapper declaring it overrides
_CAPABILITIES = {
    "supports_pipelining": ("begin_update", "flush", "pending"),
    "supports_lazy": ("fuse", "refresh", "stale"),
}


class Mapper(abc.ABC):
    """What the safety filter needs of a map source: scans in, ``ℓ_sdf`` on ``grid`` out.

    An abstract base class rather than a ``typing.Protocol``: the optional capabilities need
    defaults that a mapper inherits (as stable-baselines3's ``BaseCallback`` gives its no-op
    hooks), a mapper missing a required method fails when it is built rather than mid-episode,
    and the filter reads a declared flag instead of asking ``hasattr``. Subclass it.

    Required (abstract): the attribute ``grid`` (the :class:`~gpcbf_gym.grid2d.Grid2D` that
    ``sdf`` lives on, set in ``__init__``), :meth:`reset`, :meth:`update`, :attr:`sdf` and
    :meth:`query`. Optional: the attribute ``observed`` (None here).

    Optional capabilities, each a class flag (``False`` here) with default methods:

    * ``supports_pipelining``: :meth:`begin_update` starts mapping a scan and returns before
      ``sdf`` changes, :meth:`flush` completes it, :attr:`pending` says one is begun. The filter
      then lets the mapper's work overlap the env step (``SchedulerConfig.async_map``). Without
      it every scan is mapped with :meth:`update`.
    * ``supports_lazy``: :meth:`fuse` folds a scan into the model without rebuilding ``sdf``,
      :meth:`refresh` rebuilds it for the scans fused since, :attr:`stale` says some are not in
      ``sdf`` yet. The filter then builds only the maps a refine reads
      (``SchedulerConfig.lazy_map``). Without it every scan is mapped fully.

    A subclass that sets a flag must override that capability's methods (checked when the
    class is defined). The defaults describe a mapper without the capability: nothing is ever
    pending or stale, :meth:`flush` and :meth:`refresh` have nothing to complete, and
    :meth:`begin_update` and :meth:`fuse` raise ``NotImplementedError``.
    """

    supports_pipelining: ClassVar[bool] = False
    supports_lazy: ClassVar[bool] = False
    grid: Grid2D
    #: the ``grid`` nodes a beam has observed, where the map keeps track of them (None: it does
    #: not); a planner charges for the nodes not observed yet
    observed: Optional[np.ndarray] = None

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for flag, names in _CAPABILITIES.items():
            missing = [n for n in names if getattr(cls, flag) and getattr(cls, n) is getattr(Mapper, n)]
            if missing:
                raise TypeError(f"{cls.__name__} declares {flag} but does not override {', '.join(missing)}")

    # --- required ------------------------------------------------------------------------
    @abc.abstractmethod
    def reset(self) -> None:
        """Forget every scan: the next episode starts unmapped."""

    @abc.abstractmethod
    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        """Fold one scan into the map and rebuild ``sdf``.

        :param scan: the env's ``info["scan"]`` (see :func:`parse_scan`).
        :param state: the robot state when the scan was taken.
        :returns: what changed (``dirty`` None: nothing).
        """

    @property
    @abc.abstractmethod
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on ``grid`` nodes, shape ``grid.shape``: finite, negative where not certified free."""

    @abc.abstractmethod
    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary ``points`` (..., 2), m; a point off the map gets a negative value.

        :param points: world positions, last axis (x, y).
        """

    # --- a new world ------------------------------------------------------------------------
    def follow_world(self, world: World) -> None:
        """The env's world changed at a reset; ``grid`` stays (it spans the env's ``map_bounds``).

        A mapper learned from scans has nothing of the old world but its map, which
        :meth:`reset` forgets, so the default does nothing. A mapper built from a world's
        ground truth overrides it to take the new one.

        :param world: the env's new world.
        """

    # --- pipelined updates (supports_pipelining) -------------------------------------------
    def begin_update(self, scan: dict, state: np.ndarray) -> Optional[MapUpdate]:
        """Start mapping ``scan``; ``sdf`` changes at the next :meth:`flush`.

        :param scan: as for :meth:`update`. :param state: as for :meth:`update`.
        :returns: what an earlier begun update, completed first, did; else None.
        """
        raise NotImplementedError(f"{type(self).__name__} does not pipeline its updates (supports_pipelining is False)")

    def flush(self) -> Optional[MapUpdate]:
        """Complete a begun update and return what it did; None when nothing is pending."""
        return None

    @property
    def pending(self) -> bool:
        """Whether a :meth:`begin_update` awaits its :meth:`flush`."""
        return False

    # --- lazy maps (supports_lazy) ---------------------------------------------------------
    def fuse(self, scan: dict, state: np.ndarray) -> Optional[MapUpdate]:
        """Fold ``scan`` into the model without rebuilding ``sdf`` (:meth:`refresh` does).

        :param scan: as for :meth:`update`. :param state: as for :meth:`update`.
        :returns: what a begun update, completed first, did; else None.
        """
        raise NotImplementedError(f"{type(self).__name__} has no lazy map (supports_lazy is False)")

    def refresh(self) -> Optional[MapUpdate]:
        """Rebuild ``sdf`` for the scans fused since it was built; None when nothing changed."""
        return None

    @property
    def stale(self) -> bool:
        """Whether fused scans are not in ``sdf`` yet."""
        return False


class GroundTruthMapper(Mapper):
    """The exact world SDF minus the robot radius (the Oracle baseline's offline map).

    :param world: the world whose obstacles are known. :param grid: the output grid.
    :param robot_radius: radius of the robot disk.
    """

    #: the map is known in advance: nothing to pipeline or defer
    supports_pipelining = False
    supports_lazy = False

    def __init__(self, world: World, grid: Grid2D, robot_radius: float = JACKAL_RADIUS) -> None:
        self.world = world
        self.grid = grid
        self.robot_radius = float(robot_radius)
        self._sdf = world.signed_distance(grid.points()) - self.robot_radius
        self._fresh = True

    def reset(self) -> None:
        """The next update hands the (fixed) map over again."""
        self._fresh = True

    def follow_world(self, world: World) -> None:
        """Take ``world``'s exact SDF on the same grid (the env drew a new world).

        :param world: the new world.
        """
        self.world = world
        self._sdf = world.signed_distance(self.grid.points()) - self.robot_radius
        self._fresh = True

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        """The whole grid is dirty on the first update after a reset, nothing after it.

        :param scan: only its beam count is read. :param state: not read.
        """
        t0 = time.perf_counter()
        dirty = (0, self.grid.shape[0], 0, self.grid.shape[1]) if self._fresh else None
        self._fresh = False
        n = int(np.size(scan.get("ranges", ()))) if isinstance(scan, dict) else 0
        return MapUpdate(dirty, n, 0, 0, time.perf_counter() - t0)

    @property
    def sdf(self) -> np.ndarray:
        """The exact clearance on the grid nodes."""
        return self._sdf

    def query(self, points: np.ndarray) -> np.ndarray:
        """Exact clearance at ``points``; a non-finite point gets the unsafe value −radius − 1 (as
        the learned mappers answer outside their grid), never NaN."""
        p = np.asarray(points, dtype=float)
        ok = np.all(np.isfinite(p), axis=-1)
        out = np.full(p.shape[:-1], -self.robot_radius - 1.0)
        out[ok] = self.world.signed_distance(p[ok]) - self.robot_radius
        return out
