"""RefinedBarrier: lookup, the braking-distance boundary, control invariance, Lemma 3."""
import time

import numpy as np
import pytest

from gpcbf_gym.barriers import RefinedBarrier
from gpcbf_gym.dynamics import Jackal4D, Unicycle3D
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.reachability import RefineConfig
from gpcbf_gym.worlds.world import Box, Circle, World

DYN = Jackal4D()


def test_lookup_is_multilinear_periodic_and_clamped():
    g2 = Grid2D.from_bounds((0.0, 0.0, 2.0, 3.0), 0.25)
    b = RefinedBarrier(g2, DYN, RefineConfig(n_theta=16, n_v=6))
    X = b.grid.states()
    # A multilinear-exact field: its interpolant and nodal central differences are exact inside.
    h = 0.3 * X[..., 0] - 0.2 * X[..., 1] + 0.5 * X[..., 3] + 0.1 * np.cos(X[..., 2])
    b.set_values(h)
    val, grad = b.value_and_grad([1.1, 1.7, 0.4, 0.55])
    assert val == pytest.approx(0.3 * 1.1 - 0.2 * 1.7 + 0.5 * 0.55 + 0.1 * np.cos(0.4), abs=3e-3)
    np.testing.assert_allclose(grad[[0, 1, 3]], [0.3, -0.2, 0.5], atol=1e-5)
    assert grad[2] == pytest.approx(-0.1 * np.sin(0.4), abs=5e-3)
    # at a node: exact
    node = X[3, 5, 7, 2]
    assert b.value(node) == pytest.approx(h[3, 5, 7, 2], abs=1e-6)
    # periodic in θ
    assert b.value([1.1, 1.7, 0.4 + 2 * np.pi, 0.55]) == pytest.approx(val, abs=1e-6)
    assert b.value([1.1, 1.7, np.pi - 1e-9, 0.55]) == pytest.approx(b.value([1.1, 1.7, -np.pi, 0.55]), abs=1e-5)
    # clamped, not NaN, outside the box
    out_val, out_grad = b.value_and_grad([-5.0, 9.0, 0.0, 2.0])
    assert np.isfinite(out_val) and np.all(np.isfinite(out_grad))
    assert out_val == pytest.approx(b.value([0.0, 3.0, 0.0, 1.0]), abs=1e-6)
    # u* = argmax ∇h·g u: ∂h/∂v > 0 → full throttle; ∂h/∂θ = −0.1 sin θ < 0 at θ = 0.4 → ω min
    np.testing.assert_allclose(b.optimal_control([1.1, 1.7, 0.4, 0.55]), [0.5, -1.5])
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        b.value_and_grad([1.1, 1.7, 0.4, 0.55])
    # a functional bound, not a benchmark (benchmarks/refine_speed.py measures it): the lookup
    # must leave the 25 ms control period of a 40 Hz loop essentially free, even on a loaded machine
    assert (time.perf_counter() - t0) / n < 2.5e-3


def _reference_value_and_grad(b, x):
    """Independent numpy reference of the lookup: the same nodes and weights, one einsum."""
    nodes, wi, wd = [], [], []
    nd = b.grid.ndim
    for d in range(nd):
        n, dx, lo = b.grid.shape[d], b.grid.spacings[d], b.grid.lo[d]
        q = (x[d] - lo) / dx
        if d in b.grid.periodic_dims:
            q %= n
            i = min(int(q), n - 1)
            idx = [(i - 1) % n, i, (i + 1) % n, (i + 2) % n]
            sa = sb = 2 * dx
        else:
            q = min(max(q, 0.0), n - 1.0)
            i = min(int(q), n - 2)
            idx = [max(i - 1, 0), i, i + 1, min(i + 2, n - 1)]
            sa, sb = (idx[2] - idx[0]) * dx, (idx[3] - idx[1]) * dx
        w = q - i
        nodes.append(idx)
        wi.append(np.array([0, 1 - w, w, 0]))
        wd.append(np.array([-(1 - w) / sa, -w / sb, (1 - w) / sa, w / sb]))
    blk = b.values[np.ix_(*nodes)].astype(float)

    def contract(ws):
        out = blk
        for w in reversed(ws):
            out = out @ w
        return float(out)

    return contract(wi), np.array([contract([wd[k] if k == j else wi[k] for k in range(nd)]) for j in range(nd)])


@pytest.mark.parametrize("dyn", [DYN, Unicycle3D()], ids=["jackal4d", "unicycle3d"])
@pytest.mark.slow
def test_lookup_matches_reference_everywhere_and_sees_every_write_back(dyn):
    g2 = Grid2D.from_bounds((0.0, 0.0, 2.0, 3.0), 0.25)
    b = RefinedBarrier(g2, dyn, RefineConfig(n_theta=16, n_v=6), speed_axis=3 if dyn is DYN else None)
    rng = np.random.default_rng(4)
    b.set_values(rng.normal(size=b.grid.shape))
    lo, hi = np.array(b.grid.lo), np.array(b.grid.hi)
    # inside, on the edges, outside (clamped), θ wrapping; then repeats (the block cache)
    X = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), (300, b.grid.ndim))
    X[:40] = np.clip(X[:40], lo, hi)
    X[40:60, 2] = rng.choice([-np.pi, np.pi - 1e-12, 3 * np.pi], 20)
    X = np.concatenate([X, X[:50]])
    for x in X:
        val, grad = b.value_and_grad(x)
        ref_val, ref_grad = _reference_value_and_grad(b, x)
        assert val == pytest.approx(ref_val, abs=1e-9)
        np.testing.assert_allclose(grad, ref_grad, atol=1e-9)
    # a refine write-back must invalidate the cached block: the next lookup sees the new h
    b.set_constraint(rng.normal(size=g2.shape))
    x = X[0]
    before = b.value(x)
    b.refine(n_steps=3)
    after, grad = b.value_and_grad(x)
    ref_val, ref_grad = _reference_value_and_grad(b, x)
    assert after == pytest.approx(ref_val, abs=1e-9) and after != before
    np.testing.assert_allclose(grad, ref_grad, atol=1e-9)


def _turn_and_brake_distance(v, a=0.5, w=1.5, v_min=0.1):
    """Forward travel toward a wall while braking at a and turning at w until parallel."""
    t = np.linspace(0.0, np.pi / (2 * w), 20001)
    speed = np.maximum(v - a * t, v_min)
    return float(np.trapezoid(speed * np.cos(w * t), t))


@pytest.mark.slow
def test_boundary_heading_at_a_wall_is_the_brake_and_turn_distance():
    wall = 4.0
    g2 = Grid2D.from_bounds((0.0, 0.0, 5.0, 0.5), 0.05)
    b = RefinedBarrier(g2, DYN, RefineConfig(n_theta=36, n_v=21))
    px = g2.points()[..., 0]
    b.set_constraint(np.minimum(wall - px, 3.0))
    assert b.converge(eps=1e-5, max_iterations=4000)[1]
    h = b.values
    xs = g2.xs
    k_theta = int(np.argmin(np.abs(b.grid.coordinate_vectors[2])))  # θ = 0: straight at the wall
    for v in (0.3, 0.5, 0.8, 1.0):
        k_v = int(np.argmin(np.abs(b.grid.coordinate_vectors[3] - v)))
        line = h[:, 2, k_theta, k_v]
        i = int(np.nonzero(line >= 0)[0].max())  # last safe node before the wall
        x0 = xs[i] + line[i] / (line[i] - line[i + 1]) * (xs[i + 1] - xs[i])
        expected = _turn_and_brake_distance(v)
        # turning while braking beats braking to v_min first and then turning at radius v_min/ω
        assert expected <= (v**2 - 0.1**2) / (2 * 0.5) + 0.1 / 1.5 + 1e-9
        # first-order dissipation errs on the safe side, by about a cell in x and in θ's reach
        assert wall - expected - 0.15 <= x0 <= wall - expected + 0.02, (v, wall - x0, expected)


ROOM = World("room", (0.0, 0.0, 6.0, 6.0), (1.0, 1.0, 0.0), ((5.0, 5.0),),
             (Circle((3.0, 3.2), 0.6), Box((1.5, 4.5), (0.8, 0.5))))


@pytest.fixture(scope="module")
def room_barrier():
    g2 = Grid2D.from_bounds(ROOM.bounds, 0.15)
    b = RefinedBarrier(g2, DYN, RefineConfig(n_theta=24, n_v=11))
    b.set_constraint(ROOM.clearance(g2.points()))
    assert b.converge(eps=1e-4, max_iterations=3000)[1]
    return g2, b


@pytest.mark.slow
def test_closed_loop_with_least_restrictive_filter_stays_safe(room_barrier):
    g2, b = room_barrier
    rng = np.random.default_rng(1)
    dt = 0.025
    lo, hi = DYN.u_lo, DYN.u_hi
    starts = []
    while len(starts) < 24:
        x = np.array([*rng.uniform(0.3, 5.7, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 1.0)])
        if b.value(x) >= 0.0:
            starts.append(x)
    worst_clearance, worst_speed, interventions = np.inf, np.inf, 0
    for x in starts:
        u_nom = rng.uniform(lo, hi)
        for k in range(int(20.0 / dt)):
            if k % 20 == 0:  # a new random nominal input every 0.5 s: aggressive, not jittery
                u_nom = rng.uniform(lo, hi)
            # least restrictive: keep u_nom unless one step ahead would leave {h ≥ 0}
            if b.value(DYN.exact_step(x, u_nom, dt)) >= 0.0:
                u = u_nom
            else:
                u = b.optimal_control(x)
                interventions += 1
            x = DYN.exact_step(x, u, dt)
            worst_clearance = min(worst_clearance, float(ROOM.clearance(x[:2])))
            worst_speed = min(worst_speed, x[3] - 0.1)
    assert interventions > 100  # the filter was exercised
    tol = 0.15  # one grid cell
    assert worst_clearance >= -tol, worst_clearance
    assert worst_speed >= -0.05, worst_speed


@pytest.mark.slow
def test_lemma3_growing_constraint_keeps_certified_states(room_barrier):
    g2, converged = room_barrier
    sdf = ROOM.clearance(g2.points())
    unknown = Box((4.5, 1.5), (2.0, 2.0)).signed_distance(g2.points())
    l1 = np.minimum(sdf, -unknown)  # the box region is unobserved: not safe yet
    b = RefinedBarrier(g2, DYN, converged.config)
    b.set_constraint(l1)
    assert b.converge(eps=1e-4, max_iterations=4000)[1]
    h1 = b.values.copy()
    # h1 is a fixed point of (18) only to ε per substep, so allow that much drift per substep
    certified = h1 >= 1e-2
    b.set_constraint(sdf)  # the region is observed free: ℓ grows (Assumption 2)
    grew = False
    for chunk in range(1, 21):
        b.refine(n_steps=10)
        h = b.values
        assert np.all(h[certified] >= 0.0)
        # monotone where it matters: certified values do not drop while ℓ only grows (deep
        # inside obstacles h still creeps at the ε rate, which is the convergence tolerance)
        assert np.min(h[certified] - h1[certified]) >= -1e-4 * 10 * chunk
        grew |= np.sum(h >= 0) > np.sum(certified)
    assert grew

    # ℓ dropped in one place (a new obstacle): only states near it lose their certificate.
    b.set_values(converged.values)
    b.set_constraint(sdf)
    new = Circle((1.5, 1.5), 0.3)
    b.set_constraint(np.minimum(sdf, new.signed_distance(g2.points()) - 0.33))
    b.converge(eps=1e-4, max_iterations=3000)
    lost = (converged.values >= 1e-2) & (b.values < 0)
    assert lost.any()
    where = b.grid.states()[lost][:, :2]
    # In open space a new obstacle reaches ≈ its radius + disk + braking (≤ 1 m); here it sits
    # near a corner and pinches the gaps to the walls, so the states in those gaps go too
    # (measured 2.85 m). Everything beyond 3 m keeps its certificate — and a 3 m reach is why
    # the refine window is ±4 m.
    assert np.max(np.linalg.norm(where - 1.5, axis=-1)) <= 3.0


@pytest.mark.slow
def test_async_refine_publishes_exactly_the_synchronous_update(room_barrier):
    """refine_async + publish == refine; lookups answer from the published h until then."""
    g2, b = room_barrier
    converged = b.values.copy()
    rng = np.random.default_rng(8)
    grown = ROOM.clearance(g2.points()) + rng.uniform(0.0, 0.05, g2.shape)  # a growing map
    x = np.array([3.0, 3.0, 0.3, 0.6])
    sync = RefinedBarrier(g2, DYN, RefineConfig(n_theta=24, n_v=11))
    sync.set_constraint(ROOM.clearance(g2.points()))
    sync.set_values(converged)
    sync.set_constraint(grown)
    sync.refine(center=x[:2])
    b.set_values(converged)
    b.set_constraint(grown)
    before = b.value(x)
    b.refine_async(center=x[:2])
    assert b.pending and b.value(x) == before  # not visible yet
    np.testing.assert_array_equal(b.values, converged)
    assert b.publish() and not b.pending and not b.publish()
    np.testing.assert_array_equal(b.values, sync.values)
    assert b.safe_fraction() == sync.safe_fraction()
    # a second dispatch publishes the first; a synchronous refine publishes a pending one first
    b.refine_async(center=x[:2])
    sync.refine(center=x[:2])
    b.refine_async(center=x[:2])
    sync.refine(center=x[:2])
    b.refine(n_steps=2, center=x[:2])
    sync.refine(n_steps=2, center=x[:2])
    np.testing.assert_array_equal(b.values, sync.values)
    # set_values / reset drop a pending update (it refined a value function that is gone)
    b.refine_async(center=x[:2])
    b.set_values(converged)
    assert not b.pending
    np.testing.assert_array_equal(b.values, converged)


SMALL = World("small", (0.0, 0.0, 6.0, 6.0), (1.0, 1.0, 0.0), ((5.0, 5.0),), (Circle((3.0, 3.0), 0.5),))


@pytest.fixture(scope="module")
def small_barrier():
    g2 = Grid2D.from_bounds(SMALL.bounds, 0.2)
    b = RefinedBarrier(g2, DYN, RefineConfig(xy_resolution=0.2, n_theta=16, n_v=11, window_m=4.0))
    b.set_constraint(SMALL.clearance(g2.points()))
    b.converge(max_iterations=200)
    return g2, b


def test_non_finite_inputs_are_refused(small_barrier):
    """One NaN in ℓ or h spread through eq. (18) to the whole grid, and converge() still said
    converged; a NaN state was looked up at the grid edge."""
    g2, b = small_barrier
    bad = SMALL.clearance(g2.points())
    for value in (np.nan, -np.inf, np.inf):
        bad2 = bad.copy()
        bad2[5, 5] = value
        with pytest.raises(ValueError, match="non-finite"):
            b.set_constraint(bad2)
    h = np.array(b.values)
    h[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        b.set_values(h)
    for state in ([np.nan, 1.0, 0.0, 0.5], [1.0, 1.0, np.inf, 0.5], [1.0, 1.0, 0.0, np.nan]):
        with pytest.raises(ValueError, match="not finite"):
            b.value(state)
    assert np.all(np.isfinite(b.values))


def test_step_counts_and_caps(small_barrier):
    g2, b = small_barrier
    before = np.array(b.values)
    assert b.refine(n_steps=0) == 0.0 and b.refine(horizon=0.0) == 0.0  # nothing, not the default 10
    np.testing.assert_array_equal(b.values, before)
    for kw in (dict(n_steps=-1), dict(n_steps=2.5), dict(n_steps=np.inf), dict(horizon=-1.0), dict(horizon=np.nan)):
        with pytest.raises(ValueError):
            b.refine(**kw)
    for call in (lambda: b.converge(max_iterations=0), lambda: b.converge_region((1, 1, 2, 2), max_iterations=0),
                 lambda: b.converge(eps=np.nan)):
        with pytest.raises(ValueError):
            call()
    np.testing.assert_array_equal(b.values, before)  # the host mirror was not touched (was NaN)


@pytest.mark.parametrize("kw", [dict(window_m=np.nan), dict(window_m=np.inf), dict(xy_resolution=np.nan),
                                dict(convergence_eps=np.inf), dict(v_min=np.nan), dict(n_theta=16.5),
                                dict(n_v=True), dict(substeps_per_update=2.5), dict(max_iterations=np.nan)])
def test_refine_config_rejects_bad_values(kw):
    with pytest.raises(ValueError):
        RefineConfig(**kw)


def test_barrier_setup_checks():
    g2 = Grid2D.from_bounds((0.0, 0.0, 12.0, 12.0), 0.2)
    # a window narrower than braking + turning certified states the full grid does not
    with pytest.raises(ValueError, match="window_m"):
        RefinedBarrier(g2, DYN, RefineConfig(xy_resolution=0.2, n_theta=16, window_m=2.0))
    corridor = Grid2D.from_bounds((0.0, 0.0, 3.0, 20.0), 0.2)  # spans x, too short along y
    with pytest.raises(ValueError, match="window_m"):
        RefinedBarrier(corridor, DYN, RefineConfig(xy_resolution=0.2, n_theta=16, window_m=3.2))
    with pytest.raises(ValueError, match="v_min"):
        RefinedBarrier(g2, DYN, RefineConfig(xy_resolution=0.2, n_theta=16, v_min=1.0))
    # 3-D dynamics have no speed axis: "auto" finds none (the 4-D default used to crash there)
    b = RefinedBarrier(g2, Unicycle3D(), RefineConfig(xy_resolution=0.2, n_theta=16))
    assert b.grid.ndim == 3


def test_kernel_does_not_cache_an_edited_numpy_constraint():
    from gpcbf_gym.reachability.refine import get_kernel

    g2 = Grid2D.from_bounds(SMALL.bounds, 0.2)
    b = RefinedBarrier(g2, DYN, RefineConfig(xy_resolution=0.2, n_theta=16, window_m=4.0))
    k = get_kernel(DYN, b.grid, tuple(b.grid.shape[:2]))
    l = np.full(b.grid.shape, 0.9, np.float32)
    h, _, _ = k(np.array(l), l, 0, 0, b.dt, 1)
    l[...] = -1.0  # edited in place: the same object, new values
    h, _, _ = k(np.asarray(h), l, 0, 0, b.dt, 1)
    assert float(np.max(h)) <= -1.0  # h <- min(ℓ, ·) with the new ℓ
