"""Algorithm 1's clock: when the map and the value function are updated (lines 4–13).

:class:`SchedulerConfig` holds the rates; :class:`Algorithm1Clock` does the tick arithmetic in
simulation time: which ticks a call at time t reaches, whether the calls come at a fixed step,
and, for ``lazy_map``, whether a refine reads the map of the scan taken now before the next one
replaces it; :class:`ThreadedScheduler` runs the same updates on the wall clock instead, in
background threads (the real robot). It decides nothing about what an update does: the
:class:`~gpcbf_gym.filters.SafetyFilter` asks it when, and does the work.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..barriers.base import Barrier
    from ..mapping.base import MapUpdate

__all__ = ["SchedulerConfig", "Tick", "Algorithm1Clock", "Schedulable", "UpdateCounters", "ThreadedScheduler"]

#: two times within this are the same tick (sim times are sums of float steps)
TICK_EPS = 1e-9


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
        made in. Needs a barrier that ``supports_async_refine``; the threaded (wall-clock) mode
        always waits for its updates.
    :param async_map: the same for the map, with a mapper that ``supports_pipelining``
        (GP-SDF): a scan mapped at map tick t reaches the barrier at the next map tick,
        t + 1/map_hz, so the mapper's GP kernels run in the background while the env steps.
        Deterministic for the same reason; the older ℓ is a valid lower bound too (it is built
        from less data), so this also costs conservatism, not safety. The reset's first scan
        and the threaded mode are always mapped at once.
    :param lazy_map: simulation-time mode, with a barrier that ``reads_map_at_refine`` (the
        refined CBVF) and a mapper that ``supports_lazy`` (GP-SDF): every scan still goes into
        the map at ``map_hz`` (its BHM update), but the rest of the update (surface, local GPs,
        eq. (15): most of its cost) runs only for the scans whose ℓ a refine reads, once for
        all the scans fused since. Which ones is found by running the clock's tick arithmetic
        ahead (:meth:`Algorithm1Clock.map_read`), so it needs calls at a fixed step (an env's
        dt); irregular calls (a bag replay's scan times) map every scan, and a call that breaks
        the prediction (late, or a map tick without a scan) builds the fused scans at once, so
        no refine reads an older map than without ``lazy_map``. At the paper's SimpleNav rates
        (10 Hz map, 3 Hz refine) that is one scan per refine, 3 in 10, and each refine reads
        the map of the same scan as without ``lazy_map`` (that map is built from the same
        scans, though not bit for bit the same: see ``GPSDFMapper.fuse``). No effect where
        ``refine_hz ≥ map_hz`` (every map is read). The threaded mode and a barrier that is ℓ
        itself (GP-SDF, SDF-CBF) always map fully.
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


@dataclass(frozen=True)
class Tick:
    """What one call of :meth:`Algorithm1Clock.advance` at time ``t`` reached.

    :param t: the call's simulation time, s.
    :param step: the fixed step of the calls (the last two intervals agree), or None when they
        are irregular or too few to tell.
    :param map_due: a map tick is reached. :param refine_due: a refine tick is reached (after
        the map, in the same call).
    :param next_map_t: the first map tick after this call.
    :param refine_t: the refine tick pending when the call came (due now if ``refine_due``).
    """

    t: float
    step: Optional[float]
    map_due: bool
    refine_due: bool
    next_map_t: float
    refine_t: float


class Algorithm1Clock:
    """Map and refine ticks in simulation time, every ``1/map_hz`` and ``1/refine_hz``.

    :meth:`reset` starts the clock at the reset's time (both updates of that instant are the
    reset's own); each :meth:`advance` after an env step says which ticks the call reaches and
    moves past them, skipping ticks a long step jumped over (only the newest data matters).

    :param config: the rates (only ``map_hz`` and ``refine_hz`` are read).
    """

    #: the most calls :meth:`map_read` looks ahead (a map period longer than that maps fully)
    LOOKAHEAD_STEPS = 10_000

    def __init__(self, config: SchedulerConfig = SchedulerConfig()) -> None:
        self.config = config
        self._map_period = 1.0 / config.map_hz
        self._refine_period = 1.0 / config.refine_hz
        self.next_map_t = 0.0
        self.next_refine_t = 0.0
        self._last_t: Optional[float] = None  # the last call's time and the step before it
        self._last_step: Optional[float] = None
        self._expected_map_t: Optional[float] = None  # see expect_map_call

    def reset(self, t: float = 0.0) -> None:
        """Start at time ``t``: the first map and refine ticks are one period later.

        :param t: the reset's simulation time, s.
        """
        self.next_map_t = t + self._map_period
        self.next_refine_t = t + self._refine_period
        self._last_t, self._last_step = t, None
        self._expected_map_t = None

    def advance(self, t: float) -> Tick:
        """The ticks a call at time ``t`` reaches; the clock moves past them.

        :param t: the call's simulation time, s (calls come in increasing time).
        """
        step = None if self._last_t is None else t - self._last_t
        regular = (step is not None and step > 0 and self._last_step is not None
                   and abs(step - self._last_step) <= TICK_EPS)
        self._last_t, self._last_step = t, step
        map_due = t + TICK_EPS >= self.next_map_t
        next_m = self.next_map_t
        if map_due:
            while next_m <= t + TICK_EPS:
                next_m += self._map_period
        refine_t = self.next_refine_t
        refine_due = t + TICK_EPS >= refine_t
        if refine_due:
            while self.next_refine_t <= t + TICK_EPS:
                self.next_refine_t += self._refine_period
        self.next_map_t = next_m
        return Tick(t, step if regular else None, map_due, refine_due, next_m, refine_t)

    def map_read(self, tick: Tick, pipelined: bool) -> tuple[bool, Optional[float]]:
        """Whether the map of the scan taken at ``tick`` is read by a refine before the next map
        replaces it, if the calls go on every ``tick.step``: the tick arithmetic run ahead (in
        one call the map comes before the refine). The map reaches the barrier now, or with
        ``pipelined`` at the next map tick; it is replaced at the map tick after that.

        :param tick: a map tick with a fixed step (``tick.step`` not None).
        :param pipelined: the map reaches the barrier one map tick late (``async_map``).
        :returns: ``(read, t of the next map call)``; the time is None only when ``read``.
        :raises ValueError: ``tick.step`` is None (irregular calls cannot be predicted).
        """
        if tick.step is None:
            raise ValueError("map_read needs calls at a fixed step (tick.step is None)")
        t, dt = tick.t, tick.step
        next_m, next_r = tick.next_map_t, tick.refine_t  # next_r may be due in this very call
        in_barrier = not pipelined
        next_call = None
        for j in range(self.LOOKAHEAD_STEPS):
            tj = t + j * dt
            if j > 0 and tj + TICK_EPS >= next_m:
                if next_call is None:
                    next_call = tj
                if in_barrier:
                    return False, next_call  # replaced before a refine read it
                in_barrier = True
                while next_m <= tj + TICK_EPS:
                    next_m += self._map_period
            if tj + TICK_EPS >= next_r:
                if in_barrier:
                    return True, next_call
                while next_r <= tj + TICK_EPS:
                    next_r += self._refine_period
        return True, next_call  # a doubt maps the scan

    def expect_map_call(self, t: float) -> None:
        """Record that a judgement of :meth:`map_read` assumed the next map call, with a scan,
        at time ``t`` (:meth:`prediction_broken` checks it).

        :param t: the predicted time, s.
        """
        self._expected_map_t = t

    def prediction_broken(self, t: Optional[float]) -> bool:
        """Whether a map call at ``t`` breaks the expectation recorded since the last map call
        (None: a call without a scan or without a tick breaks any). The expectation is spent.

        :param t: this map call's time, or None.
        """
        expected, self._expected_map_t = self._expected_map_t, None
        return expected is not None and (t is None or abs(t - expected) > TICK_EPS)


class Schedulable(Protocol):
    """What :class:`~gpcbf_gym.filters.ThreadedScheduler`'s loops drive: a filter that maps and
    refines on request."""

    schedule: SchedulerConfig
    barrier: "Barrier"

    def update_map(self, state: np.ndarray, scan: Optional[dict], pipelined: Optional[bool] = None,
                   tick: Optional[Tick] = None) -> None: ...

    def refine(self, state: np.ndarray, pipelined: Optional[bool] = None) -> None: ...


class UpdateCounters:
    """The counters a scheduled filter reports in every ``FilterInfo``: map and
    refine updates, their wall-clock time, the last map update and the certified fraction."""

    map_updates: int
    refine_updates: int
    map_time_s: float
    refine_time_s: float
    last_map_update: Optional["MapUpdate"]
    _safe_fraction: float

    def _reset_counters(self) -> None:
        self.map_updates = 0
        self.refine_updates = 0
        self.map_time_s = 0.0
        self.refine_time_s = 0.0
        self.last_map_update = None
        self._safe_fraction = float("nan")

    @property
    def safe_fraction(self) -> float:
        """The certified share of the grid after the newest published update (NaN before reset)."""
        return self._safe_fraction


class ThreadedScheduler:
    """Wall-clock map and refine loops in background threads (the real-robot mode).

    Feed it the newest sensor data with ``submit(state, scan)`` from the control loop; it runs
    ``filter.update_map`` at ``map_hz`` and ``filter.refine`` at ``refine_hz`` on the newest data.
    The barrier must publish h atomically (ours builds the new arrays, then swaps one reference).
    """

    def __init__(self, safety_filter: Schedulable) -> None:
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
