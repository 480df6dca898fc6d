"""The refine kernel of eq. (18) against hj_reachability (an independent implementation)."""
import numpy as np
import pytest

from gpcbf_gym.barriers import RefinedBarrier
from gpcbf_gym.dynamics import Jackal4D, Unicycle3D
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.reachability import RefineConfig, StateGrid, constraint, get_kernel
from gpcbf_gym.worlds.world import Box, Circle, World

hj = pytest.importorskip("hj_reachability")
from gpcbf_gym.reachability.hj_backend import hj_refine  # noqa: E402

ROOM = World("room", (0.0, 0.0, 6.0, 6.0), (1.0, 1.0, 0.0), ((5.0, 5.0),),
             (Circle((3.0, 3.2), 0.6), Box((1.5, 4.5), (0.8, 0.5))))
DYN = Jackal4D()


@pytest.fixture(scope="module")
def small():
    g2 = Grid2D.from_bounds(ROOM.bounds, 0.25)
    grid = StateGrid.from_grid2d(g2, DYN, (20, 21))
    l = constraint(ROOM.clearance(g2.points()), grid, 0.1)
    return g2, grid, l


def _ours(grid, l, h0, horizon, cfl=0.75):
    k = get_kernel(DYN, grid, tuple(grid.shape[:2]))
    h = np.asarray(h0, np.float32).copy()
    import jax.numpy as jnp
    h = jnp.asarray(h)
    for dt, n in k.schedule(horizon, cfl):
        h, _, _ = k(h, l, 0, 0, dt, n)
    return np.asarray(h)


def test_grid_is_hj_grid(small):
    _, grid, _ = small
    hg = grid.to_hj()
    for ours, theirs in zip(grid.coordinate_vectors, hg.coordinate_vectors):
        np.testing.assert_allclose(ours, np.asarray(theirs), atol=1e-6)
    assert len(grid.coordinate_vectors[2]) == 20 and grid.coordinate_vectors[2][-1] < np.pi - 0.1


def test_constraint_is_min_of_sdf_and_speed(small):
    g2, grid, l = small
    l = np.asarray(l)
    sdf = ROOM.clearance(g2.points())
    v = grid.coordinate_vectors[3]
    np.testing.assert_allclose(l[4, 7, 3, :], np.minimum(sdf[4, 7], v - 0.1), atol=1e-6)
    assert np.all(l[:, :, :, 0] < 0) and np.all(l[:, :, :, 1] <= 0 + 1e-7)


@pytest.mark.parametrize("horizon", [0.3, 1.5])
@pytest.mark.slow
def test_matches_hj_low(small, horizon):
    _, grid, l = small
    ours = _ours(grid, l, l, horizon)
    ref = np.asarray(hj_refine(l, l, DYN, grid, horizon, "low"))
    assert np.max(np.abs(ours - ref)) < 1e-4
    assert np.mean((ours >= 0) == (ref >= 0)) >= 0.999


@pytest.mark.slow
def test_matches_hj_low_from_warm_start_and_other_dynamics():
    # Generic in ControlAffineDynamics: a 3-D unicycle whose g depends on θ, from a non-ℓ start.
    dyn = Unicycle3D()
    g2 = Grid2D.from_bounds((0.0, 0.0, 4.0, 4.0), 0.2)
    grid = StateGrid.from_grid2d(g2, dyn, (16,))
    sdf = np.linalg.norm(g2.points() - 2.0, axis=-1) - 0.5
    l = constraint(sdf, grid, 0.0, v_axis=None)
    rng = np.random.default_rng(0)
    h0 = np.asarray(l) - 0.2 * rng.random(grid.shape).astype(np.float32)
    k = get_kernel(dyn, grid, tuple(grid.shape[:2]))
    import jax.numpy as jnp
    h = jnp.asarray(h0)
    for dt, n in k.schedule(0.6, 0.75):
        h, _, _ = k(h, l, 0, 0, dt, n)
    ref = np.asarray(hj_refine(h0, l, dyn, grid, 0.6, "low"))
    assert np.max(np.abs(np.asarray(h) - ref)) < 1e-4


@pytest.mark.slow
def test_converged_safe_set_matches_hj_high(small):
    g2, grid, l = small
    barrier = RefinedBarrier(g2, DYN, RefineConfig(n_theta=20, n_v=21))
    barrier.set_constraint(ROOM.clearance(g2.points()))
    # The safe set settles within ~8 s of backward time (braking 2 s, turning ≲ 2 s); the values
    # creep on far longer, which hj "high" could not afford in a unit test.
    horizon = 8.0
    barrier.refine(horizon=horizon, full=True)
    at_horizon = barrier.values >= 0
    assert barrier.converge(eps=1e-4, max_iterations=3000)[1]
    assert np.mean(at_horizon == (barrier.values >= 0)) > 0.998
    high = np.asarray(hj_refine(l, l, DYN, grid, horizon, "high"))
    ours = barrier.values >= 0
    theirs = high >= 0
    iou = np.sum(ours & theirs) / np.sum(ours | theirs)
    assert iou >= 0.98, iou


@pytest.fixture(scope="module")
def open_room():
    world = World("open", (0.0, 0.0, 10.0, 10.0), (1.0, 1.0, 0.0), ((5.0, 5.0),), (Circle((8.0, 8.0), 0.5),))
    g2 = Grid2D.from_bounds(world.bounds, 0.25)
    # The window must exceed the new obstacle's reach on h (braking ≤ 1 m plus the turn, plus
    # the |h| band checked below): ±3 m here, ±4 m in paper().
    config = RefineConfig(n_theta=20, n_v=11, window_m=6.0)
    barrier = RefinedBarrier(g2, DYN, config)
    barrier.set_constraint(world.clearance(g2.points()))
    assert barrier.converge(eps=1e-5, max_iterations=3000)[1]
    return world, g2, config, barrier


def test_warm_start_from_converged_changes_nothing(open_room):
    _, _, _, barrier = open_room
    before = barrier.values.copy()
    barrier.refine(n_steps=50)
    assert np.max(np.abs(barrier.values - before)) < 1e-3
    assert np.array_equal(barrier.values >= 0, before >= 0)


@pytest.mark.parametrize("how", ["center", "dirty"])
def test_windowed_equals_full_after_convergence(open_room, how):
    world, g2, config, converged = open_room
    added = World("open+", world.bounds, world.start, world.goals, world.obstacles + (Circle((4.5, 5.0), 0.4),))
    new_sdf = added.clearance(g2.points())

    full = RefinedBarrier(g2, DYN, config)
    full.set_constraint(world.clearance(g2.points()))
    full.set_values(converged.values)
    full.set_constraint(new_sdf)
    assert full.converge(eps=1e-5, max_iterations=3000, full=True)[1]

    win = RefinedBarrier(g2, DYN, config)
    win.set_constraint(world.clearance(g2.points()))
    win.set_values(converged.values)
    win.set_constraint(new_sdf)  # dirty box found by diffing the maps
    assert win.dirty is not None
    if how == "center":
        assert win.converge(eps=1e-5, max_iterations=3000, center=(4.5, 5.0))[1]
    else:
        assert win.converge(eps=1e-5, max_iterations=3000, full=False)[1]
    # the window really is smaller than the grid
    assert win._kernel_window.window[0] < g2.shape[0]
    a, b = full.values, win.values
    assert np.array_equal(a >= 0, b >= 0)
    # Values agree where they decide safety; far from the new obstacle, large h (the distance
    # to safety's edge) may still feel it beyond the window — that changes no sign.
    near = np.minimum(a, b) < 0.5
    err = np.abs(a - b)
    assert err[near].max() < 1e-3


def _numpy_fields(dyn, grid):
    x = grid.states()
    f, g = np.asarray(dyn.f(x, np)), np.asarray(dyn.g(x, np))
    umax = np.maximum(np.abs(dyn.u_lo), np.abs(dyn.u_hi))
    return f, g, np.abs(f) + np.einsum("...ij,j->...i", np.abs(g), umax)


def _numpy_substep(h, l, dyn, grid, dt, fields):
    """One Euler substep of (18) on the whole grid in float64 numpy: upwind differences with hj's
    ghost nodes, H = p·f + Σ_j max(u_lo_j γ_j, u_hi_j γ_j), state-local Lax–Friedrichs α."""
    f, g, alpha = fields
    p, diss = [], 0.0
    for d, dx in enumerate(grid.spacings):
        if d in grid.periodic_dims:
            left, right = np.roll(h, 1, d), np.roll(h, -1, d)
        else:
            pad = np.moveaxis(h, d, 0)
            lo = pad[0] + np.sign(pad[0]) * np.abs(pad[0] - pad[1])
            hi = pad[-1] + np.sign(pad[-1]) * np.abs(pad[-1] - pad[-2])
            left = np.moveaxis(np.concatenate([lo[None], pad[:-1]]), 0, d)
            right = np.moveaxis(np.concatenate([pad[1:], hi[None]]), 0, d)
        p.append((right - left) / (2 * dx))
        diss = diss + alpha[..., d] * (right - 2 * h + left) / (2 * dx)
    p = np.stack(p, -1)
    gain = np.einsum("...ij,...i->...j", g, p)
    ham = np.sum(p * f, -1) + np.sum(np.maximum(gain * np.asarray(dyn.u_lo), gain * np.asarray(dyn.u_hi)), -1)
    return np.minimum(l, h + dt * (ham + diss))


@pytest.mark.parametrize("dyn, rest, v_axis", [(DYN, (12, 7), 3), (Unicycle3D(), (10,), None)])
@pytest.mark.slow
def test_windowed_kernel_matches_numpy_reference(dyn, rest, v_axis):
    # Windows touching each grid edge and none, both substep parities, factored and full ℓ, a warm
    # start partly above ℓ: the window evolves, everything outside it is its frozen boundary.
    import jax.numpy as jnp
    g2 = Grid2D.from_bounds((0.0, 0.0, 4.0, 3.0), 0.2)
    grid = StateGrid.from_grid2d(g2, dyn, rest)
    sdf = np.linalg.norm(g2.points() - 2.0, axis=-1) - 0.6
    l = constraint(sdf, grid, 0.1, v_axis=v_axis)
    l_np = np.asarray(l, np.float64)
    l_sdf = jnp.asarray(sdf, jnp.float32).reshape(sdf.shape + (1,) * (grid.ndim - 2))
    l_state = None if v_axis is None else jnp.asarray(grid.coordinate_vectors[v_axis] - 0.1, jnp.float32).reshape(
        (1,) * (grid.ndim - 1) + (-1,))
    rng = np.random.default_rng(3)
    h0 = (np.asarray(l) - 0.1 * rng.random(grid.shape) + 0.03).astype(np.float32)
    fields = _numpy_fields(dyn, grid)
    for window, origins in (((7, 9), [(0, 0), (5, 4), (100, 100), (0, 6)]), (tuple(grid.shape[:2]), [(0, 0)])):
        k = get_kernel(dyn, grid, window)
        dt = 0.75 * k.dt_max
        for i0, j0 in origins:
            a, b = k.origin(i0, j0)
            win = (slice(a, a + k.window[0]), slice(b, b + k.window[1]))
            for n, ell in ((1, (l, None)), (2, (l_sdf, l_state)), (5, (l, None))):
                ref = h0.astype(np.float64)
                for _ in range(n):
                    prev = ref.copy()
                    ref[win] = _numpy_substep(ref, l_np, dyn, grid, dt, fields)[win]
                h, w, delta = k(jnp.asarray(h0), ell[0], i0, j0, dt, n, ell[1])
                assert np.max(np.abs(np.asarray(h) - ref)) < 2e-5, (window, i0, j0, n)
                # the lean variant (no window copy, no Δ) updates h identically
                h_lean, none, none2 = k(jnp.asarray(h0), ell[0], i0, j0, dt, n, ell[1], lean=True)
                assert none is None and none2 is None
                np.testing.assert_array_equal(np.asarray(h_lean), np.asarray(h))
                # the Δ-only variant (no window copy) gives the same h and Δ
                h_d, same, delta_d = k(jnp.asarray(h0), ell[0], i0, j0, dt, n, ell[1], window=False)
                np.testing.assert_array_equal(np.asarray(h_d), np.asarray(h))
                assert same is h_d and float(delta_d) == float(delta)
                assert np.max(np.abs(np.asarray(w) - ref[win])) < 2e-5
                assert abs(float(delta) - np.max(np.abs(ref[win] - prev[win]))) < 2e-5


def test_kernel_without_kept_buffers_gives_same_values(small, monkeypatch):
    import jax.numpy as jnp
    from gpcbf_gym.reachability import refine

    _, grid, l = small
    k = get_kernel(DYN, grid, tuple(grid.shape[:2]))
    dt = 0.75 * k.dt_max
    ref = np.asarray(k(jnp.array(l, copy=True), l, 0, 0, dt, 3)[0]).copy()
    k.release_buffers()
    monkeypatch.setattr(refine, "KEEP_BUFFER_BYTES", 0)
    for _ in range(2):  # nothing kept: every call starts from fresh (zero) buffers
        assert np.array_equal(np.asarray(k(jnp.array(l, copy=True), l, 0, 0, dt, 3)[0]), ref)
        assert not k._spare
