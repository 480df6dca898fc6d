"""The sampled-data condition: over one held control period, h at the next sample approaches
its floor −slack no faster than the discrete-time CBF rate, and stays above it.

The continuous-time CBF row uses ∇h at the current state, but h is interpolated between grid
nodes, so along the held input it can fall faster than the row says. On BARN world 0 the
exact-map Oracle behind the planner, with the continuous row alone, touches a cylinder that way at
t = 64 s: the state below is the step where the QP's answer ("solved") takes h from +0.0015 to
−0.00008. With the env's period as ``sample_dt`` (what every env builder sets) the filter keeps
h(x⁺) ≥ 0 there (no slack in that replay), and the whole episode ends without contact. An analytic
barrier (a wall ahead) reaches each branch of the condition: the rate met, the rate missed with
the floor kept (``sampled_floor``), the fallback, and recovery below the floor.
"""
import math

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import Oracle
from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.barriers import Barrier
from gpcbf_gym.filters import FilterConfig, SafetyFilter

#: BARN world 0, Oracle + planner, seed 0, step 2523: the state, the planner's input
STATE = np.array([-1.6182417637935076, 6.711453989041398, 1.8565828677684468, 0.13851843987849935])
U_NOM = np.array([-0.13851843774318695, -1.5])
DT = 0.025


@pytest.fixture(scope="module")
def barn0_filters():
    """The Oracle filter on BARN world 0 with and without the sampled-data condition, both with no
    clearance margin and no slack: the value function of the recorded step, and the condition alone."""
    out = {}
    bare = {"clearance_margin": 0.0, "sample_slack": 0.0}
    for name, cfg in (("continuous", {"sample_dt": None, **bare}), ("sampled", {"sample_dt": DT, **bare})):
        env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_index=0), **cfg)
        env.reset(seed=0)
        out[name] = env
    yield out
    for env in out.values():
        env.close()


def test_the_env_builder_sets_the_period_and_none_turns_it_off(barn0_filters):
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0)
    assert Oracle(env, map_resolution=0.5).safety_filter.config.sample_dt == env.unwrapped.dt == DT
    assert barn0_filters["continuous"].safety_filter.config.sample_dt is None
    env.close()


def test_continuous_row_alone_lets_h_fall_below_zero_in_one_period(barn0_filters):
    f = barn0_filters["continuous"].safety_filter
    u, info = f(STATE, U_NOM)
    assert info.h >= 0 and not info.fallback and info.status == "solved"
    assert f.barrier.value(f.dynamics.step(STATE, u, DT)) < 0  # the defect the condition removes


def test_sampled_condition_keeps_h_at_the_next_sample(barn0_filters):
    f = barn0_filters["sampled"].safety_filter
    u, info = f(STATE, U_NOM)
    assert info.status == "sampled" and not info.fallback
    assert f.barrier.value(f.dynamics.step(STATE, u, DT)) >= -f.config.cbf_tol
    assert np.all(u >= f.dynamics.u_lo) and np.all(u <= f.dynamics.u_hi)


def test_jackal_step_is_the_exact_step_the_env_integrates_with():
    dyn = Jackal4D()
    x, u = np.array([0.0, 0.0, 0.3, 0.95]), np.array([0.5, -1.2])
    np.testing.assert_array_equal(dyn.step(x, u, DT), dyn.exact_step(x, u, DT))
    # the generic RK4 step agrees with the closed form to integration accuracy
    np.testing.assert_allclose(np.asarray(dyn.rk4_step(x, u, DT)), dyn.exact_step(x, u, DT), atol=1e-6)


#: BARN world 288, Oracle + planner, the default filter, seed 0, step 1429: h just below 0, the
#: planner braking
STATE_288 = np.array([-2.217975646976468, 5.887639433459522, 3.1184727688447325, 0.13306898771105213])
U_NOM_288 = np.array([-0.1330689936876297, 0.0])


def test_sampled_condition_lets_h_near_the_floor_fall_only_at_its_rate():
    """The continuous row's own input takes h down 0.0007 in one period, which a condition that
    only keeps h(x⁺) ≥ −slack accepts; five such steps later no input held the floor (the
    fallbacks of this episode). The discrete-time condition asks h(x⁺) + s ≥ (1 − γ·dt)(h + s)."""
    env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_index=288))
    env.reset(seed=0)
    f = env.safety_filter
    cfg = f.config
    u, info = f(STATE_288, U_NOM_288)
    floor = -cfg.sample_slack
    decay = floor + (1.0 - cfg.gamma * DT) * (info.h - floor)
    assert info.status == "sampled" and not info.fallback
    assert info.h_next >= decay - cfg.cbf_tol
    assert f.barrier.value(f.dynamics.step(STATE_288, u, DT)) == pytest.approx(info.h_next)
    h, grad = f.barrier.value_and_grad(STATE_288)
    lf, lg = f.dynamics.lie_derivatives(np.asarray(grad, dtype=float), STATE_288)
    row = f.qp.solve(float(h), lf, lg, U_NOM_288.tolist())
    assert row.status == "solved"
    assert floor < f.barrier.value(f.dynamics.step(STATE_288, row.u, DT)) < decay - 5e-4
    env.close()


@pytest.mark.parametrize("bad", [0.0, -0.025, float("nan")])
def test_sample_dt_must_be_positive(bad):
    with pytest.raises(ValueError, match="sample_dt"):
        FilterConfig(sample_dt=bad)


@pytest.mark.parametrize("gamma, dt", [(0.0, DT), (50.0, DT), (0.2, 6.0)])
def test_the_rate_must_lie_in_the_unit_interval(gamma, dt):
    with pytest.raises(ValueError, match="gamma · sample_dt"):
        FilterConfig(gamma=gamma, sample_dt=dt)


@pytest.mark.slow
def test_barn0_oracle_behind_the_planner_ends_without_contact():
    """The closed loop that touches a cylinder with the continuous row alone (min clearance −1.8 mm
    at t = 64.1 s)."""
    from gpcbf_gym.episode import run_loop

    env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_index=0))
    record, _ = run_loop(env, method="oracle", seed=0, max_time=70.0, policy="planner", progress=False)
    env.close()
    assert record["collisions"] == 0 and record["min_clearance_m"] > 0.0


@pytest.mark.slow
@pytest.mark.parametrize("world, policy, seconds", [(288, "planner", 40.0), (96, "adversarial", 26.0)])
def test_oracle_holds_h_without_a_fallback(world, policy, seconds):
    """With the floor-only condition, BARN world 288 behind the planner falls back at t = 35.9 s
    (114 fallbacks in 100 s), and world 96 behind the adversarial policy falls back 20 times from
    t = 24.0 s and touches a cylinder at t = 24.5 s. The discrete-time condition keeps both clear."""
    from gpcbf_gym.episode import run_loop

    env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_index=world))
    record, _ = run_loop(env, method="oracle", seed=0, max_time=seconds, policy=policy, progress=False)
    env.close()
    assert record["collisions"] == 0 and record["min_clearance_m"] > 0.0
    # the floor held at every step; where no candidate met the rate (10 and 32 steps here), it was
    # the floor that held, and the record says how often
    assert record["fallbacks"] == 0
    assert record["rate_misses"] <= 0.05 * seconds / DT


class _Plane(Barrier):
    """h(x) = c − p_x: a wall ahead of a robot heading +x, an exact analytic barrier."""

    def __init__(self, c: float) -> None:
        self.c = float(c)

    def set_constraint(self, l_sdf, dirty=None) -> None:
        pass

    def refine(self, center=None) -> None:
        pass

    def converge(self) -> None:
        pass

    def value_and_grad(self, state):
        return self.c - float(state[0]), np.array([-1.0, 0.0, 0.0, 0.0])

    def safe_fraction(self) -> float:
        return 1.0


def _plane_filter(c: float) -> SafetyFilter:
    return SafetyFilter(Jackal4D(), None, _Plane(c), FilterConfig(sample_dt=DT))


@pytest.mark.parametrize("c, heading, status, fallback", [
    # at full speed toward the wall every input loses ~0.025 of h in one period: from h = 0.03 that
    # misses the rate but keeps the floor; from h = 0.01 it does not keep the floor either
    (0.03, 0.0, "sampled_floor", False),
    (0.01, 0.0, "sampled_infeasible", True),
    # below the floor only the recovery rate counts: no floor to fall back on
    (-0.02, 0.0, "sampled_infeasible", True),
    # below the floor, driving away from the wall recovers h at more than the rate
    (-0.02, math.pi, "nominal", False),
])
def test_the_condition_rate_floor_and_fallback_on_an_analytic_barrier(c, heading, status, fallback):
    f = _plane_filter(c)
    cfg = f.config
    state = np.array([0.0, 0.0, heading, 1.0])
    u, info = f(state, np.array([0.5, 0.0]))
    assert (info.status, info.fallback) == (status, fallback)
    h, s = info.h, cfg.sample_slack
    h_next = f.barrier.value(f.dynamics.step(state, u, DT))
    assert h_next == pytest.approx(info.h_next)
    decay = -s + (1.0 - cfg.gamma * DT) * (h + s)
    if status == "sampled_floor":
        assert -s - cfg.cbf_tol <= h_next < decay
    elif status == "sampled_infeasible":
        # the fallback is the candidate with the largest h one period ahead: full braking
        assert h_next < (-s if h >= -s else decay) and u[0] == f.dynamics.u_lo[0]
        corners = [np.array([a, w]) for a in (-0.5, 0.5) for w in (-1.5, 1.5)]
        assert h_next >= max(f.barrier.value(f.dynamics.step(state, c_, DT)) for c_ in corners) - 1e-12
    else:
        assert h_next >= decay
