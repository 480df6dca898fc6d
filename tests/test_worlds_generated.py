"""Generated worlds and RandomNav-v0: determinism, feasibility checked independently of the
generator, bad settings, world files, the env checkers and world changes at reset."""
import json
import time

import gymnasium as gym
import numpy as np
import pytest
import yaml
from scipy import ndimage

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.worlds import (
    JACKAL_RADIUS,
    WORLD_KINDS,
    Box,
    World,
    WorldGenConfig,
    WorldGenerationError,
    check_world,
    generate_world,
    load_world,
    shortest_path_lengths,
    simple_nav,
    world_config,
    world_to_dict,
)

KINDS = ("forest", "rooms", "maze", "warehouse")
MARGIN = 0.15  # the generator's default


def _flood_reachable(world: World, margin: float = MARGIN, res: float = 0.15) -> list[bool]:
    """Per goal: is it 4-connected to the start through cells whose exact clearance (every
    obstacle evaluated everywhere, no windowing) is ≥ margin? A flood fill (morphological
    reconstruction from the start cell) on a grid of its own, apart from the generator's labelling."""
    xmin, ymin, xmax, ymax = world.bounds
    xs = np.arange(xmin + res / 2, xmax, res)
    ys = np.arange(ymin + res / 2, ymax, res)
    free = world.clearance(np.stack(np.meshgrid(xs, ys, indexing="ij"), -1)) >= margin

    def cell(p):
        return int((p[0] - xmin) // res), int((p[1] - ymin) // res)

    start = np.zeros_like(free)
    start[cell(world.start)] = True
    seen = ndimage.binary_propagation(start, mask=free)  # 4-connected (the default cross)
    return [bool(seen[cell(g)]) for g in world.goals]


def test_registry_has_the_four_kinds():
    assert set(KINDS) <= set(WORLD_KINDS)
    for k in KINDS:
        assert WORLD_KINDS[k].name == k and WORLD_KINDS[k].description


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_world(kind):
    a = generate_world(kind, seed=7, difficulty=0.5)
    b = generate_world(kind, seed=7, difficulty=0.5)
    assert a == b
    c = generate_world(kind, seed=8, difficulty=0.5)
    assert c != a and (c.obstacles != a.obstacles or c.goals != a.goals)
    # a Generator argument is consumed like any other draw: the same stream gives the same world
    assert generate_world(kind, seed=np.random.default_rng(3)) == generate_world(kind, seed=np.random.default_rng(3))


@pytest.mark.parametrize("kind", KINDS)
def test_generated_worlds_are_feasible_and_quick(kind):
    """20 seeds over three difficulties: the generator's verdict and an independent BFS agree."""
    times = []
    for seed in range(20):
        d = (0.0, 0.5, 1.0)[seed % 3]
        t0 = time.perf_counter()
        w = generate_world(kind, seed=seed, difficulty=d)
        times.append(time.perf_counter() - t0)
        cfg = world_config(kind, d)
        assert w.bounds == (0.0, 0.0, *cfg.size)
        assert len(w.goals) == cfg.n_goals
        assert all(_flood_reachable(w)), f"{w.name}: a goal is cut off from the start"
        assert float(w.clearance(np.asarray(w.start[:2]))) >= cfg.start_clearance
        assert np.all(w.clearance(np.asarray(w.goals)) >= cfg.goal_clearance)
        pts = np.asarray([w.start[:2], *w.goals])
        assert np.all(np.linalg.norm(np.diff(pts, axis=0), axis=1) >= cfg.goal_spacing - 1e-9)
    # generous: a loaded 2-core machine; typical times are far below (see the report)
    assert np.median(times) < 2.0, f"median generation time {np.median(times):.2f} s"


def test_check_world_finds_a_goal_walled_in():
    ring = (Box((5.0, 6.0), (3.0, 0.2)), Box((5.0, 4.0), (3.0, 0.2)),
            Box((3.6, 5.0), (0.2, 2.2)), Box((6.4, 5.0), (0.2, 2.2)))
    w = World("boxed", (0.0, 0.0, 10.0, 10.0), (1.5, 1.5, 0.0), ((8.0, 8.0), (5.0, 5.0)), ring)
    r = check_world(w)
    assert not r.feasible and r.reachable == (True, False)
    assert _flood_reachable(w) == [True, False]
    # a doorway narrower than the robot plus margins is not a way in either
    narrow = ring[:3] + (Box((6.4, 4.575), (0.2, 1.35)), Box((6.4, 5.725), (0.2, 0.75)))  # 0.5 m gap
    assert not check_world(w.__class__(**{**w.__dict__, "obstacles": narrow})).feasible
    wide = ring[:3] + (Box((6.4, 4.2), (0.2, 0.6)), Box((6.4, 5.9), (0.2, 0.4)))  # 1.2 m gap
    ok = w.__class__(**{**w.__dict__, "obstacles": wide})
    assert check_world(ok).feasible and all(_flood_reachable(ok))


@pytest.mark.parametrize("overrides, match", [
    ({"min_passage": 0.6}, "min_passage"),  # below the robot's diameter
    ({"min_passage": 0.9}, "min_passage"),  # above the diameter, below diameter + margins
    ({"density": 1.5}, "density"),
    ({"size": (40.0, 40.0)}, "outside"),
    ({"n_goals": 0}, "n_goals"),
    ({"n_goals": 30, "goal_spacing": 4.0}, "do not fit"),
    ({"start_clearance": 4.0}, "start_clearance"),
    ({"resolution": 0.5}, "resolution"),
    ({"no_such_field": 1}, "unknown"),
])
def test_bad_settings_raise_at_once(overrides, match):
    t0 = time.perf_counter()
    with pytest.raises((ValueError, TypeError), match=match):
        generate_world("forest", seed=0, **overrides)
    assert time.perf_counter() - t0 < 0.5


def test_kind_specific_and_unknown_kinds_raise():
    with pytest.raises(ValueError, match="unknown world kind"):
        generate_world("castle", seed=0)
    with pytest.raises(ValueError, match="difficulty"):
        world_config("maze", 1.5)
    with pytest.raises(ValueError, match="warehouse"):
        generate_world("warehouse", seed=0, size=(12.0, 12.0), min_passage=3.0)
    with pytest.raises(ValueError, match="rooms"):
        generate_world("rooms", seed=0, size=(8.0, 8.0), min_passage=3.0)


def test_retries_are_bounded():
    t0 = time.perf_counter()
    with pytest.raises(WorldGenerationError, match="in 3 layouts"):
        generate_world("maze", seed=0, difficulty=1.0, goal_clearance=3.0, max_tries=3)
    assert time.perf_counter() - t0 < 10.0


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_world_file_round_trip(tmp_path, suffix):
    for kind in KINDS:
        w = generate_world(kind, seed=11, difficulty=0.7)
        path = tmp_path / f"{kind}{suffix}"
        d = world_to_dict(w)
        path.write_text(yaml.safe_dump(d) if suffix == ".yaml" else json.dumps(d))
        assert load_world(path) == w


def test_config_and_shortest_paths():
    cfg = world_config("maze", 0.0, size=10.0)
    assert cfg.size == (10.0, 10.0) and isinstance(cfg, WorldGenConfig)
    w = generate_world("maze", seed=2, config=cfg, n_goals=2)
    assert len(w.goals) == 2
    legs = shortest_path_lengths(w)
    pts = np.asarray([w.start[:2], *w.goals])
    euclid = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(np.isfinite(legs)) and np.all(np.asarray(legs) >= euclid - 0.2)


# --- RandomNav-v0 ------------------------------------------------------------------------------
def _make(**kw):
    return gym.make("gpcbf_gym/RandomNav-v0", lidar_beams=90, **kw)


def test_random_nav_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    env = _make(kind=list(KINDS))
    check_env(env.unwrapped, skip_render_check=True)


def test_random_nav_sb3_check_env():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(_make(kind=["rooms", "maze"], generator={"size": 10.0}).unwrapped, warn=True)


def test_random_nav_draws_worlds_from_the_seed():
    env, other = _make(kind=list(KINDS), difficulty=(0.0, 1.0)), _make(kind=list(KINDS), difficulty=(0.0, 1.0))
    obs_a, info_a = env.reset(seed=5)
    obs_b, info_b = other.reset(seed=5)
    assert info_a["world"] == info_b["world"] and np.array_equal(obs_a, obs_b)
    assert env.unwrapped.world is info_a["world"]
    seen = {info_a["world"].name}
    for _ in range(4):  # no seed: the running np_random draws the next world
        obs, info = env.reset()
        assert env.observation_space.contains(obs)
        assert info["goals_total"] == len(info["world"].goals)
        seen.add(info["world"].name)
    assert len(seen) == 5
    assert env.reset(seed=5)[1]["world"] == info_a["world"]


def test_random_nav_reset_with_a_given_world():
    env = _make(kind="forest")
    w = simple_nav()
    obs, info = env.reset(seed=0, options={"world": w})
    assert info["world"] is w and env.unwrapped.world is w
    assert info["goals_total"] == 5 and env.observation_space.contains(obs)
    np.testing.assert_allclose(info["state"], [*w.start, 0.0])
    obs, info = env.reset(seed=0, options={"world": w, "state": [5.0, 1.0, 0.0, 0.0]})
    np.testing.assert_allclose(info["state"][:2], [5.0, 1.0])
    with pytest.raises(ValueError, match="max_size"):
        env.reset(options={"world": generate_world("warehouse", seed=0, size=(25.0, 25.0))})
    with pytest.raises(TypeError, match="World"):
        env.reset(options={"world": "simple_nav"})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"map": w})


def test_random_nav_bad_arguments():
    with pytest.raises(ValueError, match="unknown world kind"):
        _make(kind="castle")
    with pytest.raises(ValueError, match="difficulty"):
        _make(difficulty=(0.8, 0.2))
    with pytest.raises(ValueError, match="min_passage"):
        _make(generator={"min_passage": 0.5})
    with pytest.raises(TypeError, match="world"):
        _make(world="simple_nav")


@pytest.mark.parametrize("kind", KINDS)
def test_random_rollout_on_new_worlds(kind):
    """Random actions across world changes: the simulator follows the new world (the pymunk
    clearance equals the World's exact one) and observations stay in the fixed space."""
    env = _make(kind=kind, terminate_on_collision=False)
    rng = np.random.default_rng(0)
    for seed in (1, 2):
        obs, info = env.reset(seed=seed)
        world = info["world"]
        for _ in range(60):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            assert env.observation_space.contains(obs) and np.isfinite(r)
            exact = float(world.clearance(info["state"][:2]))
            assert abs(info["clearance"] - exact) < 1e-6
            assert np.all(info["scan"]["ranges"] <= env.unwrapped.lidar.range_max)
            if term:
                break
        assert "world" not in info  # only the reset info carries it


def test_random_nav_renders_each_world():
    env = _make(kind="maze", generator={"size": 10.0}, render_mode="rgb_array")
    env.reset(seed=0)
    a = env.render()
    env.reset(options={"world": simple_nav()})
    b = env.render()
    assert a.ndim == 3 and b.ndim == 3 and a.shape[-1] == 3
    env.close()


def test_fixed_world_env_keeps_its_world():
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"world": simple_nav()})
    w = env.unwrapped.world
    env.reset(seed=1)
    assert env.unwrapped.world is w


def test_a_door_as_wide_as_its_wall_allows_draws_a_world():
    # here the door's centre range hi − lo − 0.6 − width rounds to −1e-16: the draw must not raise
    w = generate_world("rooms", seed=1892592741, difficulty=0.5107065055436453)
    assert w.obstacles and w.name == "rooms-s1892592741-d0.51"
