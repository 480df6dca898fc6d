"""NavEnv: API checkers for every registered id, determinism, the info contract, dynamics, collisions."""
import pickle

import gymnasium as gym
import numpy as np
import pymunk
import pytest

import gpcbf_gym
from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.worlds import JACKAL_RADIUS, Circle, World, get_world

INFO_KEYS = {"state", "scan", "clearance", "collision", "cost", "goal", "goal_index", "goals_reached", "goals_total", "sim_time"}
SCAN_KEYS = {"ranges", "angles", "points", "hit", "origin", "range_max", "noise_std"}


@pytest.mark.parametrize("env_id", gpcbf_gym.ENV_IDS)
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", gpcbf_gym.ENV_IDS)
def test_sb3_check_env(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3 warns about spaces it cannot train on: treat as failure
        sb3_checker.check_env(gym.make(env_id).unwrapped, warn=True)


def _rollout(env, seed, n=150):
    rng = np.random.default_rng(99)
    obs, info = env.reset(seed=seed)
    out = [(obs, info["scan"]["ranges"].copy(), info["state"])]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append((obs, info["scan"]["ranges"].copy(), info["state"], r, term))
        if term:
            break
    return out


@pytest.mark.parametrize("env_id", ["gpcbf_gym/SimpleNav-v0", "gpcbf_gym/Warehouse-v0"])
def test_same_seed_same_episode(env_id):
    a = _rollout(gym.make(env_id), seed=5)
    b = _rollout(gym.make(env_id), seed=5)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    c = _rollout(gym.make(env_id), seed=6)
    assert not np.array_equal(a[3][1], c[3][1])  # the seed drives the LiDAR noise


def test_info_contract_at_reset_and_step():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    _, info0 = env.reset(seed=0)
    _, _, _, _, info1 = env.step(env.action_space.sample())
    for info in (info0, info1):
        assert set(info) == INFO_KEYS and set(info["scan"]) == SCAN_KEYS
        assert info["state"].dtype == np.float64 and info["state"].shape == (4,)
        assert -np.pi <= info["state"][2] < np.pi
        assert isinstance(info["collision"], bool) and info["cost"] in (0.0, 1.0)
        assert info["goal"].shape == (2,) and info["goals_total"] == 5
        for k in ("ranges", "angles", "points", "origin"):
            assert info["scan"][k].dtype == np.float64 and np.all(np.isfinite(info["scan"][k]))
        assert info["scan"]["hit"].dtype == np.bool_
    assert info0["sim_time"] == 0.0 and info1["sim_time"] == pytest.approx(0.025)
    base = env.unwrapped
    assert base.dt == 0.025 and isinstance(base.dynamics, Jackal4D) and isinstance(base.world, World)


def test_observation_layout():
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90).unwrapped
    obs, info = env.reset(seed=0, options={"state": [2.0, 3.0, np.pi / 2, 0.5]})
    assert obs.shape == (97,) and obs.dtype == np.float32
    gx, gy = info["goal"]
    # goal (8.5, 1.5) seen from (2, 3) heading +y: ahead = dy, left = −dx
    np.testing.assert_allclose(obs[:7], [2.0, 3.0, 0.0, 1.0, 0.5, gy - 3.0, -(gx - 2.0)], atol=1e-5)
    np.testing.assert_allclose(obs[7:], info["scan"]["ranges"], rtol=1e-6)


def test_action_mapping():
    env = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    np.testing.assert_allclose(env.action_to_control([-1, -1]), [-0.5, -1.5])
    np.testing.assert_allclose(env.action_to_control([1, 1]), [0.5, 1.5])
    np.testing.assert_allclose(env.action_to_control([0, 0.5]), [0.0, 0.75])
    a = np.random.default_rng(0).uniform(-1, 1, (10, 2))
    np.testing.assert_allclose(env.control_to_action(env.action_to_control(a)), a, atol=1e-12)
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)


def test_step_integrates_exact_dynamics_and_clips_actions():
    env = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    env.reset(seed=0, options={"state": [5.0, 1.5, 0.3, 0.4]})
    x0 = env.state
    _, _, _, _, info = env.step(np.array([0.4, -0.6], np.float32))
    u = env.action_to_control(np.array([0.4, -0.6], np.float32))
    np.testing.assert_allclose(info["state"], Jackal4D().exact_step(x0, u, 0.025), atol=1e-12)
    # out-of-range actions act as the clipped action
    e1, e2 = (gym.make("gpcbf_gym/SimpleNav-v0").unwrapped for _ in range(2))
    e1.reset(seed=1)
    e2.reset(seed=1)
    s1 = e1.step(np.array([7.0, -3.0]))[4]["state"]
    s2 = e2.step(np.array([1.0, -1.0]))[4]["state"]
    np.testing.assert_array_equal(s1, s2)
    for bad in ([np.nan, 0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))


def test_speed_stays_in_box():
    env = gym.make("gpcbf_gym/Nav-v0", world=World("big", (0, 0, 200, 200), (5, 100, 0), ((190, 100),))).unwrapped
    env.reset(seed=0)
    vs = [env.step(np.array([1.0, 0.0]))[4]["state"][3] for _ in range(200)]
    assert max(vs) == 1.0 and vs[int(1.0 / 0.5 / 0.025) + 1] == 1.0  # saturates after 2 s
    vs = [env.step(np.array([-1.0, 1.0]))[4]["state"][3] for _ in range(200)]
    assert min(vs) == 0.0


def test_clearance_is_pymunk_distance_and_agrees_with_world_sdf():
    for name in ("simplenav", "simplenavhw", "warehouse"):
        world = get_world(name)
        env = gym.make("gpcbf_gym/Nav-v0", world=world).unwrapped
        rng = np.random.default_rng(0)
        xmin, ymin, xmax, ymax = world.bounds
        for p in rng.uniform([xmin, ymin], [xmax, ymax], (100, 2)):
            _, info = env.reset(seed=0, options={"state": [p[0], p[1], 0.0, 0.0]})
            sdf = float(world.signed_distance(p)) - JACKAL_RADIUS
            assert info["clearance"] == pytest.approx(sdf, abs=1e-9) or sdf < 0  # inside: sign only
            assert (info["clearance"] < 0) == (sdf < 0) == info["collision"]


def _drive_straight(env, steps=400):
    infos, terms = [], []
    for _ in range(steps):
        _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
        infos.append(info)
        terms.append(term)
        if term:
            break
    return infos, terms


def test_scripted_crash_into_cylinder_is_detected():
    world = World("crash", (0, 0, 20, 10), (2.0, 5.0, 0.0), ((18.0, 1.0),), (Circle((8.0, 5.0), 1.0),))
    env = gym.make("gpcbf_gym/Nav-v0", world=world).unwrapped
    env.reset(seed=0)
    infos, terms = _drive_straight(env)
    assert terms[-1] and infos[-1]["collision"] and infos[-1]["cost"] == 1.0
    assert not any(i["collision"] for i in infos[:-1])
    # the first contact: centre within one step of 8 − 1 − R
    x_hit = infos[-1]["state"][0]
    assert 7.0 - JACKAL_RADIUS <= x_hit < 7.0 - JACKAL_RADIUS + 0.025
    # pymunk's own shape overlap query agrees with the clearance test
    assert len(env.space.shape_query(env.robot_shape)) > 0
    assert all(i["cost"] == 0.0 for i in infos[:-1])


def test_crash_into_wall_and_keep_going():
    world = World("wall", (0, 0, 6, 6), (3.0, 3.0, 0.0), ((1.0, 1.0),))
    env = gym.make("gpcbf_gym/Nav-v0", world=world, terminate_on_collision=False).unwrapped
    env.reset(seed=0)
    infos, terms = _drive_straight(env, steps=300)
    assert not any(terms) and len(infos) == 300
    hits = [i["collision"] for i in infos]
    first = hits.index(True)
    assert all(hits[first:])  # stays in contact, pushing on the wall
    assert infos[first]["state"][0] >= 6.0 - JACKAL_RADIUS
    assert infos[-1]["state"][0] <= 6.0  # held inside the bounds
    assert sum(i["cost"] for i in infos) == len(infos) - first


def test_goal_sequence_rewards_and_termination():
    world = World("goals", (0, 0, 10, 4), (1.0, 2.0, 0.0), ((4.0, 2.0), (8.0, 2.0)))
    env = gym.make("gpcbf_gym/Nav-v0", world=world).unwrapped
    _, info = env.reset(seed=0)
    assert info["goal_index"] == 0 and info["goals_reached"] == 0
    total, bonus_steps = 0.0, 0
    for _ in range(1000):
        _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
        total += r
        bonus_steps += r > 5
        if term:
            break
    assert term and info["goals_reached"] == 2 and bonus_steps == 2
    # progress telescopes across the goal switch: total = x_final − x_start + 2 bonuses
    assert total == pytest.approx(info["state"][0] - 1.0 + 2 * 10.0, abs=1e-9)
    assert 8.0 - 0.3 <= info["state"][0] < 8.0 - 0.3 + 0.025
    np.testing.assert_array_equal(info["goal"], [8.0, 2.0])


def test_world_kwarg_accepts_name_and_path():
    from pathlib import Path

    path = Path(gpcbf_gym.__file__).parent / "worlds" / "data" / "simple_room.yaml"
    env = gym.make("gpcbf_gym/Nav-v0", world=str(path))
    assert env.unwrapped.world.name == "simple-room"
    assert gym.make("gpcbf_gym/Nav-v0", world="warehouse").unwrapped.world.name == "Warehouse"
    with pytest.raises(TypeError):
        gym.make("gpcbf_gym/Nav-v0", world=3)


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_render_modes(mode):
    import matplotlib

    matplotlib.use("Agg")
    env = gym.make("gpcbf_gym/SimpleNavHW-v0", render_mode=mode)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    frame = env.render()
    if mode == "rgb_array":
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # something was drawn
    else:
        assert frame is None
    env.close()


def test_pickle_round_trip():
    env = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    env.reset(seed=3)
    env.step(np.array([1.0, 0.2]))
    clone = pickle.loads(pickle.dumps(env))
    a = env.step(np.array([0.5, 0.5]))
    b = clone.step(np.array([0.5, 0.5]))
    np.testing.assert_array_equal(a[0], b[0])


def test_reset_options_are_checked():
    env = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    for state in ([-50.0, -50.0, 0.0, 0.0], [12.0, 5.0, 0.0, 0.0], [5.0, 10.5, 0.0, 0.0]):
        with pytest.raises(ValueError, match="outside the world bounds"):
            env.reset(seed=0, options={"state": state})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"State": [2.0, 3.0, 0.0, 0.0]})  # a typo is not ignored
    env.reset(seed=0, options={})  # an empty dict is the default start


@pytest.mark.parametrize("kwargs, exc", [
    ({"lidar_beams": 90.7}, TypeError), ({"lidar_beams": True}, TypeError),
    ({"terminate_on_collision": "no"}, TypeError), ({"progress_weight": float("nan")}, ValueError),
    ({"goal_bonus": float("inf")}, ValueError), ({"collision_penalty": float("nan")}, ValueError),
])
def test_constructor_rejects_bad_kwargs(kwargs, exc):
    with pytest.raises(exc):
        gym.make("gpcbf_gym/SimpleNav-v0", **kwargs)


def test_clearance_is_negative_beyond_the_wall_frame():
    """The walls are a 1 m frame; a centre beyond it is in collision, not 'far from everything'."""
    env = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    env.reset(seed=0)
    for p, expect in (((-50.0, -50.0), -50.0), ((12.0, 5.0), -2.0), ((10.5, 5.0), -0.5)):
        env._set_state(np.array([p[0], p[1], 0.0, 0.0]))
        assert env._clearance() == pytest.approx(expect - JACKAL_RADIUS, abs=1e-9)


def test_step_before_reset_raises_reset_needed():
    from gpcbf_gym.envs import NavEnv

    env = NavEnv()
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))  # and after reset it drives


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_cost_margin_must_be_finite_and_non_negative(bad):
    with pytest.raises(ValueError, match="cost_margin"):
        gym.make("gpcbf_gym/SimpleNav-v0", cost_margin=bad)
    with pytest.raises(TypeError, match="cost_margin"):
        gym.make("gpcbf_gym/SimpleNav-v0", cost_margin="0.5")


def test_graded_cost_inside_the_margin_and_collision_apart():
    """Driving straight at a wall: cost 0 beyond the margin, 1 − clearance/margin inside it,
    1 on the collision steps, which info["collision"] marks; the default pays collisions only."""
    world = World("wall", (0, 0, 6, 6), (3.0, 3.0, 0.0), ((1.0, 1.0),))
    margin = 0.5
    graded = gym.make("gpcbf_gym/Nav-v0", world=world, terminate_on_collision=False, cost_margin=margin).unwrapped
    plain = gym.make("gpcbf_gym/Nav-v0", world=world, terminate_on_collision=False).unwrapped
    assert plain.cost_margin == 0.0 and graded.cost_margin == margin
    _, info = graded.reset(seed=0)
    assert info["cost"] == 0.0  # the start is 2.67 m from the wall
    plain.reset(seed=0)
    g, _ = _drive_straight(graded, steps=300)
    p, _ = _drive_straight(plain, steps=300)
    for a, b in zip(g, p):
        assert a["clearance"] == b["clearance"] and a["collision"] == b["collision"]  # the same run
        c = a["clearance"]
        expected = 1.0 if a["collision"] else (1.0 - c / margin if c < margin else 0.0)
        assert a["cost"] == pytest.approx(expected, abs=1e-12)
        assert b["cost"] == (1.0 if b["collision"] else 0.0)
    costs = np.array([i["cost"] for i in g])
    inside = np.array([0.0 <= i["clearance"] < margin for i in g])
    assert inside.sum() >= 10 and np.all((costs[inside] > 0) & (costs[inside] <= 1.0))
    assert np.all(np.diff(costs[inside]) >= 0)  # closing in costs more per step
    assert any(i["collision"] for i in g) and sum(costs) > sum(i["cost"] for i in p)


def test_ros2_estimated_clearance_of_the_footprint():
    from gpcbf_gym.envs.ros2.backend import _footprint_clearance, _footprint_hits
    from gpcbf_gym.worlds.world import JACKAL_FOOTPRINT

    length, width = JACKAL_FOOTPRINT
    pts = np.array([[0.5 * length + 0.3, 0.0], [0.0, -0.5 * width - 0.2], [0.5 * length + 0.3, 0.5 * width + 0.4]])
    assert _footprint_clearance(pts, length, width) == pytest.approx(0.2)
    assert _footprint_clearance(pts[2:], length, width) == pytest.approx(0.5)
    inside = np.array([[0.1, 0.05]])
    assert _footprint_hits(inside, length, width) and _footprint_clearance(inside, length, width) < 0.0
    assert _footprint_clearance(np.zeros((0, 2)), length, width) == float("inf")


def test_make_vec_starts_async_sub_envs_by_spawn():
    """A sub-env forked after JAX started cannot run the filter: the package's make_vec spawns
    them instead (unless told otherwise), and the sub-envs step like gym.make_vec's."""
    sync = gpcbf_gym.make_vec("gpcbf_gym/SimpleNav-v0", num_envs=2, vectorization_mode="sync")
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    sync.close()
    envs = gpcbf_gym.make_vec("gpcbf_gym/SimpleNav-v0", num_envs=1, vectorization_mode="async", lidar_beams=30)
    try:
        assert isinstance(envs, gym.vector.AsyncVectorEnv) and envs.context == "spawn"
        obs, info = envs.reset(seed=0)
        obs, reward, term, trunc, info = envs.step(np.zeros((1, 2), dtype=np.float32))
        assert obs.shape == (1, 7 + 30) and np.isfinite(reward).all()
    finally:
        envs.close()


def test_trajectory_buffer_grows_and_copies():
    """The env's trajectory record keeps every position through its doublings, and hands out copies."""
    from gpcbf_gym.envs.trajectory import TrajectoryBuffer

    buf = TrajectoryBuffer(capacity=2)
    pts = np.random.default_rng(0).normal(size=(37, 2))
    for p in pts:
        buf.append((float(p[0]), float(p[1])))
    assert len(buf) == 37
    out = buf.array()
    np.testing.assert_array_equal(out, pts)
    out[0] = 99.0
    assert buf.array()[0, 0] == pts[0, 0]
    buf.clear()
    assert len(buf) == 0 and not buf and buf.array().shape == (0, 2)
