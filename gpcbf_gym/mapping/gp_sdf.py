"""The GP-SDF mapper of section IV-A: LiDAR scans → BHM occupancy → surface points → local
Log-GPIS → the conservative clearance bound ℓ_sdf of eq. (15), on the world's 2-D grid.

This module is the mapper's pipeline and state; each step lives in its own module:

1. ``beams.py``: scan → samples, an occupied one at every valid hit and free ones along each beam.
2. ``bhm.py``: the sequential BHM update (the posterior becomes the next prior). The hits also
   go into the hit cap (``bound.py``).
3. ``cells.py``, ``local_gps.py``, ``surface.py``: the world is tiled into local domains (cells); a
   cell whose fine field depends on a changed hinge re-evaluates q = P(free), and if its
   certified mask q ≥ τ changed, its q = τ contour gives its surface points and its local
   Log-GPIS is refitted.
4. ``field_kernel.py``: each refitted local GP is evaluated on the grid nodes within
   ``distance_cap`` of its cell that q certifies (nodes certified later are filled lazily), by
   kernels JAX runs in the background.
5. ``bound.py``: eq. (15) on the nodes that changed, minus the robot radius, with the monotone
   rule (Assumption 2) and the hit cap.

:meth:`GPSDFMapper.update` runs all five; :meth:`~GPSDFMapper.begin_update` runs 1–3 and
:meth:`~GPSDFMapper.flush` 4–5, so a caller can work while the kernels run; :meth:`~GPSDFMapper.fuse`
runs 1–2 only, and :meth:`~GPSDFMapper.refresh` runs 3–5 once for every scan fused since.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from . import bhm as _bhm
from . import log_gpis as _lg
from .base import Mapper, MapUpdate, ScanError, bilinear
from .beams import beam_samples
from .bound import HitCap, model_bound, node_bound
from .cells import CellTiling, union_box
from .field_kernel import CellField, FieldKernel
from .gp_sdf_config import GPSDFConfig
from .local_gps import LocalGPs

__all__ = ["GPSDFConfig", "GPSDFMapper", "ScanError"]


def _merged(a: MapUpdate | None, b: MapUpdate) -> MapUpdate:
    """Two consecutive updates as one: the union of their dirty boxes, summed counts, and the
    later surface-point count."""
    if a is None:
        return b
    return MapUpdate(union_box(a.dirty, b.dirty), a.n_beams + b.n_beams, a.n_dropped + b.n_dropped,
                     b.n_surface_points, a.wall_time_s + b.wall_time_s, a.n_refit + b.n_refit)


class GPSDFMapper(Mapper):
    """GP-SDF mapper (BHM + local Log-GPIS + eq. (15)) on ``grid``.

    :param grid: the output grid (usually ``Grid2D.from_bounds(world.bounds, resolution)``).
    :param config: see :class:`GPSDFConfig`.
    :param robot_radius: radius of the robot disk subtracted from the distance bound.
    """

    #: begin_update / flush / pending: the GP kernels run while the caller steps the env
    supports_pipelining = True
    #: fuse / refresh / stale: a scan goes into the BHM at once, steps 3–5 when ℓ_sdf is read
    supports_lazy = True

    def __init__(self, grid: Grid2D, config: GPSDFConfig | None = None, robot_radius: float = JACKAL_RADIUS) -> None:
        self.grid = grid
        self.config = config if config is not None else GPSDFConfig.paper()
        self.robot_radius = float(robot_radius)
        c = self.config
        if c.monotone_floor <= -self.robot_radius:
            # below −radius ℓ may come from the occupied branch, which no later evidence may be held under
            raise ValueError(f"GPSDFConfig.monotone_floor ({c.monotone_floor} m) must be above −robot_radius "
                             f"({-self.robot_radius} m)")
        self._lattice = _bhm.HingeLattice.covering(grid.lo, grid.hi, c.hinge_spacing, c.rbf_scale)
        self._cells = CellTiling(grid, c, self._lattice, _lg.NODE_CHUNK)
        self._kernel = FieldKernel(c, self._cells.m_pad)
        self._hits = HitCap(grid, c, self.robot_radius)
        self._gps = LocalGPs(self._cells, c)
        # one caller at a time (reentrant): a reader on another thread (a robot's dashboard) could
        # otherwise complete an update between begin_update and flush, and update() lost its report
        self._lock = threading.RLock()
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget everything: the prior BHM, no surface points, ℓ = −cap − radius everywhere."""
        with self._lock:
            self._reset()

    def _reset(self) -> None:
        c = self.config
        self._state = _bhm.BHMState.prior(self._lattice, c.prior_var)
        self._gps.reset()
        self._sdf = np.full(self.grid.shape, -c.distance_cap - self.robot_radius)
        self._hits.reset()
        self._rng = np.random.default_rng(c.seed)
        # a begun update: (cells to recompute with their certified masks, refitted cells,
        # n_beams, n_dropped, seconds so far); see begin_update / flush
        self._pending = None
        # scans fused into the BHM (see fuse) whose steps 3–5 have not run yet: (touched hinges,
        # n_beams, n_dropped, noise std, seconds so far), or None
        self._stale = None
        # what updates completed by a reader (sdf, query, ...) did: reported by the next call that
        # returns a MapUpdate, so a caller handing maps on (the filter) loses none
        self._unreported = None
        self.n_updates = 0  # scans fused into the BHM
        self.n_builds = 0  # steps 3–5 run (once per update; for fused scans, once per refresh)

    @property
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on ``grid`` (shape ``grid.shape``, float64): clearance lower bound of the robot disk.

        The map as last built: a pending :meth:`begin_update` is completed first (what it did is
        reported by the next :meth:`flush`/:meth:`update`, as if it had been completed there), but
        scans only :meth:`fuse`-d since are not folded in (:meth:`refresh` does that). So reading
        the map never changes what the mapper does next: an episode is the same with or without
        a reader. (The array is the mapper's own, written in place by later updates.)"""
        with self._lock:
            self._complete_quietly()
            return self._sdf

    @property
    def pending(self) -> bool:
        """Whether a :meth:`begin_update` has not been completed by :meth:`flush` yet."""
        return self._pending is not None

    @property
    def stale(self) -> bool:
        """Whether scans taken by :meth:`fuse` are not in :attr:`sdf` yet (:meth:`refresh`,
        :meth:`begin_update` or :meth:`update` folds them in)."""
        return self._stale is not None

    @property
    def surface_points(self) -> np.ndarray:
        """The surface points of the map as last built, (n, 2) (see :attr:`sdf`)."""
        with self._lock:
            self._complete_quietly()
            return self._surface_points()

    def _surface_points(self) -> np.ndarray:
        return self._gps.surface_points()

    # ---------------------------------------------------------------- update
    def update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate:
        """Fold one scan into the map; see the module docstring for the steps. A pending
        :meth:`begin_update` is completed first, and what it changed is reported too.

        :param scan: the env's ``info["scan"]`` dict (see :func:`~gpcbf_gym.mapping.base.parse_scan`).
        :param state: the robot state [px, py, θ, ...], the pose of a scan without ``origin``.
        :raises ScanError: the scan cannot be read at all.
        """
        with self._lock:
            earlier = self.begin_update(scan, state)
            return _merged(earlier, self.flush())

    def begin_update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate | None:
        """The first half of :meth:`update`, steps 1–3: the BHM update and the refits, whose GP
        kernels JAX runs in the background. :attr:`sdf` does not change until :meth:`flush`
        (steps 4–5) combines them, so a caller can do other work, e.g. step an env, while the
        kernels run. ``begin_update`` then ``flush`` gives exactly what ``update`` gives.
        Scans taken by :meth:`fuse` before are folded in by the same refits.

        :param scan: as for :meth:`update`.
        :param state: as for :meth:`update`.
        :returns: what a pending update, completed first, did (see :meth:`flush`); else None.
        """
        with self._lock:
            earlier = self.flush()
            with _lg.single_thread_blas():
                self._fuse(scan, state)
                self._pending = self._begin()
            return earlier

    def fuse(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate | None:
        """Steps 1–2 only: the scan's samples go into the BHM (and its hits into the hit cap),
        but the surface, the local GPs and eq. (15) (steps 3–5, most of an update's cost) are
        left for later: the next :meth:`begin_update`/:meth:`update`/:meth:`refresh` runs them
        once for all the scans fused since (a read of :attr:`sdf` does not). For a caller that reads
        ℓ_sdf less often than it has scans (the filter's refine reads it at 3 Hz, scans come
        at 10 Hz). Every scan still counts in the posterior, in order, bit for bit as with
        ``update``, and so does the hit cap. The map built then is not bit for bit the one a
        sequence of ``update`` calls builds: a local GP is refitted when its cell's certified
        mask changed since its last fit, so it is fitted on the newer posterior, and the monotone
        rule compares with fewer intermediate maps. Both are sound lower bounds by the same
        argument (eq. (15) of the current model, the hit cap over it).

        :param scan: as for :meth:`update`.
        :param state: as for :meth:`update`.
        :returns: what a pending :meth:`begin_update`, completed first, did; else None.
        """
        with self._lock:
            earlier = self.flush()
            with _lg.single_thread_blas():
                self._fuse(scan, state)
            return earlier

    def refresh(self) -> MapUpdate | None:
        """Bring :attr:`sdf` up to date: complete a pending :meth:`begin_update` and run steps
        3–5 for the scans :meth:`fuse` took since. Returns what changed (None: nothing to do)."""
        with self._lock:
            earlier = self.flush()
            if self._stale is None:
                return earlier
            with _lg.single_thread_blas():
                self._pending = self._begin()
            return _merged(earlier, self.flush())

    def flush(self) -> MapUpdate | None:
        """Complete a pending :meth:`begin_update` (waits for its GP kernels) and return what it
        did, with what updates completed by readers since did; ``None`` if nothing is pending
        or unreported. Scans only fused stay as they are."""
        with self._lock:
            done, self._unreported = self._unreported, None
            upd = self._flush()
            return done if upd is None else _merged(done, upd)

    def _flush(self) -> MapUpdate | None:
        pending, self._pending = self._pending, None
        if pending is None:
            return None
        with _lg.single_thread_blas():
            return self._finish(*pending)

    def _complete_quietly(self) -> None:
        """For readers: complete a pending update and keep what it did for the next report."""
        self._unreported = self.flush()  # flush merges what was unreported already

    def _fuse(self, scan: dict, state: np.ndarray | None) -> None:
        """Steps 1–2 for one scan; what it touched is added to ``_stale`` for :meth:`_begin`."""
        t0 = time.perf_counter()
        c = self.config
        s = beam_samples(c, scan, state, self._rng)
        touched = np.zeros(0, dtype=np.int64)
        if len(s.points):
            self._stamp_hits(s.hits, s.noise_std)
            idx, phi = _bhm.sparse_features(self._lattice, s.points)
            self._state, touched = _bhm.bhm_update(self._state, idx, phi, s.occupied, s.weight, c.bhm_iterations)
            self.n_updates += 1
        seconds = time.perf_counter() - t0
        if self._stale is None:
            self._stale = (touched, s.n_beams, s.n_dropped, s.noise_std, seconds)
        else:  # several fused scans: their hinges together; the largest noise (wider variances)
            t_old, n_old, d_old, noise_old, s_old = self._stale
            self._stale = (np.union1d(t_old, touched), n_old + s.n_beams, d_old + s.n_dropped,
                           max(noise_old, s.noise_std), s_old + seconds)

    def _stamp_hits(self, hits: np.ndarray, noise: float) -> None:
        """Record a scan's hits in the hit cap (see :class:`~gpcbf_gym.mapping.bound.HitCap`)."""
        self._hits.stamp(hits, noise)

    @property
    def _hit_cap(self) -> np.ndarray:
        return self._hits.cap

    def _begin(self):
        """Step 3 for the scans fused since the last one (``_stale``), kernels dispatched."""
        t0 = time.perf_counter()
        self.n_builds += 1
        touched, n, n_drop, noise, seconds = self._stale
        if len(touched) == 0:
            self._stale = None
            return [], [], n, n_drop, seconds + time.perf_counter() - t0
        cells = self._cells.reached(touched)
        try:
            refit = [cell for cell in cells if self._gps.refresh(cell, self._state, noise, self._eval_field)]
            # nodes to recompute: own boxes of touched cells and of the neighbours of refitted cells
            recompute = set(cells)
            for cell in refit:
                recompute.update(self._cells.neighbours(cell))
            # JAX runs the dispatched kernels asynchronously, in dispatch (= refit) order: combine
            # first the cells that wait on no kernel, then by the latest kernel they wait on, so the
            # CPU work overlaps the kernels instead of blocking on the first pending one. Each cell
            # writes only its own nodes, so the order does not change the result.
            order = {cell: k for k, cell in enumerate(refit)
                     if self._gps.field.get(cell) is not None and self._gps.field[cell].pending}

            def wait_key(cell):
                return max(order.get(nb, -1) for nb in self._cells.neighbours(cell)), cell

            # which own nodes q certifies, and the kernels for the ones a neighbouring field has not
            # been evaluated on yet: dispatched now too, so flush finds them done more often
            recompute = [(cell, self._gps.prepare(cell, self._state, self._dispatch))
                         for cell in sorted(recompute, key=wait_key)]
        except BaseException:
            # a failed build leaves the fused scans stale for the next one, which must redo these
            # cells in full: forget their masks (a cell whose mask was stored before its refit
            # failed, or whose neighbours' nodes were not recomputed, would be skipped)
            for cell in cells:
                for nb in self._cells.neighbours(cell):
                    self._gps.mask.pop(nb, None)
            raise
        self._stale = None  # only now: a failure above leaves the fused scans to the next build
        return recompute, refit, n, n_drop, seconds + time.perf_counter() - t0

    def _finish(self, recompute, refit, n, n_drop, seconds) -> MapUpdate:
        """Steps 4–5: eq. (15) on the nodes :meth:`_begin` chose, once their kernels are done."""
        t0 = time.perf_counter()
        box = None
        for cell, free in recompute:
            if self._recompute_nodes(cell, free):
                box = union_box(box, self._cells.own[cell])
        box = union_box(box, self._hits.apply(self._sdf))
        return MapUpdate(box, n, n_drop, len(self._surface_points()), seconds + time.perf_counter() - t0, len(refit))

    # The kernel steps stay methods of the mapper, passed to LocalGPs at each call: a benchmark
    # wraps _dispatch to time the kernels, a test wraps _eval_field to inject a fault.
    def _eval_field(self, cell, P, pv) -> CellField:
        """The refitted GP's field, dispatched on the influence-box nodes q certifies now."""
        return self._gps.new_field(cell, P, pv, self._state, self._dispatch)

    def _dispatch(self, cell, P, pv, sel):
        """The kernel for the cell's GP on its influence-box nodes ``sel``, dispatched."""
        return self._kernel.dispatch(P, pv, self._cells.nodes(cell)[0], sel)

    def _field_of(self, cell):
        """The cell's field on its influence box, 2-D (NaN where not evaluated yet), or None."""
        return self._gps.field_of(cell)

    def _recompute_nodes(self, cell, free) -> bool:
        """ℓ on the cell's own nodes from q (``free``, from ``LocalGPs.prepare``) and the ≤ 9
        local fields that reach them; whether it changed."""
        if free is None:
            return False
        i0, i1, j0, j1 = self._cells.own[cell]
        reaching = []
        for nb, (x0, x1, y0, y1) in self._gps.overlaps(cell):
            k0, k1, l0, l1 = self._cells.infl[nb]
            fs = self._field_of(nb)[x0 - k0 : x1 - k0, y0 - l0 : y1 - l0]
            reaching.append(((x0 - i0, x1 - i0, y0 - j0, y1 - j0), fs))
        old = self._sdf[i0:i1, j0:j1]
        new = node_bound(self.config, self.robot_radius, free, reaching, old, self._hits.cap[i0:i1, j0:j1],
                         self._hits.entry[i0:i1, j0:j1])
        if np.array_equal(new, old):
            return False
        self._sdf[i0:i1, j0:j1] = new
        return True

    # ---------------------------------------------------------------- queries
    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary points: bilinear interpolation of :attr:`sdf` (what refinement sees).

        Points outside the grid get −cap − radius (unsafe).

        :param points: ``(..., 2)`` points.
        :returns: ℓ_sdf at them, shape ``points.shape[:-1]``.
        """
        with self._lock:
            return bilinear(self.grid, self.sdf, points, -self.config.distance_cap - self.robot_radius)

    def query_model(self, points: np.ndarray) -> np.ndarray:
        """Eq. (15) of the CURRENT model evaluated directly at points (float64 numpy; no monotone
        rule): the combination of the ≤ 4 local GPs whose domains reach each point.

        :param points: ``(..., 2)`` points.
        :returns: ℓ at them, shape ``points.shape[:-1]``.
        """
        with self._lock:
            # the current model: the local GPs of the scans fused since the last build are built now
            # (a diagnostic: mid-episode it changes when the filter's maps are built). What the
            # build did is reported by the next flush/update, as for a reader.
            self._unreported = self.refresh()
            p = np.asarray(points, dtype=float)
            flat = p.reshape(-1, 2)
            q = _bhm.free_probability(*_bhm.predict_logit(self._lattice, self._state, flat))
            gps = [(cell, P, pv, lambda cell=cell: self._gps.alpha_of(cell)) for cell, (P, pv) in self._gps.gp.items()]
            out = model_bound(self.config, self.robot_radius, self.grid.lo, flat, q, gps)
            return out.reshape(p.shape[:-1])
