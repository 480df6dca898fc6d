"""The larger of two lower bounds: :class:`BoundUnion`.

Two mappers on one grid, each with ``ℓ_sdf`` a lower bound on the robot disk's clearance: their
maximum is one too, and it only grows where both do (Assumption 2). GP-CBF's map (the method
``gpcbf``, :func:`gp_free_space_mapper`) is the GP-SDF mapper and a
:class:`~gpcbf_gym.mapping.free_space.FreeSpaceMapper` joined so: the GP's bound where it reaches
further, the beams' where the BHM smooths thin obstacles away.

The union maps every scan synchronously (no pipelining: reading the primary's map mid-update
would complete it early). A lazy primary's ``fuse`` / ``refresh`` are forwarded (``supports_lazy``
follows the primary's), and the secondary (cheap) folds each scan in as it comes; the maximum is
rebuilt when the primary's map is.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from .base import Mapper, MapUpdate, changed_box
from .cells import union_box

__all__ = ["BoundUnion", "gp_free_space_mapper"]


class BoundUnion(Mapper):
    """``ℓ_sdf = max(primary.sdf, secondary.sdf)`` on their common grid.

    :param primary: the mapper whose lazy updates the union forwards (e.g. the GP-SDF mapper).
    :param secondary: a mapper updated with every scan (its own ``update``).
    :raises ValueError: the two grids differ.
    """

    supports_pipelining = False
    #: declared so that the lazy methods exist; each union reports its primary's (``__init__``)
    supports_lazy = True

    def __init__(self, primary: Mapper, secondary: Mapper) -> None:
        if primary.grid != secondary.grid:
            raise ValueError(f"BoundUnion: the mappers' grids differ ({primary.grid} and {secondary.grid})")
        self.primary, self.secondary = primary, secondary
        self.grid = primary.grid
        self.supports_lazy = bool(primary.supports_lazy)
        self.robot_radius = getattr(primary, "robot_radius", getattr(secondary, "robot_radius", None))
        self.config = getattr(primary, "config", None)
        self._box = None  # where the secondary changed since the maximum was last rebuilt
        self._n_beams = 0
        self._sdf = np.maximum(primary.sdf, secondary.sdf)

    @property
    def observed(self):
        """The nodes either mapper has observed (None when neither keeps track)."""
        a, b = self.primary.observed, self.secondary.observed
        if a is None or b is None:
            return a if b is None else b
        return a | b

    def reset(self) -> None:
        """Both mappers forget every scan."""
        self.primary.reset()
        self.secondary.reset()
        self._box = None
        self._sdf = np.maximum(self.primary.sdf, self.secondary.sdf)

    def follow_world(self, world) -> None:
        """Both mappers take the env's new world."""
        self.primary.follow_world(world)
        self.secondary.follow_world(world)

    @property
    def sdf(self) -> np.ndarray:
        """The larger of the two bounds, as of the last rebuild."""
        return self._sdf

    def query(self, points: np.ndarray) -> np.ndarray:
        """The larger of the two mappers' bounds at ``points``."""
        return np.maximum(self.primary.query(points), self.secondary.query(points))

    # --- joining ---------------------------------------------------------------------------
    def _second(self, scan: dict, state: np.ndarray) -> None:
        upd = self.secondary.update(scan, state)
        self._n_beams = upd.n_beams
        if upd.dirty is not None:
            self._box = union_box(self._box, upd.dirty)

    def _joined(self, upd: Optional[MapUpdate], t0: float) -> Optional[MapUpdate]:
        """Rebuild the maximum after ``upd`` (the primary's, or None) and the secondary's changes."""
        if upd is None and self._box is None:
            return None
        old = self._sdf
        self._sdf = np.maximum(self.primary.sdf, self.secondary.sdf)
        self._box = None
        dirty = changed_box(old, self._sdf)
        if upd is None:
            return MapUpdate(dirty, self._n_beams, 0, 0, time.perf_counter() - t0)
        return MapUpdate(dirty, upd.n_beams, upd.n_dropped, upd.n_surface_points, upd.wall_time_s
                         + (time.perf_counter() - t0), upd.n_refit)

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        """Fold ``scan`` into both mappers and rebuild the maximum."""
        t0 = time.perf_counter()
        self._second(scan, state)
        upd = self.primary.update(scan, state)
        out = self._joined(upd, t0)
        return out if out is not None else MapUpdate(None, upd.n_beams, upd.n_dropped, upd.n_surface_points,
                                                     time.perf_counter() - t0, upd.n_refit)

    # --- lazy (forwarded) ----------------------------------------------------------------------
    def fuse(self, scan: dict, state: np.ndarray) -> Optional[MapUpdate]:
        """The primary fuses ``scan`` (its map not rebuilt), the secondary maps it."""
        if not self.supports_lazy:
            raise NotImplementedError(f"BoundUnion of a {type(self.primary).__name__} has no lazy map")
        t0 = time.perf_counter()
        self._second(scan, state)
        done = self.primary.fuse(scan, state)
        return self._joined(done, t0) if done is not None else None

    def refresh(self) -> Optional[MapUpdate]:
        """The primary rebuilds its map; the maximum is rebuilt with the secondary's."""
        if not self.supports_lazy:
            return None
        t0 = time.perf_counter()
        return self._joined(self.primary.refresh(), t0)

    @property
    def stale(self) -> bool:
        """Scans fused since the maximum was rebuilt."""
        return self._box is not None or (self.supports_lazy and self.primary.stale)


def gp_free_space_mapper(base_env, grid, mapper_config) -> BoundUnion:
    """GP-CBF's mapper: the GP-SDF mapper (``mapper_config``, a ``GPSDFConfig``) joined with a
    free-space mapper of the same distance cap and monotone rule (``FreeSpaceConfig.alongside``).

    :param base_env: the env (unused; the part signature of ``build_gpcbf_filter``).
    :param grid: the map grid. :param mapper_config: the GP-SDF mapper's config.
    """
    from .free_space import FreeSpaceConfig, FreeSpaceMapper
    from .gp_sdf import GPSDFMapper

    return BoundUnion(GPSDFMapper(grid, mapper_config), FreeSpaceMapper(grid, FreeSpaceConfig.alongside(mapper_config)))
