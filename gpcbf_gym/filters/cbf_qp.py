"""The CBF safety-filter quadratic program, eq. (20) of the paper, on OSQP.

    min_u (u − u_nom)ᵀ R (u − u_nom)   s.t.   L_f h + L_g h · u + γ h ≥ 0,   u_lo ≤ u ≤ u_hi

with R = diag(1/(u_hi − u_lo)²) (refineCBF's weighting, so both inputs count equally per unit of
their range). The problem is set up once and warm-started; only q and the first row of A change.

Three facts shape the code:
- OSQP at default tolerances violates the CBF row by up to 1e-3. We use tight tolerances with
  polishing, then *verify* the returned u and, if the row is still violated by more than
  ``cbf_tol``, move u along the segment to u* = argmax L_g h · u (which maximises the row over
  the box, so the repair is exact and minimal along that segment). That is reported as
  ``repaired``.
- When u_nom already satisfies the row, it is the QP's solution; we return it without calling
  OSQP (this is also the common case, and it avoids OSQP's "polishing not needed" printf).
- When the row cannot be met anywhere in the box (max_u L_g h·u < −L_f h − γh) the QP is
  infeasible; we return the explicit fallback u*, which is the best the box allows, and report it.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np
import scipy.sparse as sp

from .._checks import check_integer, check_number

__all__ = ["FilterConfig", "QPResult", "CBFQP", "solve_box_halfspace_qp"]


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the safety-filter QP.

    :param gamma: class-K gain γ in α(h) = γh (0.2 in refineCBF's Jackal configs).
    :param eps_abs: OSQP absolute tolerance.
    :param eps_rel: OSQP relative tolerance.
    :param polishing: OSQP solution polishing (needed for 1e-6 accuracy).
    :param max_iter: OSQP iteration limit.
    :param cbf_tol: the CBF row must hold to this; beyond it the solution is repaired.
    :param nan_action: ``"raise"`` (ValueError on NaN/inf nominal actions) or ``"fallback"``
        (use u* and report ``nonfinite_action`` in the info).
    :param sample_dt: the control period, s, over which the input is held (None: the
        continuous-time condition only). With it, the filter also enforces the sampled-data
        condition on the value function it reads, with x⁺ the state one period ahead under the
        held input: the discrete-time CBF condition h(x⁺) + s ≥ (1 − γ·dt)·(h(x) + s),
        s = ``sample_slack``, so {h ≥ −s} stays invariant and h recovers below it; an input that
        misses the rate but keeps h(x⁺) ≥ −s is accepted (``sampled_floor``). The continuous-time row
        uses ∇h at x, and between grid nodes the interpolated h bends, so over one period h can
        fall faster than the row allows (``docs/guarantees.md``). The env builders set it to the
        env's ``dt``.
    :param sample_iterations: re-linearisations of the sampled-data condition before the
        filter falls back to the held input that maximises h(x⁺).
    :param sample_slack: the sampled-data condition keeps h ≥ −slack, not h ≥ 0: where the
        gridded h is not exactly viable (a state with h ≥ 0 whose every input leads to h < 0),
        it lets the robot use that much of the clearance margin instead of falling back. The
        env builders add it to ``RefineConfig.clearance_margin``, so the set kept is still
        inside the free space (5 mm; ``docs/guarantees.md`` compares it with none).
    """

    gamma: float = 0.2
    eps_abs: float = 1e-7
    eps_rel: float = 1e-7
    polishing: bool = True
    max_iter: int = 4000
    cbf_tol: float = 1e-6
    nan_action: str = "raise"
    sample_dt: Optional[float] = None
    sample_iterations: int = 3
    sample_slack: float = 0.005

    def __post_init__(self) -> None:
        for name in ("gamma", "eps_abs", "eps_rel", "cbf_tol"):
            check_number(name, getattr(self, name))
        if self.eps_abs == 0 and self.eps_rel == 0:
            raise ValueError("eps_abs and eps_rel cannot both be 0")
        check_integer("max_iter", self.max_iter, 1)
        if self.sample_dt is not None:
            check_number("sample_dt", self.sample_dt, positive=True)
            if not 0.0 < self.gamma * self.sample_dt <= 1.0:
                # outside (0, 1] the discrete-time condition's rate 1 − γ·dt no longer keeps h
                # above its floor
                raise ValueError(f"gamma · sample_dt must lie in (0, 1], got {self.gamma} · {self.sample_dt}")
        check_integer("sample_iterations", self.sample_iterations, 1)
        check_number("sample_slack", self.sample_slack)
        if self.nan_action not in ("raise", "fallback"):
            raise ValueError(f"nan_action must be 'raise' or 'fallback', got {self.nan_action!r}")

    @classmethod
    def paper(cls) -> "FilterConfig":
        return cls()


class QPResult(NamedTuple):
    """:param u: the filtered input (physical units), finite and inside the box.
    :param status: ``"nominal"`` (u_nom already safe), ``"solved"``, ``"repaired"``,
        ``"infeasible"`` or ``"solver_failed"``.
    :param fallback: True when u is the fallback u* = argmax L_g h · u.
    :param residual: L_f h + L_g h·u + γh at the returned u (≥ −cbf_tol unless fallback).

    (A named tuple: it is built at 40 Hz, and a frozen dataclass costs several µs more.)
    """

    u: np.ndarray
    status: str
    fallback: bool
    residual: float
    solve_time_s: float


class CBFQP:
    """Warm-started OSQP solver for the filter QP of a system with ``len(u_lo)`` box inputs."""

    def __init__(self, u_lo, u_hi, config: FilterConfig = FilterConfig()) -> None:
        self.u_lo = np.asarray(u_lo, dtype=float)
        self.u_hi = np.asarray(u_hi, dtype=float)
        if self.u_lo.shape != self.u_hi.shape or self.u_lo.ndim != 1:
            raise ValueError("u_lo and u_hi must be 1-D arrays of equal length")
        if np.any(self.u_hi <= self.u_lo):
            raise ValueError("every input needs u_hi > u_lo")
        self.config = config
        p = self.u_lo.size
        self.weights = 1.0 / (self.u_hi - self.u_lo) ** 2
        self._P = sp.csc_matrix(np.diag(2.0 * self.weights))
        # A = [L_g h ; I], stored densely in the CBF row so the sparsity pattern never changes.
        data, indices, indptr = [], [], [0]
        for j in range(p):
            data += [1.0, 1.0]
            indices += [0, j + 1]
            indptr.append(len(data))
        self._A = sp.csc_matrix((np.array(data), np.array(indices), np.array(indptr)), shape=(p + 1, p))
        self._Ax = np.array(data)
        self._l = np.concatenate([[-np.inf], self.u_lo])
        self._u = np.concatenate([[np.inf], self.u_hi])
        self._setup()
        self._devnull = os.open(os.devnull, os.O_WRONLY)
        #: the input box as Python floats (the 40 Hz code works on floats, not 2-vectors)
        self.lo_list = [float(v) for v in self.u_lo]
        self.hi_list = [float(v) for v in self.u_hi]
        self._q = np.zeros(p)
        self._q_scale = -2.0 * self.weights

    def _setup(self) -> None:
        import osqp

        p = self.u_lo.size
        self._solver = osqp.OSQP()
        self._solver.setup(self._P, np.zeros(p), self._A, self._l, self._u, verbose=False,
                           eps_abs=self.config.eps_abs, eps_rel=self.config.eps_rel,
                           polishing=self.config.polishing, max_iter=self.config.max_iter, warm_starting=True)
        # The osqp package's OSQP class wraps a pybind11 solver object; its update()/solve() add
        # ~15 µs of Python per call (clamping l/u to OSQP_INFTY, a derivative cache, a results
        # namespace built from every info field). Our l is always finite and u never changes,
        # so we call the extension's own update_data_vec / update_data_mat / solve when it has
        # them (same C calls, same results; checked by the tests), else the public API.
        ext = getattr(self._solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, k) for k in needed) else None

    def reset(self) -> None:
        """A fresh solver, as built. OSQP's warm start and adapted step size carry over from one
        solve to the next; a fresh solver at each episode keeps its QP answers (to round-off) free
        of the episodes before it, so the same seed gives the same episode."""
        self._setup()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            os.close(self._devnull)
        except Exception:
            pass

    def best_control(self, lg) -> np.ndarray:
        """u* = argmax_u L_g h · u over the box (mid-box where a gain is 0).

        Gains below 1e-9 of the largest count as 0, so round-off does not flip an input
        between its bounds.
        """
        return np.array(self._best(self._floats(lg)))

    @staticmethod
    def _floats(x) -> list:
        return [float(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]

    def _best(self, lg: list) -> list:
        tol = 1e-9 * max(abs(g) for g in lg)
        return [hi if g > tol else (lo if g < -tol else 0.5 * (lo + hi))
                for g, lo, hi in zip(lg, self.lo_list, self.hi_list)]

    def solve(self, h: float, lf: float, lg, u_nom) -> QPResult:
        """Filter ``u_nom`` (physical units, assumed finite; clipped into the box first).

        :param h: barrier value at the state.
        :param lf: L_f h = ∇h · f(x).
        :param lg: L_g h = ∇h · g(x), shape (p,).
        :param u_nom: nominal input.

        Runs at 40 Hz on a p = 2 problem, so the bookkeeping is on Python floats (numpy's
        per-call overhead on 2-vectors was ~2/3 of the time); OSQP does the solve.
        """
        t0 = time.perf_counter()
        lg = self._floats(lg)
        lo_l, hi_l = self.lo_list, self.hi_list
        u_nom = [lo if u < lo else (hi if u > hi else u) for u, lo, hi in zip(self._floats(u_nom), lo_l, hi_l)]
        b = -(float(lf) + self.config.gamma * float(h))  # need lg·u ≥ b

        def row(u):
            return sum(g * x for g, x in zip(lg, u)) - b

        r_nom = row(u_nom)
        if r_nom >= 0.0:
            return QPResult(np.array(u_nom), "nominal", False, r_nom, time.perf_counter() - t0)
        u_star = self._best(lg)
        r_star = row(u_star)
        if r_star < -self.config.cbf_tol:
            return QPResult(np.array(u_star), "infeasible", True, r_star, time.perf_counter() - t0)
        self._q[:] = u_nom
        self._q *= self._q_scale
        self._Ax[0::2] = lg
        self._l[0] = b
        status_val, x = self._run_osqp()
        # 1 solved, 2 solved inaccurate, 7 max iterations (thin feasible slivers): the iterate is
        # still a usable start for the exact repair below; anything else falls back.
        if status_val not in (1, 2, 7) or x is None or not all(math.isfinite(v) for v in x):
            return QPResult(np.array(u_star), "solver_failed", True, r_star, time.perf_counter() - t0)
        u = [lo if v < lo else (hi if v > hi else v) for v, lo, hi in zip(x, lo_l, hi_l)]
        status = "solved"
        r = row(u)
        if r < -self.config.cbf_tol:
            # Move toward u* just far enough: row is affine along the segment, row(u*) ≥ -tol.
            t = min(1.0, (0.0 - r) / max(r_star - r, 1e-300))
            u = [min(max(v + t * (vs - v), lo), hi) for v, vs, lo, hi in zip(u, u_star, lo_l, hi_l)]
            status = "repaired"
            r = row(u)
        elif status_val == 7:
            status = "repaired"
        return QPResult(np.array(u), status, False, r, time.perf_counter() - t0)

    def _run_osqp(self) -> tuple[int, Optional[list]]:
        """Load q, the CBF row and its bound into OSQP, solve; (status_val, x as floats or None)."""
        ext = self._ext
        if ext is not None:
            ext.update_data_vec(q=self._q, l=self._l, u=None)
            ext.update_data_mat(P_x=None, P_i=None, A_x=self._Ax, A_i=None)
            self._quiet(ext.solve)
            x = ext.solution.x
            return int(ext.info.status_val), (None if x is None else x.tolist())
        self._solver.update(q=self._q, Ax=self._Ax, l=self._l)
        res = self._quiet(lambda: self._solver.solve(raise_error=False))
        return int(res.info.status_val), (None if res.x is None else np.asarray(res.x, float).tolist())

    def _quiet(self, solve):
        # OSQP's polishing printf goes to the C stdout even with verbose=False.
        _silence_stdout(self._devnull)
        try:
            return solve()
        finally:
            _restore_stdout()


# fd 1 is process-wide: solves in several threads (e.g. one filter per thread) share one
# redirect, counted, so the last one out restores the real stdout (unguarded save/restore pairs
# interleaved and could leave fd 1 on /dev/null for good). While any solve runs, other threads'
# C-level and Python stdout writes are discarded too; stderr is never touched.
_stdout_lock = threading.Lock()
_stdout_depth = 0
_stdout_saved: Optional[int] = None


def _silence_stdout(devnull: int) -> None:
    global _stdout_depth, _stdout_saved
    with _stdout_lock:
        if _stdout_depth == 0:
            sys.stdout.flush()
            _stdout_saved = os.dup(1)
            os.dup2(devnull, 1)
        _stdout_depth += 1


def _restore_stdout() -> None:
    global _stdout_depth, _stdout_saved
    with _stdout_lock:
        _stdout_depth -= 1
        if _stdout_depth == 0 and _stdout_saved is not None:
            os.dup2(_stdout_saved, 1)
            os.close(_stdout_saved)
            _stdout_saved = None


def solve_box_halfspace_qp(weights, u_nom, a, b, lo, hi) -> np.ndarray | None:
    """Exact solution of min Σ w_i (u_i − u0_i)² s.t. a·u ≥ b, lo ≤ u ≤ hi (numpy reference).

    KKT: u(λ) = clip(u0 + λ a / (2w), lo, hi) for the multiplier λ ≥ 0 of the half-space; a·u(λ)
    is continuous, piecewise linear and non-decreasing in λ, so λ is found exactly between its
    breakpoints. Returns None when the problem is infeasible.
    """
    w = np.asarray(weights, float)
    u0 = np.clip(np.asarray(u_nom, float), lo, hi)
    a = np.asarray(a, float)
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if a @ u0 >= b:
        return u0
    if np.sum(np.maximum(a * lo, a * hi)) < b - 1e-12:
        return None
    s = a / (2.0 * w)
    with np.errstate(divide="ignore", invalid="ignore"):
        bps = np.concatenate([(lo - u0) / s, (hi - u0) / s])
    bps = np.unique(np.concatenate([[0.0], bps[np.isfinite(bps) & (bps > 0)]]))
    u_of = lambda lam: np.clip(u0 + lam * s, lo, hi)  # noqa: E731
    prev = 0.0
    for lam in bps[1:]:
        if a @ u_of(lam) >= b:
            break
        prev = lam
    else:
        lam = prev + 1.0
    # a·u(λ) is linear on [prev, lam]
    f0, f1 = a @ u_of(prev), a @ u_of(lam)
    t = (b - f0) / (f1 - f0) if f1 > f0 else 1.0
    return u_of(prev + t * (lam - prev))
