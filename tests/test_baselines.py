"""The paper's baselines as wrappers: each completes a SimpleNav episode with the GP-CBF info
schema; the Oracle reaches every goal without a collision over 5 seeds; the GP-SDF baseline
does what L_g h = 0 implies (u_nom or the mid-box fallback, nothing else); the raw-SDF barrier's
gradient against finite differences; D* Lite is the planning navigator on the GP-SDF map, with no
filter, and tracks a collision-free path on its blocked grid.

Grids are coarser than the paper preset (0.2 m, 16 headings) to keep the suite short.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.barriers import SDFBarrier
from gpcbf_gym.baselines import GPSDF, ISDF, SDFCBF, DStarLite, Oracle, PDController
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFMapper
from gpcbf_gym.policies import PlannerPolicy

FAST = dict(map_resolution=0.2, n_theta=16)
CONFIGS = {
    "oracle": (Oracle, dict(FAST)),
    "gpsdf": (GPSDF, dict(FAST)),
    "sdfcbf": (SDFCBF, dict(FAST)),
    "isdf": (ISDF, dict(FAST, map_hz=2.0)),  # each iSDF update trains the network: 2 Hz keeps this short
    "dstar": (DStarLite, dict(map_resolution=0.2)),
}
SCHEMA = ("u_nom", "u_safe", "h", "intervened", "fallback", "safe_fraction", "status", "action_safe", "map_updates")


def make(name, **kw):
    cls, cfg = CONFIGS[name]
    cfg = dict(cfg)
    cfg.update(kw)
    return cls(gym.make("gpcbf_gym/SimpleNav-v0"), **cfg)


def rollout(env, seconds, seed=0, policy=None):
    policy = policy or PDController(env)
    obs, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(int(seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        infos.append(info)
        if term or trunc or info["goals_reached"] == info["goals_total"]:
            break
    return infos


FILTERS = sorted(n for n in CONFIGS if n != "dstar")  # D* Lite has no filter


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "isdf" else n for n in FILTERS])
def test_short_episode_fills_info_schema(name):
    env = make(name)
    infos = rollout(env, 4.0)
    first = infos[0]["safety_filter"]
    assert {"h", "safe_fraction", "intervened", "fallback"} <= set(first)
    assert 0.0 < first["safe_fraction"] < 1.0
    for info in infos[1:]:
        sf = info["safety_filter"]
        assert all(k in sf for k in SCHEMA), set(SCHEMA) - set(sf)
        assert np.all(np.isfinite(sf["action_safe"])) and np.all(np.abs(sf["action_safe"]) <= 1.0)
        assert np.isfinite(sf["h"]) and 0.0 <= sf["safe_fraction"] <= 1.0
    assert len(infos) == 161 and not any(i["collision"] for i in infos)
    assert infos[-1]["safety_filter"]["map_updates"] >= 2
    # the wall-clock numbers are on the wrapper (info holds only what the seed decides)
    assert set(env.last_timing) == {"qp_time_s", "filter_time_s", "map_time_s", "refine_time_s", "init_time_s"}
    assert env.last_timing["map_time_s"] > 0.0 and not set(env.last_timing) & set(infos[-1]["safety_filter"])
    env.close()


@pytest.mark.slow
def test_oracle_reaches_all_goals_without_collision_over_seeds():
    # The Oracle's map is static and the reset converges h on it (Algorithm 1, line 2), so later
    # windowed refines do not change h; refine_hz=0.2 only skips that redundant work.
    env = make("oracle", refine_hz=0.2)
    for seed in range(5):
        infos = rollout(env, 120.0, seed=seed)
        assert infos[-1]["goals_reached"] == infos[-1]["goals_total"] == 5, seed
        assert min(i["clearance"] for i in infos) > 0.0
        assert not any(i["collision"] for i in infos)
    env.close()


def test_gpsdf_filter_with_zero_lg_h_passes_or_falls_back_to_mid_box():
    """Where the SDF branch of h is active, L_g h = 0: the filter returns u_nom (row holds) or the
    mid-box fallback [0, 0] (infeasible) — never a braking or steering correction."""
    env = make("gpsdf")
    barrier = env.safety_filter.barrier
    dyn = env.unwrapped.dynamics

    def toward_obstacle(obs, info):  # full throttle at the nearest observed obstacle
        s, st = info["scan"], info["state"]
        pts = s["points"][s["hit"]]
        q = pts[np.argmin(np.linalg.norm(pts - st[:2], axis=1))]
        b = (np.arctan2(q[1] - st[1], q[0] - st[0]) - st[2] + np.pi) % (2 * np.pi) - np.pi
        return np.array([1.0, np.clip(3.0 * b, -1.0, 1.0)], dtype=np.float32)

    obs, info = env.reset(seed=0)
    sdf_branch_steps = fallbacks = 0
    for _ in range(int(6.0 / env.unwrapped.dt)):
        state = info["state"]
        h, grad = barrier.value_and_grad(state)
        obs, _, term, trunc, info = env.step(toward_obstacle(obs, info))
        sf = info["safety_filter"]
        if grad[3] == 0.0:  # the SDF branch
            sdf_branch_steps += 1
            np.testing.assert_allclose(grad @ dyn.g(state), 0.0, atol=1e-12)
            if sf["fallback"]:
                fallbacks += 1
                assert sf["status"] == "infeasible"
                np.testing.assert_allclose(sf["u_safe"], 0.5 * (dyn.u_lo + dyn.u_hi))
            else:
                np.testing.assert_allclose(sf["u_safe"], np.clip(sf["u_nom"], dyn.u_lo, dyn.u_hi))
        if term or trunc:
            break
    assert sdf_branch_steps > 0 and fallbacks > 0  # the numbers show it
    env.close()


def test_sdf_barrier_value_and_gradient():
    grid = Grid2D((0.0, 0.0), (4.0, 3.0), (21, 16))
    P = grid.points()
    l_sdf = np.sin(P[..., 0]) + 0.3 * P[..., 1] ** 2 - 1.0
    b = SDFBarrier(grid, v_min=0.1)
    b.set_constraint(l_sdf)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.array([rng.uniform(0.3, 3.7), rng.uniform(0.3, 2.7), rng.uniform(-3, 3), rng.uniform(0, 1)])
        h, g = b.value_and_grad(x)
        l_s, _ = b.sdf_value_and_grad(x[:2])
        assert h == pytest.approx(min(l_s, x[3] - 0.1))
        eps = 1e-6
        fd = [(b.value_and_grad(x + eps * e)[0] - b.value_and_grad(x - eps * e)[0]) / (2 * eps) for e in np.eye(4)]
        if abs(l_s - (x[3] - 0.1)) > 1e-3:  # away from the kink of the min
            np.testing.assert_allclose(g, fd, atol=1e-5)
    # nodes are reproduced exactly; safe share = ℓ_sdf ≥ 0 share × share of speed nodes ≥ v_min
    assert b.sdf_value_and_grad(P[4, 7])[0] == pytest.approx(l_sdf[4, 7])
    assert b.safe_fraction() == pytest.approx(np.mean(l_sdf >= 0) * 10 / 11)
    with pytest.raises(ValueError):
        b.set_constraint(np.zeros((3, 3)))


def test_dstar_is_the_navigator_on_the_gp_sdf_map_with_no_filter():
    env = make("dstar")
    infos = rollout(env, 10.0)
    nav = env.navigator
    assert isinstance(nav, PlannerPolicy) and nav.mapper is env.mapper and isinstance(env.mapper, GPSDFMapper)
    assert not any("safety_filter" in i for i in infos)
    # blocked where the GP-SDF's ℓ at the planning grid's nodes is below the margin
    blocked = env.mapper.query(nav.grid.points()) < nav.config.block_margin
    np.testing.assert_array_equal(nav.blocked, blocked)
    cells = nav.grid.index_of(np.asarray(nav.path_xy[1:-1]))
    assert len(cells) and not blocked[cells[:, 0], cells[:, 1]].any()
    last = infos[-1]["navigator"]
    assert last["replans"] > 10 and last["status"] == "tracking" and last["map_updates"] == 100  # 10 Hz for 10 s
    # the env ran the navigator's action, not the nominal one
    assert not np.array_equal(last["action"], last["action_nom"])
    p0, p1 = infos[0]["state"][:2], infos[-1]["state"][:2]
    g = infos[0]["goal"]
    assert np.linalg.norm(p1 - g) < np.linalg.norm(p0 - g) - 0.5
    env.close()


def test_same_seed_same_trajectory_and_bad_config():
    env = make("sdfcbf")
    runs = [np.array([i["state"] for i in rollout(env, 2.0, seed=3)]) for _ in range(2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    env.close()
    for cls in (Oracle, GPSDF, SDFCBF, ISDF, DStarLite):
        with pytest.raises(TypeError):
            cls(gym.make("gpcbf_gym/SimpleNav-v0"), not_a_key=1)
