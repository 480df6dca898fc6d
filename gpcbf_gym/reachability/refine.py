"""refineCBF: the CBVF update of eq. (18), h ← min(ℓ, h + Δ·H(x, ∇h)), as a fused JAX kernel.

This is the engine behind Algorithm 1 (paper section IV-B): warm-started from any candidate h,
refined a few substeps per update against the newest ℓ, or run to convergence.

Numerical scheme — chosen to match ``hj_reachability``'s ``"low"`` preset node for node:

* first-order upwind differences D⁻, D⁺ on every axis; Lax–Friedrichs numerical Hamiltonian
  Ĥ = H(x, (D⁻+D⁺)/2) + Σ_i α_i (D⁺_i − D⁻_i)/2 with α_i(x) = |f_i(x)| + Σ_j |g_ij(x)|·max(|u_lo_j|, |u_hi_j|)
  (hj's ``partial_max_magnitudes``; for control-affine dynamics without disturbance its "global"
  LF is this state-local α);
* H(x, p) = p·f(x) + Σ_j max(g_j(x)·p·u_lo_j, g_j(x)·p·u_hi_j), the closed-form max over the input box;
* forward Euler in backward time with Δ = CFL / max_x Σ_i α_i/Δx_i, then h ← min(ℓ, h) (hj's
  ``value_postprocessor``);
* boundaries: periodic axes wrap; other axes use hj's ``extrapolate_away_from_zero`` ghost node
  (ghost = h_edge + sign(h_edge)·|h_edge − h_inner|). In a window, an edge inside the map takes
  its ghost from the frozen h just outside the window instead.

Speed (measured on the 2-core CPU box; see benchmarks/refine_speed.py) comes from four things:

* f, g and α are tabulated once per grid on the few axes they depend on (θ and v for the Jackal)
  and folded, with the Lax–Friedrichs term and dt, into per-node coefficients, so a node costs a
  handful of multiply-adds and one |·| per input (:func:`_stencil_coefficients`);
* h is held in an internal layout — the non-(px, py) axes, then the padded (px, py) plane
  flattened — so the SIMD loop runs over ~10⁴ contiguous nodes with coefficients constant along
  it; only the entry and exit of a call re-lay the window out;
* every substep is ONE fused XLA loop per region reading a padded buffer and writing the other one
  in place (ping-pong, two substeps per ``fori_loop`` iteration): ghost nodes are selects, not
  concatenations (XLA materialises concatenated neighbours), and the non-periodic outer axes are
  split into bulk and edge layers so the bulk carries only the py ghost selects (:func:`_regions`);
* the two buffers persist across calls (donated through the jit): on this VM, first-touching fresh
  temporaries cost more than the substeps themselves.
"""
from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_number
from ..dynamics import ControlAffineDynamics
from .grid import StateGrid

__all__ = ["RefineConfig", "constraint", "DynamicsTables", "RefineKernel", "get_kernel"]


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refine engine.

    :param xy_resolution: suggested (px, py) spacing in m for the map grid (the mapper owns the
        actual :class:`Grid2D`; the barrier uses its nodes as they are).
    :param n_theta: heading nodes over [−π, π) (periodic, no duplicated endpoint).
    :param n_v: speed nodes over [v_lo, v_hi] of the dynamics (both ends included).
    :param v_min: deadlock-mitigation speed floor in ℓ = min(ℓ_sdf, v − v_min), m/s.
    :param cfl: CFL number; Δ = cfl / max Σ α_i/Δx_i.
    :param substeps_per_update: Euler substeps of (18) per scheduled refine update.
    :param convergence_eps: converged when max |h^k − h^(k−1)| over one substep is below this.
    :param max_iterations: substep cap for :meth:`RefinedBarrier.converge`.
    :param window_m: side length (m) of the square (px, py) window refined per update.
    :param frontier_windows: windows refined per scheduled update besides the robot's, taken in
        turn from the grid's window-sized tiles where ℓ changed and h has not settled since
        (0: the robot's window only). h grows into new free space only where it is refined, so
        with the robot's window alone the certified set stops at that window's edge, however far
        the map has grown beyond it.
    :param clearance_margin: m subtracted from ℓ_sdf before it constrains h: what the grid and
        the control period cannot resolve (:func:`gpcbf_gym.filters.margin.clearance_margin`;
        the env builders derive it, the bare engine keeps none).
    """

    xy_resolution: float = 0.1
    n_theta: int = 24
    n_v: int = 11
    v_min: float = 0.1
    cfl: float = 0.75
    substeps_per_update: int = 10
    convergence_eps: float = 1e-4
    max_iterations: int = 3000
    window_m: float = 8.0
    frontier_windows: int = 1
    clearance_margin: float = 0.0

    def __post_init__(self) -> None:
        for name, lo in (("n_theta", 4), ("n_v", 2), ("substeps_per_update", 1), ("max_iterations", 1),
                         ("frontier_windows", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
        if not 0.0 < self.cfl <= 1.0:  # also rejects NaN
            raise ValueError(f"cfl must be in (0, 1], got {self.cfl}")
        for name in ("window_m", "xy_resolution", "convergence_eps"):
            check_number(name, getattr(self, name), positive=True)
        check_number("v_min", self.v_min)
        check_number("clearance_margin", self.clearance_margin)

    @classmethod
    def paper(cls) -> "RefineConfig":
        """The defaults at the paper's resolution (see the README for why these values), with this
        package's refine frontier; ``frontier_windows=0`` refines the robot's window alone."""
        return cls()


def constraint(l_sdf_2d: np.ndarray, grid: StateGrid, v_min: float, v_axis: int = 3):
    """ℓ(x) = min(ℓ_sdf(px, py), v − v_min) on the state grid, float32 (JAX array).

    :param l_sdf_2d: clearance lower bound on the (px, py) nodes, shape ``grid.shape[:2]``.
    :param grid: the state grid.
    :param v_min: speed floor.
    :param v_axis: the speed axis (3 for the Jackal); ``None`` for dynamics without one.
    """
    l_sdf_2d = jnp.asarray(l_sdf_2d, dtype=jnp.float32)
    if l_sdf_2d.shape != tuple(grid.shape[:2]):
        raise ValueError(f"ℓ_sdf has shape {l_sdf_2d.shape}, the grid's (px, py) shape is {grid.shape[:2]}")
    return _constraint(l_sdf_2d, tuple(grid.shape), None if v_axis is None else
                       jnp.asarray(grid.coordinate_vectors[v_axis], jnp.float32), v_axis, jnp.float32(v_min))


@functools.partial(jax.jit, static_argnums=(1, 3))
def _constraint(l2, shape, v_coords, v_axis, v_min):
    l = jnp.broadcast_to(l2.reshape(l2.shape + (1,) * (len(shape) - 2)), shape)
    if v_axis is None:
        return l
    vshape = [1] * len(shape)
    vshape[v_axis] = shape[v_axis]
    return jnp.minimum(l, (v_coords - v_min).reshape(vshape))


class DynamicsTables:
    """f, g and α tabulated on the state axes each component depends on (found by probing).

    ``f[i]``, ``g[i][j]`` and ``alpha[i]`` are float32 numpy arrays broadcastable to the grid
    shape, or ``None`` where the component is identically zero (so the kernel skips the term).
    """

    def __init__(self, dynamics: ControlAffineDynamics, grid: StateGrid, seed: int = 0):
        n = grid.ndim
        if dynamics.state_dim != n:
            raise ValueError(f"grid has {n} axes, dynamics {dynamics.state_dim}")
        m = dynamics.control_dim
        rng = np.random.default_rng(seed)
        lo, hi = np.asarray(grid.lo), np.asarray(grid.hi)
        probe = lo + rng.random((64, n)) * (hi - lo)
        f0, g0 = np.asarray(dynamics.f(probe, np)), np.asarray(dynamics.g(probe, np))
        depends_f = np.zeros((n, n), bool)  # [component, axis]
        depends_g = np.zeros((n, m, n), bool)
        for a in range(n):
            moved = probe.copy()
            moved[:, a] = lo[a] + rng.random(64) * (hi[a] - lo[a])
            f1, g1 = np.asarray(dynamics.f(moved, np)), np.asarray(dynamics.g(moved, np))
            depends_f[:, a] = np.any(np.abs(f1 - f0) > 1e-12 * (1 + np.abs(f0)), axis=0)
            depends_g[:, :, a] = np.any(np.abs(g1 - g0) > 1e-12 * (1 + np.abs(g0)), axis=0)
        union = depends_f.any(0) | depends_g.any((0, 1))
        coords = grid.coordinate_vectors
        axes = [coords[a] if union[a] else coords[a][:1] for a in range(n)]
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        F, G = np.asarray(dynamics.f(mesh, np), float), np.asarray(dynamics.g(mesh, np), float)
        umax = np.maximum(np.abs(dynamics.u_lo), np.abs(dynamics.u_hi))
        A = np.abs(F) + np.einsum("...ij,j->...i", np.abs(G), umax)

        def reduce(arr, dep):
            idx = tuple(slice(None) if dep[a] else slice(0, 1) for a in range(n))
            out = arr[idx].astype(np.float32)
            return None if not np.any(out) else out

        self.f = [reduce(F[..., i], depends_f[i]) for i in range(n)]
        self.g = [[reduce(G[..., i, j], depends_g[i, j]) for j in range(m)] for i in range(n)]
        self.alpha = [reduce(A[..., i], depends_f[i] | depends_g[i].any(0)) for i in range(n)]
        self.u_lo = tuple(float(v) for v in dynamics.u_lo)
        self.u_hi = tuple(float(v) for v in dynamics.u_hi)
        # CFL bound, as hj: Δ_max = 1 / max_x Σ_i α_i(x)/Δx_i.
        rate = sum((a if a is not None else 0.0) / dx for a, dx in zip(self.alpha, grid.spacings))
        self.max_rate = float(np.max(rate)) if np.ndim(rate) else float(rate)
        if not self.max_rate > 0:
            raise ValueError("the dynamics do not move: the CFL bound is infinite")


def _window_slice(arr, i0, j0, wx, wy):
    """The window's part of a broadcastable table (tables constant in px/py pass through)."""
    if arr.shape[0] > 1:
        arr = jax.lax.dynamic_slice_in_dim(arr, i0, wx, 0)
    if arr.shape[1] > 1:
        arr = jax.lax.dynamic_slice_in_dim(arr, j0, wy, 1)
    return arr


def _stencil_coefficients(tables: "DynamicsTables", spacings):
    """Eq. (18)'s substep as ``h' = k_c·c + Σ_d (a_d·R_d + b_d·L_d) + Σ_j |Σ_d G_jd·(R_d − L_d)|``, all ×dt.

    With p_d = (R_d − L_d)/(2Δx_d), H = p·f + Σ_j max(u_lo_j·γ_j, u_hi_j·γ_j), γ_j = Σ_d g_dj·p_d, and
    max(u_lo·γ, u_hi·γ) = mid·γ + rad·|γ| (mid, rad: the box's centre and half-width), the linear part
    of H and the Lax–Friedrichs term α_d·(R_d − 2c + L_d)/(2Δx_d) fold into per-node coefficient
    tables (on the few axes f, g, α depend on), leaving a handful of FMAs and one |·| per input.
    Returns numpy tables in state layout, per unit dt: ``(k_c − 1, a, b, G)``; entries None where zero.
    """
    n = len(spacings)
    mid = [(lo + hi) / 2 for lo, hi in zip(tables.u_lo, tables.u_hi)]
    rad = [(hi - lo) / 2 for lo, hi in zip(tables.u_lo, tables.u_hi)]
    add = lambda x, y: y if x is None else (x if y is None else x + y)
    scale = lambda x, k: None if x is None else np.asarray(x, np.float64) * k
    kc, a, b, G = None, [], [], [[None] * n for _ in mid]
    for d in range(n):
        h2 = 0.5 / spacings[d]
        lin = scale(tables.f[d], 1.0)
        for j in range(len(mid)):
            if tables.g[d][j] is not None:
                lin = add(lin, scale(tables.g[d][j], mid[j]) if mid[j] else None)
                if rad[j]:
                    G[j][d] = scale(tables.g[d][j], rad[j] * h2)
        al = scale(tables.alpha[d], 1.0)
        a.append(add(scale(lin, h2), scale(al, h2)))
        b.append(add(scale(lin, -h2), scale(al, h2)))
        kc = add(kc, scale(al, -2.0 * h2))
    G = [row for row in G if any(x is not None for x in row)]
    return kc, a, b, G


def _regions(geom):
    """Split the computed region so the edge selects run only on the edge layers.

    Axes split: the non-periodic non-(px, py) axes and px (both outer to the SIMD loop). Region i
    of axis S_i's edge has S_<i interior, S_i one edge layer, S_>i whole; plus the all-interior
    bulk. A region is ``(ranges over the non-(px, py) axes, (row0, row1) of the plane)``.
    """
    rest, wx, wy, periodic, _ = geom
    m = len(rest)
    sizes = list(rest) + [wx]
    split = [d for d in range(m + 1) if (d == m or d not in periodic) and sizes[d] >= 3]
    out = []
    for i, d in enumerate(split):
        for edge in ((0, 1), (sizes[d] - 1, sizes[d])):
            r = [(0, s) for s in sizes]
            for e in split[:i]:
                r[e] = (1, sizes[e] - 1)
            r[d] = edge
            out.append(r)
    bulk = [(0, s) for s in sizes]
    for e in split:
        bulk[e] = (1, sizes[e] - 1)
    out.insert(0, bulk)
    return [(tuple(r[:m]), r[m]) for r in out]


def _cut(arr, region, row):
    """The part of a broadcastable internal-layout array over ``region``."""
    ranges, (r0, r1) = region
    for d, (lo, hi) in enumerate(ranges):
        if arr.shape[d] > 1:
            arr = jax.lax.slice_in_dim(arr, lo, hi, axis=d)
    if arr.shape[-1] > 1:
        arr = jax.lax.slice_in_dim(arr, r0 * row, r1 * row, axis=arr.ndim - 1)
    return arr


def _plane_step(P, l, coef, geom, free_lo, free_hi, region):
    """One Euler substep of (18) from the padded block ``P`` over ``region``; returns its new values.

    Layout: ``P`` is (r_1+2, …, r_m+2, (wx+2)·(wy+2)) — the non-(px, py) axes, each padded by one
    node, then the padded (px, py) plane flattened, py fastest. The computed region is rows
    1..wx of the plane, all wy+2 columns (so the SIMD loop runs over ~wx·(wy+2) contiguous nodes);
    its two padding columns are passed through unchanged. Padding is read only where the window's
    frozen halo lives (``free_*[d]`` False); elsewhere edges take hj's ghost nodes by selects —
    periodic axes wrap, others extrapolate away from zero — so padding is never refreshed.
    ``free_*[d]``: Python or traced scalar bools, True: use the ghost. ``region`` (see
    :func:`_regions`) is a box of the computed region; a select is emitted only for the edges
    the box touches.
    """
    rest, wx, wy, periodic, masks = geom
    m = len(rest)
    row = wy + 2
    nd = m + 2
    ranges, (r0, r1) = region
    size = [hi - lo for lo, hi in ranges] + [(r1 - r0) * row]
    base = [1 + lo for lo, _ in ranges] + [row * (1 + r0)]
    cut = lambda arr: None if arr is None else _cut(arr, region, row)

    def sl(d, off, at=None):
        """The region shifted by ``off`` nodes along internal axis d (``at``: layer ``at`` of d instead)."""
        lo, sz = list(base), list(size)
        if at is not None:
            lo[d], sz[d] = 1 + at, 1
        elif d < m:
            lo[d] += off
        else:
            lo[m] += off * (row if d == m else 1)
        return jax.lax.slice(P, tuple(lo), tuple(x + y for x, y in zip(lo, sz)))

    def edge(d, hi_side):
        """True, False, or the mask of the region's nodes on axis d's lo / hi edge."""
        if d < m + 1:
            lo, hi = ranges[d] if d < m else (r0, r1)
            n_d = rest[d] if d < m else wx
            target = n_d - 1 if hi_side else 0
            if not lo <= target < hi:
                return False
            if hi - lo == 1:
                return True
            if d == m:
                return cut(jnp.asarray(masks[(0, hi_side)]))
            idx = jax.lax.broadcasted_iota(jnp.int32, tuple(hi - lo if a == d else 1 for a in range(m + 1)), d)
            return idx == target - lo
        return cut(jnp.asarray(masks[(1, hi_side)]))

    def pick(mask, free, ghost, raw):
        if free is False or mask is False:
            return raw
        if free is not True:
            mask = mask & free
        elif mask is True:
            return ghost()
        return jnp.where(mask, ghost(), raw)

    c = sl(0, 0)
    sign_c = []
    sgn = lambda: sign_c[0] if sign_c else sign_c.append(jnp.sign(c)) or sign_c[0]
    kc = cut(coef["kc"])
    out = c if kc is None else c + kc * c
    diffs = {}
    for d in range(nd):
        if coef["a"][d] is None and coef["b"][d] is None and not any(row_[d] is not None for row_ in coef["G"]):
            continue
        raw_l, raw_r = sl(d, -1), sl(d, 1)
        at_lo, at_hi = edge(d, False), edge(d, True)
        if d < m and d in periodic:
            left = raw_l if at_lo is False else jnp.where(at_lo, sl(d, 0, at=rest[d] - 1), raw_l)
            right = raw_r if at_hi is False else jnp.where(at_hi, sl(d, 0, at=0), raw_r)
        else:
            left = pick(at_lo, free_lo[d], lambda: c + sgn() * jnp.abs(c - raw_r), raw_l)
            right = pick(at_hi, free_hi[d], lambda: c + sgn() * jnp.abs(c - raw_l), raw_r)
        if coef["a"][d] is not None:
            out = out + cut(coef["a"][d]) * right
        if coef["b"][d] is not None:
            out = out + cut(coef["b"][d]) * left
        diffs[d] = right - left
    for row_ in coef["G"]:
        gain = None
        for d, gd in enumerate(row_):
            if gd is not None:
                term = cut(gd) * diffs[d]
                gain = term if gain is None else gain + term
        out = out + jnp.abs(gain)
    for part in l:
        part = cut(part)
        out = jnp.where(part < out, part, out)  # min(ℓ, ·); NaN in h propagates
    return jnp.where(cut(jnp.asarray(masks["pad"])), c, out)


#: Most bytes of work buffers all kernels together keep between calls (beyond it, a kernel
#: allocates its buffers per call: correct, only slower).
KEEP_BUFFER_BYTES = 1 << 30
_kept_bytes = 0
_kept_lock = threading.Lock()


class RefineKernel:
    """The compiled refine of one (dynamics, grid, window shape); see :func:`get_kernel`.

    ``__call__(h, l, i0, j0, dt, n_steps, l_state=None) -> (h, h_window, max_delta)`` runs
    ``n_steps`` ≥ 1 substeps on the window ``[i0, i0+wx) × [j0, j0+wy)`` (all other axes), the rest
    of h frozen as its boundary, writes the window back into ``h`` (donated) and returns it, the
    window's new values, and max |h^k − h^(k−1)| of the last substep. With the window equal to the
    whole (px, py) grid it is the full-grid refine, and the window returned is ``h`` itself (no
    extra 4-D copy; like ``h`` it is donated by the next call, so copy it to keep it).

    The kernel keeps two padded work buffers between calls (taken under a lock, so concurrent
    calls each get their own) and, for a full-size ℓ, its re-laid-out copy for the last ℓ seen.

    ℓ may be given full-size, or factored as ``min(l, l_state)`` with ``l`` broadcastable (the
    map's ℓ_sdf as shape (nx, ny, 1, 1)) and ``l_state`` a small table (v − v_min as (1, 1, 1, n_v)):
    then a substep streams only h (8 B/point) and a new map costs a 2-D upload, not a 4-D one.
    """

    def __init__(self, dynamics: ControlAffineDynamics, grid: StateGrid, window: tuple[int, int]):
        self.grid = grid
        self.tables = DynamicsTables(dynamics, grid)
        nx, ny = grid.shape[:2]
        wx, wy = int(min(window[0], nx)), int(min(window[1], ny))
        if wx < 2 or wy < 2:
            raise ValueError(f"window must be at least 2×2 nodes, got {window}")
        self.window = (wx, wy)
        self.dt_max = 1.0 / self.tables.max_rate
        spacings = tuple(float(s) for s in grid.spacings)
        periodic = tuple(grid.periodic_dims)
        if 0 in periodic or 1 in periodic:
            raise ValueError("the (px, py) axes cannot be periodic")
        n = grid.ndim
        # Internal layout: the non-(px, py) axes, then the (px, py) plane flattened (py fastest),
        # so the fused loop's SIMD axis is long and contiguous and the per-(θ, v) coefficients
        # are constant along it. See _plane_step.
        perm = tuple(range(2, n)) + (0, 1)
        inv = tuple(int(k) for k in np.argsort(perm))
        m = n - 2
        rest = tuple(grid.shape[2:])
        row = wy + 2
        length = wx * row
        col, rows = np.arange(length) % row, np.arange(length) // row
        flat = (1,) * m + (length,)
        masks = {(0, False): rows == 0, (0, True): rows == wx - 1, (1, False): col == 1, (1, True): col == wy,
                 "pad": (col == 0) | (col == wy + 1)}
        masks = {k: v.reshape(flat) for k, v in masks.items()}
        geom = (rest, wx, wy, tuple(k for k in range(m) if perm[k] in periodic), masks)
        regions = _regions(geom)
        kc, ca, cb, cG = _stencil_coefficients(self.tables, spacings)
        dev = lambda x: None if x is None else jnp.asarray(x, jnp.float32)
        coef_state = {"kc": dev(kc), "a": [dev(ca[perm[d]]) for d in range(n)],
                      "b": [dev(cb[perm[d]]) for d in range(n)],
                      "G": [[dev(r[perm[d]]) for d in range(n)] for r in cG]}
        full = (wx, wy) == (nx, ny)
        ones = (1,) * n

        def to_int(arr, i0, j0):
            """A broadcastable state-layout table → the window's part in the internal layout."""
            if arr is None:
                return None
            arr = jnp.transpose(_window_slice(arr, i0, j0, wx, wy), perm)
            if arr.shape[-2:] == (1, 1):
                return arr.reshape(arr.shape[:-2] + (1,))
            arr = jnp.broadcast_to(arr, arr.shape[:-2] + (wx, wy))
            arr = jnp.pad(arr, [(0, 0)] * m + [(0, 0), (1, 1)])
            return arr.reshape(arr.shape[:-2] + (length,))

        padded = tuple(r + 2 for r in rest) + (wx + 2, wy + 2)
        self._buffer_shape = padded
        flat_shape = padded[:m] + ((wx + 2) * row,)
        self._spare: list = []  # persistent ping-pong buffers, donated through each call
        self._lock = threading.Lock()
        self._kept = False
        self._warmed: set = set()  # (lean, window, ℓ shape, l_state shape) variants compiled by warm_up
        self._l_cache = None  # (ℓ as given, ℓ in the internal layout) for a full-size ℓ

        def l_internal(l):
            return to_int(l, 0, 0)

        def run(h, A, B, l, l_state, i0, j0, dt, n_steps, l_ready, lean, want_window):
            i0 = jnp.clip(i0, 0, nx - wx)
            j0 = jnp.clip(j0, 0, ny - wy)
            start = (i0, j0) + (0,) * m
            hw = jax.lax.dynamic_slice(h, start, (wx, wy) + rest)
            # ℓ kept factored so the min is fused into each substep (a broadcast 4-D ℓ would be
            # materialised before the loop).
            lw = ((l,) if l_ready else (to_int(l, i0, j0),)) + (() if l_state is None else (to_int(l_state, i0, j0),))
            scaled = lambda x: None if x is None else to_int(x, i0, j0) * dt
            coef = {"kc": scaled(coef_state["kc"]), "a": [scaled(x) for x in coef_state["a"]],
                    "b": [scaled(x) for x in coef_state["b"]], "G": [[scaled(x) for x in r] for r in coef_state["G"]]}
            # A and B are reused across calls (donated), so no call page-faults fresh memory in;
            # B's interior is written before it is read, only its padding (the halo) must be set.
            A = jax.lax.dynamic_update_slice(A, jnp.transpose(hw, perm), ones)
            free_lo, free_hi = [True] * n, [True] * n
            if not full:
                # Frozen h just outside the window, parked in the padding (dynamic_slice clamps;
                # unused where clamped, i.e. where the window touches the grid edge).
                z = (0,) * m
                halos = (
                    (m, 0, jax.lax.dynamic_slice(h, (i0 - 1, j0) + z, (1, wy) + rest)),
                    (m, wx + 1, jax.lax.dynamic_slice(h, (i0 + wx, j0) + z, (1, wy) + rest)),
                    (m + 1, 0, jax.lax.dynamic_slice(h, (i0, j0 - 1) + z, (wx, 1) + rest)),
                    (m + 1, wy + 1, jax.lax.dynamic_slice(h, (i0, j0 + wy) + z, (wx, 1) + rest)),
                )
                for k, at, val in halos:
                    at = tuple(at if a == k else 1 for a in range(n))
                    val = jnp.transpose(val, perm)
                    A = jax.lax.dynamic_update_slice(A, val, at)
                    B = jax.lax.dynamic_update_slice(B, val, at)
                free_lo[m], free_hi[m] = i0 == 0, i0 + wx == nx
                free_lo[m + 1], free_hi[m + 1] = j0 == 0, j0 + wy == ny
            A = A.reshape(flat_shape)
            B = B.reshape(flat_shape)

            def step_into(src, dst):
                # In place into the other buffer (same padding, i.e. the same frozen halo), one
                # fused loop per region.
                for reg in regions:
                    ranges, (r0, _) = reg
                    pos = tuple(1 + lo for lo, _ in ranges) + (row * (1 + r0),)
                    dst = jax.lax.dynamic_update_slice(
                        dst, _plane_step(src, lw, coef, geom, free_lo, free_hi, reg), pos)
                return dst

            def pair(_, ab):
                a, b = ab
                b = step_into(a, b)
                return step_into(b, a), b

            # n = 2k: k pairs, the newest h in A. n = 2k+1: then one more step, the newest in B.
            A, B = jax.lax.fori_loop(0, n_steps // 2, pair, (A, B))
            odd = n_steps % 2 == 1
            B = jax.lax.cond(odd, lambda a, b: step_into(a, b), lambda a, b: b, A, B)
            interior = lambda buf: buf.reshape(padded)[(slice(1, -1),) * m + (slice(1, wx + 1), slice(1, wy + 1))]
            # The last substep's change, either parity. Over the whole buffers: their padding is
            # equal (zeros as allocated, the same halo, pad columns copied through), so it adds
            # nothing — and reducing the buffers as they are avoids materialising two interiors.
            delta = None if lean else jnp.max(jnp.abs(A - B))
            new = jnp.transpose(jnp.where(odd, interior(B), interior(A)), inv)
            h = jax.lax.dynamic_update_slice(h, new, start)
            # lean: h only. The separate window output is a transposed copy of ~40 % of an update's
            # fixed cost; a caller can read the window from h before its next call instead.
            window = None if (full or lean or not want_window) else new
            return h, window, delta, A.reshape(padded), B.reshape(padded)

        self._run = jax.jit(run, donate_argnums=(0, 1, 2), static_argnums=(9, 10, 11))
        self._l_internal = jax.jit(l_internal)

    def warm_up(self, l, l_state=None, lean: bool = False, window: bool = True) -> None:
        """Compile the variant for ℓ / l_state of these shapes now, on scratch data (once each):
        a first call in the middle of an episode would otherwise stall 2-3 s compiling it."""
        key = (bool(lean), bool(window), tuple(np.shape(l)), None if l_state is None else tuple(np.shape(l_state)))
        if key in self._warmed:
            return
        scratch = jnp.zeros(self.grid.shape, jnp.float32)
        zeros = lambda x: None if x is None else jnp.zeros(np.shape(x), jnp.float32)  # noqa: E731
        self(scratch, zeros(l), 0, 0, self.dt_max, 1, zeros(l_state), lean=lean, window=window)[0].block_until_ready()
        self._warmed.add(key)

    def origin(self, i0: int, j0: int) -> tuple[int, int]:
        """The window origin actually used (clamped into the grid)."""
        nx, ny = self.grid.shape[:2]
        return int(np.clip(i0, 0, nx - self.window[0])), int(np.clip(j0, 0, ny - self.window[1]))

    def __call__(self, h, l, i0: int, j0: int, dt: float, n_steps: int, l_state=None, lean: bool = False,
                 window: bool = True):
        """See the class docstring. ``lean=True`` returns ``(h, None, None)``: no window copy and
        no max |Δh| (a separately compiled variant, for callers that read the window from h).
        ``window=False`` keeps max |Δh| but skips the window copy (another variant): the second
        item is then h itself."""
        if n_steps < 1:
            raise ValueError("n_steps must be >= 1")
        i0, j0 = self.origin(i0, j0)
        full = self.window == tuple(self.grid.shape[:2])
        l_ready = False
        if full and tuple(np.shape(l)) == tuple(self.grid.shape):
            # A full-size ℓ is loop-invariant across calls too: re-lay it out once per ℓ.
            with self._lock:
                cache = self._l_cache
            if not isinstance(l, jax.Array):
                l = jnp.asarray(l)  # a numpy ℓ may be edited in place: never cached by identity
            if cache is None or cache[0] is not l:
                cache = (l, self._l_internal(l))
                with self._lock:
                    self._l_cache = cache
            l, l_ready = cache[1], True
        with self._lock:
            bufs = self._spare.pop() if self._spare else None
        if bufs is None:
            bufs = (jnp.zeros(self._buffer_shape, jnp.float32), jnp.zeros(self._buffer_shape, jnp.float32))
        h, new, delta, A, B = self._run(h, bufs[0], bufs[1], l, l_state, np.int32(i0), np.int32(j0),
                                        np.float32(dt), np.int32(n_steps), l_ready, bool(lean), bool(window))
        with self._lock:
            if not self._spare and self._may_keep():
                self._spare.append((A, B))
        if lean:
            return h, None, None
        return h, (h if new is None else new), delta

    def _may_keep(self) -> bool:
        """Whether this kernel may hold its buffers (a process-wide cap; kernels are cached)."""
        global _kept_bytes
        if self._kept:
            return True
        size = 2 * 4 * int(np.prod(self._buffer_shape))
        with _kept_lock:
            if _kept_bytes + size > KEEP_BUFFER_BYTES:
                return False
            _kept_bytes += size
        self._kept = True
        return True

    def release_buffers(self) -> None:
        """Drop the kept work buffers (the next call allocates them again)."""
        global _kept_bytes
        with self._lock:
            self._spare.clear()
            if self._kept:
                with _kept_lock:
                    _kept_bytes -= 2 * 4 * int(np.prod(self._buffer_shape))
                self._kept = False

    def schedule(self, horizon: float, cfl: float) -> list[tuple[float, int]]:
        """(dt, n) pairs covering ``horizon`` as hj does: CFL-sized steps, then the remainder."""
        dt = cfl * self.dt_max
        n_full = int(np.floor(horizon / dt + 1e-9))
        rem = horizon - n_full * dt
        out = [(dt, n_full)] if n_full else []
        if rem > 1e-7 * max(horizon, 1.0):
            out.append((rem, 1))
        return out


@functools.lru_cache(maxsize=32)
def get_kernel(dynamics: ControlAffineDynamics, grid: StateGrid, window: tuple[int, int]) -> RefineKernel:
    """The compiled kernel for this (dynamics, grid, window shape), built once per process."""
    return RefineKernel(dynamics, grid, tuple(window))

