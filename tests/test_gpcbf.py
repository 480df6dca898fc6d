"""The GP-CBF wrapper end to end: safety by rollouts (true clearance every step), the CBF
condition at every feasible step, determinism, vector envs, spec round trip, bad actions.

Episodes use a coarser grid than the paper preset (0.2 m, 16 headings) to keep the suite
short; the pipeline (GP-SDF mapper → refine → OSQP) is the real one.
"""
from __future__ import annotations

import numpy as np
import pytest
import gymnasium as gym

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import PDController
from gpcbf_gym.mapping import GPSDFMapper
from gpcbf_gym.wrappers import GPCBF

FAST = dict(map_resolution=0.2, n_theta=16)
EPISODE_S = 12.0


def make(**kw):
    cfg = dict(FAST)
    cfg.update(kw)
    return GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **cfg)


def adversarial(obs, info):
    """Full throttle at the nearest observed obstacle point."""
    s, st = info["scan"], info["state"]
    pts = s["points"][s["hit"]]
    q = pts[np.argmin(np.linalg.norm(pts - st[:2], axis=1))]
    bearing = np.arctan2(q[1] - st[1], q[0] - st[0]) - st[2]
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    return np.array([1.0, np.clip(3.0 * bearing, -1.0, 1.0)], dtype=np.float32)


def rollout(env, policy, seed, seconds=EPISODE_S):
    obs, info = env.reset(seed=seed)
    records = []
    for _ in range(int(seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        sf = info["safety_filter"]
        records.append((info["clearance"], info["collision"], sf["fallback"], sf["residual"], sf["intervened"]))
        assert np.all(np.isfinite(sf["action_safe"])) and np.all(np.abs(sf["action_safe"]) <= 1.0)
        if term or trunc:
            break
    return np.array(records, dtype=float), info


@pytest.fixture(scope="module")
def env():
    e = make()
    yield e
    e.close()


NOISE_LEVELS = (0.01, 0.05, 0.1)


@pytest.fixture(scope="module")
def envs_by_noise():
    """One filtered env per LiDAR noise level σ (compiled kernels are shared across them)."""
    es = {sigma: GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", lidar_noise_std=sigma), **FAST) for sigma in NOISE_LEVELS}
    yield es
    for e in es.values():
        e.close()


POLICIES = {
    "pd": lambda env, seed: PDController(env),
    "random": lambda env, seed: (lambda rng: (lambda o, i: rng.uniform(-1, 1, 2).astype(np.float32)))(np.random.default_rng(seed)),
    "adversarial": lambda env, seed: adversarial,
}


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_zero_collisions_over_seeds(envs_by_noise, policy):
    """12 seeds per policy across LiDAR noise σ ∈ {0.01, 0.05, 0.1}; the true clearance is
    checked at every step."""
    interventions = 0
    for seed in range(12):
        env = envs_by_noise[NOISE_LEVELS[seed % len(NOISE_LEVELS)]]
        rec, info = rollout(env, POLICIES[policy](env, seed), seed)
        clearance, collision, fallback, residual, intervened = rec.T
        assert clearance.min() > 0.0, f"{policy} seed {seed} σ={env.unwrapped.lidar.noise_std}: clearance {clearance.min():.3f}"
        assert not collision.any()
        # the CBF condition holds at every step where the QP was feasible
        feasible = fallback == 0
        assert np.all(residual[feasible] >= -1e-6)
        interventions += int(intervened.sum())
    if policy == "adversarial":
        assert interventions > 0  # the filter actually had to act


def test_pd_reaches_all_goals():
    env = make()
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    min_clear = np.inf
    for _ in range(int(240.0 / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(pd(obs, info))
        min_clear = min(min_clear, info["clearance"])
        if term or trunc or info["goals_reached"] == info["goals_total"]:
            break
    assert info["goals_reached"] == info["goals_total"] == 5
    assert min_clear > 0.0
    env.close()


def test_same_seed_same_trajectory(env):
    pd = PDController(env)
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=7)
        states = []
        for _ in range(120):
            obs, _, _, _, info = env.step(pd(obs, info))
            states.append(info["state"])
        runs.append(np.array(states))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_refine_update_is_used_from_the_next_refine_tick():
    """async_refine (the default): the filter runs on the last *finished* update, as on the
    robot, so what it uses after refine tick k is the update made at tick k − 1; with
    async_refine=False it is the update of tick k."""
    for lag in (True, False):
        env = make(async_refine=lag)
        sf = env.safety_filter
        obs, info = env.reset(seed=3)
        pd = PDController(env)
        n_refine, used, made = sf.refine_updates, [], []
        for _ in range(80):
            obs, _, _, _, info = env.step(pd(obs, info))
            if sf.refine_updates != n_refine:
                n_refine = sf.refine_updates
                assert sf.barrier.pending == lag
                used.append(sf.barrier.values.copy())  # what lookups answer from
                made.append(np.array(sf.barrier._h, copy=True))  # the newest update (device)
        assert len(used) >= 3
        for k in range(1, len(used)):
            if lag:
                np.testing.assert_array_equal(used[k], made[k - 1])
                assert not np.array_equal(used[k], made[k])
            else:
                np.testing.assert_array_equal(used[k], made[k])
        env.close()


def test_map_update_reaches_the_barrier_at_the_next_map_tick():
    """async_map (the default): the ℓ the barrier holds after map tick k is the map of the scan
    of tick k − 1, as built by an independent mapper fed the same scans one by one; with
    async_map=False it is the map of tick k's scan."""
    for lag in (True, False):
        env = make(async_map=lag, lazy_map=False)  # every scan's map built (see the lazy test)
        sf = env.safety_filter
        obs, info = env.reset(seed=3)
        m = sf.mapper
        ref = GPSDFMapper(m.grid, m.config, robot_radius=m.robot_radius)
        ref.update(info["scan"], info["state"])
        maps = [ref.sdf.astype(np.float32)]
        pd = PDController(env)
        n_map = sf.map_updates
        for _ in range(60):
            obs, _, _, _, info = env.step(pd(obs, info))
            if sf.map_updates != n_map:
                n_map = sf.map_updates
                ref.update(info["scan"], info["state"])
                maps.append(ref.sdf.astype(np.float32))
                assert m.pending == lag
                np.testing.assert_array_equal(sf.barrier._l_sdf, maps[-2] if lag else maps[-1])
        assert len(maps) >= 10 and not np.array_equal(maps[-1], maps[-2])
        env.close()


def test_lazy_map_builds_only_the_maps_a_refine_reads():
    """lazy_map (the default): at the paper's SimpleNav rates (10 Hz map, 3 Hz refine) every
    scan goes into the BHM but only the scans whose ℓ a refine reads are mapped fully, and each
    refine reads the map of the scan it would read with every map built (the scan of the map
    tick before the last one: async_map), or one tick older where a map tick and the refine
    fall in the same env step. With refine_hz ≥ map_hz (every map read) it changes nothing."""
    env = make()
    sf = env.safety_filter
    assert sf.schedule.lazy_map and sf.schedule.async_map
    obs, info = env.reset(seed=3)
    m = sf.mapper
    keep = lambda scan: {k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in scan.items()}
    calls = [("full", keep(info["scan"]), info["state"].copy())]  # the reset's scan is mapped at once
    fuse, begin = m.fuse, m.begin_update
    m.fuse = lambda scan, x: (calls.append(("fuse", keep(scan), x.copy())), fuse(scan, x))[1]
    m.begin_update = lambda scan, x: (calls.append(("full", keep(scan), x.copy())), begin(scan, x))[1]
    reads, map_ticks, steps = [], [], 0
    refine_async = sf.barrier.refine_async

    def on_refine(*a, **k):  # what the refine reads: ℓ, at this step, after this many map ticks
        reads.append((steps, sf.map_updates - 1, sf.barrier._l_sdf.copy()))  # (less the reset's)
        return refine_async(*a, **k)
    sf.barrier.refine_async = on_refine
    pd = PDController(env)
    n_map = sf.map_updates
    for steps in range(1, 161):  # 4 s: 40 map ticks, 12 refines
        obs, _, _, _, info = env.step(pd(obs, info))
        if sf.map_updates != n_map:
            n_map = sf.map_updates
            map_ticks.append(steps)
    env.close()
    kinds = [kind for kind, _, _ in calls[1:]]
    assert len(kinds) == len(map_ticks) == 40 and len(reads) == 12
    assert 12 <= kinds.count("full") <= 16, kinds  # about one full map per refine, not 40
    assert m.n_updates == 41  # but every scan went into the BHM
    # an independent mapper replays the calls: its map after each fully mapped scan
    ref = GPSDFMapper(m.grid, m.config, robot_radius=m.robot_radius)
    maps = {}
    for k, (kind, scan, x) in enumerate(calls):
        if kind == "fuse":
            ref.fuse(scan, x)
        else:
            ref.update(scan, x)
            maps[k] = ref.sdf.astype(np.float32)
    for step, ticks, l_read in reads:
        eager = max(ticks - 1, 0)  # with every map built: the scan of the map tick before the last
        got = max(k for k in maps if k <= eager)  # the newest fully mapped scan handed over by then
        same_step = step in map_ticks  # this step's map tick came first
        assert got == eager or (same_step and got == eager - 1), (step, got, eager)
        np.testing.assert_array_equal(l_read, maps[got])

    # refine_hz ≥ map_hz: every map is read, so lazy_map changes nothing, bit for bit
    runs = []
    for lazy in (True, False):
        env = make(map_hz=2.0, lazy_map=lazy)
        obs, info = env.reset(seed=1)
        pd = PDController(env)
        traj = []
        for _ in range(120):
            obs, _, _, _, info = env.step(pd(obs, info))
            traj.append(info["state"])
        runs.append((np.array(traj), env.safety_filter.barrier.values.copy()))
        env.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_info_schema_and_reset(env):
    obs, info = env.reset(seed=0)
    sf = info["safety_filter"]
    assert {"h", "safe_fraction", "intervened", "fallback"} <= set(sf)
    assert 0.0 < sf["safe_fraction"] < 1.0
    obs, _, _, _, info = env.step(np.zeros(2, np.float32))
    sf = info["safety_filter"]
    for key in ("u_nom", "u_safe", "h", "intervened", "fallback", "safe_fraction", "qp_time_s", "map_time_s", "refine_time_s", "status"):
        assert key in sf
    # the start state has v = 0 < v_min: h < 0, so the filter must push the speed up
    assert sf["u_safe"][0] > 0.0


def test_bad_actions(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    _, _, _, _, info = env.step(np.array([5.0, -7.0], np.float32))
    sf = info["safety_filter"]
    assert sf["clipped"] and np.all(np.abs(sf["action_safe"]) <= 1.0)


def test_nan_fallback_flag():
    env = make(nan_action="fallback")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([np.inf, 0.0], np.float32))
    sf = info["safety_filter"]
    assert sf["fallback"] and sf["status"] == "nonfinite_action" and np.all(np.isfinite(sf["u_safe"]))
    env.close()


def test_unknown_config_and_wrong_env():
    with pytest.raises(TypeError, match="unknown config"):
        GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), bogus=1)
    with pytest.raises(TypeError, match="Box action space"):
        GPCBF(gym.make("CartPole-v1"))


def test_an_action_wrapper_below_the_filter_is_refused():
    """The filter certifies base-env actions: a rescaling wrapper under it would make the robot
    execute something else. Above it is fine."""
    from gymnasium.wrappers import RescaleAction, TransformAction

    with pytest.raises(TypeError, match="RescaleAction below it changes"):
        GPCBF(RescaleAction(gym.make("gpcbf_gym/SimpleNav-v0"), 0.0, 1.0), **FAST)
    flip = TransformAction(gym.make("gpcbf_gym/SimpleNav-v0"), lambda a: -a, action_space=None)  # same Box
    with pytest.raises(TypeError, match="TransformAction below it changes"):
        GPCBF(flip, **FAST)
    outer = RescaleAction(make(), 0.0, 1.0)
    assert outer.action_space.low.tolist() == [0.0, 0.0]
    outer.close()


def test_forked_child_gets_a_clear_error_not_a_hang():
    """After JAX started, a fork-started child (gym.make_vec's async default) would hang in its
    first JAX call; it raises at construction instead."""
    import multiprocessing as mp

    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # JAX's runtime is up in this process

    q = mp.get_context("fork").Queue()
    p = mp.get_context("fork").Process(target=_build_in_child, args=(q,))
    p.start()
    p.join(60)
    assert p.exitcode == 0, p.exitcode
    msg = q.get(timeout=5)
    assert msg.startswith("RuntimeError") and "spawn" in msg, msg


def _build_in_child(q):
    try:
        GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **FAST)
        q.put("built")
    except Exception as exc:  # noqa: BLE001
        q.put(f"{type(exc).__name__}: {exc}")


def test_close_closes_the_inner_env_even_if_the_loops_do_not_stop(monkeypatch):
    env = make()
    closed = []
    monkeypatch.setattr(env.env, "close", lambda: closed.append(True))
    class Stuck:
        def stop(self):
            raise RuntimeError("stuck")

    env._scheduler = Stuck()
    with pytest.raises(RuntimeError, match="stuck"):
        env.close()
    assert closed == [True]


def test_info_counts_the_updates_of_its_own_step(env):
    """info["safety_filter"]'s counters include the map/refine ticks of the step it reports."""
    obs, info = env.reset(seed=0)
    sf = env.safety_filter
    for _ in range(30):
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))
        rec = info["safety_filter"]
        assert (rec["map_updates"], rec["refine_updates"]) == (sf.map_updates, sf.refine_updates)
        assert rec["safe_fraction"] == sf.safe_fraction
    assert sf.map_updates >= 3 and sf.refine_updates >= 2


def test_spec_round_trip():
    env = make(gamma=0.3)
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, GPCBF)
    assert rebuilt.safety_filter.config.gamma == 0.3
    assert rebuilt.safety_filter.barrier.grid.shape == env.safety_filter.barrier.grid.shape
    env.close()
    rebuilt.close()


def test_make_vec_one_filter_per_sub_env():
    venv = gym.make_vec(
        "gpcbf_gym/SimpleNav-v0", num_envs=2, vectorization_mode="sync", wrappers=[lambda e: GPCBF(e, **FAST)]
    )
    obs, info = venv.reset(seed=[0, 1])
    filters = [e.safety_filter for e in venv.envs]
    assert filters[0] is not filters[1]
    for _ in range(5):
        obs, r, term, trunc, info = venv.step(np.zeros((2, 2), np.float32))
    assert "safety_filter" in info and len(info["safety_filter"]["h"]) == 2
    venv.close()
