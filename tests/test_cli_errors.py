"""Every error a command-line user can cause is one line on stderr and exit status 2, naming the
file, option or missing extra (and how to install it), raised before any episode starts;
``GPCBF_DEBUG=1`` gives the traceback instead."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gpcbf_gym.cli import main
from gpcbf_gym.training.callbacks import EPISODE_FIELDS

ROOT = Path(__file__).resolve().parents[1]
ROS_HINT = 'pip install -e ".[ros]"'  # from a clone, as the README installs


def _world_files(tmp: Path) -> dict[str, Path]:
    files = {"bin": tmp / "some.bin", "yaml": tmp / "bad.yaml", "field": tmp / "field.yaml", "bag": tmp / "bag"}
    files["bin"].write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary")
    files["yaml"].write_text("name: b\nbounds: x: y\n")
    files["field"].write_text("name: b\nbounds: [0, 0, 5]\nstart: [1, 1, 0]\ngoals: [[4, 4]]\n")
    files["bag"].mkdir()
    return files


# (argv, the strings the one line must hold, a module made missing for the case)
CASES = {
    "unknown world": (["run", "--world", "nonexistent"], ["unknown world 'nonexistent'", "simplenav", ".yaml"], None),
    "missing policy": (["run", "--policy", "{tmp}/missing.zip"], ["missing.zip"], None),
    "binary world": (["run", "--world", "{bin}"], ["some.bin", "not a text world file"], None),
    "malformed YAML": (["run", "--world", "{yaml}"], ["bad.yaml", "invalid YAML", "line 2"], None),
    "bad world field": (["run", "--world", "{field}"], ["field.yaml", "field 'bounds'"], None),
    "max-time 0": (["run", "--max-time", "0"], ["--max-time must be > 0"], None),
    "max-time -5": (["run", "--max-time", "-5"], ["--max-time must be > 0", "-5"], None),
    "max-time not a number": (["run", "--max-time", "soon"], ["--max-time", "soon", "--help"], None),
    "unknown method": (["run", "--method", "nope"], ["--method", "'nope'", "gpcbf"], None),
    "negative seed": (["run", "--seed", "-1"], ["--seed must be an integer >= 0", "-1"], None),
    "unknown run config key": (["run", "--config", "bogus_key=1"], ["unknown config keys", "bogus_key"], None),
    "run config without =": (["run", "--config", "n_theta"], ["--config expects key=value", "n_theta"], None),
    "missing method factory": (["run", "--method", "mine=no_such_module:make"], ["no_such_module", "cannot import"], None),
    "method factory without attr": (["run", "--method", "mine=gpcbf_gym.methods"], ["module:attr"], None),
    "method factory over a built-in": (["run", "--method", "gpcbf=gpcbf_gym.methods:no_filter"],
                                       ["'gpcbf' is registered already"], None),
    "unknown env": (["run", "--env", "Nope"], ["unknown env 'Nope'", "SimpleNav"], None),
    "unknown option": (["run", "--speed", "3"], ["unrecognized arguments: --speed 3"], None),
    "bench unknown method": (["bench", "--methods", "nope", "--envs", "SimpleNav"], ["unknown --methods nope"], None),
    "bench unknown config key": (["bench", "--methods", "none", "--envs", "SimpleNav", "--config", "bogus_key=1",
                                  "--no-reference"], ["--config", "bogus_key"], None),
    "ablation unknown method": (["ablation", "--method", "nope"], ["unknown --method 'nope'"], None),
    "train unknown algorithm": (["train", "--algo", "nope"], ["--algo", "'nope'", "ppo"], None),
    "train bad value": (["train", "--total-timesteps", "0"], ["total_timesteps"], None),
    "train bad JSON": (["train", "--algo-kwargs", "[n_steps"], ["--algo-kwargs", "not valid JSON"], None),
    "train without torch": (["train"], ["gpcbf-gym train", "[train]", "torch==2.13.0"], "torch"),
    "train-plot missing log": (["train-plot", "{tmp}/nolog"], ["nolog", "episodes.csv"], None),
    "sim-bridge without ROS": (["sim-bridge", "--world", "simple_nav"], ["rclpy", ROS_HINT], "rclpy"),
    "replay without rosbags": (["replay", "{bag}"], ["rosbags", ROS_HINT], "rosbags"),
    "replay missing bag": (["replay", "{tmp}/nobag"], ["no bag at", "nobag"], None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_every_cli_error_is_one_line_and_exit_status_2(case, tmp_path, capsys, monkeypatch):
    argv, expected, missing = CASES[case]
    files = _world_files(tmp_path)
    argv = [a.format(tmp=tmp_path, **files) for a in argv]
    out = tmp_path / "out"
    if argv[0] in ("run", "bench", "ablation", "train", "replay"):
        argv += ["--out", str(out)]
    if argv[0] in ("run", "bench", "ablation"):
        argv.append("--no-progress")
    if missing:  # the extra is not installed: its import fails as it would
        monkeypatch.setitem(sys.modules, missing, None)
    monkeypatch.delenv("GPCBF_DEBUG", raising=False)
    monkeypatch.chdir(tmp_path)
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own errors exit from parse_args
        status = exc.code
    captured = capsys.readouterr()
    err = captured.err
    assert status == 2, (status, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("gpcbf-gym") and ": error: " in err, err  # unrecognized options: the top-level parser's
    for text in expected:
        assert text in err, (text, err)
    # the error comes before the start-up: no episode ran, nothing was written
    assert not out.exists() and not (tmp_path / "docs").exists()
    assert "episode summary" not in captured.out


def _python(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != "GPCBF_DEBUG"}
    full.update(PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **env)
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=full, timeout=300)


def test_a_missing_ros_extra_in_a_fresh_process_is_one_line_naming_the_extra():
    """The console-script path (``sys.exit(main())``) in a process where rclpy cannot be imported."""
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "from gpcbf_gym.cli import main\n"
            "sys.exit(main(['sim-bridge', '--world', 'simple_nav', '--duration', '1']))")
    res = _python(["-c", code], {})
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert ROS_HINT in res.stderr and "sim-bridge ready" not in res.stdout


def test_gpcbf_debug_re_raises_for_the_traceback(monkeypatch):
    """``GPCBF_DEBUG=1``: the exception itself, so its traceback shows where it was raised."""
    monkeypatch.setenv("GPCBF_DEBUG", "1")
    with pytest.raises(KeyError, match="unknown world 'nonexistent'") as exc:
        main(["run", "--world", "nonexistent"])
    assert exc.traceback[-1].path.name == "builtin.py"


def test_train_plot_writes_beside_the_log_it_reads(tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"
    run.mkdir()
    with open(run / "episodes.csv", "w", newline="") as fh:  # the log gpcbf-gym train writes
        writer = csv.DictWriter(fh, fieldnames=EPISODE_FIELDS)
        writer.writeheader()
        for k in range(4):
            writer.writerow({f: 0 for f in EPISODE_FIELDS} | {"timesteps": 100 * (k + 1), "return": k, "collisions": k % 2})
    monkeypatch.chdir(tmp_path / "run")
    assert main(["train-plot", str(run), "--window", "2"]) == 0
    png = run / "train_curve.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert capsys.readouterr().out.strip() == str(png)
    assert not (tmp_path / "docs").exists() and not (run / "docs").exists()
