"""The method registry: a method registered from outside the package is one entry, and every
front end sees it: ``gpcbf-gym run --method``, ``bench`` and its table, and ``replay``."""
import json

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym import methods
from gpcbf_gym.cli import build_parser, main
from gpcbf_gym.filters.compose import build_gpcbf_filter

STEPS: dict[str, int] = {}


class Counting(gym.Wrapper):
    """Passes actions through, counting steps: a method that is not part of the package."""

    def step(self, action):
        STEPS["n"] = STEPS.get("n", 0) + 1
        return super().step(action)


def make_counting(env, **config):
    if config:
        raise TypeError(f"Counting got unknown config keys: {sorted(config)}")
    return Counting(env)


def counting_filter(base, config):
    return build_gpcbf_filter(base, config, name="Counting")


@pytest.fixture
def registered():
    entry = methods.register_method("counting", make_counting, label="Counting (test)", color="#123456",
                                    paper_table1={"SimpleNav": (1, 5, 12, 3)}, build_filter=counting_filter)
    STEPS.clear()
    try:
        yield entry
    finally:
        methods.METHODS.pop("counting")


def _subparser(parser, name):
    return next(a for a in parser._actions if isinstance(a, type(parser._subparsers._group_actions[0]))).choices[name]


def test_register_method_checks_its_input():
    with pytest.raises(ValueError, match="name"):
        methods.register_method("a.b", make_counting)
    with pytest.raises(TypeError, match="callable"):
        methods.register_method("x", "not callable")
    with pytest.raises(KeyError, match="available: .*gpcbf"):
        methods.get_method("no-such-method")
    assert "counting" not in methods.METHODS


def test_an_outside_method_runs_through_gpcbf_gym_run(registered, tmp_path, capsys):
    parser = build_parser()
    assert parser.parse_args(["run", "--method", "counting"]).method == "counting"
    assert "counting" in _subparser(parser, "run").format_help()
    assert main(["run", "--method", "not-registered", "--out", str(tmp_path)]) == 2
    assert "not-registered" in capsys.readouterr().err
    assert main(["run", "--method", "counting", "--max-time", "1", "--out", str(tmp_path), "--no-progress"]) == 0
    record = json.loads((tmp_path / "SimpleNav_counting_seed0.json").read_text())
    assert record["method"] == "counting" and STEPS["n"] == 40 and record["sim_time_s"] == pytest.approx(1.0)


def test_an_outside_method_is_benchmarked_and_tabled(registered, tmp_path, capsys):
    from gpcbf_gym.cli.bench import bench_specs

    args = build_parser().parse_args(["bench", "--envs", "SimpleNav"])
    assert "counting" in [s.method for s in bench_specs(args)]  # it has a paper row: in the default set
    argv = ["bench", "--methods", "counting", "none", "--envs", "SimpleNav", "--seeds", "0", "--max-time", "1",
            "--workers", "1", "--no-reference", "--no-plots", "--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    recs = json.loads((tmp_path / "results.json").read_text())["records"]
    assert [r["method"] for r in recs] == ["counting", "none"] and all("error" not in r for r in recs)
    table = (tmp_path / "table.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| Counting (test) |"))
    assert row.endswith("| 1/5 | 12 | 3 |")  # its paper row from the registry
    assert table.index("| PD only (no filter) |") < table.index("| Counting (test) |")  # registry order


def _write_bag(directory, steps: int = 6, commands: bool = False):
    """A short NavEnv episode as a bag: meta, then odometry and a scan per step (and, with
    ``commands``, a velocity command v = 0.01·k m/s, ω = 0.2 rad/s after each)."""
    pytest.importorskip("rosbags")
    pytest.importorskip("rclpy")
    from gpcbf_gym.envs.make import make_env
    from gpcbf_gym.envs.ros2 import BagRecorder, RosConfig
    from gpcbf_gym.envs.ros2.conversions import laserscan_msg, odometry_msg, twist_msg

    config = RosConfig()
    env = make_env("SimpleNav", lidar_beams=90)
    _, info = env.reset(seed=0)
    bag = BagRecorder(directory / "run.mcap", config)
    bag.write_meta(env.unwrapped.world, config, (0.0, 0.0, 0.0), t_ns=1)
    t = 10
    states = []
    for k in range(steps):
        states.append(info["state"])
        bag.write("odom", odometry_msg(info["state"], t, config.odom_frame, config.base_frame), t)
        bag.write("scan", laserscan_msg(info["scan"], t + 1, config.laser_frame), t + 1)
        if commands:
            bag.write("cmd", twist_msg(0.01 * k, 0.2, config.twist_stamped, t + 2), t + 2)
        t += 25_000_000
        _, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    bag.close()
    env.close()
    return bag.directory if not commands else (bag.directory, np.asarray(states))


@pytest.mark.slow
def test_an_outside_method_replays_a_bag(registered, tmp_path, capsys):
    from gpcbf_gym.replay import replay_method

    assert "counting" in methods.replay_methods()
    assert build_parser().parse_args(["replay", "bag", "--method", "counting"]).method == "counting"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["replay", "bag", "--method", "dstar"])  # a planner: no filter to replay
    bag = _write_bag(tmp_path)
    with pytest.raises(ValueError, match="unknown replay method"):
        replay_method(bag, method="none")
    assert main(["replay", str(bag), "--method", "counting", "--map-resolution", "0.2", "--out", str(tmp_path / "out")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["method"] == "counting (replay)" and summary["scans"] == 6 and summary["odometry"] == 6
    assert summary["map_updates"] >= 1 and 0.0 < summary["safe_fraction"] < 1.0
    assert summary["distance_m"] > 0.0 and summary["min_clearance_m"] > 0.0 and summary["collisions"] == 0


@pytest.mark.slow
def test_a_replay_is_an_episode_of_the_loop_over_the_bags_odometry(tmp_path):
    """The replay runs the episode loop over the bag: one step per odometry message, the record's
    distance and clearance those of the recorded states (computed here from them), the filter fed
    the recorded commands (the acceleration between commanded speeds, the yaw rate) as u_nom."""
    from gpcbf_gym.envs.ros2 import BagEnv
    from gpcbf_gym.replay import replay_method
    from gpcbf_gym.worlds.builtin import simple_nav

    bag, states = _write_bag(tmp_path, steps=8, commands=True)
    env = BagEnv(bag)
    lo, hi = env.dynamics.u_lo, env.dynamics.u_hi
    _, info = env.reset()
    # the first odometry message precedes the first scan: the episode starts at the second
    assert env.steps == 6 and np.array_equal(info["state"], states[1])
    # in effect: the first command, v = 0 against the measured speed, over one nominal period
    np.testing.assert_allclose(env.action_to_control(env.recorded_action()),
                               np.clip([(0.0 - states[1][3]) / 0.025, 0.2], lo, hi), atol=1e-6)
    _, _, _, truncated, info = env.step(np.zeros(2, np.float32))
    # then the acceleration from one commanded speed to the next: 0.01 m/s in 25 ms
    np.testing.assert_allclose(env.action_to_control(env.recorded_action()), [0.4, 0.2], atol=1e-6)
    assert not truncated and np.array_equal(info["state"], states[2]) and info["sim_time"] == pytest.approx(0.05)
    wrapped, record, replayed = replay_method(bag, method="gpcbf", map_resolution=0.2, n_theta=16)
    world, driven = simple_nav(), states[1:]
    assert record["termination"] == "end_of_bag" and record["policy"] == "recorded commands"
    assert record["distance_m"] == pytest.approx(float(np.sum(np.linalg.norm(np.diff(driven[:, :2], axis=0), axis=1))))
    assert record["min_clearance_m"] == pytest.approx(min(float(world.clearance(s[:2])) for s in driven))
    assert record["sim_time_s"] == pytest.approx(7 * 0.025, abs=1e-6) and record["odometry"] == 8 and record["commands"] == 8
    assert record["map_updates"] == wrapped.safety_filter.map_updates >= 1
    np.testing.assert_array_equal(replayed, driven)
    with pytest.raises(gym.error.ResetNeeded):
        for _ in range(env.steps):
            env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("name, preset", [("gpcbf", "sound"), ("gpcbf_sound", "sound"), ("gpcbf_paper", "paper")])
def test_gpcbf_has_the_sound_bounds_and_gpcbf_paper_the_papers(name, preset):
    """``GPCBF(env)`` and the method ``gpcbf`` map with GPSDFConfig.sound() joined with the
    free-space bound; ``gpcbf_sound`` with the GP-SDF bound alone, ``gpcbf_paper`` with the
    paper's, and it carries the paper's rows. A caller's key still wins over the preset, in the
    wrapper and in the replay builder alike."""
    from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper
    from gpcbf_gym.mapping.free_space import FreeSpaceMapper
    from gpcbf_gym.mapping.union import BoundUnion
    from gpcbf_gym.wrappers import GPCBF, GPCBFSound

    coarse = {"map_resolution": 0.5, "n_theta": 8, "n_v": 3}
    want = getattr(GPSDFConfig, preset)()
    envs = [methods.get_method(name)(gym.make("gpcbf_gym/SimpleNav-v0"), **coarse)]
    envs += {"gpcbf": [GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **coarse)],
             "gpcbf_sound": [GPCBFSound(gym.make("gpcbf_gym/SimpleNav-v0"), **coarse)]}.get(name, [])
    base = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    built = methods.get_method(name).build_filter(base, {**coarse, "occlusion_margin": 0.5})
    for mapper in [env.safety_filter.mapper for env in envs] + [built.mapper]:
        if name == "gpcbf":
            assert isinstance(mapper, BoundUnion) and isinstance(mapper.secondary, FreeSpaceMapper)
            mapper = mapper.primary
        assert type(mapper) is GPSDFMapper
    for env in envs:
        cfg = env.safety_filter.mapper.config
        assert (cfg.hit_cap, cfg.occlusion_margin, cfg.occlusion_margin_per_m) == \
            (want.hit_cap, want.occlusion_margin, want.occlusion_margin_per_m)
        env.close()
    assert built.mapper.config.occlusion_margin == 0.5 and built.mapper.config.hit_cap == want.hit_cap
    assert (name in methods.paper_methods()) == (name == "gpcbf_paper")
