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
from gpcbf_gym.policies import AdversarialPolicy, RandomPolicy
from gpcbf_gym.mapping import GPSDFMapper
from gpcbf_gym.mapping.gp_sdf_config import PAPER_BOUND
from gpcbf_gym.wrappers import GPCBF, GPCBFSound

FAST = dict(map_resolution=0.2, n_theta=16)
EPISODE_S = 12.0


def make(**kw):
    cfg = dict(FAST)
    cfg.update(kw)
    return GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **cfg)


def make_gp(**kw):
    """GP-CBF on the GP-SDF bound alone: the GP-SDF mapper's pipelined and lazy paths, which the
    joined map of ``GPCBF`` does not take (it maps each scan at once)."""
    cfg = dict(FAST)
    cfg.update(kw)
    return GPCBFSound(gym.make("gpcbf_gym/SimpleNav-v0"), **cfg)


def rollout(env, policy, seed, seconds=EPISODE_S):
    obs, info = env.reset(seed=seed)
    records = []
    for _ in range(int(seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        sf = info["safety_filter"]
        records.append((info["clearance"], info["collision"], sf["fallback"], sf["residual"], sf["intervened"],
                        sf["status"].startswith("sampled"), sf["status"] == "sampled_floor", sf["h"], sf["h_next"]))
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
    "random": lambda env, seed: RandomPolicy(env, seed=seed),
    "adversarial": lambda env, seed: AdversarialPolicy(env),
}


@pytest.mark.parametrize("policy", sorted(POLICIES))
@pytest.mark.slow
def test_zero_collisions_over_seeds(envs_by_noise, policy):
    """12 seeds per policy across LiDAR noise σ ∈ {0.01, 0.05, 0.1}; the true clearance is
    checked at every step."""
    interventions = 0
    for seed in range(12):
        env = envs_by_noise[NOISE_LEVELS[seed % len(NOISE_LEVELS)]]
        rec, info = rollout(env, POLICIES[policy](env, seed), seed)
        clearance, collision, fallback, residual, intervened, sampled, rate_miss, h, h_next = rec.T
        assert clearance.min() > 0.0, f"{policy} seed {seed} σ={env.unwrapped.lidar.noise_std}: clearance {clearance.min():.3f}"
        assert not collision.any()
        # every input but a fallback meets the continuous-time row or, where the sampled-data
        # condition chose it, the discrete-time condition h(x⁺) + s ≥ (1 − γ·dt)(h + s); a
        # "sampled_floor" input misses that rate but still keeps h(x⁺) ≥ −s
        cfg = env.safety_filter.config
        s = cfg.sample_slack
        assert np.all(residual[(fallback == 0) & (sampled == 0)] >= -1e-6)
        decay = -s + (1 - cfg.gamma * cfg.sample_dt) * (h + s)
        kept = fallback == 0
        assert np.all((h_next >= decay - 1e-6)[kept & (rate_miss == 0)])
        assert np.all((h_next >= -s - 1e-6)[kept & (rate_miss == 1)])
        assert np.all((h >= -s)[rate_miss == 1])  # below the floor only the rate counts
        interventions += int(intervened.sum())
    if policy == "adversarial":
        assert interventions > 0  # the filter actually had to act


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_map_update_reaches_the_barrier_at_the_next_map_tick():
    """async_map (the default): the ℓ the barrier holds after map tick k is the map of the scan
    of tick k − 1, as built by an independent mapper fed the same scans one by one; with
    async_map=False it is the map of tick k's scan."""
    for lag in (True, False):
        env = make_gp(async_map=lag, lazy_map=False)  # every scan's map built (see the lazy test)
        sf = env.safety_filter
        obs, info = env.reset(seed=3)
        m = sf.mapper
        ref = GPSDFMapper(m.grid, m.config, robot_radius=m.robot_radius)
        ref.update(info["scan"], info["state"])
        margin = np.float32(sf.barrier.config.clearance_margin)  # the barrier holds ℓ_sdf − margin
        maps = [ref.sdf.astype(np.float32) - margin]
        pd = PDController(env)
        n_map = sf.map_updates
        for _ in range(60):
            obs, _, _, _, info = env.step(pd(obs, info))
            if sf.map_updates != n_map:
                n_map = sf.map_updates
                ref.update(info["scan"], info["state"])
                maps.append(ref.sdf.astype(np.float32) - margin)
                assert m.pending == lag
                np.testing.assert_array_equal(sf.barrier._l_sdf, maps[-2] if lag else maps[-1])
        assert len(maps) >= 10 and not np.array_equal(maps[-1], maps[-2])
        env.close()


def _lazy_episode(steps, seed=3, replay=False, **config):
    """A PD episode logging, per map call, whether the scan was fused only or mapped fully, and,
    per refine, the number of map calls so far and the ℓ it read. ``replay``: also the map an
    independent mapper builds after each fully mapped scan, replaying the same calls."""
    env = make_gp(**config)
    sf = env.safety_filter
    obs, info = env.reset(seed=seed)
    m = sf.mapper
    keep = lambda scan: {k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in scan.items()}
    calls = [("full", keep(info["scan"]), info["state"].copy())]  # the reset's scan is mapped at once
    for name, kind in (("fuse", "fuse"), ("begin_update", "full")):  # update() calls begin_update
        inner = getattr(m, name)
        setattr(m, name, lambda scan, x, inner=inner, kind=kind: (calls.append((kind, keep(scan), x.copy())),
                                                                 inner(scan, x))[1])
    reads = []
    barrier = sf.barrier
    name = "refine_async" if sf.schedule.async_refine else "refine"
    inner_refine = getattr(barrier, name)

    def on_refine(*a, **k):  # what the refine reads: ℓ, after this many map calls (less the reset's)
        reads.append((sf.map_updates - 1, barrier._l_sdf.copy()))
        return inner_refine(*a, **k)
    setattr(barrier, name, on_refine)
    pd = PDController(env)
    for _ in range(steps):
        obs, _, _, _, info = env.step(pd(obs, info))
    env.close()
    maps = {}
    if replay:
        ref = GPSDFMapper(m.grid, m.config, robot_radius=m.robot_radius)
        for k, (kind, scan, x) in enumerate(calls):
            if kind == "fuse":
                ref.fuse(scan, x)
            else:
                ref.update(scan, x)
                maps[k] = ref.sdf.astype(np.float32) - np.float32(env.safety_filter.barrier.config.clearance_margin)
    return [kind for kind, _, _ in calls[1:]], reads, maps, m


@pytest.mark.parametrize("rates", [dict(), dict(async_map=False), dict(map_hz=100.0), dict(map_hz=10.0, refine_hz=5.0),
                                   dict(map_hz=10.0, refine_hz=7.0, async_map=False), dict(map_hz=30.0, refine_hz=4.0)])
@pytest.mark.slow
def test_lazy_map_builds_only_the_maps_a_refine_reads(rates):
    """lazy_map (the default): every scan goes into the BHM, but only the scans whose ℓ a
    refine reads are mapped fully, and each refine reads the map of exactly the scan it would
    read with every map built: the scan of the map call before the last one with async_map,
    of the last one without. Rates include a map faster than the 40 Hz step and refine ticks
    on map ticks."""
    kinds, reads, maps, m = _lazy_episode(120, replay=not rates, **rates)
    use_async = rates.get("async_map", True)
    assert m.n_updates == 1 + len(kinds)  # every scan (and the reset's) went into the BHM
    assert kinds.count("full") <= len(reads) + 1 < len(kinds), (kinds.count("full"), len(reads), len(kinds))
    full = [0] + [k + 1 for k, kind in enumerate(kinds) if kind == "full"]  # scan 0: the reset's
    for calls_so_far, l_read in reads:
        eager = max(calls_so_far - 1, 0) if use_async else calls_so_far  # with every map built
        got = max(k for k in full if k <= eager)  # the newest fully mapped scan handed over by then
        assert got == eager, (calls_so_far, got, eager)
        if maps:  # and what it reads is that scan's map, as an independent replay builds it
            np.testing.assert_array_equal(l_read, maps[got])
    if not rates:  # the paper's SimpleNav rates, 10 Hz / 3 Hz: one map built per refine, 3 in 10
        assert len(kinds) == 30 and kinds.count("full") == len(reads) == 9


@pytest.mark.slow
def test_lazy_map_changes_nothing_where_every_map_is_read_or_calls_are_irregular():
    """refine_hz ≥ map_hz: every map is read, so lazy_map changes nothing, bit for bit. And a
    scheduler driven at irregular times (a bag replay's scan stamps) maps every scan."""
    runs = []
    for lazy in (True, False):
        env = make_gp(map_hz=2.0, lazy_map=lazy)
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

    env = make_gp()
    sf = env.safety_filter
    obs, info = env.reset(seed=0)
    fused = []
    fuse = sf.mapper.fuse
    sf.mapper.fuse = lambda *a: (fused.append(1), fuse(*a))[1]
    rng = np.random.default_rng(0)
    t = 0.0
    for k in range(30):  # 10 Hz scans with 4 ms of jitter on their stamps
        t = 0.1 * (k + 1) + rng.normal(0.0, 0.004)
        sf.observe(t, info["state"], info["scan"])
    assert sf.map_updates > 20 and not fused  # (a stamp just before its tick maps at the next)
    env.close()


def _scan_reads(lazy, drop=(), none_at=(), async_map=True):
    """Drive the filter's scheduler by hand at 10 Hz scan times (as a bag replay does), leaving
    out the scans ``drop`` (a late call) and passing no scan at ``none_at``; returns, for each
    refine, the index of the scan its ℓ was built from (0: the reset's)."""
    env = make_gp(lazy_map=lazy, async_map=async_map)
    sf, base = env.safety_filter, env.unwrapped
    m = sf.mapper
    obs, info = env.reset(seed=3)
    scans = [(info["state"], info["scan"])]
    for _ in range(40):
        for _ in range(4):
            _, _, _, _, info = base.step(np.array([0.3, 0.0], np.float32))
        scans.append((info["state"], info["scan"]))
    sf.reset(*scans[0], t=0.0)
    tag = dict(fused=0, built=[], done=0, held=0)
    fuse_one, begin, finish, hand_over = m._fuse, m._begin, m._finish, sf._hand_over

    def _fuse(*a):
        tag["fused"] += 1
        return fuse_one(*a)

    def _begin():
        tag["built"].append(tag["fused"])
        return begin()

    def _finish(*a):
        tag["done"] = tag["built"].pop(0)
        return finish(*a)

    def _hand(upd, first):
        if upd is not None:
            tag["held"] = tag["done"]
        return hand_over(upd, first)
    m._fuse, m._begin, m._finish, sf._hand_over = _fuse, _begin, _finish, _hand
    reads = []
    refine = sf.barrier.refine_async
    sf.barrier.refine_async = lambda *a, **k: (reads.append(tag["held"]), refine(*a, **k))[1]
    for k in range(1, 41):
        if k not in drop:
            sf.observe(0.1 * k, scans[k][0], None if k in none_at else scans[k][1])
    env.close()
    return reads


@pytest.mark.slow
def test_lazy_map_never_reads_an_older_map_when_the_calls_break_its_prediction():
    """lazy_map judges a scan unread by predicting the next calls. When they break that (a call
    comes late, as when a bag lost a scan; a map tick comes without a scan), the fused scans are
    built at once: the refines read the scan they read with every map built (late call), or a
    newer one (no scan: eager keeps the older map pending), never an older one."""
    for async_map in (True, False):
        for drop in ((6,), (13, 27)):
            lazy, eager = _scan_reads(True, drop=drop, async_map=async_map), _scan_reads(False, drop=drop, async_map=async_map)
            assert len(lazy) == len(eager) > 8 and lazy == eager, (async_map, drop, lazy, eager)
        lazy, eager = _scan_reads(True, none_at=(6, 24), async_map=async_map), _scan_reads(False, none_at=(6, 24), async_map=async_map)
        assert len(lazy) == len(eager) > 8 and all(a >= b for a, b in zip(lazy, eager)), (async_map, lazy, eager)


@pytest.mark.slow
def test_reading_the_map_does_not_change_the_episode():
    """Reading the mapper mid-episode (sdf, query, surface points), as a dashboard would, leaves
    the episode as it is: a read completes a pending update quietly and its report reaches the
    barrier at the filter's next flush; it does not build the scans only fused."""
    runs = []
    for read in (False, True):
        for lazy in (True, False):
            env = make_gp(lazy_map=lazy)
            sf = env.safety_filter
            obs, info = env.reset(seed=2)
            pd = PDController(env)
            handed = [0]
            set_constraint = sf.barrier.set_constraint
            sf.barrier.set_constraint = lambda *a: (handed.__setitem__(0, handed[0] + 1), set_constraint(*a))[1]
            traj = []
            for _ in range(100):
                obs, _, _, _, info = env.step(pd(obs, info))
                traj.append(info["state"])
                if read:
                    m = sf.mapper
                    stale = m.stale
                    _ = m.sdf, len(m.surface_points), m.query(info["state"][None, :2])
                    assert m.stale == stale and not m.pending
            runs.append((read, lazy, np.array(traj), handed[0]))
            env.close()
    by = {(read, lazy): (traj, n) for read, lazy, traj, n in runs}
    for lazy in (True, False):
        np.testing.assert_array_equal(by[True, lazy][0], by[False, lazy][0])
        assert by[True, lazy][1] == by[False, lazy][1] > 5


def test_info_schema_and_reset(env):
    obs, info = env.reset(seed=0)
    sf = info["safety_filter"]
    assert {"h", "safe_fraction", "intervened", "fallback"} <= set(sf)
    assert 0.0 < sf["safe_fraction"] < 1.0
    obs, _, _, _, info = env.step(np.zeros(2, np.float32))
    sf = info["safety_filter"]
    for key in ("u_nom", "u_safe", "h", "intervened", "fallback", "safe_fraction", "status"):
        assert key in sf
    # wall-clock numbers differ between same-seed runs: on the wrapper, not in info
    assert not {"qp_time_s", "filter_time_s", "map_time_s", "refine_time_s", "init_time_s"} & set(sf)
    assert {"qp_time_s", "filter_time_s", "map_time_s", "refine_time_s", "init_time_s"} == set(env.last_timing)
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


@pytest.mark.parametrize("shape", [(1, 2), (2, 1), (3,), (), (1, 1, 2)])
def test_action_shapes_other_than_2_are_rejected_as_by_the_env(env, shape):
    bare = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    bare.reset(seed=0)
    with pytest.raises(ValueError) as by_env:
        bare.step(np.zeros(shape, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError) as by_filter:
        env.step(np.zeros(shape, np.float32))
    assert str(by_filter.value) == str(by_env.value) == f"action must have shape (2,), got {shape}"


# --- render: the env's frame with the filter drawn over it -----------------------------------------
# coarse enough to start fast, fine enough that the GP-SDF certifies a visible share of the map: at
# 0.25 m that takes the paper's bound (the sound one certifies next to nothing in the first 2 s there)
CHEAP = dict(map_resolution=0.25, n_theta=8, n_v=5, max_iterations=200, **PAPER_BOUND)
SAFE_GREEN = np.array([197, 234, 197])  # draw_safe_set's fill (#7fd17f at alpha 0.45) over white


def _green_pixels(frame: np.ndarray) -> int:
    return int(np.sum(np.all(np.abs(frame.astype(int) - SAFE_GREEN) <= 6, axis=-1)))


@pytest.fixture(scope="module")
def drawn():
    """A filtered rgb_array env 2 s into a PD episode, and its bare twin at the same state."""
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", render_mode="rgb_array"), **CHEAP)
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    for _ in range(80):
        obs, _, _, _, info = env.step(pd(obs, info))
    yield env, info
    env.close()


def test_render_draws_safe_set_h_and_correction(drawn):
    from gpcbf_gym.wrappers.rendering import safe_set_at_speed

    env, info = drawn
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    plain = env.env.render()  # the env's own frame of the same moment: no safe set
    assert frame.shape == plain.shape
    assert _green_pixels(plain) < 1e-3 * plain.shape[0] * plain.shape[1]  # goal disks' antialiased edges only
    mask, extent, v_drawn = safe_set_at_speed(env.safety_filter.barrier, info["state"][3])
    assert mask.any() and not mask.all() and v_drawn >= 0.1
    # the safe set covers a share of the frame of the order of its share of the map
    assert _green_pixels(frame) > 0.03 * frame.shape[0] * frame.shape[1]
    ax = env._overlay.renderer.ax
    assert f"h = {info['safety_filter']['h']:+.2f}" in ax.get_title()
    assert sorted(t.get_text() for t in ax.get_legend().get_texts()) == ["u_nom", "u_safe"]


def test_safe_set_is_drawn_at_the_robots_speed(drawn):
    from gpcbf_gym.wrappers.rendering import safe_set_at_speed

    env, _ = drawn
    barrier = env.safety_filter.barrier
    vs = np.asarray(barrier.grid.coordinate_vectors[3])
    h = np.asarray(barrier.values)
    for v in (0.0, 0.3, 0.6, 1.0):
        mask, _, v_drawn = safe_set_at_speed(barrier, v)
        iv = int(np.argmin(np.abs(vs - v_drawn)))
        assert vs[iv] == v_drawn and v_drawn >= barrier.config.v_min
        np.testing.assert_array_equal(mask, h[:, :, :, iv].max(axis=2) >= 0.0)
    # below v_min nothing is certified (h <= v - v_min < 0): the slowest certified node is drawn
    assert safe_set_at_speed(barrier, 0.0)[2] == vs[vs >= barrier.config.v_min][0]


def test_render_is_the_run_video_picture(drawn, tmp_path):
    from gpcbf_gym.bench.plots import VideoRecorder

    env, info = drawn
    rec = VideoRecorder(tmp_path / "v.gif", every=1)
    rec(env, info, 0)
    np.testing.assert_array_equal(rec.frames[0], env.render())


def test_render_modes_and_before_reset():
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", render_mode="rgb_array"), **CHEAP)
    with pytest.raises(gym.error.ResetNeeded):  # as the env: nothing to draw before reset
        env.render()
    env.close()
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **CHEAP)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None  # no render_mode: the env's warning, nothing drawn
    env.close()
    human = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", render_mode="human"), **CHEAP)
    human.reset(seed=0)
    human.step(np.zeros(2, np.float32))
    assert human.render() is None and human._overlay is not None and human._overlay.renderer.human
    human.close()


def test_record_video_records_the_filtered_picture(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    from gpcbf_gym.bench.plots import VideoRecorder

    env = RecordVideo(GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", render_mode="rgb_array"), **CHEAP), str(tmp_path / "videos"),
                      episode_trigger=lambda episode: True, disable_logger=True)
    _, info = env.reset(seed=0)
    first = np.array(env.recorded_frames[0])
    same = VideoRecorder(tmp_path / "v.gif", every=1)
    same(env, info, 0)
    np.testing.assert_array_equal(first, same.frames[0])
    assert _green_pixels(first) > 0
    for _ in range(10):
        env.step(np.zeros(2, np.float32))
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
