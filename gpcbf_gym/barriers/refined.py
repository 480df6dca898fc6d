"""The refined CBVF as a stateful object: Algorithm 1's barrier side (paper section IV-B).

:class:`RefinedBarrier` holds h on the 4-D grid, takes each new map ℓ_sdf, refines eq. (18)
warm-started (in a fixed-size window around the robot / the changed region, or on the whole
grid), and answers the 40 Hz filter's questions: h(x), ∇h(x) and u*(x) = argmax ∇h·g u.

Lookup is plain numpy on a host mirror of h that is updated window by window, so neither a
refine update nor a query costs in proportion to the map's area. ∇h is the multilinear
interpolant of the nodal central differences (one-sided at the box edges), read from a 4×4×4×4
block of h around the query: no gradient fields are stored (on the Warehouse grid they would be
four more copies of a 40 M-point array).
"""
from __future__ import annotations

import math
import threading
from typing import Any, Optional, Sequence

import jax.numpy as jnp
import numpy as np

from .._checks import check_integer, check_number
from ..dynamics import ControlAffineDynamics, Jackal4D
from ..footprint import Footprint, filter_cover, filter_covers, footprint_constraint, heading_drop, map_floor
from ..grid2d import Grid2D
from ..reachability.grid import StateGrid
from ..reachability.refine import RefineConfig, get_kernel
from ..worlds.world import JACKAL_RADIUS
from .base import Barrier

__all__ = ["RefinedBarrier"]


class RefinedBarrier(Barrier):
    """h on a state grid, refined by eq. (18) against the newest ℓ (a :class:`Barrier`).

    :param grid2d: the map grid the mapper writes ℓ_sdf on; the state grid uses its (px, py) nodes.
    :param dynamics: control-affine robot model (its state box spans the other axes).
    :param config: refine settings.
    :param speed_axis: the state axis the ``v − v_min`` constraint applies to (``None``: none;
        ``"auto"``, the default: the state named ``v`` if the dynamics has one).
    :param footprint: the robot's :class:`~gpcbf_gym.footprint.Footprint` (None: the default
        disk). A disk of another radius than ``map_radius`` shifts ℓ_sdf by the difference; a
        polygon makes ℓ depend on the heading: ℓ(x, y, θ_k) is
        :func:`~gpcbf_gym.footprint.footprint_constraint` of the map's distance bound ℓ_sdf +
        ``map_radius`` over the cover of :func:`~gpcbf_gym.footprint.filter_covers` at each heading,
        less the clearance margin (computed by the config for the footprint's cover).
    :param map_radius: the disk radius the mapper subtracted from its distance bound, m.
    :param fixed_shapes: run every refine, the initial region convergence included, on the
        ``window_m`` window's compiled kernel (:meth:`converge_region` tiles its box with it and
        with its halves along each axis) or the full grid's, so no map content ever needs a
        kernel of another shape. For envs whose world changes at reset: a new world then
        compiles nothing. Off, the region convergence compiles one kernel per box shape it
        meets (rounded up to ``quantum``).
    """

    #: ℓ is read only by refine/converge, never by a lookup: a map handed over and replaced
    #: before the next refine is never used (the filter's ``lazy_map`` skips building it).
    reads_map_at_refine = True
    #: refine_async / publish / pending: the kernel runs while the env steps
    supports_async_refine = True
    #: converge_region: the initial convergence on the certified region's box only
    supports_region_convergence = True
    #: values on the state grid ``grid``; v_min from the refine config
    has_value_grid = True
    #: refine(frontier=True) / refine_async(frontier=True): the frontier's tiles beside the window
    supports_frontier = True

    def __init__(
        self,
        grid2d: Grid2D,
        dynamics: ControlAffineDynamics = Jackal4D(),
        config: RefineConfig = RefineConfig.paper(),
        speed_axis: Optional[int] | str = "auto",
        fixed_shapes: bool = False,
        footprint: Any = None,
        map_radius: float = JACKAL_RADIUS,
    ):
        if speed_axis == "auto":  # the state named "v" (3 for the Jackal; none for Unicycle3D)
            names = tuple(dynamics.state_names)
            if names:
                speed_axis = names.index("v") if "v" in names else None
            else:  # unnamed states: the earlier default, axis 3 of a 4-D model
                speed_axis = 3 if dynamics.state_dim >= 4 else None
        if speed_axis is not None and not 2 <= int(speed_axis) < dynamics.state_dim:
            raise ValueError(f"speed_axis {speed_axis} is not a state axis beyond (px, py) of {type(dynamics).__name__}")
        self.dynamics = dynamics
        self.config = config
        self.fixed_shapes = bool(fixed_shapes)
        rest = tuple((config.n_theta if d in dynamics.periodic_dims else config.n_v) for d in range(2, dynamics.state_dim))
        self.grid = StateGrid.from_grid2d(grid2d, dynamics, rest)
        self.grid2d = grid2d
        dx, dy = grid2d.spacing
        self.footprint = Footprint.parse(footprint)
        self.map_radius = check_number("map_radius", map_radius)
        if self.map_radius < 0:
            raise ValueError(f"map_radius must be >= 0 m, got {map_radius!r}")
        self._heading_axis: Optional[int] = None
        if not self.footprint.is_disk:
            if len(dynamics.periodic_dims) != 1:
                raise ValueError(f"a polygon footprint needs one heading axis; {type(dynamics).__name__} has "
                                 f"periodic axes {tuple(dynamics.periodic_dims)}")
            self._heading_axis = int(dynamics.periodic_dims[0])
            thetas = self.grid.coordinate_vectors[self._heading_axis]
            if not np.allclose(thetas, -np.pi + 2.0 * np.pi * np.arange(len(thetas)) / len(thetas)):
                raise ValueError("a polygon footprint needs heading nodes -π + 2πk/n_θ")
            self._covers = filter_covers(self.footprint, (dx, dy), config.n_theta)
            body = filter_cover(self.footprint, (dx, dy), config.n_theta)
            self._drop = heading_drop(body, config.n_theta)
            self._reach = body.reach  # how far from a node its ℓ reads the map
        reach = dynamics.reach_m()
        # per axis: a window that spans the grid along an axis is the full grid there
        short = [config.window_m < grid2d.hi[k] - grid2d.lo[k] for k in (0, 1)]
        if reach is not None and any(short) and config.window_m / 2.0 < reach + max(dx, dy):
            # a change of ℓ moves h up to `reach` away; a narrower window freezes h there and
            # certified states the full grid does not (measured with a 2 m window)
            raise ValueError(f"window_m = {config.window_m} m is too small for {type(dynamics).__name__}: a refine window "
                             f"must reach {reach:.2f} m (braking + turning) and a cell beyond, i.e. window_m >= "
                             f"{2.0 * (reach + max(dx, dy)):.2f} m")
        window = (int(round(config.window_m / dx)) + 1, int(round(config.window_m / dy)) + 1)
        self._kernel_window = get_kernel(dynamics, self.grid, window)
        self._kernel_full = get_kernel(dynamics, self.grid, tuple(self.grid.shape[:2]))
        self.dt = config.cfl * self._kernel_full.dt_max
        self._speed_axis = speed_axis
        if speed_axis is not None:
            lo_v, hi_v = dynamics.state_lo[speed_axis], dynamics.state_hi[speed_axis]
            if not lo_v <= config.v_min < hi_v:
                raise ValueError(f"v_min = {config.v_min} must lie in [{lo_v}, {hi_v}) of the speed axis")
            shape = [1] * self.grid.ndim
            shape[speed_axis] = self.grid.shape[speed_axis]
            v = self.grid.coordinate_vectors[speed_axis]
            self._l_state = jnp.asarray((v - config.v_min).reshape(shape), jnp.float32)
        else:
            self._l_state = None
        # Guards the host mirror of h: a window write-back and a lookup never interleave, so a
        # 40 Hz control thread reads either the old or the new h, never a torn mix (the threaded
        # scheduler refines in the background).
        self._publish_lock = threading.Lock()
        self._l_sdf: Optional[np.ndarray] = None
        self._l_dev = None
        self._h = None
        self._h_np: Optional[np.ndarray] = None
        self._safe_count = 0
        self.dirty: Optional[tuple[float, float, float, float]] = None
        self._version = 0  # bumped by every change of the host mirror (see value_and_grad)
        self._block = None  # (node indices, version, the 4^n block of h they address)
        self._pending = None  # dispatched, unpublished refine windows (see refine_async)
        self._tiles = None  # the region convergence's kernels by window shape (see _tile_kernels)
        # The frontier: window-sized tiles of the grid, refined in turn beside the robot's window
        # while ℓ changed in or near them and h there has not settled since (frontier_windows).
        wx, wy = window
        nx, ny = self.grid.shape[:2]
        self._frontier_tiles = list(dict.fromkeys(self._kernel_window.origin(i, j)
                                                  for i in range(0, nx, wx) for j in range(0, ny, wy)))
        self._frontier_stale = [False] * len(self._frontier_tiles)
        self._frontier_next = 0  # where the round-robin over stale tiles resumes
        self._frontier_deltas: list = []  # (tile, its mark count, max |Δh| of its last substep) not yet read
        self._frontier_marks = [0] * len(self._frontier_tiles)  # times ℓ changed near each tile
        # Plain Python per-axis constants for the 40 Hz lookup (scalar indexing of numpy arrays
        # costs more than the arithmetic there).
        ndim = self.grid.ndim
        strides = np.cumprod((self.grid.shape[1:] + (1,))[::-1])[::-1]
        half = ndim // 2
        self._halves = (list(range(half)), list(range(half, ndim)))
        self._n_list = [int(v) for v in self.grid.shape]
        self._dx_list = [float(v) for v in self.grid.spacings]
        self._lo_list = [float(v) for v in self.grid.lo]
        self._stride_list = [int(v) for v in strides]
        self._periodic_list = [d in self.grid.periodic_dims for d in range(ndim)]

    def reset(self) -> None:
        """Forget the map and the value function: the next ``set_constraint`` starts from h⁰ = ℓ⁰.

        A new episode must not inherit the last one's h (it certified a different map).
        """
        with self._publish_lock:
            self._l_sdf = None
            self._l_dev = None
            self._h = None
            self._h_np = None
            self._safe_count = 0
            self.dirty = None
            self._version += 1
            self._block = None
            self._pending = None
            self._frontier_stale = [False] * len(self._frontier_tiles)
            self._frontier_next = 0
            self._frontier_deltas = []
            self._frontier_marks = [0] * len(self._frontier_tiles)

    # --- the constraint and the value -----------------------------------------------------
    def set_constraint(self, l_sdf_2d: np.ndarray,
                       dirty: Optional[tuple[float, float, float, float]] = None) -> None:
        """Take a new map: ℓ(x) = min(ℓ_sdf(px, py), v − v_min).

        The first call also sets h⁰ = ℓ⁰ (the paper's initialisation). Later calls only replace ℓ;
        h is refined against it by :meth:`refine` / :meth:`converge`.

        :param l_sdf_2d: clearance lower bound on the map grid nodes, shape ``grid2d.shape``
            (negative where unknown or occupied).
        :param dirty: ``(xmin, ymin, xmax, ymax)`` in m where ℓ_sdf changed; found by comparing
            with the previous map when not given.
        """
        # a private float32 copy: the mapper keeps writing its own array in place; the margin is
        # what the grid and the control period cannot resolve (RefineConfig.clearance_margin)
        l_sdf_2d = np.array(l_sdf_2d, dtype=np.float32)
        if self.config.clearance_margin:
            l_sdf_2d -= np.float32(self.config.clearance_margin)
        if l_sdf_2d.shape != tuple(self.grid.shape[:2]):
            raise ValueError(f"ℓ_sdf has shape {l_sdf_2d.shape}, the map grid is {self.grid.shape[:2]}")
        if not np.all(np.isfinite(l_sdf_2d)):
            # one NaN spreads through eq. (18) to the whole grid (and min(ℓ, ·) skips a NaN ℓ:
            # that node would lose its constraint); a mapper marks unknown space finite-negative
            raise ValueError(f"ℓ_sdf has {int(np.count_nonzero(~np.isfinite(l_sdf_2d)))} non-finite values")
        if self._l_sdf is not None:
            if dirty is None:
                changed = np.argwhere(l_sdf_2d != self._l_sdf)
                if len(changed):
                    (i0, j0), (i1, j1) = changed.min(0), changed.max(0)
                    xs, ys = self.grid.coordinate_vectors[:2]
                    dirty = (xs[i0], ys[j0], xs[i1], ys[j1])
            if dirty is not None and self._heading_axis is not None:
                # a footprint's ℓ at c reads the map around c + R(θ)p_j and its cell's corners
                pad = self._reach + float(sum(self.grid2d.spacing))
                dirty = (dirty[0] - pad, dirty[1] - pad, dirty[2] + pad, dirty[3] + pad)
            if dirty is not None:
                self._mark_frontier(dirty)
                self.dirty = dirty if self.dirty is None else (
                    min(self.dirty[0], dirty[0]), min(self.dirty[1], dirty[1]),
                    max(self.dirty[2], dirty[2]), max(self.dirty[3], dirty[3]))
        self._l_sdf = l_sdf_2d
        self._l_dev = jnp.asarray(self._constraint_table(l_sdf_2d))
        if self._h is None:
            self.set_values(np.asarray(self.constraint_values()))

    @property
    def map_floor(self) -> float:
        """The lowest map ℓ_sdf that can take part in a certified ℓ here, m (≤ 0): 0 for the map's
        own disk, the footprint's cover radius less ``map_radius`` otherwise. The mapper's
        monotone rule and the first convergence's region start there."""
        return map_floor(self.footprint, self.grid2d.spacing, self.config.n_theta, self.map_radius)

    def _constraint_table(self, l_sdf_2d: np.ndarray) -> np.ndarray:
        """ℓ as the kernel takes it: (nx, ny, 1, …) for the disk, (nx, ny, n_θ, 1, …) (the heading
        axis full) for a polygon footprint; ``l_sdf_2d`` has the margin subtracted already."""
        if self._heading_axis is None:
            if self.footprint.radius != self.map_radius:  # another disk than the map's
                l_sdf_2d = l_sdf_2d + np.float32(self.map_radius - self.footprint.radius)
            return l_sdf_2d.reshape(l_sdf_2d.shape + (1,) * (self.grid.ndim - 2))
        # the distance bound the map's disk clearance came from; the margin moves with it
        bound = l_sdf_2d + np.float32(self.map_radius)
        ax = self._heading_axis
        l3 = footprint_constraint(bound, self.grid2d.spacing, self._covers, self._drop)
        shape = [1] * self.grid.ndim
        shape[0], shape[1], shape[ax] = l3.shape
        return np.ascontiguousarray(l3.astype(np.float32)).reshape(shape)

    def constraint_values(self):
        """ℓ on the full state grid (JAX array; allocates the whole grid)."""
        self._require_constraint()
        l = jnp.broadcast_to(self._l_dev, self.grid.shape)
        return l if self._l_state is None else jnp.minimum(l, self._l_state)

    def set_values(self, h: np.ndarray) -> None:
        """Warm start from any candidate h on the grid (e.g. a previous converged value)."""
        h = np.asarray(h, dtype=np.float32)
        if h.shape != tuple(self.grid.shape):
            raise ValueError(f"h has shape {h.shape}, the grid is {self.grid.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError(f"h has {int(np.count_nonzero(~np.isfinite(h)))} non-finite values")
        with self._publish_lock:
            self._h = jnp.array(h)
            self._h_np = np.array(h)
            self._h_flat = self._h_np.reshape(-1)  # a view: write-backs show through
            self._safe_count = int(np.count_nonzero(self._h_np >= 0))
            self._version += 1
            self._block = None
            self._pending = None
            self._frontier_deltas = []  # they measured a superseded h

    @property
    def v_min(self) -> float:
        """The speed floor of ℓ, ``config.v_min`` (m/s)."""
        return self.config.v_min

    @property
    def values(self) -> np.ndarray:
        """h on the grid (read-only view of the host mirror), axes in state order."""
        self._require_values()
        view = self._h_np.view()
        view.flags.writeable = False
        return view

    # --- refinement ----------------------------------------------------------------------
    def refine(self, n_steps: Optional[int] = None, horizon: Optional[float] = None,
               center: Optional[Sequence[float]] = None, full: bool = False, frontier: bool = False) -> float:
        """Apply eq. (18) against the newest ℓ, warm-started from the current h.

        Where: ``full=True`` the whole grid; else a ``window_m`` square centred on ``center``
        (the robot's (px, py)); else windows tiling the dirty box grown by half a window; with
        nothing dirty and no centre, the whole grid.

        :param n_steps: substeps of size Δ (default ``config.substeps_per_update``; 0: nothing).
        :param horizon: alternatively, seconds of backward time (CFL steps, then the remainder).
        :param frontier: with ``center`` (a scheduled update), also refine up to
            ``config.frontier_windows`` stale tiles of the frontier, the same substeps each.
        :returns: max |h^k − h^(k−1)| of the last substep over the refined region (0.0 when no
            substep ran; NaN propagates, it is not hidden by the max); the frontier's tiles are
            not part of it.
        """
        self._require_constraint()
        self.publish()
        if horizon is not None:
            check_number("horizon", horizon)
            schedule = self._kernel_full.schedule(horizon, self.config.cfl)
        else:
            schedule = [(self.dt, _substeps(n_steps, self.config.substeps_per_update))]
        origins = self._origins(center, full)
        kernel = self._kernel_full if origins is None else self._kernel_window
        delta = 0.0
        for i0, j0 in (origins or [(0, 0)]):
            window = None
            for dt, n in schedule:
                if n < 1:
                    continue
                self._h, window, d = kernel(self._h, self._l_dev, i0, j0, dt, n, self._l_state)
                d = float(d)
                if math.isnan(d) or (not math.isnan(delta) and d > delta):  # a NaN sticks
                    delta = d
            if window is not None:
                self._write_back(kernel, i0, j0, window)
        if frontier and center is not None and not full:
            kernel = self._kernel_window
            for t in self._frontier_pick():
                ti, tj = self._frontier_tiles[t]
                window, d = None, None
                for dt, n in schedule:
                    if n >= 1:
                        self._h, window, d = kernel(self._h, self._l_dev, ti, tj, dt, n, self._l_state)
                if window is not None:
                    self._write_back(kernel, ti, tj, window)
                    self._frontier_deltas.append((t, self._frontier_marks[t], d))
            self._settle_frontier()
        return delta

    def refine_async(self, center: Sequence[float], n_steps: Optional[int] = None, frontier: bool = False) -> None:
        """Dispatch one scheduled refine update (the window around ``center``) without waiting.

        JAX runs the kernel in the background. The device h moves on at once (a later refine
        or convergence starts from it), but lookups keep answering from the published h until
        :meth:`publish`, which waits for the kernel and writes the window back. At most one
        update is pending: the next ``refine_async`` (or any synchronous refine) publishes the
        previous one first.

        :param center: the robot's state. :param n_steps: as for :meth:`refine`.
        :param frontier: also dispatch up to ``config.frontier_windows`` stale frontier tiles,
            published with the window.
        """
        self._require_constraint()
        self.publish()
        kernel = self._kernel_window
        (i0, j0), = self._origins(center, False)
        n = _substeps(n_steps, self.config.substeps_per_update)
        if n == 0:
            return
        self._h, _, _ = kernel(self._h, self._l_dev, i0, j0, self.dt, n, self._l_state, lean=True)
        pending = [(kernel, i0, j0)]  # clamped origins (from _origins and the tiles)
        for t in (self._frontier_pick() if frontier else ()):
            ti, tj = self._frontier_tiles[t]
            self._h, _, d = kernel(self._h, self._l_dev, ti, tj, self.dt, n, self._l_state, window=False)
            pending.append((kernel, ti, tj))
            self._frontier_deltas.append((t, self._frontier_marks[t], d))
        self._pending = pending

    def publish(self) -> bool:
        """Make the pending :meth:`refine_async` update visible to lookups (blocks until it is
        computed). Returns whether there was one."""
        pending, self._pending = self._pending, None
        if pending is None:
            return False
        # Nothing has touched the device h since the dispatch (every other writer publishes
        # first), so its windows are the update's. np.asarray of a CPU array is a view, not a
        # copy; it is dropped before the next kernel call donates h.
        h = np.asarray(self._h)
        for kernel, i0, j0 in pending:
            self._write_back(kernel, i0, j0, h[i0:i0 + kernel.window[0], j0:j0 + kernel.window[1]])
        del h
        self._settle_frontier()
        return True

    # --- the frontier ------------------------------------------------------------------------
    @property
    def frontier_stale_tiles(self) -> int:
        """How many frontier tiles wait to be refined (0: h has settled beyond the window)."""
        return sum(self._frontier_stale)

    def _mark_frontier(self, box: tuple[float, float, float, float]) -> None:
        """Mark stale the frontier tiles within half a window of ``box`` (m), where ℓ changed:
        h may now grow there and in the tiles it drains into."""
        if not self.config.frontier_windows or len(self._frontier_tiles) < 2:
            return
        grow = 0.5 * self.config.window_m
        i0, j0 = self.grid2d.index_of(np.array([box[0] - grow, box[1] - grow]))
        i1, j1 = self.grid2d.index_of(np.array([box[2] + grow, box[3] + grow]))
        self._mark_tiles(int(i0), int(i1), int(j0), int(j1))

    def _mark_tiles(self, i0: int, i1: int, j0: int, j1: int) -> None:
        """Mark stale (and count a mark on) every tile that overlaps the nodes [i0, i1] × [j0, j1]."""
        wx, wy = self._kernel_window.window
        for t, (a, b) in enumerate(self._frontier_tiles):
            if a <= i1 and a + wx - 1 >= i0 and b <= j1 and b + wy - 1 >= j0:
                self._frontier_stale[t] = True
                self._frontier_marks[t] += 1

    def _frontier_pick(self) -> list[int]:
        """Up to ``frontier_windows`` stale tiles, in turn. (A tile that is the robot's window
        is refined twice in that update; only its own refine says whether it has settled.)"""
        k, n = self.config.frontier_windows, len(self._frontier_tiles)
        picked: list[int] = []
        if not k or n < 2:
            return picked
        for step in range(n):
            t = (self._frontier_next + step) % n
            if self._frontier_stale[t]:
                picked.append(t)
                if len(picked) == k:
                    break
        if picked:
            self._frontier_next = (picked[-1] + 1) % n
        return picked

    def _settle_frontier(self) -> None:
        """Read the refined tiles' max |Δh|: a tile that moved less than ``convergence_eps``
        has settled, unless ℓ changed near it since its refine was dispatched (that refine
        measured the older ℓ); one that moved more stays stale and makes its neighbours stale
        (h it raised at its edge lets theirs grow)."""
        deltas, self._frontier_deltas = self._frontier_deltas, []
        wx, wy = self._kernel_window.window
        for t, marks, d in deltas:
            if float(d) < self.config.convergence_eps:  # NaN: not settled
                if marks == self._frontier_marks[t]:
                    self._frontier_stale[t] = False
                continue
            a, b = self._frontier_tiles[t]
            self._mark_tiles(a - 1, a + wx, b - 1, b + wy)  # the tile and its neighbours

    @property
    def pending(self) -> bool:
        """Whether a dispatched refine update is not published yet."""
        return self._pending is not None

    def warm_up(self, lean: bool = True) -> None:
        """Compile the windowed refine now (once per process, grid and variant), on scratch data.

        The first scheduled refine would otherwise compile it in the middle of an episode (a
        2-3 s stall of the refine loop; in simulation time, of the whole episode). h and ℓ are
        untouched. ``lean``: the variant :meth:`refine_async` uses; else the one of :meth:`refine`.
        A no-op before the first ``set_constraint`` (the kernel's shapes need ℓ).
        """
        if self._l_dev is not None:
            self._kernel_window.warm_up(self._l_dev, self._l_state, lean=lean)
            if lean and self.config.frontier_windows and len(self._frontier_tiles) > 1:
                # refine_async's frontier tiles: the variant with max |Δh| and no window copy
                self._kernel_window.warm_up(self._l_dev, self._l_state, lean=False, window=False)

    def converge(self, eps: Optional[float] = None, max_iterations: Optional[int] = None,
                 center: Optional[Sequence[float]] = None, full: bool = True) -> tuple[int, bool]:
        """Refine until max |h^k − h^(k−1)| < eps (Algorithm 1, line 2).

        :returns: (substeps taken, whether it converged).
        """
        eps, cap = _convergence_args(self.config, eps, max_iterations)
        chunk = max(self.config.substeps_per_update, 10)
        steps = 0
        while steps < cap:
            n = min(chunk, cap - steps)
            delta = self.refine(n_steps=n, center=center, full=full and center is None)
            steps += n
            if not math.isfinite(delta):
                raise FloatingPointError(f"refinement produced a non-finite h (max |Δh| = {delta})")
            if delta < eps:
                if center is None:
                    self.dirty = None
                    if full:  # every tile has settled
                        self._frontier_stale = [False] * len(self._frontier_tiles)
                return steps, True
        return steps, False

    def converge_region(self, box: tuple[float, float, float, float], eps: Optional[float] = None,
                        max_iterations: Optional[int] = None, quantum: int = 16) -> tuple[int, bool]:
        """Refine to convergence on one (px, py) box only, the rest of h frozen as its boundary.

        For the initial convergence on a large map (Algorithm 1, line 2): outside the region the
        robot can reach safely ℓ < 0, so h = ℓ < 0 there is already a fixed point of eq. (18) and
        refining it is wasted work. The box is rounded up to a multiple of ``quantum`` nodes so a
        few compiled window shapes serve every episode. Falls back to the full grid when the box
        covers most of it. With ``fixed_shapes``, the box is
        tiled with the refine window's kernel and its half windows instead
        (:meth:`_converge_tiles`): no new shape after the first convergence, at the price of more
        sweeps (slower than one box-shaped kernel).

        :param box: ``(xmin, ymin, xmax, ymax)`` in m.
        :returns: (substeps taken, whether it converged).
        """
        self._require_constraint()
        self.publish()
        eps, cap = _convergence_args(self.config, eps, max_iterations)
        nx, ny = self.grid.shape[:2]
        i0, j0 = self.grid2d.index_of(np.array(box[:2]))
        i1, j1 = self.grid2d.index_of(np.array(box[2:]))
        if self.fixed_shapes:
            return self._converge_tiles(int(i0), int(j0), int(i1), int(j1), eps, cap)
        wx = min(nx, int(np.ceil((i1 - i0 + 1) / quantum)) * quantum)
        wy = min(ny, int(np.ceil((j1 - j0 + 1) / quantum)) * quantum)
        if wx * wy >= 0.7 * nx * ny:
            return self.converge(eps, cap, full=True)
        kernel = get_kernel(self.dynamics, self.grid, (wx, wy))
        oi, oj = kernel.origin(int(i0), int(j0))
        chunk = max(self.config.substeps_per_update, 10)
        steps, window = 0, None
        while steps < cap:
            n = min(chunk, cap - steps)
            self._h, window, delta = kernel(self._h, self._l_dev, oi, oj, self.dt, n, self._l_state)
            steps += n
            if not math.isfinite(float(delta)):
                raise FloatingPointError(f"refinement produced a non-finite h (max |Δh| = {float(delta)})")
            if float(delta) < eps:
                self._write_back(kernel, oi, oj, window)
                return steps, True
        self._write_back(kernel, oi, oj, window)
        return steps, False

    def _tile_kernels(self) -> dict[tuple[int, int], Any]:
        """The kernels that tile a region convergence: the refine window and its halves along
        each axis (four shapes, built and compiled on the first convergence, so that a later
        world compiles nothing whichever shapes its box needs)."""
        if self._tiles is None:
            (wx, wy), (hx, hy) = self._kernel_window.window, _half_window(self._kernel_window.window)
            self._tiles = {(a, b): self._kernel_window if (a, b) == (wx, wy) else get_kernel(self.dynamics, self.grid, (a, b))
                           for a in dict.fromkeys((wx, hx)) for b in dict.fromkeys((wy, hy))}
        for kernel in self._tiles.values():
            kernel.warm_up(self._l_dev, self._l_state, lean=False, window=False)
        return self._tiles

    def _converge_tiles(self, i0: int, j0: int, i1: int, j1: int, eps: float, cap: int) -> tuple[int, bool]:
        """Converge on the nodes [i0, i1] × [j0, j1] with compiled kernels only: sweeps over the
        windows tiling the box, each window refined a chunk of substeps with its neighbours'
        current h as its frozen halo, until one sweep changes no window by ``eps`` or more.
        The fixed point is the region convergence's. Each axis is covered by refine windows and
        at most one half window (:func:`_tile_cover`): a box a few nodes wider than a window
        costs a window and a half along that axis, not two windows."""
        kernels = self._tile_kernels()
        full, half = self._kernel_window.window, _half_window(self._kernel_window.window)
        tiles = list(dict.fromkeys((kernels[(a, b)], *kernels[(a, b)].origin(x, y))
                                   for x, a in _tile_cover(i0, i1, full[0], half[0])
                                   for y, b in _tile_cover(j0, j1, full[1], half[1])))
        chunk = max(self.config.substeps_per_update, 10)
        steps, converged = 0, False
        while steps < cap and not converged:
            n = min(chunk, cap - steps)
            # the sweep's windows are all dispatched before any max |Δh| is read: reading each
            # one right after its dispatch would leave the queue empty while the host waits
            deltas = []
            for kernel, oi, oj in tiles:  # the final h is read at the end: no window copies
                self._h, _, d = kernel(self._h, self._l_dev, oi, oj, self.dt, n, self._l_state, window=False)
                deltas.append(d)
            values = [float(d) for d in deltas]
            delta = max(values) if all(map(math.isfinite, values)) else math.nan
            if not math.isfinite(delta):
                raise FloatingPointError(f"refinement produced a non-finite h (max |Δh| = {delta})")
            steps += n
            converged = delta < eps
        h = np.asarray(self._h)
        for kernel, oi, oj in tiles:  # overlapping windows (clamped at the grid edge) read the final h
            wx, wy = kernel.window
            self._write_back(kernel, oi, oj, h[oi:oi + wx, oj:oj + wy])
        return steps, converged

    def _origins(self, center, full):
        if full:
            return None
        wx, wy = self._kernel_window.window
        dx, dy = self.grid2d.spacing
        if center is not None:
            ci = (float(center[0]) - self.grid.lo[0]) / dx
            cj = (float(center[1]) - self.grid.lo[1]) / dy
            return [self._kernel_window.origin(int(round(ci - (wx - 1) / 2)), int(round(cj - (wy - 1) / 2)))]
        if self.dirty is None:
            return None
        grow = 0.5 * self.config.window_m
        x0, y0, x1, y1 = self.dirty
        i0, j0 = self.grid2d.index_of(np.array([x0 - grow, y0 - grow]))
        i1, j1 = self.grid2d.index_of(np.array([x1 + grow, y1 + grow]))
        ni = int(np.ceil((i1 - i0 + 1) / wx))
        nj = int(np.ceil((j1 - j0 + 1) / wy))
        return [self._kernel_window.origin(i0 + a * wx, j0 + b * wy) for a in range(ni) for b in range(nj)]

    def _write_back(self, kernel, i0, j0, window) -> None:
        """Copy a refined window into the host mirror (under the publish lock)."""
        i0, j0 = kernel.origin(i0, j0)
        wx, wy = kernel.window
        new = np.asarray(window)
        with self._publish_lock:
            block = self._h_np[i0:i0 + wx, j0:j0 + wy]
            before = int(np.count_nonzero(block >= 0))
            block[...] = new
            self._safe_count += int(np.count_nonzero(block >= 0)) - before
            self._version += 1

    # --- lookup ------------------------------------------------------------------------------
    def safe_fraction(self) -> float:
        """Share of the grid's nodes with h ≥ 0."""
        self._require_values()
        return self._safe_count / self.grid.size

    def value(self, state: Sequence[float]) -> float:
        """h(x) by multilinear interpolation (θ periodic, other axes clamped to the box)."""
        return self.value_and_grad(state)[0]

    def value_and_grad(self, state: Sequence[float]) -> tuple[float, np.ndarray]:
        """h(x) and ∇h(x) at one state (θ periodic; clamped, never NaN, at the box edges).

        Both are separable weightings of the 4^n block of nodes i−1 .. i+2 around x: ∇h is the
        multilinear interpolant of the nodal central differences (one-sided where an index was
        clamped). The 40 Hz filter moves ~1 cm per call, so consecutive calls mostly read the
        same block: it is kept, with the version of h it was read from, and gathered again only
        when the cell or h changed (every write-back bumps the version).
        """
        if self._h_np is None:
            self._require_values()
        n_l, dx_l, lo_l, per_l = self._n_list, self._dx_list, self._lo_list, self._periodic_list
        nd = len(n_l)
        base, ws, spans = [], [], []
        for d in range(nd):
            n, dx = n_l[d], dx_l[d]
            x = float(state[d])
            if not math.isfinite(x):
                raise ValueError(f"state component {d} is not finite: {x}")
            q = (x - lo_l[d]) / dx
            if per_l[d]:
                q %= n
                i = int(q)
                if i > n - 1:
                    i = n - 1
                spans.append((2.0 * dx, 2.0 * dx))
            else:
                if q < 0.0:
                    q = 0.0
                elif q > n - 1.0:
                    q = n - 1.0
                i = int(q)
                if i > n - 2:
                    i = n - 2
                # one-sided differences where node i−1 or i+2 is clamped to the edge
                spans.append((2.0 * dx if i > 0 else dx, 2.0 * dx if i + 2 < n else dx))
            base.append(i)
            ws.append(q - i)
        key = tuple(base)
        with self._publish_lock:
            cached = self._block
            if cached is not None and cached[0] == key and cached[1] == self._version:
                block = cached[2]
            else:
                block = self._h_flat.take(self._block_index(self._block_nodes(base)))
                if nd == 4:
                    block = block.ravel().tolist()
                self._block = (key, self._version, block)
        if nd == 4:
            return _value_and_grad_4d(ws, spans, block)
        interp = [(0.0, 1.0 - w, w, 0.0) for w in ws]
        # (1−w)·(h[i+1]−h[i−1])/span_a + w·(h[i+2]−h[i])/span_b
        deriv = [(-(1.0 - w) / sa, -w / sb, (1.0 - w) / sa, w / sb) for w, (sa, sb) in zip(ws, spans)]
        rows, cols = self._halves
        a = _kron_rows(interp, deriv, rows)
        b = _kron_rows(interp, deriv, cols)
        p = a @ block @ b.T
        grad = np.concatenate((p[1:, 0], p[0, 1:]))
        return float(p[0, 0]), grad

    def _block_nodes(self, base) -> list:
        """The 4 node indices i−1 .. i+2 per axis (wrapped on periodic axes, else clamped)."""
        out = []
        for i, n, periodic in zip(base, self._n_list, self._periodic_list):
            if periodic:
                out.append(((i - 1) % n, i, (i + 1) % n, (i + 2) % n))
            else:
                out.append((max(i - 1, 0), i, i + 1, min(i + 2, n - 1)))
        return out

    def _block_index(self, nodes) -> np.ndarray:
        """Flat indices of the 4^n block: (4^|rows|, 4^|cols|), state axes in order."""
        rows, cols = self._halves
        st = self._stride_list
        def flat(dims):
            index = None
            for d in dims:
                off = np.array(nodes[d]) * st[d]
                index = off if index is None else (index[:, None] + off[None, :]).ravel()
            return index
        return flat(rows)[:, None] + flat(cols)[None, :]

    def optimal_control(self, state: Sequence[float]) -> np.ndarray:
        """u*(x) = argmax_u ∇h(x)·g(x) u over the input box."""
        _, grad = self.value_and_grad(state)
        return np.asarray(self.dynamics.optimal_control(grad, np.asarray(state, dtype=float), np), dtype=float)

    def _require_constraint(self) -> None:
        if self._l_dev is None:
            raise RuntimeError("no constraint yet: call set_constraint(l_sdf_2d) first")

    def _require_values(self) -> None:
        if self._h_np is None:
            raise RuntimeError("no value function yet: call set_constraint(l_sdf_2d) or set_values(h) first")


def _substeps(n_steps, default: int) -> int:
    """``n_steps`` (None: ``default``) as a substep count >= 0."""
    return int(default) if n_steps is None else check_integer("n_steps", n_steps, 0)


def _half_window(window: tuple[int, int]) -> tuple[int, int]:
    """The half window of a region convergence's tiling, per axis (at least 2 nodes)."""
    return tuple(max(2, (int(w) + 1) // 2) for w in window)  # type: ignore[return-value]


def _tile_cover(lo: int, hi: int, full: int, half: int) -> list[tuple[int, int]]:
    """(start, size) of the windows that cover the nodes lo..hi along one axis, side by side:
    whole windows while more than half a window is left, then a half window if one is.

    >>> _tile_cover(0, 41, 41, 21)
    [(0, 41), (41, 21)]
    """
    out, start = [], int(lo)
    while start <= hi:
        size = full if hi - start + 1 > half else half
        out.append((start, size))
        start += size
    return out


def _convergence_args(config, eps, max_iterations) -> tuple[float, int]:
    eps = config.convergence_eps if eps is None else eps
    cap = config.max_iterations if max_iterations is None else max_iterations
    return check_number("eps", eps, positive=True), check_integer("max_iterations", cap, 1)


def _value_and_grad_4d(ws: list, spans: list, B: list) -> tuple[float, np.ndarray]:
    """The 4-D case of the separable weighting, as straight-line code on Python floats.

    ``ws``: the fractional position in the cell per axis; ``spans``: the two central-difference
    spans per axis; ``B``: the 4×4×4×4 block, flat (index 64a + 16b + 4c + e). The interpolation
    weights vanish on the outer nodes, so h needs the 2^4 inner corners and each ∂_d h the 4
    nodes of axis d times the 2^3 inner ones of the others: ~140 multiply-adds, which plain
    Python does faster than numpy dispatches the equivalent small matrix products (and it stays
    fast when the control loop's caches are cold). Generated by unrolling the generic path;
    the tests check it against an einsum over the same block.
    """
    w0, w1, w2, w3 = ws
    i00, i01, i10, i11, i20, i21, i30, i31 = 1.0 - w0, w0, 1.0 - w1, w1, 1.0 - w2, w2, 1.0 - w3, w3
    (a0, b0), (a1, b1), (a2, b2), (a3, b3) = spans
    d00, d01, d02, d03 = -i00 / a0, -w0 / b0, i00 / a0, w0 / b0
    d10, d11, d12, d13 = -i10 / a1, -w1 / b1, i10 / a1, w1 / b1
    d20, d21, d22, d23 = -i20 / a2, -w2 / b2, i20 / a2, w2 / b2
    d30, d31, d32, d33 = -i30 / a3, -w3 / b3, i30 / a3, w3 / b3
    w11, w12, w21, w22 = i20 * i30, i20 * i31, i21 * i30, i21 * i31
    v01 = w11 * B[21] + w12 * B[22] + w21 * B[25] + w22 * B[26]
    v02 = w11 * B[37] + w12 * B[38] + w21 * B[41] + w22 * B[42]
    v10 = w11 * B[69] + w12 * B[70] + w21 * B[73] + w22 * B[74]
    v11 = w11 * B[85] + w12 * B[86] + w21 * B[89] + w22 * B[90]
    v12 = w11 * B[101] + w12 * B[102] + w21 * B[105] + w22 * B[106]
    v13 = w11 * B[117] + w12 * B[118] + w21 * B[121] + w22 * B[122]
    v20 = w11 * B[133] + w12 * B[134] + w21 * B[137] + w22 * B[138]
    v21 = w11 * B[149] + w12 * B[150] + w21 * B[153] + w22 * B[154]
    v22 = w11 * B[165] + w12 * B[166] + w21 * B[169] + w22 * B[170]
    v23 = w11 * B[181] + w12 * B[182] + w21 * B[185] + w22 * B[186]
    v31 = w11 * B[213] + w12 * B[214] + w21 * B[217] + w22 * B[218]
    v32 = w11 * B[229] + w12 * B[230] + w21 * B[233] + w22 * B[234]
    t11 = (i30 * (d20 * B[81] + d21 * B[85] + d22 * B[89] + d23 * B[93])
           + i31 * (d20 * B[82] + d21 * B[86] + d22 * B[90] + d23 * B[94]))
    u11 = (i20 * (d30 * B[84] + d31 * B[85] + d32 * B[86] + d33 * B[87])
           + i21 * (d30 * B[88] + d31 * B[89] + d32 * B[90] + d33 * B[91]))
    t12 = (i30 * (d20 * B[97] + d21 * B[101] + d22 * B[105] + d23 * B[109])
           + i31 * (d20 * B[98] + d21 * B[102] + d22 * B[106] + d23 * B[110]))
    u12 = (i20 * (d30 * B[100] + d31 * B[101] + d32 * B[102] + d33 * B[103])
           + i21 * (d30 * B[104] + d31 * B[105] + d32 * B[106] + d33 * B[107]))
    t21 = (i30 * (d20 * B[145] + d21 * B[149] + d22 * B[153] + d23 * B[157])
           + i31 * (d20 * B[146] + d21 * B[150] + d22 * B[154] + d23 * B[158]))
    u21 = (i20 * (d30 * B[148] + d31 * B[149] + d32 * B[150] + d33 * B[151])
           + i21 * (d30 * B[152] + d31 * B[153] + d32 * B[154] + d33 * B[155]))
    t22 = (i30 * (d20 * B[161] + d21 * B[165] + d22 * B[169] + d23 * B[173])
           + i31 * (d20 * B[162] + d21 * B[166] + d22 * B[170] + d23 * B[174]))
    u22 = (i20 * (d30 * B[164] + d31 * B[165] + d32 * B[166] + d33 * B[167])
           + i21 * (d30 * B[168] + d31 * B[169] + d32 * B[170] + d33 * B[171]))
    w0011, w0012, w0021, w0022 = i00 * i10, i00 * i11, i01 * i10, i01 * i11
    val = w0011 * v11 + w0012 * v12 + w0021 * v21 + w0022 * v22
    g2 = w0011 * t11 + w0012 * t12 + w0021 * t21 + w0022 * t22
    g3 = w0011 * u11 + w0012 * u12 + w0021 * u21 + w0022 * u22
    g0 = (d00 * (i10 * v01 + i11 * v02) + d01 * (i10 * v11 + i11 * v12)
        + d02 * (i10 * v21 + i11 * v22) + d03 * (i10 * v31 + i11 * v32))
    g1 = (d10 * (i00 * v10 + i01 * v20) + d11 * (i00 * v11 + i01 * v21)
        + d12 * (i00 * v12 + i01 * v22) + d13 * (i00 * v13 + i01 * v23))

    return val, np.array((g0, g1, g2, g3))


def _kron_rows(interp: list, deriv: list, dims: list) -> np.ndarray:
    """Weights over the 4^len(dims) nodes of ``dims``: row 0 is ⊗_d interp[d], row 1+k has
    deriv in place of interp for the k-th of ``dims``."""
    if len(dims) == 2:
        d0, d1 = dims
        i0, i1 = interp[d0], interp[d1]
        return (np.array((i0, deriv[d0], i0))[:, :, None] * np.array((i1, i1, deriv[d1]))[:, None, :]).reshape(3, 16)
    if len(dims) == 1:
        return np.array((interp[dims[0]], deriv[dims[0]]))
    weights = None
    for k, d in enumerate(dims):
        stack = np.array([deriv[d] if r == k + 1 else interp[d] for r in range(len(dims) + 1)])
        weights = stack if weights is None else (weights[:, :, None] * stack[:, None, :]).reshape(len(stack), -1)
    return weights
