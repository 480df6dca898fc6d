"""The planner's local planner (``gpcbf_gym.policies.rollout``): the value-grid lookup it reads h
with (``StateGrid.interpolate``) against the barrier's own interpolation and an exactly
representable function, its rollouts against the Jackal's RK4 step, its admissibility rules
recomputed independently (the scan's clearance along the braking tail, the filter's decay bound
ḣ ≥ −γh), and the policy behind a real filter."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial import cKDTree

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.policies import PlannerConfig, PlannerPolicy
from gpcbf_gym.policies.rollout import RolloutPlanner
from gpcbf_gym.reachability.grid import StateGrid

JACKAL = Jackal4D()


def planner(**overrides) -> RolloutPlanner:
    cfg = PlannerConfig(**overrides)
    return RolloutPlanner(JACKAL.u_lo, JACKAL.u_hi, 1.0, cfg.robot_radius, cfg)


def straight_path(y0: float = 0.0, length: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    pts = np.stack([np.linspace(0.0, length, 51), np.full(51, y0)], axis=1)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts, s


def test_grid_lookup_is_exact_on_multilinear_functions_and_wraps_theta():
    """h = a·x + b·y + d·v (constant along θ) is multilinear on each cell: the interpolation must
    reproduce it exactly inside the box, clamp outside it, and wrap θ."""
    grid = StateGrid(lo=(-1.0, -2.0, -math.pi, 0.0), hi=(3.0, 2.0, math.pi, 1.0), shape=(9, 11, 8, 5),
                     periodic_dims=(2,))
    xs = [np.linspace(grid.lo[d], grid.hi[d], grid.shape[d]) for d in (0, 1, 3)]
    X, Y, V = np.meshgrid(xs[0], xs[1], xs[2], indexing="ij")
    values = np.broadcast_to((0.5 * X - 0.25 * Y + 2.0 * V)[:, :, None, :], (9, 11, 8, 5)).copy()
    rng = np.random.default_rng(0)
    states = np.stack([rng.uniform(-1, 3, 200), rng.uniform(-2, 2, 200), rng.uniform(-10, 10, 200),
                       rng.uniform(0, 1, 200)], axis=1)
    got = grid.interpolate(values, states)
    np.testing.assert_allclose(got, 0.5 * states[:, 0] - 0.25 * states[:, 1] + 2.0 * states[:, 3], atol=1e-12)
    outside = np.array([[10.0, 0.0, 0.0, 0.5]])  # clamped to x = 3
    np.testing.assert_allclose(grid.interpolate(values, outside), [1.5 + 1.0], atol=1e-12)
    # a value that varies along θ: periodic wrap between the last node and the first
    per = np.zeros((9, 11, 8, 5))
    per[:, :, 0, :] = 1.0
    th_last = grid.lo[2] + 7 * (2 * math.pi / 8)
    mid = th_last + 0.5 * (2 * math.pi / 8)
    np.testing.assert_allclose(grid.interpolate(per, np.array([[0.0, 0.0, mid, 0.5]])), [0.5], atol=1e-12)
    # just below −π the wrapped index rounds to n: that is node 0 at weight 0, not an extrapolation
    below = np.array([[0.0, 0.0, -math.pi - 1e-17, 0.5], [0.0, 0.0, -math.pi - 1e-9, 0.5]])
    got = grid.interpolate(per, below)
    assert np.all(got <= 1.0 + 1e-12) and np.all(got >= 0.0)
    np.testing.assert_allclose(got, [1.0, 1.0], atol=1e-6)


def test_grid_lookup_matches_the_barriers_own_interpolation():
    from gpcbf_gym.barriers.refined import RefinedBarrier
    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.reachability import RefineConfig

    g2 = Grid2D.from_bounds((0.0, 0.0, 4.0, 4.0), 0.2)
    barrier = RefinedBarrier(g2, JACKAL, RefineConfig(n_theta=12, n_v=6))
    rng = np.random.default_rng(1)
    h = rng.normal(size=barrier.grid.shape).astype(np.float32)
    barrier.set_values(h)
    states = np.stack([rng.uniform(0, 4, 50), rng.uniform(0, 4, 50), rng.uniform(-4, 4, 50), rng.uniform(0, 1, 50)], axis=1)
    ref = np.array([barrier.value(s) for s in states])
    np.testing.assert_allclose(barrier.grid.interpolate(barrier.values, states), ref, rtol=1e-5, atol=1e-5)


def test_rollouts_follow_the_jackals_rk4_step():
    rp = planner()
    x0 = np.array([1.0, 2.0, 0.3, 0.4])
    traj = rp.rollouts(x0)
    for c in (0, len(rp.inputs) // 2, len(rp.inputs) - 1):
        u = rp.inputs[c]
        x = x0.copy()
        for k in range(rp.n_hold):
            for _ in range(10):
                x = np.asarray(JACKAL.rk4_step(x, u, rp.dt / 10))
                x[3] = min(max(x[3], 0.0), 1.0)
            err = np.hypot(*(traj[c, k, :2] - x[:2]))
            assert err < 2e-3, (c, k, err)


def test_braking_tail_stops_at_the_speed_floor():
    rp = planner()
    traj = rp.rollouts(np.array([0.0, 0.0, 0.0, 0.8]), v_floor=0.1)
    tail = traj[:, rp.n_hold:, 3]
    assert np.all(tail >= 0.1 - 1e-12) and np.allclose(traj[:, -1, 3], 0.1)
    assert np.allclose(rp.rollouts(np.array([0.0, 0.0, 0.0, 0.8]))[:, -1, 3], 0.0)


def test_a_wall_ahead_is_kept_at_its_clearance_along_the_whole_rollout():
    """A wall across the path 1.2 m ahead of a robot at 1 m/s: the chosen rollout, recomputed
    here, keeps ``rollout_clearance_min`` from every wall point, braking tail included."""
    rp = planner()
    wall = np.stack([np.full(81, 1.2 + rp.radius), np.linspace(-4.0, 4.0, 81)], axis=1)
    path, s = straight_path()
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    u, info = rp.choose(x0, cKDTree(wall), path, s, 0)
    assert info["admissible"] > 0
    c = int(np.flatnonzero(np.all(rp.inputs == u, axis=1))[0])
    traj = rp.rollouts(x0)[c]
    d = np.min(np.linalg.norm(traj[:, None, :2] - wall[None], axis=2), axis=1) - rp.radius
    assert d.min() >= rp.config.rollout_clearance_min - 1e-9
    # without the wall it speeds up along the path at full throttle
    u_free, _ = rp.choose(np.array([0.0, 0.0, 0.0, 0.5]), None, path, s, 0)
    assert u_free[0] == JACKAL.u_hi[0] and abs(u_free[1]) < 0.3


def test_the_filters_decay_bound_holds_on_the_chosen_rollout():
    """With h = 2 − x (falling along the path) and γ = 0.2, the chosen rollout keeps h above
    0.9·h(now)·exp(−γt) while it holds its input; without h the robot goes faster."""
    rp = planner()
    path, s = straight_path()

    def h_of(states):
        return 2.0 - np.asarray(states)[..., 0]

    x0 = np.array([0.0, 0.0, 0.0, 0.6])
    u, info = rp.choose(x0, None, path, s, 0, h_of=h_of, gamma=0.2)
    assert info["admissible"] > 0
    c = int(np.flatnonzero(np.all(rp.inputs == u, axis=1))[0])
    hold = rp.rollouts(x0)[c, :rp.n_hold]
    t = rp.dt * np.arange(1, rp.n_hold + 1)
    assert np.all(h_of(hold) >= 0.9 * 2.0 * np.exp(-0.2 * t) - 1e-9)
    u_free, _ = rp.choose(x0, None, path, s, 0)
    assert u_free[0] > u[0]


def test_nothing_admissible_takes_the_least_violation():
    """Boxed in by points on every side closer than the clearance minimum: some input is still
    returned (finite, in the box), the one whose rollout keeps the largest worst clearance."""
    rp = planner()
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) * (rp.radius + 0.01)
    path, s = straight_path()
    u, info = rp.choose(np.array([0.0, 0.0, 0.0, 0.0]), cKDTree(ring), path, s, 0)
    assert info["admissible"] == 0 and np.all(np.isfinite(u))
    assert np.all(u >= JACKAL.u_lo) and np.all(u <= JACKAL.u_hi)
    # recomputed here: every candidate's worst clearance; the chosen one's is the largest
    traj = rp.rollouts(np.array([0.0, 0.0, 0.0, 0.0]))
    worst = (np.min(np.linalg.norm(traj[:, :, None, :2] - ring[None, None], axis=3), axis=(1, 2)) - rp.radius)
    c = int(np.flatnonzero(np.all(rp.inputs == u, axis=1))[0])
    assert worst[c] >= worst.max() - 1e-9


def test_config_and_argument_checks():
    with pytest.raises(ValueError, match="rollout_omegas"):
        PlannerConfig(rollout_omegas=1)
    with pytest.raises(ValueError, match="rollout_hold_s"):
        PlannerConfig(rollout_hold_s=0.0)
    with pytest.raises(TypeError, match="local_planner"):
        PlannerConfig(local_planner="yes")
    with pytest.raises(ValueError, match="rollout_path_window"):
        PlannerConfig(rollout_path_window=1)
    rp = planner()
    path, s = straight_path()
    with pytest.raises(ValueError, match="finite"):
        rp.choose(np.array([0.0, np.nan, 0.0, 0.5]), None, path, s, 0)
    with pytest.raises(ValueError, match="2 points"):
        rp.choose(np.array([0.0, 0.0, 0.0, 0.5]), None, path[:1], s[:1], 0)
    # the robot at the path's end: progress is read on the last segment, nothing raises
    u, _ = rp.choose(np.array([10.0, 0.0, 0.0, 0.5]), None, path, s, len(path) - 1)
    assert np.all(np.isfinite(u))
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    with pytest.raises(TypeError, match="safety_filter"):
        PlannerPolicy(env, safety_filter=3)


def test_behind_the_oracle_the_planner_reads_the_filters_h():
    """Through the doorway behind the Oracle (γ = 1) with the filter handed to the policy (as the
    episode loop does): the goal is reached without a collision, and the filter corrects fewer
    steps than behind the same planner that does not read h."""
    from gpcbf_gym.baselines import Oracle
    from gpcbf_gym.wrappers import active_filter

    from test_policies import doorway_world

    out = {}
    for reads in (True, False):
        env = Oracle(gym.make("gpcbf_gym/Nav-v0", world=doorway_world()), map_resolution=0.2, n_theta=16, gamma=1.0)
        policy = PlannerPolicy(env, local_planner=True, safety_filter=(lambda: active_filter(env)) if reads else None)
        obs, info = env.reset(seed=0)
        interventions, reached = 0, 0
        for _ in range(int(60.0 / env.unwrapped.dt)):
            obs, _, term, _, info = env.step(policy(obs, info))
            assert not info["collision"]
            interventions += bool(info["safety_filter"]["intervened"])
            if info["goals_reached"] == info["goals_total"]:
                reached = 1
                break
        out[reads] = (reached, interventions)
    assert out[True][0] == 1, out
    assert out[True][1] < out[False][1], out
