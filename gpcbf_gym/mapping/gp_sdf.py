"""The GP-SDF mapper of section IV-A: BHM occupancy → surface points → local Log-GPIS → the
conservative clearance bound ℓ_sdf of eq. (15), on the world's 2-D grid.

Pipeline of one :meth:`GPSDFMapper.update`:

1. Scan → samples: an occupied sample at every valid hit, free samples along each beam, stopped
   short of the hit by ``max(free_gap, 3·noise_std)``. Bad beams (NaN/inf/negative range, no
   return) are dropped and counted.
2. Sequential BHM update (``bhm.py``): the posterior becomes the next prior.
3. The world is tiled into square local cells of side ``2·cell_half_width`` (the paper's local
   domains). A cell whose hinges moved re-evaluates q = P(free) on a fine sub-grid; if the
   certified-free mask ``q ≥ τ`` changed, marching squares (``skimage.measure.find_contours``)
   at level τ give its surface points (≤ ``max_surface_points``, each with a position
   variance) and its local Log-GPIS is refitted (``log_gpis.py``).
4. Each local GP is evaluated on the grid nodes within ``distance_cap`` of its cell, i.e. the
   nodes for which it is one of the ≤ 4 neighbouring local GPs (only on those that q certifies,
   q ≥ τ: eq. (15) ignores the distance elsewhere; nodes certified later are filled lazily); a
   node keeps the smallest distance. ``distance_cap ≤ cell_half_width`` makes that exact: a surface in any other cell is
   farther than the cap, and distances are saturated at the cap anyway.
5. Eq. (15) on the nodes that changed, minus the robot radius, with the monotone rule.

Why the surface is the q = τ contour (the boundary of the CERTIFIED free set) rather than the
q = 0.5 occupancy boundary: the prior is q = 0.5, so the 0.5-contour is undefined along the
frontier of observed space. Using the τ-contour, the frontier is a surface too, and the distance
to it lower-bounds the clearance even to obstacles no beam has seen yet (e.g. the side of a
box viewed edge-on). Near observed obstacles the τ-contour lies on the free side of the
occupancy boundary, which is the conservative side.

Eq. (15), as implemented (see docs/design.md, "The GP-SDF bound as implemented", and the paper's
remark after (15)):

* free branch (q ≥ τ): ``r(μ) − β·σ̃``, σ̃ from the softmin fusion (16)–(17). The literal
  ``r(μ + βσ_s)`` with the GP std of (9b) is negative everywhere more than ~0.1 m from a surface
  point (σ_s → 1 there), so the paper uses the fused variance "in practice"; so do we.
* occupied branch (q < τ): ``−r(max(ε, μ − βσ_s))`` with ``ε = exp(−λ·cap)``. We bound σ_s by
  its prior value 1 (the posterior variance never exceeds the prior), which is conservative and
  gives ``μ − β ≤ ε`` for β ≥ 1: the branch is the ε floor, ``−cap``. Unobserved space is there.

Distance cap: every distance saturates at ``distance_cap`` (default 1.5 m, see
:class:`GPSDFConfig`). The field kernel (``log_gpis.field_cell_jax``) works with
``ln μ`` relative to the distance to the points' bounding box, so float32 never underflows.

Monotone growth (Assumption 2, on by default): where the previous ℓ was ≥ 0 the new ℓ is
``max(new, old)``; elsewhere it is the new value. So the safe set {ℓ ≥ 0} only grows and ℓ never
decreases on it.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from .._checks import check_integer, check_number
from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from . import bhm as _bhm
from . import log_gpis as _lg
from .base import MapUpdate, ScanError, bilinear, parse_scan

__all__ = ["GPSDFConfig", "GPSDFMapper", "ScanError"]


@dataclass(frozen=True)
class GPSDFConfig:
    """Parameters of the GP-SDF mapper. Use :meth:`paper` for the paper's values.

    :param cell_half_width: half-width of a local domain, m (paper: 2.5).
    :param hinges_per_cell: BHM hinge points per axis per local domain (paper: 10, i.e. 100 basis
        functions, 0.5 m apart).
    :param rbf_scale: RBF std as a fraction of the hinge spacing.
    :param prior_var: prior variance of each BHM weight.
    :param bhm_iterations: Jaakkola EM iterations per update.
    :param free_samples_per_beam: stratified free samples along each beam.
    :param near_samples_per_beam: extra free samples in the last ``near_distance`` m before the hit.
    :param near_distance: see above, m.
    :param free_gap: free samples stop this far before the hit (at least 3·noise_std), m.
    :param occupied_weight: weight of a hit relative to a free sample.
    :param surface_resolution: fine sub-grid spacing for marching squares, m. Default 0.1 m (the
        map resolution), not 0.05: a 51² instead of 101² fine grid per cell, half as many
        contour points (so most cells fall in the 128-point bucket of the GP kernel, whose cost
        is ∝ points). Measured on the 40-scan ``benchmarks/mapper_rate.py`` paths: Warehouse
        CPU time per update −35 %, SimpleNav −10 %; unsound share 0.19 % → 0.08 % (SimpleNav),
        0 → 0 (Warehouse); certified share of the free space 56.9 % → 55.9 % (SimpleNav).
        Contour vertices interpolate q linearly between fine nodes, and the RBF width (0.3 m)
        is three fine cells, so the τ-contour is still resolved.
    :param max_surface_points: surface points per local GP (paper: 256).
    :param tau: BHM decision threshold τ on q = P(free) (sign and surface level).
    :param lam: Log-GPIS λ (Matérn 3/2 with kernel scale √3/λ; paper: 20).
    :param noise_var: GP observation noise variance σ²_on (erl_gp_sdf: 0.01).
    :param softmin_temperature: α of eq. (16) (erl_gp_sdf: 10).
    :param invalid_position_var: position variance of a surface point whose BHM gradient
        vanishes (erl_gp_sdf: 0.25), and the cap on every position variance.
    :param position_std_floor: smallest position std of a surface point, m.
    :param beta: confidence multiplier β of eq. (15).
    :param distance_cap: saturation distance, m; must be ≤ cell_half_width. Default 1.5 m, not
        the local-domain half-width: the refine engine only needs clearance up to about the
        braking distance plus a turning margin (~1.5 m), and each local GP is evaluated on the
        nodes within the cap of its domain, (C + 2·cap)² nodes: 6561 instead of 10201 at 0.1 m.
        Saturating lower keeps a lower bound a lower bound.
    :param max_range_used: beams are used up to this range, m (``None``: the full range). A
        beam whose hit lies more than ``near_distance`` beyond it still gives free evidence up
        to ``max_range_used`` but no hit; a hit closer than that is used as usual. The paper's
        local domains make the work local; without this a 360-beam scan in the Warehouse
        touches ~20 local domains, most of them with grazing, far, low-information beams.
        8 m covers the refine engine's window with margin.
    :param monotone: enforce Assumption 2 (the safe set only grows).
    :param seed: seed of the free-sample positions.
    """

    cell_half_width: float = 2.5
    hinges_per_cell: int = 10
    rbf_scale: float = 0.6
    prior_var: float = 1.0
    bhm_iterations: int = 2
    free_samples_per_beam: int = 8
    near_samples_per_beam: int = 4
    near_distance: float = 1.0
    free_gap: float = 0.1
    occupied_weight: float = 2.0
    surface_resolution: float = 0.1
    max_surface_points: int = 256
    tau: float = 0.7
    lam: float = 20.0
    noise_var: float = 0.01
    softmin_temperature: float = 10.0
    invalid_position_var: float = 0.25
    position_std_floor: float = 0.05
    beta: float = 2.0
    distance_cap: float = 1.5
    max_range_used: float | None = 8.0
    monotone: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 < self.distance_cap <= self.cell_half_width + 1e-12):
            raise ValueError(
                f"distance_cap ({self.distance_cap}) must be in (0, cell_half_width={self.cell_half_width}]: "
                "beyond it a surface in a non-neighbouring local GP could be nearer"
            )
        if not (0.5 < self.tau < 1.0):
            raise ValueError(f"tau must be in (0.5, 1) so that unobserved space (q = 0.5) is unsafe, got {self.tau}")
        if self.max_range_used is not None and not self.max_range_used > 0:
            raise ValueError(f"max_range_used must be positive or None, got {self.max_range_used}")
        if self.hinges_per_cell < 2 or self.max_surface_points < 1:
            raise ValueError("hinges_per_cell must be ≥ 2 and max_surface_points ≥ 1")
        positive = ("cell_half_width", "rbf_scale", "prior_var", "surface_resolution", "lam", "noise_var",
                    "softmin_temperature", "invalid_position_var", "occupied_weight", "near_distance")
        for name in positive:  # a NaN, zero or negative one made the bound unsound or divided by zero
            check_number(name, getattr(self, name), positive=True)
        for name in ("beta", "free_gap", "position_std_floor"):
            check_number(name, getattr(self, name))
        for name in ("bhm_iterations", "free_samples_per_beam", "near_samples_per_beam"):
            check_integer(name, getattr(self, name), 0)

    @classmethod
    def paper(cls, **overrides) -> "GPSDFConfig":
        """The paper's numbers (section IV-A, V) and those of its erl_gp_sdf code."""
        return replace(cls(), **overrides)

    @property
    def cell_size(self) -> float:
        return 2.0 * self.cell_half_width

    @property
    def hinge_spacing(self) -> float:
        return self.cell_size / self.hinges_per_cell


def _grad_at(f: np.ndarray, i: np.ndarray, j: np.ndarray, axis: int, h: float) -> np.ndarray:
    """``np.gradient(f, h)[axis][i, j]`` (same formulas, so the same values) evaluated only at the
    nodes (i, j): central differences inside, one-sided at the two edges. The full gradient of a
    cell's fine grid was ~0.07 ms per refit, for the few hundred contour nodes that use it."""
    n = f.shape[axis]
    k = i if axis == 0 else j
    lo = np.where(k == 0, 0, np.where(k == n - 1, n - 2, k - 1))
    hi = np.where(k == 0, 1, np.where(k == n - 1, n - 1, k + 1))
    fa = f[hi, j] if axis == 0 else f[i, hi]
    fb = f[lo, j] if axis == 0 else f[i, lo]
    inner = (k > 0) & (k < n - 1)
    return np.where(inner, (fa - fb) / (2.0 * h), (fa - fb) / h)


def _union_box(a, b):
    """The smallest node box (i0, i1, j0, j1) holding both; None stands for the empty box."""
    if a is None or b is None:
        return b if a is None else a
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


def _merged(a: MapUpdate | None, b: MapUpdate) -> MapUpdate:
    """Two consecutive updates as one: the union of their dirty boxes, summed counts, and the
    later surface-point count."""
    if a is None:
        return b
    return MapUpdate(_union_box(a.dirty, b.dirty), a.n_beams + b.n_beams, a.n_dropped + b.n_dropped,
                     b.n_surface_points, a.wall_time_s + b.wall_time_s, a.n_refit + b.n_refit)


class _CellField:
    """One local GP's lower distance bound on its influence box (flat node order).

    ``values``: NaN where not evaluated yet; ``pending``: dispatched kernels ``(node indices,
    device array)`` not collected into ``values`` yet; ``evaluated``: nodes that have a value or
    a pending kernel (so what is missing is known without waiting for the kernels)."""

    __slots__ = ("values", "pending", "evaluated")

    def __init__(self, size: int) -> None:
        self.values = np.full(size, np.nan)
        self.pending: list = []
        self.evaluated = np.zeros(size, bool)


class GPSDFMapper:
    """GP-SDF mapper (BHM + local Log-GPIS + eq. (15)) on ``grid``.

    :param grid: the output grid (usually ``Grid2D.from_bounds(world.bounds, resolution)``).
    :param config: see :class:`GPSDFConfig`.
    :param robot_radius: radius of the robot disk subtracted from the distance bound.
    """

    def __init__(self, grid: Grid2D, config: GPSDFConfig | None = None, robot_radius: float = JACKAL_RADIUS) -> None:
        self.grid = grid
        self.config = config if config is not None else GPSDFConfig.paper()
        self.robot_radius = float(robot_radius)
        c = self.config
        C = c.cell_size
        self._lattice = _bhm.HingeLattice.covering(grid.lo, grid.hi, c.hinge_spacing, c.rbf_scale)
        W = grid.hi[0] - grid.lo[0]
        H = grid.hi[1] - grid.lo[1]
        self._ncell = (max(1, int(np.ceil(W / C - 1e-9))), max(1, int(np.ceil(H / C - 1e-9))))
        dx, dy = grid.spacing
        nf = int(round(C / c.surface_resolution)) + 1
        self._fine_n = nf
        self._fine_res = C / (nf - 1)
        # node boxes: a cell's own nodes (a partition of the grid) and its influence box
        self._own = {}
        self._infl = {}
        nx, ny = grid.shape
        for a in range(self._ncell[0]):
            for b in range(self._ncell[1]):
                x0, y0 = grid.lo[0] + a * C, grid.lo[1] + b * C
                i0 = int(np.ceil((x0 - grid.lo[0]) / dx - 1e-9))
                i1 = nx if a == self._ncell[0] - 1 else int(np.ceil((x0 + C - grid.lo[0]) / dx - 1e-9))
                j0 = int(np.ceil((y0 - grid.lo[1]) / dy - 1e-9))
                j1 = ny if b == self._ncell[1] - 1 else int(np.ceil((y0 + C - grid.lo[1]) / dy - 1e-9))
                self._own[a, b] = (min(i0, nx), min(i1, nx), min(j0, ny), min(j1, ny))
                cap = c.distance_cap
                k0 = max(0, int(np.ceil((x0 - cap - grid.lo[0]) / dx - 1e-9)))
                k1 = min(nx, int(np.floor((x0 + C + cap - grid.lo[0]) / dx + 1e-9)) + 1)
                l0 = max(0, int(np.ceil((y0 - cap - grid.lo[1]) / dy - 1e-9)))
                l1 = min(ny, int(np.floor((y0 + C + cap - grid.lo[1]) / dy + 1e-9)) + 1)
                self._infl[a, b] = (k0, k1, l0, l1)
        m_pad = max((k1 - k0) * (l1 - l0) for k0, k1, l0, l1 in self._infl.values())
        self._m_pad = -(-m_pad // _lg.NODE_CHUNK) * _lg.NODE_CHUNK  # whole kernel chunks
        self._xs, self._ys = grid.xs, grid.ys
        self._fine = {}  # cell → fine-grid geometry (lazy, see _fine_geometry)
        self._axes = {}  # (kind, cell) → BHM axis matrices of a node box (lazy)
        self._nodes = {}  # cell → (1, m_pad, 2) float32 node coordinates of its influence box (lazy)
        # point-count buckets of the kernel, multiples of 32 (≥ 64): its cost is ∝ padded points,
        # and powers of two wasted ~25 % of it; 7 compiles at the 256-point default. The node count
        # needs no buckets: the kernel loops over as many 512-node chunks as there are nodes.
        mp = c.max_surface_points
        self._buckets = sorted({min(mp, max(64, 32 * k)) for k in range(2, -(-mp // 32) + 1)} | {min(mp, 64)})
        self._kernel = _lg.field_cell_jax(abs(c.lam - 2.0 * c.softmin_temperature) < 1e-12)
        import jax  # (field_cell_jax above imported it) constants on the device once: each kernel
        # call would otherwise transfer five numpy scalars (~20 µs of its ~150 µs dispatch)

        self._kconst = tuple(jax.device_put(np.float32(v)) for v in (c.lam, c.noise_var, c.softmin_temperature,
                                                                     c.beta, c.distance_cap))
        # the hit cap's stencil: node offsets within distance_cap (beyond it the cap cannot bind)
        ri, rj = int(np.ceil(c.distance_cap / dx)), int(np.ceil(c.distance_cap / dy))
        di, dj = np.meshgrid(np.arange(-ri, ri + 1), np.arange(-rj, rj + 1), indexing="ij")
        dd = np.hypot(di * dx, dj * dy)
        keep = dd <= c.distance_cap + 0.5 * max(dx, dy)
        self._stencil = (di[keep], dj[keep], dd[keep], ri, rj)
        self._snap = 0.5 * float(np.hypot(dx, dy))  # a hit's distance to its nearest node, at most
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
        self._mask: dict = {}
        self._gp: dict = {}  # cell → (points (n,2), point_var (n,))
        self._field: dict = {}  # cell → _CellField
        self._alpha: dict = {}  # cell → GP weights (K + σ²I)⁻¹ 1
        self._sdf = np.full(self.grid.shape, -c.distance_cap - self.robot_radius)
        # the hit cap: min over recorded hits of |node − hit node| + margin − radius, see _stamp_hits
        self._hit_cap = np.full(self.grid.shape, np.inf)
        self._hit_node = np.zeros(self.grid.shape, bool)
        self._cap_box = None  # node box (i0, i1, j0, j1) where the cap changed since the last combination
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
        pts = [p for p, _ in self._gp.values() if len(p)]
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    # ---------------------------------------------------------------- update
    def update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate:
        """Fold one scan into the map; see the module docstring for the steps. A pending
        :meth:`begin_update` is completed first, and what it changed is reported too."""
        with self._lock:
            earlier = self.begin_update(scan, state)
            return _merged(earlier, self.flush())

    def begin_update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate | None:
        """The first half of :meth:`update`, steps 1–3: the BHM update and the refits, whose GP
        kernels JAX runs in the background. :attr:`sdf` does not change until :meth:`flush`
        (steps 4–5) combines them, so a caller can do other work, e.g. step an env, while the
        kernels run. ``begin_update`` then ``flush`` gives exactly what ``update`` gives.
        Scans taken by :meth:`fuse` before are folded in by the same refits.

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
        n, origin, world_ang, r, hit = parse_scan(scan, state)
        world_ang, r = world_ang[hit], r[hit]  # a beam without a return gives no surface point here
        dirs = np.stack([np.cos(world_ang), np.sin(world_ang)], -1)
        n_drop = n - len(r)
        noise = float(scan.get("noise_std", 0.0) or 0.0)
        noise = noise if np.isfinite(noise) and noise > 0 else 0.0
        touched = np.zeros(0, dtype=np.int64)
        if len(r):
            o = origin[:2]
            # beams are used up to max_range_used; a hit up to near_distance beyond it is kept (with
            # its free samples up to the usual gap), so free evidence without a hit always ends
            # ≥ near_distance short of the obstacle: a bare free sample just before a wall would
            # otherwise pull the certified set onto it (we measured 0.2% unsound nodes)
            far = np.zeros(len(r), bool) if c.max_range_used is None else r > c.max_range_used + c.near_distance
            hits = o + r[~far, None] * dirs[~far]
            free_end = np.maximum(r - max(c.free_gap, 3.0 * noise), 0.0)
            free_end = np.where(far, np.minimum(free_end, c.max_range_used or np.inf), free_end)
            kf, kn = c.free_samples_per_beam, c.near_samples_per_beam
            u = (np.arange(kf)[None, :] + self._rng.random((len(r), kf))) / kf
            t_far = u * free_end[:, None]
            nd = np.minimum(c.near_distance, free_end)[:, None]
            t_near = free_end[:, None] - nd * self._rng.random((len(r), kn))
            t = np.concatenate([t_far, t_near], 1)
            free = o + t[..., None] * dirs[:, None, :]
            pts = np.concatenate([hits, free.reshape(-1, 2)])
            occ = np.zeros(len(pts), bool)
            occ[: len(hits)] = True
            w = np.where(occ, c.occupied_weight, 1.0)
            self._stamp_hits(hits, noise)
            idx, phi = _bhm.sparse_features(self._lattice, pts)
            self._state, touched = _bhm.bhm_update(self._state, idx, phi, occ, w, c.bhm_iterations)
            self.n_updates += 1
        seconds = time.perf_counter() - t0
        if self._stale is None:
            self._stale = (touched, n, n_drop, noise, seconds)
        else:  # several fused scans: their hinges together; the largest noise (wider variances)
            t_old, n_old, d_old, noise_old, s_old = self._stale
            self._stale = (np.union1d(t_old, touched), n_old + n, d_old + n_drop, max(noise_old, noise), s_old + seconds)

    def _begin(self):
        """Step 3 for the scans fused since the last one (``_stale``), kernels dispatched."""
        t0 = time.perf_counter()
        self.n_builds += 1
        touched, n, n_drop, noise, seconds = self._stale
        if len(touched) == 0:
            self._stale = None
            return [], [], n, n_drop, seconds + time.perf_counter() - t0
        c = self.config
        # cells whose fine field depends on a touched hinge
        hi_, hj_ = np.unravel_index(touched, self._lattice.shape)
        hx = self._lattice.lo[0] + hi_ * self._lattice.spacing
        hy = self._lattice.lo[1] + hj_ * self._lattice.spacing
        reach = (self._lattice.support // 2) * self._lattice.spacing
        C = c.cell_size
        cells = set()
        for sx in (-reach, reach):
            for sy in (-reach, reach):
                ca = np.clip(np.floor((hx + sx - self.grid.lo[0]) / C).astype(int), 0, self._ncell[0] - 1)
                cb = np.clip(np.floor((hy + sy - self.grid.lo[1]) / C).astype(int), 0, self._ncell[1] - 1)
                cells.update(zip(ca.tolist(), cb.tolist()))
        # a box of cells covers the corners' span
        if cells:
            arr = np.array(sorted(cells))
            cells = set(map(tuple, arr.tolist()))
        try:
            refit = []
            for cell in cells:
                if self._refresh_cell(cell, noise):
                    refit.append(cell)
            # nodes to recompute: own boxes of touched cells and of the neighbours of refitted cells
            recompute = set(cells)
            for a, b in refit:
                for da in (-1, 0, 1):
                    for db in (-1, 0, 1):
                        if 0 <= a + da < self._ncell[0] and 0 <= b + db < self._ncell[1]:
                            recompute.add((a + da, b + db))
            # JAX runs the dispatched kernels asynchronously, in dispatch (= refit) order: combine
            # first the cells that wait on no kernel, then by the latest kernel they wait on, so the
            # CPU work overlaps the kernels instead of blocking on the first pending one. Each cell
            # writes only its own nodes, so the order does not change the result.
            order = {cell: k for k, cell in enumerate(refit)
                     if self._field.get(cell) is not None and self._field[cell].pending}

            def wait_key(cell):
                a, b = cell
                return max((order.get((a + da, b + db), -1) for da in (-1, 0, 1) for db in (-1, 0, 1)), default=-1)

            # which own nodes q certifies, and the kernels for the ones a neighbouring field has not
            # been evaluated on yet: dispatched now too, so flush finds them done more often
            recompute = [(cell, self._prepare_nodes(cell)) for cell in sorted(recompute, key=lambda cl: (wait_key(cl), cl))]
        except BaseException:
            # a failed build leaves the fused scans stale for the next one, which must redo these
            # cells in full: forget their masks (a cell whose mask was stored before its refit
            # failed, or whose neighbours' nodes were not recomputed, would be skipped)
            for a, b in cells:
                for da in (-1, 0, 1):
                    for db in (-1, 0, 1):
                        self._mask.pop((a + da, b + db), None)
            raise
        self._stale = None  # only now: a failure above leaves the fused scans to the next build
        return recompute, refit, n, n_drop, seconds + time.perf_counter() - t0

    def _finish(self, recompute, refit, n, n_drop, seconds) -> MapUpdate:
        t0 = time.perf_counter()
        box = None
        for cell, free in recompute:
            if self._recompute_nodes(cell, free):
                box = _union_box(box, self._own[cell])
        if self._cap_box is not None:  # new hits may cap nodes of cells nothing else touched
            i0, i1, j0, j1 = self._cap_box
            self._cap_box = None
            sub = self._sdf[i0:i1, j0:j1]
            capped = np.minimum(sub, self._hit_cap[i0:i1, j0:j1])
            if not np.array_equal(capped, sub):
                sub[...] = capped
                box = _union_box(box, (i0, i1, j0, j1))
        return MapUpdate(box, n, n_drop, len(self._surface_points()), seconds + time.perf_counter() - t0, len(refit))

    def _stamp_hits(self, hits: np.ndarray, noise: float) -> None:
        """Record this scan's hits in the hit cap: ℓ_sdf(x) ≤ |x − hit| + 3σ + (snap) − radius.

        A hit is a measured surface point (within its noise), so the true clearance of a disk at
        x is at most its distance to the hit, plus the noise, minus the radius: a bound from the
        measurements themselves, applied over eq. (15) (and over the monotone rule, which may
        never lift a node above it). It removes what the BHM's 0.5 m RBFs smooth away: a pole
        thinner than the hinge spacing, hit by a few beams among many free samples, forms no
        q = τ contour, and its centre was certified ~1 m clear. Hits are snapped to grid nodes
        (``_snap`` added); only nodes not hit before are stamped.
        """
        if len(hits) == 0:
            return
        g = self.grid
        inside = (hits[:, 0] >= g.lo[0]) & (hits[:, 0] <= g.hi[0]) & (hits[:, 1] >= g.lo[1]) & (hits[:, 1] <= g.hi[1])
        if not inside.any():
            return
        ij = np.unique(g.index_of(hits[inside]), axis=0)
        new = ~self._hit_node[ij[:, 0], ij[:, 1]]
        ij = ij[new]
        if len(ij) == 0:
            return
        self._hit_node[ij[:, 0], ij[:, 1]] = True
        di, dj, dd, ri, rj = self._stencil
        nx, ny = g.shape
        ii = ij[:, 0:1] + di[None, :]
        jj = ij[:, 1:2] + dj[None, :]
        ok = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
        value = np.broadcast_to(dd + (3.0 * noise + self._snap - self.robot_radius), ii.shape)
        np.minimum.at(self._hit_cap.reshape(-1), ii[ok] * ny + jj[ok], value[ok])
        box = (max(int(ij[:, 0].min()) - ri, 0), min(int(ij[:, 0].max()) + ri + 1, nx),
               max(int(ij[:, 1].min()) - rj, 0), min(int(ij[:, 1].max()) + rj + 1, ny))
        self._cap_box = box if self._cap_box is None else _union_box(self._cap_box, box)

    def _cell_fine_axes(self, cell):
        C = self.config.cell_size
        x0 = self.grid.lo[0] + cell[0] * C
        y0 = self.grid.lo[1] + cell[1] * C
        ax = x0 + self._fine_res * np.arange(self._fine_n)
        ay = y0 + self._fine_res * np.arange(self._fine_n)
        return ax, ay

    def _fine_geometry(self, cell):
        """The cell's fine grid, cached: node axes (with the one-node ring of zero q added around
        border cells), the BHM axis matrices, and which rows/columns are forced to q = 0."""
        geo = self._fine.get(cell)
        if geo is None:
            ax, ay = self._cell_fine_axes(cell)
            pad = ((1 if cell[0] == 0 else 0, 1 if ax[-1] >= self.grid.hi[0] - 1e-9 else 0),
                   (1 if cell[1] == 0 else 0, 1 if ay[-1] >= self.grid.hi[1] - 1e-9 else 0))
            # m, v on the ring are edge copies: predict there at the edge coordinates
            pax = np.concatenate([np.full(pad[0][0], ax[0]), ax, np.full(pad[0][1], ax[-1])])
            pay = np.concatenate([np.full(pad[1][0], ay[0]), ay, np.full(pad[1][1], ay[-1])])
            ax = np.concatenate([ax[0] - self._fine_res * np.arange(pad[0][0], 0, -1), ax,
                                 ax[-1] + self._fine_res * np.arange(1, pad[0][1] + 1)])
            ay = np.concatenate([ay[0] - self._fine_res * np.arange(pad[1][0], 0, -1), ay,
                                 ay[-1] + self._fine_res * np.arange(1, pad[1][1] + 1)])
            # Nothing outside the grid is certified: beyond it stand the walls or the unknown.
            # Zeroing q there (and on the ring) makes the grid edge a surface.
            zx = ax > self.grid.hi[0] + 1e-9
            zy = ay > self.grid.hi[1] + 1e-9
            zx[: pad[0][0]] = True
            zx[len(zx) - pad[0][1]:] = True
            zy[: pad[1][0]] = True
            zy[len(zy) - pad[1][1]:] = True
            geo = (ax, ay, _bhm.grid_axes(self._lattice, pax, pay), np.flatnonzero(zx), np.flatnonzero(zy))
            self._fine[cell] = geo
        return geo

    def _box_axes(self, kind: str, cell) -> _bhm.GridAxes:
        """BHM axis matrices of the cell's own (``"own"``) or influence (``"infl"``) node box."""
        g = self._axes.get((kind, cell))
        if g is None:
            i0, i1, j0, j1 = (self._own if kind == "own" else self._infl)[cell]
            g = _bhm.grid_axes(self._lattice, self._xs[i0:i1], self._ys[j0:j1])
            self._axes[kind, cell] = g
        return g

    def _refresh_cell(self, cell, noise: float) -> bool:
        """Re-evaluate q on the cell's fine grid; refit its GP if the certified mask changed."""
        from skimage.measure import find_contours

        c = self.config
        ax, ay, g, zx, zy = self._fine_geometry(cell)
        m, v = _bhm.predict_logit_grid(self._lattice, self._state, g)
        q = _bhm.free_probability(m, v)
        q[zx, :] = 0.0
        q[:, zy] = 0.0
        mask = q >= c.tau
        old = self._mask.get(cell)
        if old is not None and np.array_equal(old, mask):
            return False
        self._mask[cell] = mask
        if not mask.any():
            for store in (self._gp, self._field, self._alpha):
                store.pop(cell, None)
            return True
        contours = find_contours(q, c.tau)
        if not contours:
            for store in (self._gp, self._field, self._alpha):
                store.pop(cell, None)
            return True
        ij = np.concatenate(contours)
        if len(ij) > c.max_surface_points:
            ij = ij[np.linspace(0, len(ij) - 1, c.max_surface_points).round().astype(int)]
        P = np.stack([ax[0] + ij[:, 0] * self._fine_res, ay[0] + ij[:, 1] * self._fine_res], -1)
        # position variance: first-order level-set uncertainty var(logit)/|∇logit|², + sensor noise
        ii = np.minimum(np.rint(ij).astype(int), np.array(m.shape) - 1)
        g2 = _grad_at(m, ii[:, 0], ii[:, 1], 0, self._fine_res) ** 2 + _grad_at(m, ii[:, 0], ii[:, 1], 1, self._fine_res) ** 2
        vl = v[ii[:, 0], ii[:, 1]]
        pv = np.where(g2 > 1e-12, vl / np.maximum(g2, 1e-12), c.invalid_position_var)
        pv = np.clip(pv + noise**2, c.position_std_floor**2, c.invalid_position_var)
        self._gp[cell] = (P, pv)
        self._field[cell] = self._eval_field(cell, P, pv)
        return True

    def _cell_nodes(self, cell) -> np.ndarray:
        nodes = self._nodes.get(cell)
        if nodes is None:
            k0, k1, l0, l1 = self._infl[cell]
            X, Y = np.meshgrid(self._xs[k0:k1], self._ys[l0:l1], indexing="ij")
            nodes = np.zeros((1, self._m_pad, 2), np.float32)
            nodes[0, :, 0], nodes[0, :, 1] = X.flat[0], Y.flat[0]  # padding: a copy of a real node
            nodes[0, : X.size, 0] = X.ravel()
            nodes[0, : X.size, 1] = Y.ravel()
            self._nodes[cell] = nodes
        return nodes

    def _eval_field(self, cell, P, pv):
        """Fit the cell's GP and evaluate its lower distance bound on the nodes of its influence
        box that q currently certifies (q ≥ τ; elsewhere eq. (15) is −cap whatever the distance,
        and that was about half the box). Float32 JAX, fused fit + field. The kernel is
        DISPATCHED: JAX runs it asynchronously while the next cells' contours are extracted;
        :meth:`_field_of` materialises it. Nodes that q certifies only later are filled lazily
        by :meth:`_fill`."""
        k0, k1, l0, l1 = self._infl[cell]
        m, v = _bhm.predict_logit_grid(self._lattice, self._state, self._box_axes("infl", cell))
        need = np.flatnonzero(_bhm.free_probability(m, v) >= self.config.tau)
        self._alpha.pop(cell, None)  # computed on demand by query_model
        field = _CellField((k1 - k0) * (l1 - l0))
        if need.size:
            field.pending.append((need, self._dispatch(cell, P, pv, need)))
            field.evaluated[need] = True
        return field

    def _dispatch(self, cell, P, pv, sel):
        """Dispatch the kernel for the cell's GP on its influence-box nodes ``sel`` (flat, at most
        ``m_pad``); the result's first ``len(sel)`` values are theirs."""
        # points padded to a bucket: the kernel costs O(nodes × padded points), and one compile
        # per bucket keeps the shapes fixed
        Pn = next(b for b in self._buckets if b >= len(P))
        self._warm_up(cell)
        pts, y = _lg.pad_points(P, Pn)
        var = np.zeros(Pn, np.float32)
        var[: len(P)] = pv
        allnodes = self._cell_nodes(cell)[0]
        nodes = np.empty((self._m_pad, 2), np.float32)
        nodes[: len(sel)] = allnodes[sel]
        nodes[len(sel):] = allnodes[sel[0]]  # padding: a copy of a real node
        return self._kernel(pts, y > 0, var, nodes, np.int32(len(sel)), *self._kconst)

    def _fill(self, cell, sel) -> None:
        """Dispatch the cell's field on the (not yet evaluated) influence-box nodes ``sel``;
        :meth:`_field_of` collects it."""
        P, pv = self._gp[cell]
        field = self._field[cell]
        field.evaluated[sel] = True
        for s0 in range(0, len(sel), self._m_pad):
            part = sel[s0 : s0 + self._m_pad]
            field.pending.append((part, self._dispatch(cell, P, pv, part)))

    _compiled: set = set()

    def _warm_up(self, cell) -> None:
        """Compile the kernel for every point bucket at once (first refit only), so no compile
        lands in the middle of a run."""
        key = (self._m_pad, tuple(self._buckets), self._kernel)
        if key in GPSDFMapper._compiled:
            return
        nodes = self._cell_nodes(cell)[0]
        for Pn in self._buckets:
            pts, y = _lg.pad_points(np.zeros((1, 2)), Pn)
            np.asarray(self._kernel(pts, y > 0, np.zeros(Pn, np.float32), nodes, np.int32(1), *self._kconst))
        GPSDFMapper._compiled.add(key)

    def _field_of(self, cell):
        """The cell's field on its influence box, 2-D (NaN where not evaluated yet), or None."""
        field = self._field.get(cell)
        if field is None:
            return None
        for sel, out in field.pending:
            field.values[sel] = np.asarray(out, dtype=float)[: len(sel)]
        field.pending.clear()
        k0, k1, l0, l1 = self._infl[cell]
        return field.values.reshape(k1 - k0, l1 - l0)

    def _alpha_of(self, cell) -> np.ndarray:
        a = self._alpha.get(cell)
        if a is None:
            P, _ = self._gp[cell]
            a = _lg.fit(P, np.zeros(len(P)), self.config.lam, self.config.noise_var).alpha
            self._alpha[cell] = a
        return a

    def _prepare_nodes(self, cell):
        """The first half of :meth:`_recompute_nodes`: which of the cell's own nodes q certifies
        (None for an empty box), and the field kernels for those that a neighbouring field has
        not been evaluated on (eq. (15) needs the distance there now), dispatched."""
        i0, i1, j0, j1 = self._own[cell]
        if i1 <= i0 or j1 <= j0:
            return None
        m, v = _bhm.predict_logit_grid(self._lattice, self._state, self._box_axes("own", cell))
        free = _bhm.free_probability(m, v) >= self.config.tau
        for nb, (x0, x1, y0, y1) in self._neighbour_overlaps(cell):
            k0, k1, l0, l1 = self._infl[nb]
            done = self._field[nb].evaluated.reshape(k1 - k0, l1 - l0)[x0 - k0 : x1 - k0, y0 - l0 : y1 - l0]
            miss = free[x0 - i0 : x1 - i0, y0 - j0 : y1 - j0] & ~done
            if miss.any():
                mi, mj = np.nonzero(miss)
                self._fill(nb, (mi + (x0 - k0)) * (l1 - l0) + (mj + (y0 - l0)))
        return free

    def _neighbour_overlaps(self, cell):
        """(neighbour with a field, overlap of its influence box with the cell's own box)."""
        i0, i1, j0, j1 = self._own[cell]
        a, b = cell
        for da in (-1, 0, 1):
            for db in (-1, 0, 1):
                nb = (a + da, b + db)
                if self._field.get(nb) is None:
                    continue
                k0, k1, l0, l1 = self._infl[nb]
                x0, x1, y0, y1 = max(i0, k0), min(i1, k1), max(j0, l0), min(j1, l1)
                if x1 > x0 and y1 > y0:
                    yield nb, (x0, x1, y0, y1)

    def _recompute_nodes(self, cell, free) -> bool:
        """ℓ on the cell's own nodes from q (``free``, from :meth:`_prepare_nodes`) and the ≤ 9
        local fields that reach them."""
        c = self.config
        if free is None:
            return False
        i0, i1, j0, j1 = self._own[cell]
        dist = np.full((i1 - i0, j1 - j0), c.distance_cap)
        nan = np.zeros(dist.shape, bool)
        for nb, (x0, x1, y0, y1) in self._neighbour_overlaps(cell):
            k0, k1, l0, l1 = self._infl[nb]
            fs = self._field_of(nb)[x0 - k0 : x1 - k0, y0 - l0 : y1 - l0]
            sub = dist[x0 - i0 : x1 - i0, y0 - j0 : y1 - j0]
            np.fmin(sub, fs, out=sub)  # NaN (not evaluated) only where q < τ: ignored there
            nan[x0 - i0 : x1 - i0, y0 - j0 : y1 - j0] |= np.isnan(fs)
        # where q certifies, every reaching field was evaluated: a NaN there is a fault of the
        # field (e.g. a NaN config value), and fmin would have turned it into the cap: unsafe
        new = np.where(free & ~nan, dist, -c.distance_cap) - self.robot_radius
        old = self._sdf[i0:i1, j0:j1]
        if c.monotone:
            new = np.where(old >= 0.0, np.maximum(new, old), new)
        np.minimum(new, self._hit_cap[i0:i1, j0:j1], out=new)  # measured hits bound everything
        if np.array_equal(new, old):
            return False
        self._sdf[i0:i1, j0:j1] = new
        return True

    # ---------------------------------------------------------------- queries
    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary points: bilinear interpolation of :attr:`sdf` (what refinement sees).

        Points outside the grid get −cap − radius (unsafe)."""
        with self._lock:
            return bilinear(self.grid, self.sdf, points, -self.config.distance_cap - self.robot_radius)

    def query_model(self, points: np.ndarray) -> np.ndarray:
        """Eq. (15) of the CURRENT model evaluated directly at points (float64 numpy; no monotone
        rule): the combination of the ≤ 4 local GPs whose domains reach each point."""
        with self._lock:
            # the current model: the local GPs of the scans fused since the last build are built now
            # (a diagnostic: mid-episode it changes when the filter's maps are built). What the
            # build did is reported by the next flush/update, as for a reader.
            self._unreported = self.refresh()
            c = self.config
            p = np.asarray(points, dtype=float)
            flat = p.reshape(-1, 2)
            m, v = _bhm.predict_logit(self._lattice, self._state, flat)
            q = _bhm.free_probability(m, v)
            dist = np.full(len(flat), c.distance_cap)
            C = c.cell_size
            for (a, b), (P, pv) in self._gp.items():
                x0 = self.grid.lo[0] + a * C - c.distance_cap
                y0 = self.grid.lo[1] + b * C - c.distance_cap
                sel = np.nonzero((flat[:, 0] >= x0) & (flat[:, 0] <= x0 + C + 2 * c.distance_cap)
                                 & (flat[:, 1] >= y0) & (flat[:, 1] <= y0 + C + 2 * c.distance_cap))[0]
                if sel.size == 0:
                    continue
                k = _lg.matern32(flat[sel], P, c.lam)
                d = _lg.distance(np.sum(k * self._alpha_of((a, b))[None, :], axis=1), c.lam, c.distance_cap)
                s = np.sqrt(_lg.softmin_variance(P, pv, flat[sel], c.softmin_temperature))
                dist[sel] = np.minimum(dist[sel], np.minimum(d - c.beta * s, c.distance_cap))
            out = np.where(q >= c.tau, dist, -c.distance_cap) - self.robot_radius
            return out.reshape(p.shape[:-1])
