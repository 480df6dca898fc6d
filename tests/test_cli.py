"""The gpcbf-gym CLI: `run` writes a summary, a JSON record and a plot; methods plug in by name."""
import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym
from gpcbf_gym import cli
from gpcbf_gym.envs.make import make_env
from gpcbf_gym.episode import run_episode
from gpcbf_gym.methods import METHODS, register_method

RECORD_KEYS = {"env", "method", "seed", "goals_reached", "goals_total", "completion_time_s", "distance_m", "collisions", "min_clearance_m", "sim_time_s", "wall_time_s"}


def test_run_writes_summary_record_and_plot(tmp_path, capsys):
    assert cli.main(["run", "--method", "none", "--max-time", "3", "--out", str(tmp_path), "--no-progress", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    for key in RECORD_KEYS:
        assert key in out
    record = json.loads((tmp_path / "SimpleNav_none_seed2.json").read_text())
    assert RECORD_KEYS <= set(record)
    assert record["env"] == "gpcbf_gym/SimpleNav-v0" and record["seed"] == 2
    assert record["sim_time_s"] == pytest.approx(3.0) and record["distance_m"] > 0.5
    png = tmp_path / "SimpleNav_none_seed2.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_run_with_world_file_and_short_env_name(tmp_path):
    path = Path(gpcbf_gym.__file__).parent / "worlds" / "data" / "ros_map.yaml"
    assert cli.main(["run", "--method", "none", "--world", str(path), "--max-time", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    assert json.loads((tmp_path / "ros_map_none_seed0.json").read_text())["env"] == "gpcbf_gym/Nav-v0"
    assert make_env("Warehouse").spec.id == "gpcbf_gym/Warehouse-v0"


def test_pd_episode_makes_progress_and_records_collisions():
    env = make_env("SimpleNav")
    record, traj = run_episode(env, max_time=60.0, progress=False)
    assert record["goals_reached"] >= 1
    assert traj.shape[1] == 4 and len(traj) == int(round(record["sim_time_s"] / 0.025)) + 1
    # no safety filter: if it ended early it was a collision, and the record says so
    if record["sim_time_s"] < 60.0 and record["goals_reached"] < record["goals_total"]:
        assert record["collisions"] >= 1 and record["min_clearance_m"] < 0


def test_methods_plug_in_by_name(tmp_path):
    seen = {}

    class Tag(gym.Wrapper):
        def step(self, action):
            seen["steps"] = seen.get("steps", 0) + 1
            return super().step(action)

    register_method("tag", lambda env, **kw: Tag(env))
    try:
        record, _ = run_episode(make_env(), method="tag", max_time=1.0, progress=False)
        assert record["method"] == "tag" and seen["steps"] == 40
    finally:
        METHODS.pop("tag")
    assert cli.main(["run", "--method", "no-such-method", "--out", str(tmp_path)]) == 2
    with pytest.raises(KeyError, match="none"):
        run_episode(make_env(), method="no-such-method")


def test_run_takes_a_method_from_outside_the_package_and_its_config(tmp_path, monkeypatch, capsys):
    """``run --method NAME=module:attr --config KEY=VALUE``, as ``bench`` takes them: the factory
    is imported, gets the config, and its name is in the record and the file names."""
    (tmp_path / "my_methods.py").write_text(
        "import gymnasium as gym\n"
        "CALLS = []\n"
        "def make_tag(env, **config):\n"
        "    CALLS.append(config)\n"
        "    return gym.wrappers.RecordEpisodeStatistics(env)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert cli.main(["run", "--method", "tag=my_methods:make_tag", "--config", "gain=2", "--config", "mode=\"a\"",
                         "--max-time", "1", "--out", str(tmp_path), "--no-progress"]) == 0
        import my_methods

        assert my_methods.CALLS == [{"gain": 2, "mode": "a"}]
        record = json.loads((tmp_path / "SimpleNav_tag_seed0.json").read_text())
        assert record["method"] == "tag" and record["method_config"] == {"gain": 2, "mode": "a"}
    finally:
        METHODS.pop("tag", None)


def test_default_run_is_a_gpcbf_episode(tmp_path, capsys):
    assert cli.main(["run", "--max-time", "4", "--map-resolution", "0.2", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "interventions" in out
    record = json.loads((tmp_path / "SimpleNav_gpcbf_seed0.json").read_text())
    assert record["method"] == "gpcbf" and record["collisions"] == 0 and record["min_clearance_m"] > 0
    assert (tmp_path / "SimpleNav_gpcbf_seed0.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_interventions_and_fallbacks_are_the_filters_own_counts():
    # full throttle straight ahead: the filter has to brake or turn before the wall
    flags = []

    def collect(wrapped, info, step):
        if step > 0:
            sf = info["safety_filter"]
            flags.append((bool(sf["intervened"]), bool(sf["fallback"])))

    record, _ = run_episode(make_env(), method="gpcbf", max_time=12.0, progress=False, keep_env=True,
                                method_kwargs={"map_resolution": 0.2, "n_theta": 16},
                                controller=lambda obs, info: np.array([1.0, 0.0], dtype=np.float32), on_step=collect)
    wrapped = record.pop("_env")
    assert record["collisions"] == 0 and record["min_clearance_m"] > 0
    assert record["interventions"] > 0
    assert record["interventions"] == sum(i for i, _ in flags) == wrapped.interventions
    assert record["fallbacks"] == sum(f for _, f in flags) == wrapped.fallbacks
    assert len(flags) == round(record["sim_time_s"] / 0.025)


def _subcommands(parser):
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


@pytest.mark.parametrize("command", ["run", "bench", "ablation", "train", "train-plot", "sim-bridge", "replay"])
def test_every_option_has_help_and_shows_its_default(command):
    parser = _subcommands(cli.build_parser())[command]
    formatter = parser.formatter_class(prog=parser.prog)
    options = [a for a in parser._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
    assert options
    for action in options:
        assert action.help and action.help.strip(), f"{command} {action.option_strings[0]} has no help"
        assert "%(default)" in formatter._get_help_string(action), f"{command} {action.option_strings[0]} hides its default"
    text = parser.format_help()
    assert "(default:" in text
    if command != "train-plot":
        assert "examples:" in text and f"gpcbf-gym {command}" in text


def test_help_shows_the_defaults_users_asked_about():
    commands = _subcommands(cli.build_parser())
    run_help = " ".join(commands["run"].format_help().split())
    train_help = " ".join(commands["train"].format_help().split())
    assert "--seed SEED reset seed (drives the LiDAR noise) (default: 0)" in run_help
    assert "(default: 360)" in run_help and "(default: runs)" in run_help
    assert "(default: 90)" in train_help and "(default: ppo)" in train_help


def test_no_arguments_prints_help_and_version(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: gpcbf-gym") and "examples:" in out
    flat = " ".join(out.split())
    assert "(PPO, SAC, A2C, TD3, DDPG)" in flat and "PPO/SAC" not in flat
    for command in ("run", "bench", "ablation", "train", "train-plot", "sim-bridge", "replay"):
        assert f" {command} " in flat
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"gpcbf-gym {gpcbf_gym.__version__}"
