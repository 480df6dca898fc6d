"""The pure GP-CBF safety filter: mapper + barrier + QP, driven by Algorithm 1's scheduler.

``SafetyFilter`` knows nothing of Gymnasium. Per control step it reads h(x), ∇h(x) from the
barrier, forms L_f h and L_g h from the dynamics, and solves the QP of eq. (20). The scheduler
calls the mapper every 1/map_hz and refines the value function every 1/refine_hz, in *simulation
time* by default so an episode is a deterministic function of its seed (Algorithm 1, lines 4–13).
At reset it maps the first scan and refines to convergence before the first action (line 2). As
on the robot, where a refine update takes its whole period, an update started at one refine tick
is used from the next (``SchedulerConfig.async_refine``); meanwhile its kernel runs in the
background. The map likewise reaches the barrier one map tick after its scan (``async_map``), so
the mapper's GP kernels run while the env steps.

``ThreadedScheduler`` runs the same map and refine loops on the wall clock in background threads
for the real robot; the barrier publishes each new h atomically (double buffering), so the 40 Hz
control loop never reads a half-written value function.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Optional, Protocol

import numpy as np

from ..dynamics import ControlAffineDynamics
from .cbf_qp import CBFQP, FilterConfig

__all__ = ["SchedulerConfig", "FilterInfo", "Barrier", "SafetyFilter", "ThreadedScheduler"]


class Barrier(Protocol):
    """What the filter needs of a barrier (refined CBVF, or a raw SDF for the GP-SDF baseline)."""

    def set_constraint(self, l_sdf: np.ndarray, dirty: Optional[tuple] = None) -> None: ...

    def refine(self, center: Optional[np.ndarray] = None) -> Any: ...

    def converge(self) -> Any: ...

    def value_and_grad(self, state: np.ndarray) -> tuple[float, np.ndarray]: ...

    def safe_fraction(self) -> float: ...


@dataclass(frozen=True)
class SchedulerConfig:
    """Rates of Algorithm 1.

    :param map_hz: mapper update rate f_map (sim time), Hz. The paper: 10 Hz (SimpleNav).
    :param refine_hz: value-function refinement rate f_refine, Hz. The paper: ~3 Hz.
    :param converge_at_reset: refine to convergence on the first scan before the first action.
    :param converge_margin_m: that convergence covers the certified region's bounding box grown
        by this margin (the rest of the grid has h = ℓ < 0, already a fixed point).
    :param async_refine: simulation-time mode: a refine update started at tick t is used by the
        filter from the next refine tick, t + 1/refine_hz, as on the robot, where an update
        takes its whole period and the 40 Hz loop runs on the last finished CBVF (paper,
        section V-A). Deterministic (publication is tied to sim time, not to when the kernel
        finishes), and it lets the kernel run in the background (JAX async dispatch) while the
        env steps and the mapper work. Both the old and the new h are valid CBVFs (Lemma 3), so
        the lag costs conservatism, not safety. False: each update is used from the step it is
        made in. The threaded (wall-clock) mode always waits for its updates.
    :param async_map: the same for the map, with a mapper that has ``begin_update``/``flush``
        (GP-SDF): a scan mapped at map tick t reaches the barrier at the next map tick,
        t + 1/map_hz, so the mapper's GP kernels run in the background while the env steps.
        Deterministic for the same reason; the older ℓ is a valid lower bound too (it is built
        from less data), so this also costs conservatism, not safety. The reset's first scan
        and the threaded mode are always mapped at once.
    :param lazy_map: simulation-time mode, with a barrier that reads ℓ only when it refines
        (the refined CBVF) and a mapper that has ``fuse`` (GP-SDF): every scan still goes into
        the map at ``map_hz`` (its BHM update), but the rest of the update (surface, local GPs,
        eq. (15): most of its cost) runs only for the scans whose ℓ a refine reads, once for
        all the scans fused since. Which ones is found by running the scheduler's tick
        arithmetic ahead, so it needs calls at a fixed step (an env's dt); irregular calls (a
        bag replay's scan times) map every scan, and a call that breaks the prediction (late,
        or a map tick without a scan) builds the fused scans at once, so no refine reads an
        older map than without ``lazy_map``. At the paper's SimpleNav rates (10 Hz map,
        3 Hz refine) that is one scan per refine, 3 in 10, and each refine reads the map of the
        same scan as without ``lazy_map`` (that map is built from the same scans, though not
        bit for bit the same: see ``GPSDFMapper.fuse``). No effect where ``refine_hz ≥ map_hz`` (every map
        is read). The threaded mode and a barrier that is ℓ itself (GP-SDF, SDF-CBF) always
        map fully.
    """

    map_hz: float = 10.0
    refine_hz: float = 3.0
    converge_at_reset: bool = True
    converge_margin_m: float = 1.0
    async_refine: bool = True
    async_map: bool = True
    lazy_map: bool = True

    def __post_init__(self) -> None:
        if not (self.map_hz > 0 and self.refine_hz > 0):
            raise ValueError(f"map_hz and refine_hz must be > 0, got {self.map_hz}, {self.refine_hz}")

    @classmethod
    def paper(cls) -> "SchedulerConfig":
        return cls(map_hz=10.0, refine_hz=3.0, converge_at_reset=True)


@dataclass
class FilterInfo:
    """What one filter call did (all inputs in physical units).

    :param status: QP status: nominal / solved / repaired / infeasible / solver_failed /
        nonfinite_action.
    :param clipped: the nominal input lay outside the box and was clipped before filtering.
    """

    u_nom: np.ndarray
    u_safe: np.ndarray
    h: float
    intervened: bool
    fallback: bool
    status: str
    residual: float
    clipped: bool
    safe_fraction: float
    qp_time_s: float
    filter_time_s: float
    map_updates: int
    refine_updates: int
    map_time_s: float
    refine_time_s: float

    def as_dict(self) -> dict:
        # Shallow: the wrapper calls this every step, and dataclasses.asdict deep-copies the
        # arrays (~17 µs); u_nom / u_safe are fresh arrays per call, so sharing them is safe.
        return dict(vars(self))


class SafetyFilter:
    """``filter(state, u_nom) -> (u_safe, FilterInfo)`` with Algorithm 1's map/refine schedule.

    :param dynamics: the robot's control-affine model.
    :param mapper: a ``gpcbf_gym.mapping.Mapper`` (LiDAR → ℓ_sdf on its grid), or None when the
        barrier's constraint is fixed (e.g. a known map).
    :param barrier: the value function to filter with (see ``Barrier``).
    :param filter_config: the QP's settings.
    :param scheduler_config: map/refine rates.
    """

    def __init__(
        self,
        dynamics: ControlAffineDynamics,
        mapper: Any,
        barrier: Barrier,
        filter_config: FilterConfig = FilterConfig(),
        scheduler_config: SchedulerConfig = SchedulerConfig(),
    ) -> None:
        self.dynamics = dynamics
        self.mapper = mapper
        self.barrier = barrier
        self.config = filter_config
        self.schedule = scheduler_config
        self.qp = CBFQP(dynamics.u_lo, dynamics.u_hi, filter_config)
        # Serializes map and refine updates when they run in background threads (the barrier's
        # own publish lock keeps lookups consistent with a concurrent refine).
        self._model_lock = threading.RLock()
        self._reset_counters()

    def _reset_counters(self) -> None:
        self.map_updates = 0
        self.refine_updates = 0
        self.map_time_s = 0.0
        self.refine_time_s = 0.0
        self.last_map_update = None
        self._next_map_t = 0.0
        self._last_t = None  # the last observe's time and the step before it (see observe)
        self._last_dt = None
        self._lazy_expect = None  # when a fused-only scan's judgement expects the next map call
        self._next_refine_t = 0.0
        self._safe_fraction = float("nan")

    @property
    def safe_fraction(self) -> float:
        """The certified fraction of the grid after the newest published refine (NaN before reset)."""
        return self._safe_fraction

    # --- Algorithm 1 -----------------------------------------------------------------------
    def reset(self, state: np.ndarray, scan: Optional[dict], t: float = 0.0) -> None:
        """Map the first scan and (by default) refine to convergence (Algorithm 1, line 2)."""
        self._reset_counters()
        if self.mapper is not None:
            self.mapper.reset()
        if hasattr(self.barrier, "reset"):
            self.barrier.reset()
        self.update_map(state, scan, pipelined=False)
        t0 = time.perf_counter()
        if self.schedule.converge_at_reset:
            self._converge_initial(state)
        else:
            self.barrier.refine(center=np.asarray(state))
        if hasattr(self.barrier, "warm_up"):  # compile the scheduled refine now, not mid-episode
            self.barrier.warm_up(lean=self.schedule.async_refine)
        self.refine_time_s += time.perf_counter() - t0
        self.refine_updates += 1
        self._safe_fraction = float(self.barrier.safe_fraction())
        self._next_map_t = t + 1.0 / self.schedule.map_hz
        self._next_refine_t = t + 1.0 / self.schedule.refine_hz
        self._last_t, self._last_dt = t, None

    def _converge_initial(self, state: np.ndarray) -> None:
        """Refine the first value function to convergence where it matters.

        Only states with ℓ ≥ 0 can be certified, and h = ℓ < 0 elsewhere is already a fixed
        point, so on large maps the convergence runs on the certified region's bounding box
        grown by a margin (the reach of the braking/turning dynamics), not on the whole grid.
        """
        sdf = None
        if self.mapper is not None:
            sdf = self.mapper.sdf() if callable(self.mapper.sdf) else self.mapper.sdf
        converge_region = getattr(self.barrier, "converge_region", None)
        if sdf is None or converge_region is None or not hasattr(self.mapper, "grid"):
            self.barrier.converge()
            return
        free = np.argwhere(np.asarray(sdf) >= 0.0)
        if len(free) == 0:
            self.barrier.converge()
            return
        g = self.mapper.grid
        dx, dy = g.spacing
        (i0, j0), (i1, j1) = free.min(0), free.max(0)
        margin = self.schedule.converge_margin_m
        box = (g.lo[0] + i0 * dx - margin, g.lo[1] + j0 * dy - margin, g.lo[0] + i1 * dx + margin, g.lo[1] + j1 * dy + margin)
        converge_region(box)

    def update_map(self, state: np.ndarray, scan: Optional[dict], pipelined: Optional[bool] = None,
                   tick: Optional[tuple[float, Optional[float], float]] = None) -> None:
        """One mapper update, then hand the new ℓ_sdf to the barrier (not yet refined).

        :param pipelined: begin mapping the scan and hand the barrier the PREVIOUS scan's
            completed map (``async_map``, the default in simulation time; needs a mapper with
            ``begin_update``/``flush``), or map the scan and hand over its map now.
        :param tick: ``(t, dt, next map tick)`` from the scheduler, ``dt`` its fixed step or None
            when its calls are irregular. With a step, ``lazy_map`` only fuses a scan whose map
            no refine would read. None: map it fully.
        """
        if self.mapper is None:
            return
        # A scan only fused was judged unread on the prediction that the next map call comes at
        # a known time with a scan. If it does not (a late call, no scan), a refine before the
        # next build may be due that map: build the fused scans now (never an older map than
        # with every map built).
        lazy = (self.schedule.lazy_map and self.map_updates > 0 and hasattr(self.mapper, "fuse")
                and getattr(self.barrier, "reads_map_at_refine", False))
        expected, self._lazy_expect = self._lazy_expect, None  # only set when lazy
        t_now = None if tick is None else tick[0]
        missed = (expected is not None and getattr(self.mapper, "stale", False)
                  and (scan is None or t_now is None or abs(t_now - expected) > 1e-9))
        if scan is None:
            # a map tick without a scan hands nothing over, where the judgements assumed it
            # would (the last built scan's map, with async_map): lazily, hand over what there is
            # (this covers a missed prediction too: it implies fused scans)
            if lazy and (getattr(self.mapper, "stale", False) or getattr(self.mapper, "pending", False)):
                with self._model_lock:
                    t0 = time.perf_counter()
                    self._hand_over(self.mapper.refresh(), first=False)
                    self.map_time_s += time.perf_counter() - t0
            return
        use_async = ((self.schedule.async_map if pipelined is None else pipelined)
                     and hasattr(self.mapper, "begin_update") and self.map_updates > 0)
        fuse_only = False
        if lazy and tick is not None and tick[1] is not None and not missed:
            read, next_call = self._map_read(tick[0], tick[1], tick[2], use_async)
            if not read:
                fuse_only, self._lazy_expect = True, next_call
        with self._model_lock:
            t0 = time.perf_counter()
            if use_async:
                # the hand-over reads sdf, so it comes before the next scan is begun; after a
                # missed prediction it is the build of the scans fused since, as eager's flush
                self._hand_over(self.mapper.refresh() if missed else self.mapper.flush(), first=False)
                (self.mapper.fuse if fuse_only else self.mapper.begin_update)(scan, np.asarray(state))
            elif fuse_only:
                self._hand_over(self.mapper.fuse(scan, np.asarray(state)), first=False)
            else:
                self._hand_over(self.mapper.update(scan, np.asarray(state)), first=self.map_updates == 0)
            self.map_time_s += time.perf_counter() - t0
            self.map_updates += 1

    #: the most env steps :meth:`_map_read` looks ahead (a map period longer than that maps fully)
    MAP_LOOKAHEAD_STEPS = 10_000

    def _map_read(self, t: float, dt: float, next_map_t: float, use_async: bool) -> tuple[bool, float]:
        """Whether the map of the scan taken at ``t`` is read by a refine before the next map
        replaces it, if calls go on every ``dt``: the scheduler's own tick arithmetic run ahead
        (in one step the map comes before the refine). The map reaches the barrier now (sync) or
        at the next map tick (``async_map``); it is replaced at the map tick after that. Also
        returns when the next map call is due (what a fused-only scan's judgement assumed)."""
        eps = 1e-9  # as in observe
        period_m, period_r = 1.0 / self.schedule.map_hz, 1.0 / self.schedule.refine_hz
        next_m, next_r = next_map_t, self._next_refine_t  # next_r may be due in this very step
        in_barrier = not use_async
        next_call = None
        for j in range(self.MAP_LOOKAHEAD_STEPS):
            tj = t + j * dt
            if j > 0 and tj + eps >= next_m:
                if next_call is None:
                    next_call = tj
                if in_barrier:
                    return False, next_call  # replaced before a refine read it
                in_barrier = True
                while next_m <= tj + eps:
                    next_m += period_m
            if tj + eps >= next_r:
                if in_barrier:
                    return True, next_call
                while next_r <= tj + eps:
                    next_r += period_r
        return True, next_call  # a doubt maps the scan

    def _hand_over(self, upd, first: bool) -> None:
        """Give the barrier the mapper's ℓ_sdf after the update ``upd`` (None: none completed)
        if it changed, or if it is the first (the barrier needs one, changed or not)."""
        if upd is None:
            return
        self.last_map_update = upd
        dirty = getattr(upd, "dirty", None)
        if dirty is not None or first:
            sdf = self.mapper.sdf() if callable(self.mapper.sdf) else self.mapper.sdf
            self.barrier.set_constraint(sdf, self._dirty_metres(dirty))

    def _dirty_metres(self, dirty):
        """Mapper node box (i0, i1, j0, j1), half-open → barrier box (xmin, ymin, xmax, ymax) in m."""
        if dirty is None or not hasattr(self.mapper, "grid"):
            return None
        i0, i1, j0, j1 = dirty
        g = self.mapper.grid
        dx, dy = g.spacing
        return (g.lo[0] + i0 * dx, g.lo[1] + j0 * dy, g.lo[0] + (i1 - 1) * dx, g.lo[1] + (j1 - 1) * dy)

    def refine(self, state: np.ndarray, pipelined: Optional[bool] = None) -> None:
        """One scheduled refine update of eq. (18), in a window around the robot.

        :param pipelined: dispatch it and publish it at the next call (``async_refine``, the
            default in simulation time; needs a barrier with ``refine_async``), or refine and
            publish now. ``refine_time_s`` then counts the dispatch and the wait at publication.
        """
        use_async = self.schedule.async_refine if pipelined is None else pipelined
        with self._model_lock:
            t0 = time.perf_counter()
            if use_async and hasattr(self.barrier, "refine_async"):
                self.barrier.refine_async(center=np.asarray(state))
            else:
                self.barrier.refine(center=np.asarray(state))
            self.refine_time_s += time.perf_counter() - t0
            self.refine_updates += 1
            self._safe_fraction = float(self.barrier.safe_fraction())

    def observe(self, t: float, state: np.ndarray, scan: Optional[dict]) -> None:
        """Scheduler tick after an env step at simulation time ``t`` (Algorithm 1, lines 4–13)."""
        eps = 1e-9
        # lazy_map predicts the ticks ahead, so only while calls come at a fixed step dt
        dt = None if self._last_t is None else t - self._last_t
        regular = dt is not None and dt > 0 and self._last_dt is not None and abs(dt - self._last_dt) <= 1e-9
        self._last_t, self._last_dt = t, dt
        if t + eps >= self._next_map_t:
            next_m = self._next_map_t
            while next_m <= t + eps:
                next_m += 1.0 / self.schedule.map_hz
            self.update_map(state, scan, tick=(t, dt if regular else None, next_m))
            self._next_map_t = next_m
        if t + eps >= self._next_refine_t:
            self.refine(state)
            while self._next_refine_t <= t + eps:
                self._next_refine_t += 1.0 / self.schedule.refine_hz

    # --- the control step --------------------------------------------------------------------
    def __call__(self, state: np.ndarray, u_nom: np.ndarray) -> tuple[np.ndarray, FilterInfo]:
        """Minimally modify ``u_nom`` (physical units) so that the CBF condition holds at ``state``.

        Raises ``ValueError`` for a non-finite ``u_nom`` unless ``nan_action="fallback"``.
        """
        t_start = time.perf_counter()
        state = np.asarray(state, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float).reshape(-1)
        lo, hi = self.qp.lo_list, self.qp.hi_list
        if u_nom.shape != (len(lo),):
            raise ValueError(f"u_nom must have shape {(len(lo),)}, got {u_nom.shape}")
        if not all(map(math.isfinite, state.tolist())):
            raise ValueError(f"state must be finite, got {state}")
        h, grad = self.barrier.value_and_grad(state)
        h = float(h)
        lf, lg = self.dynamics.lie_derivatives(np.asarray(grad, dtype=float), state)
        un = u_nom.tolist()
        nonfinite = not all(math.isfinite(v) for v in un)
        if nonfinite:
            if self.config.nan_action == "raise":
                raise ValueError(
                    f"non-finite nominal action {u_nom}; pass nan_action='fallback' to replace it by the safe fallback"
                )
            u = self.qp.best_control(lg)
            res_status, fallback, residual, qp_t = "nonfinite_action", True, float(lg @ u + lf + self.config.gamma * h), 0.0
            clipped = False
            u_nom_rep = np.where(np.isfinite(u_nom), u_nom, np.nan)
            intervened = True
        else:
            clipped = any(v < l or v > h_ for v, l, h_ in zip(un, lo, hi))
            r = self.qp.solve(h, lf, lg, un)
            u, res_status, fallback, residual, qp_t = r.u, r.status, r.fallback, r.residual, r.solve_time_s
            u_nom_rep = u_nom
            # the QP returns u inside the box; compare with the clipped nominal input
            intervened = max(abs(x - min(max(v, l), h_)) for x, v, l, h_ in zip(u.tolist(), un, lo, hi)) > 1e-9
        info = FilterInfo(
            u_nom=u_nom_rep,
            u_safe=u,
            h=h,
            intervened=bool(intervened),
            fallback=bool(fallback),
            status=res_status,
            residual=float(residual),
            clipped=clipped,
            safe_fraction=self._safe_fraction,
            qp_time_s=float(qp_t),
            filter_time_s=time.perf_counter() - t_start,
            map_updates=self.map_updates,
            refine_updates=self.refine_updates,
            map_time_s=self.map_time_s,
            refine_time_s=self.refine_time_s,
        )
        return u, info


class ThreadedScheduler:
    """Wall-clock map and refine loops in background threads (the real-robot mode).

    Feed it the newest sensor data with ``submit(state, scan)`` from the control loop; it runs
    ``filter.update_map`` at ``map_hz`` and ``filter.refine`` at ``refine_hz`` on the newest data.
    The barrier must publish h atomically (ours builds the new arrays, then swaps one reference).
    """

    def __init__(self, safety_filter: SafetyFilter) -> None:
        self.filter = safety_filter
        self._latest: Optional[tuple[np.ndarray, dict]] = None
        self._lock = threading.Lock()  # the loops poll on their own clocks; nothing waits on data
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.errors: list[BaseException] = []

    def submit(self, state: np.ndarray, scan: Optional[dict]) -> None:
        with self._lock:
            self._latest = (np.array(state, dtype=float), scan)

    def _loop(self, period: float, work) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                latest = self._latest
            if latest is not None:
                try:
                    work(*latest)
                except BaseException as exc:  # reported, never swallowed silently
                    self.errors.append(exc)
                    self._stop.set()
                    return
            # Skip ticks missed during a stall (e.g. a JIT compile) instead of bursting through
            # them: only the newest sensor data matters.
            next_t = max(next_t + period, time.monotonic())
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def start(self) -> None:
        if self._threads:
            if self._stop.is_set():
                raise RuntimeError("the loops of a stop() that timed out are still running; cannot start again")
            return
        self._stop.clear()
        f = self.filter
        if hasattr(f.barrier, "warm_up"):
            f.barrier.warm_up(lean=False)  # the refine loop waits for its updates: that variant

        def do_map(state, scan):
            f.update_map(state, scan, pipelined=False)

        def do_refine(state, scan):
            f.refine(state, pipelined=False)  # wall clock: the loop itself is the asynchrony

        self._threads = [
            threading.Thread(target=self._loop, args=(1.0 / f.schedule.map_hz, do_map), daemon=True, name="gpcbf-map"),
            threading.Thread(target=self._loop, args=(1.0 / f.schedule.refine_hz, do_refine), daemon=True, name="gpcbf-refine"),
        ]
        for t in self._threads:
            t.start()

    def stop(self, timeout: float = 60.0) -> None:
        """Stop both loops and wait for them: an update in flight finishes first (a loop checks
        the stop flag between updates), so none lands after ``stop`` returns, e.g. in the next
        episode's map. The newest submitted data is dropped.

        :raises RuntimeError: a loop still runs after ``timeout`` s (its thread is kept, and the
            scheduler cannot start again until it has ended).
        """
        self._stop.set()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        alive = [t.name for t in self._threads if t.is_alive()]
        if alive:
            raise RuntimeError(f"safety-filter background loop(s) {alive} did not stop within {timeout} s")
        self._threads = []
        with self._lock:
            self._latest = None
