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

:class:`~gpcbf_gym.filters.scheduler.ThreadedScheduler` runs the same map and refine loops on the
wall clock in background threads for the real robot; the barrier publishes each new h atomically
(double buffering), so the 40 Hz control loop never reads a half-written value function.
"""
from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from ..barriers.base import Barrier
from ..dynamics import ControlAffineDynamics
from .cbf_qp import CBFQP, FilterConfig, solve_box_halfspace_qp
from .scheduler import Algorithm1Clock, SchedulerConfig, Tick, UpdateCounters

if TYPE_CHECKING:
    from ..mapping.base import Mapper, MapUpdate

__all__ = ["SchedulerConfig", "FilterInfo", "Barrier", "SafetyFilter", "check_parts",
           "hand_over_map"]


@dataclass
class FilterInfo:
    """What one filter call did (all inputs in physical units).

    :param status: QP status: nominal / solved / repaired / infeasible / solver_failed /
        nonfinite_action, or sampled (the sampled-data condition moved the QP's input) /
        sampled_floor (no candidate input met its rate, this one still keeps h(x⁺) ≥ −slack; only
        while h ≥ −slack) / sampled_infeasible (no candidate met what safety needs: h(x⁺) ≥ −slack
        while h ≥ −slack, the recovery rate below it; the reported fallback).
    :param clipped: the nominal input lay outside the box and was clipped before filtering.
    :param residual: L_f h + L_g h·u + γh at the returned input (≥ −cbf_tol unless it is a
        fallback or the sampled-data condition chose it).
    :param h_next: h one control period ahead under the returned input, as the sampled-data
        condition predicts it (None without ``FilterConfig.sample_dt``); unless it is a fallback,
        ≥ −``sample_slack`` while h ≥ −``sample_slack``, and up at the recovery rate below it
        (each to ``cbf_tol``).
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
    h_next: Optional[float] = None

    def as_dict(self) -> dict:
        # Shallow: the wrapper calls this every step, and dataclasses.asdict deep-copies the
        # arrays (~17 µs); u_nom / u_safe are fresh arrays per call, so sharing them is safe.
        return dict(vars(self))


def hand_over_map(mapper: Mapper, barrier: Barrier, update: MapUpdate, first: bool) -> None:
    """Give ``barrier`` the mapper's ℓ_sdf after ``update`` if it changed, or if it is the first
    (the barrier needs one, changed or not).

    :param mapper: the mapper. :param barrier: the barrier. :param update: what the mapper did.
    :param first: this is the episode's first map.
    """
    if update.dirty is not None or first:
        dirty = None if update.dirty is None else mapper.grid.node_box_bounds(*update.dirty)
        barrier.set_constraint(mapper.sdf, dirty)


def check_parts(mapper: Optional[Mapper], barrier: Barrier) -> None:
    """Raise ``TypeError`` unless ``mapper`` (or None) and ``barrier`` implement their contracts.

    :param mapper: a :class:`~gpcbf_gym.mapping.Mapper` or None. :param barrier: a :class:`Barrier`.
    """
    if mapper is not None:
        # imported here: gpcbf_gym.mapping loads JAX, and whoever built a mapper has loaded it already
        from ..mapping.base import Mapper

        if not isinstance(mapper, Mapper):
            raise TypeError(f"mapper must subclass gpcbf_gym.mapping.Mapper (its capabilities are declared there), "
                            f"got {type(mapper).__name__}")
    if not isinstance(barrier, Barrier):
        raise TypeError(f"barrier must subclass gpcbf_gym.barriers.Barrier (its capabilities are declared there), "
                        f"got {type(barrier).__name__}")


def _convergence(result: Any) -> tuple[Optional[int], bool]:
    """A barrier's ``converge`` result as (substeps, converged); the contract lets it return
    anything, so a result of another form is (None, False)."""
    if isinstance(result, tuple) and len(result) == 2 and isinstance(result[0], (int, np.integer)):
        return int(result[0]), bool(result[1])
    return None, False


class SafetyFilter(UpdateCounters):
    """``filter(state, u_nom) -> (u_safe, FilterInfo)`` with Algorithm 1's map/refine schedule.

    The parts meet through their contracts: what the filter does with a part follows from the
    capabilities the part declares (:class:`~gpcbf_gym.mapping.Mapper`,
    :class:`~gpcbf_gym.barriers.Barrier`), and when it does it from :attr:`clock`
    (:class:`~gpcbf_gym.filters.scheduler.Algorithm1Clock`).

    :param dynamics: the robot's control-affine model.
    :param mapper: a :class:`~gpcbf_gym.mapping.Mapper` (LiDAR → ℓ_sdf on its grid), or None
        when the barrier's constraint is fixed (e.g. a known map).
    :param barrier: the value function to filter with, a :class:`~gpcbf_gym.barriers.Barrier`.
    :param filter_config: the QP's settings.
    :param scheduler_config: map/refine rates.
    :raises TypeError: ``mapper`` or ``barrier`` does not implement its contract.
    """

    def __init__(
        self,
        dynamics: ControlAffineDynamics,
        mapper: Optional[Mapper],
        barrier: Barrier,
        filter_config: FilterConfig = FilterConfig(),
        scheduler_config: SchedulerConfig = SchedulerConfig(),
    ) -> None:
        check_parts(mapper, barrier)
        self.dynamics = dynamics
        self.mapper = mapper
        self.barrier = barrier
        self.config = filter_config
        self.schedule = scheduler_config
        self.clock = Algorithm1Clock(scheduler_config)
        self.qp = CBFQP(dynamics.u_lo, dynamics.u_hi, filter_config)
        # Serializes map and refine updates when they run in background threads (the barrier's
        # own publish lock keeps lookups consistent with a concurrent refine).
        self._model_lock = threading.RLock()
        #: (substeps, converged) of the last reset's convergence (Algorithm 1, line 2); (None,
        #: False) before a reset, without one (``converge_at_reset=False``) or from a barrier
        #: whose ``converge`` does not report it
        self.start_convergence: tuple[Optional[int], bool] = (None, False)
        self._reset_counters()

    # --- Algorithm 1 -----------------------------------------------------------------------
    def reset(self, state: np.ndarray, scan: Optional[dict], t: float = 0.0) -> None:
        """Map the first scan and (by default) refine to convergence (Algorithm 1, line 2).

        :param state: the robot state at the reset. :param scan: its scan (None: none).
        :param t: the reset's simulation time, s (the clock starts there).
        """
        self._reset_counters()
        self.clock.reset(t)
        self.qp.reset()
        if self.mapper is not None:
            self.mapper.reset()
        self.barrier.reset()
        self.update_map(state, scan, pipelined=False)
        t0 = time.perf_counter()
        self.start_convergence = (None, False)
        if self.schedule.converge_at_reset:
            self.start_convergence = self._converge_initial(state)
        else:
            self.barrier.refine(center=np.asarray(state))
        self.barrier.warm_up(lean=self.schedule.async_refine)  # compile the scheduled refine now, not mid-episode
        self.refine_time_s += time.perf_counter() - t0
        self.refine_updates += 1
        self._safe_fraction = float(self.barrier.safe_fraction())

    def _converge_initial(self, state: np.ndarray) -> tuple[Optional[int], bool]:
        """Refine the first value function to convergence where it matters.

        Only states with ℓ ≥ 0 can be certified (for a polygon footprint: map nodes with ℓ_sdf at
        least the barrier's ``map_floor``), and h = ℓ < 0 elsewhere is already a fixed point, so on large maps the convergence runs on the certified region's bounding box
        grown by a margin (the reach of the braking/turning dynamics), not on the whole grid.

        :returns: the barrier's (substeps taken, whether it converged); (None, False) for a
            barrier whose ``converge`` does not say.
        """
        if self.mapper is None or not self.barrier.supports_region_convergence:
            return _convergence(self.barrier.converge())
        # a polygon footprint certifies nodes whose disk ℓ_sdf is below 0 (its cover disks are smaller)
        free = np.argwhere(np.asarray(self.mapper.sdf) >= float(getattr(self.barrier, "map_floor", 0.0)))
        if len(free) == 0:
            return _convergence(self.barrier.converge())
        (i0, j0), (i1, j1) = free.min(0), free.max(0)
        x0, y0, x1, y1 = self.mapper.grid.node_box_bounds(i0, i1 + 1, j0, j1 + 1)
        margin = self.schedule.converge_margin_m
        return _convergence(self.barrier.converge_region((x0 - margin, y0 - margin, x1 + margin, y1 + margin)))

    def update_map(self, state: np.ndarray, scan: Optional[dict], pipelined: Optional[bool] = None,
                   tick: Optional[Tick] = None) -> None:
        """One mapper update, then hand the new ℓ_sdf to the barrier (not yet refined).

        :param state: the robot state of the scan. :param scan: the scan (None: none this tick).
        :param pipelined: begin mapping the scan and hand the barrier the PREVIOUS scan's
            completed map (``async_map``, the default in simulation time; needs a mapper that
            ``supports_pipelining``), or map the scan and hand over its map now.
        :param tick: the clock's map tick. With a fixed step, ``lazy_map`` only fuses a scan
            whose map no refine would read. None (or irregular calls): map it fully.
        """
        mapper = self.mapper
        if mapper is None:
            return
        # A scan only fused was judged unread on the prediction that the next map call comes at
        # a known time with a scan. If it does not (a late call, no scan), a refine before the
        # next build may be due that map: build the fused scans now (never an older map than
        # with every map built).
        lazy = (self.schedule.lazy_map and self.map_updates > 0 and mapper.supports_lazy
                and self.barrier.reads_map_at_refine)
        broken = self.clock.prediction_broken(None if scan is None or tick is None else tick.t)
        missed = broken and mapper.stale
        if scan is None:
            # a map tick without a scan hands nothing over, where the judgements assumed it
            # would (the last built scan's map, with async_map): lazily, hand over what there is
            # (this covers a missed prediction too: it implies fused scans)
            if lazy and (mapper.stale or mapper.pending):
                with self._model_lock:
                    t0 = time.perf_counter()
                    self._hand_over(mapper.refresh(), first=False)
                    self.map_time_s += time.perf_counter() - t0
            return
        use_async = ((self.schedule.async_map if pipelined is None else pipelined)
                     and mapper.supports_pipelining and self.map_updates > 0)
        fuse_only = False
        if lazy and tick is not None and tick.step is not None and not missed:
            read, next_call = self.clock.map_read(tick, use_async)
            if not read:
                fuse_only = True
                self.clock.expect_map_call(next_call)
        with self._model_lock:
            t0 = time.perf_counter()
            if use_async:
                # the hand-over reads sdf, so it comes before the next scan is begun; after a
                # missed prediction it is the build of the scans fused since, as eager's flush
                self._hand_over(mapper.refresh() if missed else mapper.flush(), first=False)
                (mapper.fuse if fuse_only else mapper.begin_update)(scan, np.asarray(state))
            elif fuse_only:
                self._hand_over(mapper.fuse(scan, np.asarray(state)), first=False)
            else:
                self._hand_over(mapper.update(scan, np.asarray(state)), first=self.map_updates == 0)
            self.map_time_s += time.perf_counter() - t0
            self.map_updates += 1

    def _hand_over(self, upd: Optional[MapUpdate], first: bool) -> None:
        """Give the barrier the mapper's ℓ_sdf after the update ``upd`` (None: none completed)."""
        if upd is None:
            return
        self.last_map_update = upd
        hand_over_map(self.mapper, self.barrier, upd, first)

    def refine(self, state: np.ndarray, pipelined: Optional[bool] = None) -> None:
        """One scheduled refine update of eq. (18), in a window around the robot.

        :param state: the robot state the window is centred on.
        :param pipelined: dispatch it and publish it at the next call (``async_refine``, the
            default in simulation time; needs a barrier that ``supports_async_refine``), or
            refine and publish now. ``refine_time_s`` then counts the dispatch and the wait at
            publication.
        """
        use_async = self.schedule.async_refine if pipelined is None else pipelined
        with self._model_lock:
            t0 = time.perf_counter()
            # the frontier: tiles beyond the robot's window where the map grew (RefineConfig)
            more = {"frontier": True} if self.barrier.supports_frontier else {}
            if use_async and self.barrier.supports_async_refine:
                self.barrier.refine_async(center=np.asarray(state), **more)
            else:
                self.barrier.refine(center=np.asarray(state), **more)
            self.refine_time_s += time.perf_counter() - t0
            self.refine_updates += 1
            self._safe_fraction = float(self.barrier.safe_fraction())

    def observe(self, t: float, state: np.ndarray, scan: Optional[dict]) -> None:
        """Scheduler tick after an env step at simulation time ``t`` (Algorithm 1, lines 4–13).

        :param t: the simulation time after the step, s. :param state: the robot state then.
        :param scan: the scan then (None: none).
        """
        tick = self.clock.advance(t)
        if tick.map_due:
            self.update_map(state, scan, tick=tick)
        if tick.refine_due:
            self.refine(state)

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
        h_next = None
        lf, lg = self.dynamics.lie_derivatives(np.asarray(grad, dtype=float), state)
        un = u_nom.tolist()
        nonfinite = not all(math.isfinite(v) for v in un)
        if nonfinite:
            if self.config.nan_action == "raise":
                raise ValueError(
                    f"non-finite nominal action {u_nom}; pass nan_action='fallback' to replace it by the safe fallback"
                )
            u = self.qp.best_control(lg)
            if self.config.sample_dt is not None:  # the fallback that best holds h at the next sample
                u, h_next = self._best_held(state, u)
            res_status, fallback, residual, qp_t = "nonfinite_action", True, float(lg @ u + lf + self.config.gamma * h), 0.0
            clipped = False
            u_nom_rep = np.where(np.isfinite(u_nom), u_nom, np.nan)
            intervened = True
        else:
            clipped = any(v < l or v > h_ for v, l, h_ in zip(un, lo, hi))
            r = self.qp.solve(h, lf, lg, un)
            u, res_status, fallback, residual, qp_t = r.u, r.status, r.fallback, r.residual, r.solve_time_s
            if self.config.sample_dt is not None:
                u, res_status, fallback, h_next = self._sampled(state, h, u, un, res_status, fallback)
                if res_status.startswith("sampled"):  # the row at the input actually returned
                    residual = float(lf + float(np.dot(lg, u)) + self.config.gamma * h)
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
            h_next=h_next,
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


    def _sampled(self, state: np.ndarray, h: float, u: np.ndarray, u_nom: list, status: str,
                 fallback: bool) -> tuple[np.ndarray, str, bool, float]:
        """Hold the set {h ≥ −slack} over the period the input is held (``sample_dt``), by the
        discrete-time CBF condition on h + slack: h(x⁺) + slack ≥ (1 − γ·dt)·(h(x) + slack).

        The continuous-time row holds at x, but h is interpolated between grid nodes, so along
        the held input it can fall faster than ∇h(x) says. The discrete condition lets h approach
        −slack only geometrically, so the filter turns the robot while a held input can still
        stop the fall; a condition that only asks h(x⁺) ≥ −slack lets h drop to the floor in a few
        steps, where the gridded h is not viable (no input holds it), and the filter falls back.
        Where the QP's input already meets the condition, it is returned as it is (the row shaped
        it); otherwise the input is chosen for the sampled condition alone, nearest the nominal
        one. Here x⁺ is predicted with the dynamics' own step, the condition is linearised in u
        at the current input (a finite difference of h(x⁺(u))), and the exact box/half-space QP
        is solved again, up to ``sample_iterations`` times. If it still fails, the candidate
        input (the QP's, the iterates, u* of a linearisation, the box corners) with the largest
        h(x⁺) is returned: with status ``"sampled_floor"`` where it still keeps h(x⁺) ≥ −slack
        (safety holds, only the rate does not), and as the ``fallback`` with status
        ``"sampled_infeasible"`` where it does not.

        :returns: the input, the status, whether it is the fallback, and h(x⁺) under it.
        """
        cfg = self.config
        dt = float(cfg.sample_dt)
        floor = -cfg.sample_slack
        decay = floor + (1.0 - cfg.gamma * dt) * (h - floor)  # above the floor while h is; up toward it below
        target = decay - cfg.cbf_tol
        # what safety needs: inside {h ≥ −slack}, to stay in it; below it, to recover
        hold = (floor if h >= floor else decay) - cfg.cbf_tol
        dyn, value = self.dynamics, self.barrier.value
        lo, hi = self.qp.u_lo, self.qp.u_hi

        def ahead(uu: np.ndarray) -> float:
            return float(value(dyn.step(state, uu, dt)))

        h1 = ahead(u)
        if h1 >= target:
            # a continuous row no input meets, whose fallback still holds h at the next sample,
            # is certified by the condition that guarantees safety: not a fallback
            return (u, "sampled", False, h1) if status == "infeasible" else (u, status, fallback, h1)
        best_u, best_h = u, h1
        if status == "infeasible":  # search from the nominal input, not from u* at the box's edge
            u = np.clip(np.asarray(u_nom, dtype=float), lo, hi)
            h1 = ahead(u)
            if h1 > best_h:
                best_u, best_h = u, h1
        step = 1e-3 * (hi - lo)
        for _ in range(cfg.sample_iterations):
            grad = np.empty(len(u))
            for i in range(len(u)):  # one-sided difference, stepping inward from a bound
                e = np.zeros(len(u))
                e[i] = step[i] if u[i] + step[i] <= hi[i] else -step[i]
                grad[i] = (ahead(u + e) - h1) / e[i]
            new = solve_box_halfspace_qp(self.qp.weights, u_nom, grad, target - h1 + grad @ u, lo, hi)
            if new is None:  # the linearised row cannot be met in the box: its best input
                new = np.where(grad > 0, hi, np.where(grad < 0, lo, np.clip(u, lo, hi)))
            u, h1 = np.asarray(new, dtype=float), ahead(new)
            if h1 > best_h:
                best_u, best_h = u, h1
            if h1 >= target:
                return u, "sampled", False, h1
        best_u, best_h = self._best_held(state, best_u)
        if best_h >= hold:
            return best_u, ("sampled" if best_h >= target else "sampled_floor"), False, best_h
        return best_u, "sampled_infeasible", True, best_h

    def _best_held(self, state: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, float]:
        """Of ``first`` and the input box's corners, the input with the largest h one period
        ahead, and that h (``first`` wins a tie)."""
        dt = float(self.config.sample_dt)
        candidates = [first, *map(np.array, itertools.product(*zip(self.qp.lo_list, self.qp.hi_list)))]
        values = [float(self.barrier.value(self.dynamics.step(state, np.asarray(c, dtype=float), dt))) for c in candidates]
        k = int(np.argmax(values))
        return np.asarray(candidates[k], dtype=float), values[k]
