"""Dynamics: closed-form solutions, state bounds, numpy/JAX agreement, the box-input Hamiltonian."""
import itertools

import numpy as np
import pytest

from gpcbf_gym.dynamics import ControlAffineDynamics, Jackal4D, Unicycle3D, wrap_angle


def _fine_euler(x, u, dt, n=20000):
    """Independent reference: tiny explicit Euler steps of eq. (21) with v saturated each step."""
    px, py, th, v = map(float, x)
    h = dt / n
    for _ in range(n):
        px += h * v * np.cos(th)
        py += h * v * np.sin(th)
        th += h * u[1]
        v = min(max(v + h * u[0], 0.0), 1.0)
    return np.array([px, py, wrap_angle(th), v])


def test_jackal_vector_field_is_eq21():
    dyn = Jackal4D()
    x = np.array([1.0, 2.0, 0.7, 0.4])
    u = np.array([0.3, -1.1])
    expected = [0.4 * np.cos(0.7), 0.4 * np.sin(0.7), -1.1, 0.3]
    np.testing.assert_allclose(dyn(x, u), expected, atol=1e-15)
    assert dyn.f(x).shape == (4,) and dyn.g(x).shape == (4, 2)
    assert dyn.control_lo == (-0.5, -1.5) and dyn.control_hi == (0.5, 1.5)
    assert dyn.state_lo[3] == 0.0 and dyn.state_hi[3] == 1.0 and dyn.periodic_dims == (2,)


def test_vector_field_broadcasts_over_grids():
    dyn = Jackal4D()
    x = np.random.default_rng(0).uniform(-1, 1, (5, 3, 4))
    u = np.random.default_rng(1).uniform(-1, 1, (5, 3, 2))
    out = dyn(x, u)
    assert out.shape == (5, 3, 4)
    np.testing.assert_allclose(out[2, 1], dyn(x[2, 1], u[2, 1]))


@pytest.mark.parametrize("v0, w", [(0.5, 0.0), (0.8, 1.2), (0.3, -1.5)])
def test_exact_step_constant_speed_is_a_circle_arc(v0, w):
    dyn = Jackal4D()
    x = np.array([1.0, -2.0, 0.4, v0])
    dt = 0.7
    out = dyn.exact_step(x, [0.0, w], dt)
    if w == 0.0:
        ref = [1.0 + v0 * dt * np.cos(0.4), -2.0 + v0 * dt * np.sin(0.4)]
    else:  # centre of the turning circle, radius v/ω
        r = v0 / w
        cx, cy = 1.0 - r * np.sin(0.4), -2.0 + r * np.cos(0.4)
        th1 = 0.4 + w * dt
        ref = [cx + r * np.sin(th1), cy - r * np.cos(th1)]
    np.testing.assert_allclose(out[:2], ref, atol=1e-12)
    assert out[2] == pytest.approx(wrap_angle(0.4 + w * dt), abs=1e-12)
    assert out[3] == pytest.approx(v0)


@pytest.mark.parametrize(
    "x0, u, dt",
    [
        ([0.0, 0.0, 0.0, 0.2], [0.5, 0.0], 1.0),  # straight acceleration, no saturation
        ([0.0, 0.0, 1.0, 0.9], [0.5, 1.0], 1.0),  # saturates at v = 1 after 0.2 s
        ([2.0, 1.0, -2.0, 0.3], [-0.5, -1.3], 1.5),  # decelerates to v = 0 and turns on the spot
        ([0.0, 0.0, 3.0, 0.5], [0.25, 1.5], 0.025),  # one control period, wraps θ past π
    ],
)
def test_exact_step_matches_fine_integration(x0, u, dt):
    dyn = Jackal4D()
    out = dyn.exact_step(np.array(x0), u, dt)
    ref = _fine_euler(x0, u, dt)
    np.testing.assert_allclose(out[[0, 1, 3]], ref[[0, 1, 3]], atol=2e-4)
    assert abs(wrap_angle(out[2] - ref[2])) < 1e-9


@pytest.mark.parametrize("w", [1e-12, 7.5e-10, 1.1e-9, 1e-8, 1e-7, 1e-5, 1e-3, 0.39, 0.41, -1e-9, -0.2, 1.5])
def test_exact_step_is_exact_for_every_turn_rate(w):
    """Near-zero ω (where the closed form cancels catastrophically) against a tight ODE solve."""
    from scipy.integrate import solve_ivp

    for th, v, a in [(0.3, 1.0, 0.0), (-2.0, 0.4, 0.5), (2.9, 0.7, -0.5)]:
        rhs = lambda t, x: [x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), w, a]  # noqa: E731
        ref = solve_ivp(rhs, (0.0, 0.025), [5.0, 5.0, th, v], rtol=1e-12, atol=1e-14).y[:, -1]
        out = Jackal4D().exact_step(np.array([5.0, 5.0, th, v]), [a, w], 0.025)
        np.testing.assert_allclose(out[[0, 1, 3]], ref[[0, 1, 3]], atol=1e-12)


def test_wrap_angle_stays_in_the_half_open_range():
    below = np.nextafter(-np.pi, -4.0)  # (θ + π) mod 2π rounds this to 2π: +π before the fix
    for th in [below, -np.pi, np.pi, 3 * np.pi, -3 * np.pi, np.nextafter(np.pi, 4.0), 0.0, 1e-300]:
        r = wrap_angle(th)
        assert isinstance(r, float) and -np.pi <= r < np.pi, (th, r)
    arr = wrap_angle(np.array([below, np.pi, 7.0]))
    assert arr.shape == (3,) and np.all((arr >= -np.pi) & (arr < np.pi))
    import jax

    out = jax.jit(lambda t: wrap_angle(t))(np.array([4.0, -4.0], np.float32))  # traceable under jit
    np.testing.assert_allclose(np.asarray(out), [4.0 - 2 * np.pi, -4.0 + 2 * np.pi], rtol=1e-6)


def test_exact_step_straight_acceleration_closed_form():
    out = Jackal4D().exact_step(np.array([0.0, 0.0, 0.0, 0.2]), [0.5, 0.0], 1.0)
    np.testing.assert_allclose(out, [0.2 + 0.25, 0.0, 0.0, 0.7], atol=1e-12)
    # saturation: v reaches 1 at t = 0.2 s, then cruises: x = 0.9·0.2 + 0.5·0.5·0.04 + 0.8
    out = Jackal4D().exact_step(np.array([0.0, 0.0, 0.0, 0.9]), [0.5, 0.0], 1.0)
    np.testing.assert_allclose(out, [0.18 + 0.01 + 0.8, 0.0, 0.0, 1.0], atol=1e-12)


def test_state_box_holds_under_extreme_inputs():
    dyn = Jackal4D()
    rng = np.random.default_rng(3)
    x = np.array([0.0, 0.0, 0.0, 0.5])
    for _ in range(2000):
        u = rng.choice([-1.0, 1.0], 2) * np.array([0.5, 1.5])
        x = dyn.exact_step(x, u, 0.025)
        assert 0.0 <= x[3] <= 1.0
        assert -np.pi <= x[2] < np.pi
    y = dyn.rk4_step(np.array([0.0, 0.0, 3.1, 0.99]), np.array([0.5, 1.5]), 0.1)
    assert y[3] == 1.0 and -np.pi <= y[2] < np.pi
    np.testing.assert_allclose(dyn.clip_state(np.array([0.0, 0.0, 4.0, -1.0])), [0.0, 0.0, 4.0 - 2 * np.pi, 0.0])


def test_rk4_agrees_with_exact_step_inside_the_box():
    dyn = Jackal4D()
    x = np.array([1.0, 1.0, 0.3, 0.5])
    u = np.array([0.2, 0.8])
    np.testing.assert_allclose(dyn.rk4_step(x, u, 0.025), dyn.exact_step(x, u, 0.025), atol=1e-10)


def test_unicycle3d_closed_form_arc():
    dyn = Unicycle3D()
    assert dyn.state_dim == 3 and dyn.control_dim == 2
    x = np.array([0.0, 0.0, 0.0])
    u = np.array([0.5, 0.5])  # radius 1 circle
    for _ in range(100):
        x = dyn.rk4_step(x, u, 0.02)
    np.testing.assert_allclose(x, [np.sin(1.0), 1.0 - np.cos(1.0), 1.0], atol=1e-9)


@pytest.mark.parametrize("dyn", [Jackal4D(), Unicycle3D()])
def test_hamiltonian_and_optimal_control_maximise_over_box_vertices(dyn):
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, (50, dyn.state_dim))
    grad = rng.normal(size=(50, dyn.state_dim))
    H = dyn.hamiltonian(grad, x)
    vertices = np.array(list(itertools.product(*zip(dyn.control_lo, dyn.control_hi))))
    brute = np.max([np.sum(grad * dyn(x, np.broadcast_to(v, (50, dyn.control_dim))), -1) for v in vertices], axis=0)
    np.testing.assert_allclose(H, brute, atol=1e-12)
    u_star = dyn.optimal_control(grad, x)
    np.testing.assert_allclose(np.sum(grad * dyn(x, u_star), -1), H, atol=1e-12)


@pytest.mark.parametrize("dyn", [Jackal4D(), Unicycle3D()])
def test_jax_traceable_and_matches_numpy(dyn):
    jax = pytest.importorskip("jax")
    jnp = jax.numpy
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (20, dyn.state_dim))
    u = rng.uniform(-1, 1, (20, dyn.control_dim))
    grad = rng.normal(size=(20, dyn.state_dim))
    xdot = jax.jit(lambda x, u: dyn(x, u, jnp))(jnp.asarray(x), jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(xdot), dyn(x, u), atol=1e-5)
    H = jax.jit(lambda g, x: dyn.hamiltonian(g, x, jnp))(jnp.asarray(grad), jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(H), dyn.hamiltonian(grad, x), atol=1e-5)
    clipped = jax.jit(lambda x: dyn.clip_state(x, jnp))(jnp.asarray(x * 5))
    np.testing.assert_allclose(np.asarray(clipped), dyn.clip_state(x * 5), atol=1e-5)


def test_invalid_boxes_are_rejected():
    with pytest.raises(ValueError, match="control_lo"):
        ControlAffineDynamics(state_lo=(0.0,), state_hi=(1.0,), control_lo=(1.0,), control_hi=(0.0,))
    with pytest.raises(ValueError, match="state_lo"):
        ControlAffineDynamics(state_lo=(0.0, 0.0), state_hi=(1.0,), control_lo=(0.0,), control_hi=(1.0,))


def test_jackal_scalar_lie_derivatives_match_the_generic_form():
    from gpcbf_gym.dynamics import ControlAffineDynamics, Jackal4D

    dyn = Jackal4D()
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.uniform([-5, -5, -np.pi, 0.0], [5, 5, np.pi, 1.0])
        grad = rng.normal(size=4)
        lf, lg = dyn.lie_derivatives(grad, x)
        lf_ref, lg_ref = ControlAffineDynamics.lie_derivatives(dyn, grad, x)
        assert lf == pytest.approx(lf_ref, abs=1e-12)
        np.testing.assert_allclose(lg, lg_ref, atol=1e-12)
