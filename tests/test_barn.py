"""BARN: the shipped worlds and rules, the score, the index syntax, the Gazebo SDF loader (on two raw
BARN files and hand-written worlds) and ``BARN-v0`` (both env checkers, determinism, the draw per
reset, ``info["barn"]`` at the end of an episode)."""
import json
import math
import warnings
from importlib import resources
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.worlds import Box, Circle, WorldFileError, load_world
from gpcbf_gym.worlds.barn import (
    BARN_BOUNDS,
    BARN_GOAL,
    BARN_START,
    BARN_WORLD_COUNT,
    BarnResult,
    barn_path_length,
    barn_score,
    barn_world,
    is_barn_layout,
    parse_barn_indices,
)

BARN_DATA = Path(__file__).resolve().parent / "data" / "barn"


def _json() -> dict:
    return json.loads(resources.files("gpcbf_gym.worlds").joinpath("data", "barn", "barn_worlds.json").read_text())


# --- the data and the worlds -------------------------------------------------------------------
def test_the_data_ships_with_its_license_and_matches_the_rules():
    base = resources.files("gpcbf_gym.worlds").joinpath("data", "barn")
    assert "MIT License" in base.joinpath("LICENSE-BARN").read_text()
    assert "Zifan Xu" in base.joinpath("LICENSE-BARN").read_text()
    data = _json()
    assert len(data["worlds"]) == BARN_WORLD_COUNT == 300
    assert data["start"][:2] == list(BARN_START[:2]) and data["goal"] == list(BARN_GOAL)
    assert BARN_START[2] == math.pi / 2  # the challenge writes 1.57
    assert (data["goal_tolerance_m"], data["time_limit_s"]) == (1.0, 100.0)


def test_barn_world_is_the_data_under_the_rules():
    w = barn_world(30)
    data = _json()["worlds"][30]
    assert w.name == "barn-30" and w.bounds == BARN_BOUNDS
    assert w.start == BARN_START and w.goals == (BARN_GOAL,) and w.goal_radius == 1.0
    assert all(isinstance(o, Circle) and o.radius == 0.075 for o in w.obstacles)
    assert [list(o.center) for o in w.obstacles] == data["cylinders"]
    assert barn_path_length(30) == data["path_length_m"]
    assert barn_world(30) is w  # cached: the same index is the same world
    # the bounds hold the field and the goal circle, with the robot's room beyond the goal
    xmin, ymin, xmax, ymax = w.bounds
    centres = np.array([o.center for o in w.obstacles])
    assert xmin < centres[:, 0].min() - 0.075 and centres[:, 0].max() + 0.075 < xmax
    assert ymin < centres[:, 1].min() - 0.075 and BARN_GOAL[1] + 1.0 + 0.34 < ymax


def test_every_barn_world_is_recognised_and_a_broken_wall_is_not():
    assert all(is_barn_layout(barn_world(i).obstacles) for i in range(BARN_WORLD_COUNT))
    obstacles = list(barn_world(0).obstacles)
    wall = [o for o in obstacles if o.center[0] == pytest.approx(-4.425)]
    assert len(wall) == 64  # the full left column
    assert not is_barn_layout([o for o in obstacles if o is not wall[10]])
    assert not is_barn_layout(obstacles + [Circle((-2.0, 5.0), 0.2)])
    assert not is_barn_layout(obstacles + [Box((-2.0, 5.0), (0.15, 0.15))])


@pytest.mark.parametrize("bad", [-1, 300, "3", 3.0, True, None])
def test_barn_world_rejects_a_bad_index_in_one_line(bad):
    with pytest.raises(ValueError, match="0–299") as exc:
        barn_world(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="0–299"):
        barn_path_length(bad)


# --- the score ---------------------------------------------------------------------------------
# path length 12 m: OT = 6 s; today's clip [12, 48] s, the older one [24, 48] s
@pytest.mark.parametrize("success, t, k, expected", [
    (False, 10.0, 2.0, 0.0),
    (False, 10.0, 4.0, 0.0),
    (True, 5.0, 2.0, 0.5),     # below the clip: the best score, 1/k
    (True, 5.0, 4.0, 0.25),
    (True, 24.0, 2.0, 0.25),   # in the clip range: OT / T
    (True, 30.0, 4.0, 0.2),
    (True, 60.0, 2.0, 0.125),  # above 8·OT: 1/8
    (True, 60.0, 4.0, 0.125),
])
def test_score_on_hand_computed_cases(success, t, k, expected):
    assert barn_score(success, t, 12.0, k=k) == pytest.approx(expected, abs=1e-12)


def test_score_defaults_to_todays_scale_and_rejects_bad_input():
    assert barn_score(True, 1.0, 12.0) == 0.5
    for kwargs in ({"k": 9.0}, {"k": 0.0}, {"k": math.nan}):
        with pytest.raises(ValueError, match="k must be"):
            barn_score(True, 10.0, 12.0, **kwargs)
    for t in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="time_s"):
            barn_score(True, t, 12.0)
    with pytest.raises(ValueError, match="path_length_m"):
        barn_score(True, 10.0, 0.0)


def test_barn_result_scores_its_world():
    r = BarnResult(0, True, 20.0)
    ot = barn_path_length(0) / 2.0
    assert r.score == pytest.approx(ot / 20.0) and r.score_k4 == pytest.approx(0.25)  # 20 s < 4·OT ≈ 27 s
    assert r.as_dict() == {"world_index": 0, "success": True, "collided": False, "time_s": 20.0,
                           "path_length_m": barn_path_length(0), "score": r.score, "score_k4": r.score_k4}
    with pytest.raises(ValueError, match="0–299"):
        BarnResult(300, True, 1.0)


# --- index text --------------------------------------------------------------------------------
@pytest.mark.parametrize("text, expected", [
    ("all", list(range(300))),
    (" ALL ", list(range(300))),
    ("5", [5]),
    ("0,30,60", [0, 30, 60]),
    ("60, 0,30,0", [0, 30, 60]),
    ("0-299", list(range(300))),
    ("0-299:6", list(range(0, 300, 6))),
    ("10-12, 3", [3, 10, 11, 12]),
    ("299", [299]),
])
def test_parse_barn_indices(text, expected):
    assert parse_barn_indices(text) == expected


def test_every_6th_is_the_challenges_local_test_set():
    indices = parse_barn_indices("0-299:6")
    assert len(indices) == 50 and indices[0] == 0 and indices[-1] == 294


@pytest.mark.parametrize("text, match", [
    ("", "cannot read"), ("300", "300 is outside 0–299"), ("0-300", "300 is outside"), ("a", "cannot read 'a'"),
    ("-1", "cannot read"), ("5-3", "empty range"), ("0-10:0", "empty range"), ("1,,2", "cannot read ''"),
    ("0-299:6:2", "cannot read"), ("1.5", "cannot read"),
])
def test_parse_barn_indices_rejects_bad_text_in_one_line(text, match):
    with pytest.raises(ValueError, match=match) as exc:
        parse_barn_indices(text)
    assert "\n" not in str(exc.value)


def test_parse_barn_indices_wants_text():
    with pytest.raises(TypeError, match="string"):
        parse_barn_indices(5)


# --- the Gazebo SDF loader ---------------------------------------------------------------------
@pytest.mark.parametrize("index", [0, 30])
def test_raw_barn_world_files_load_as_the_data(index):
    world = load_world(BARN_DATA / f"world_{index}.world")
    expected = np.array(sorted(map(tuple, _json()["worlds"][index]["cylinders"])))
    assert len(world.obstacles) == len(expected)
    assert all(isinstance(o, Circle) and o.radius == pytest.approx(0.075, abs=1e-12) for o in world.obstacles)
    np.testing.assert_allclose(np.array(sorted(o.center for o in world.obstacles)), expected, atol=1e-6)
    # recognised as BARN: the rules come with it
    ref = barn_world(index)
    assert (world.start, world.goals, world.goal_radius, world.bounds) == (ref.start, ref.goals, ref.goal_radius, ref.bounds)


def test_barn_license_sits_beside_the_raw_files():
    assert "MIT License" in (BARN_DATA / "LICENSE-BARN").read_text()


def test_a_raw_barn_file_makes_a_nav_env():
    env = gym.make("gpcbf_gym/Nav-v0", world=str(BARN_DATA / "world_0.world"))
    _, info = env.reset(seed=0)
    assert info["goals_total"] == 1 and env.unwrapped.world.goal_radius == 1.0
    env.close()


SDF = """<?xml version="1.0"?>
<sdf version="1.6">
  <world name="lab">
    <include><uri>model://sun</uri></include>
    <light name="lamp" type="point"><pose>0 0 3 0 0 0</pose></light>
    <physics type="ode"><max_step_size>0.001</max_step_size></physics>
    <model name="ground_plane">
      <static>1</static>
      <link name="link"><collision name="c"><geometry><plane><normal>0 0 1</normal><size>100 100</size></plane></geometry></collision></link>
    </model>
    <model name="shelf">
      <static>true</static>
      <pose>1 2 0 0 0 0.5</pose>
      <link name="body">
        <pose>0.5 0 0 0 0 0.25</pose>
        <collision name="c">
          <pose>0 0 0.5 0 0 0</pose>
          <geometry><box><size>2 0.4 1</size></box></geometry>
        </collision>
        <visual name="v"><geometry><mesh><uri>model://shelf/mesh.dae</uri></mesh></geometry></visual>
      </link>
    </model>
    <model name="post">
      <pose>4 4 0 0 0 1.0</pose>
      <link name="link">
        <pose>1 0 0 0 0 0</pose>
        <collision name="c"><pose>0 1 0 0 0 0</pose><geometry><cylinder><radius>0.3</radius><length>1</length></cylinder></geometry></collision>
      </link>
    </model>
    <model name="flipped">
      <pose>7 1 0 3.141592653589793 0 0</pose>
      <link name="link"><collision name="c"><geometry><cylinder><radius>0.2</radius><length>1</length></cylinder></geometry></collision></link>
    </model>
    <model name="moved">
      <pose>0 0 0 0 0 0</pose>
      <link name="link"><collision name="c"><geometry><box><size>0.5 0.5 0.5</size></box></geometry></collision></link>
    </model>
    <state world_name="lab">
      <model name="moved"><pose>6 6 0 0 0 0</pose><scale>1 1 1</scale>
        <link name="link"><pose>6 6 0 0 0 0</pose></link></model>
    </state>
  </world>
</sdf>
"""


def _write(tmp_path, text, name="lab.world"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_sdf_world_composes_nested_poses(tmp_path):
    world = load_world(_write(tmp_path, SDF), start=[0.5, 0.5, 0.0], goals=[[8.0, 8.0]])
    shelf, post, flipped, moved = world.obstacles
    assert isinstance(shelf, Box) and shelf.size == (2.0, 0.4)
    np.testing.assert_allclose(shelf.center, [1 + 0.5 * math.cos(0.5), 2 + 0.5 * math.sin(0.5)], atol=1e-12)
    assert shelf.angle == pytest.approx(0.75)
    assert isinstance(post, Circle) and post.radius == 0.3
    c, s = math.cos(1.0), math.sin(1.0)
    np.testing.assert_allclose(post.center, [4 + c - s, 4 + s + c], atol=1e-12)
    assert isinstance(flipped, Circle) and flipped.center == pytest.approx((7.0, 1.0))  # upside down is upright
    assert isinstance(moved, Box) and moved.center == pytest.approx((6.0, 6.0))  # <state> wins over <model>
    assert world.name == "lab" and world.goal_radius == 0.3
    # bounds: the extent of obstacles, start and goals, 1 m beyond
    every = np.concatenate([np.array([[0.5, 0.5], [8.0, 8.0]])] +
                           [o.vertices() if isinstance(o, Box) else np.add(o.center, [[-o.radius] * 2, [o.radius] * 2])
                            for o in world.obstacles])
    np.testing.assert_allclose(world.bounds, [*(every.min(0) - 1.0), *(every.max(0) + 1.0)])


def test_sdf_world_in_degrees_and_quaternions(tmp_path):
    text = SDF.replace("<pose>1 2 0 0 0 0.5</pose>", f"<pose degrees=\"true\">1 2 0 0 0 {math.degrees(0.5)}</pose>")
    text = text.replace("<pose>4 4 0 0 0 1.0</pose>",
                        f"<pose rotation_format=\"quat_xyzw\">4 4 0 0 0 {math.sin(0.5)} {math.cos(0.5)}</pose>")
    a = load_world(_write(tmp_path, text), start=[0.5, 0.5, 0.0], goals=[[8.0, 8.0]])
    b = load_world(_write(tmp_path, SDF, "b.world"), start=[0.5, 0.5, 0.0], goals=[[8.0, 8.0]])
    for x, y in zip(a.obstacles, b.obstacles):
        np.testing.assert_allclose(x.center, y.center, atol=1e-12)
    assert a.obstacles[0].angle == pytest.approx(b.obstacles[0].angle)


def _one_line_error(path, match, **kwargs):
    with pytest.raises(WorldFileError, match=match) as exc:
        load_world(path, **kwargs)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    return str(exc.value)


GIVEN = {"start": [0.5, 0.5, 0.0], "goals": [[8.0, 8.0]]}


def test_sdf_unsupported_geometry_is_named(tmp_path):
    text = SDF.replace("<cylinder><radius>0.3</radius><length>1</length></cylinder>", "<mesh><uri>model://x/a.dae</uri></mesh>")
    message = _one_line_error(_write(tmp_path, text), "mesh", **GIVEN)
    assert "post" in message
    text = SDF.replace("<box><size>2 0.4 1</size></box>", "<sphere><radius>1</radius></sphere>")
    assert "shelf" in _one_line_error(_write(tmp_path, text), "sphere", **GIVEN)


@pytest.mark.parametrize("edit, match", [
    (("<pose>4 4 0 0 0 1.0</pose>", "<pose>4 4 0 0 0.5 1.0</pose>"), "tipped"),
    (("<pose>4 4 0 0 0 1.0</pose>", "<pose>4 4 0 0 1.0</pose>"), "must be 6 finite numbers"),
    (("<pose>4 4 0 0 0 1.0</pose>", "<pose relative_to=\"shelf\">4 4 0 0 0 1.0</pose>"), "relative to frame 'shelf'"),
    (("<radius>0.3</radius>", "<radius>-0.3</radius>"), "radius must be positive"),
    (("<size>2 0.4 1</size>", "<size>2 0.4</size>"), "box size must be 3"),
    (("<include><uri>model://sun</uri></include>", "<include><uri>model://table</uri></include>"), "model://table"),
    (("<normal>0 0 1</normal>", "<normal>1 0 0</normal>"), "not horizontal"),
    (("<scale>1 1 1</scale>", "<scale>2 2 2</scale>"), "scaled"),
    (("</world>", "<actor name=\"walker\"/></world>"), "actor"),
])
def test_sdf_bad_content_is_one_line(tmp_path, edit, match):
    _one_line_error(_write(tmp_path, SDF.replace(*edit)), match, **GIVEN)


def test_sdf_malformed_empty_or_without_start(tmp_path):
    _one_line_error(_write(tmp_path, SDF[:-40]), "invalid XML", **GIVEN)
    _one_line_error(_write(tmp_path, "<robot name='r'/>"), "not an SDF file", **GIVEN)
    empty = "<sdf version='1.6'><world name='w'><include><uri>model://ground_plane</uri></include></world></sdf>"
    _one_line_error(_write(tmp_path, empty), "no obstacles", **GIVEN)
    assert "start and goals" in _one_line_error(_write(tmp_path, SDF), "carries no start or goals")
    _one_line_error(_write(tmp_path, SDF), r"missing: goals", start=[0.5, 0.5, 0.0])
    _one_line_error(_write(tmp_path, SDF), "inside an obstacle", start=[6.0, 6.0, 0.0], goals=[[8.0, 8.0]])
    _one_line_error(tmp_path / "missing.world", "cannot read", **GIVEN)


def test_a_barn_file_takes_a_start_and_goals_of_the_users():
    world = load_world(BARN_DATA / "world_0.world", goals=[[-2.25, 11.0], [-1.0, 12.0]])
    assert world.start == BARN_START and world.goals == ((-2.25, 11.0), (-1.0, 12.0)) and world.bounds == BARN_BOUNDS


# --- BARN-v0 -----------------------------------------------------------------------------------
def test_barn_env_passes_both_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("gpcbf_gym/BARN-v0", world_index=30)
    assert env.spec.max_episode_steps == 4000  # 100 s at 40 Hz
    check_env(env.unwrapped, skip_render_check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


def _rollout(env, seed, n=60):
    rng = np.random.default_rng(1)
    obs, info = env.reset(seed=seed)
    out = [(obs, info["scan"]["ranges"], info["barn"]["world_index"])]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append((obs, info["scan"]["ranges"], r, term, info["barn"]["time_s"]))
        if term:
            break
    return out


def test_same_seed_same_episode_with_a_drawn_world():
    make = lambda: gym.make("gpcbf_gym/BARN-v0", world_indices="0-299:6")  # noqa: E731
    a, b, c = _rollout(make(), seed=3), _rollout(make(), seed=3), _rollout(make(), seed=4)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    assert a[0][2] != c[0][2] or not np.array_equal(a[0][1], c[0][1])


def test_a_world_is_drawn_per_reset_or_picked():
    env = gym.make("gpcbf_gym/BARN-v0", world_indices=[0, 30, 60])
    base = env.unwrapped
    assert base.world_varies and base.world_indices == (0, 30, 60)
    drawn = []
    for seed in range(12):
        _, info = env.reset(seed=seed)
        drawn.append(base.world_index)
        assert info["world"] is base.world is barn_world(base.world_index)
        assert info["barn"]["world_index"] == base.world_index and base.map_bounds == BARN_BOUNDS
    assert set(drawn) == {0, 30, 60}
    _, info = env.reset(seed=0, options={"world_index": 7})  # any BARN world, not only the drawn ones
    assert base.world_index == 7 and info["world"] is barn_world(7)
    with pytest.raises(ValueError, match="0–299"):
        env.reset(options={"world_index": 300})
    fixed = gym.make("gpcbf_gym/BARN-v0", world_index=5).unwrapped
    assert not fixed.world_varies and fixed.world is barn_world(5)
    fixed.reset(seed=0)
    assert fixed.world is barn_world(5)
    assert gym.make("gpcbf_gym/BARN-v0").unwrapped.world_indices == tuple(range(300))


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"world_index": 300}, ValueError, "0–299"),
    ({"world_index": -1}, ValueError, "0–299"),
    ({"world_index": "3"}, ValueError, "integer in 0–299"),
    ({"world_index": 2.0}, ValueError, "integer in 0–299"),
    ({"world_index": 1, "world_indices": [1, 2]}, ValueError, "not both"),
    ({"world_indices": []}, ValueError, "at least one"),
    ({"world_indices": "0-300"}, ValueError, "300 is outside"),
    ({"world_indices": 5}, TypeError, "sequence"),
    ({"world": "simple_nav"}, TypeError, "world_index"),
])
def test_barn_env_rejects_bad_arguments_in_one_line(kwargs, exc, match):
    with pytest.raises(exc, match=match) as err:
        gym.make("gpcbf_gym/BARN-v0", **kwargs)
    assert "\n" not in str(err.value)


def test_info_barn_at_a_timeout():
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0, max_episode_steps=40)
    _, info = env.reset(seed=0)
    assert info["barn"] == {"world_index": 0, "success": False, "collided": False, "time_s": 0.0,
                            "path_length_m": barn_path_length(0), "score": 0.0, "score_k4": 0.0}
    for _ in range(40):
        _, _, term, trunc, info = env.step(np.array([-1.0, 0.0], np.float32))  # stand still
    assert trunc and not term
    assert info["barn"]["time_s"] == pytest.approx(1.0) and not info["barn"]["success"]
    assert info["barn"]["score"] == 0.0 and info["barn"]["score_k4"] == 0.0


def test_info_barn_on_a_collision():
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0)
    env.reset(seed=0)
    for _ in range(400):  # straight ahead from the start runs into world 0's cylinders
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term or trunc:
            break
    assert term and info["collision"]
    assert info["barn"]["collided"] and not info["barn"]["success"] and info["barn"]["score"] == 0.0


def test_info_barn_on_a_success_scores_it():
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0)
    # past the field, 1.5 m short of the goal, at full speed: about 0.5 s to the 1 m circle
    env.reset(seed=0, options={"state": [-2.25, 11.5, math.pi / 2, 1.0]})
    for _ in range(100):
        _, _, term, trunc, info = env.step(np.array([0.0, 0.0], np.float32))
        if term or trunc:
            break
    barn = info["barn"]
    assert term and barn["success"] and not barn["collided"]
    assert barn["time_s"] == pytest.approx(info["sim_time"]) and 0.4 < barn["time_s"] < 0.6
    assert barn["score"] == barn_score(True, barn["time_s"], barn_path_length(0), k=2.0) == 0.5  # T < 2·OT
    assert barn["score_k4"] == 0.25


def test_a_filter_follows_a_world_change():
    """The mechanism of RandomNav-v0: every BARN world has the same map bounds, so the filter keeps its
    grids and hands the new world to its mapper (the Oracle's ground truth takes the new SDF)."""
    from gpcbf_gym.baselines import Oracle
    from gpcbf_gym.wrappers import UncertifiedStartWarning

    env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_indices=[0, 30]), map_resolution=0.5, n_theta=8, n_v=3,
                 max_iterations=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UncertifiedStartWarning)  # the capped convergence may leave h < 0 at the start
        for index in (30, 0):
            env.reset(seed=0, options={"world_index": index})
            env.step(np.zeros(2, np.float32))
            assert env.safety_filter.mapper.world is env.unwrapped.world is barn_world(index)
    assert env.world_changes == 2  # the env started on world 0
    env.close()


def test_the_package_data_rule_ships_the_barn_folder():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert "data/barn/*" in pyproject["tool"]["setuptools"]["package-data"]["gpcbf_gym.worlds"]
