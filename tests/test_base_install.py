"""The front door on a base install (``pip install -e .``, no extras): every command but
``train`` starts, ``gpcbf-gym run`` runs an episode, and what needs an extra says in one line
which extra to install (exit 2). ``.ci/run`` also checks it in a real fresh venv."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from gpcbf_gym import __version__
from gpcbf_gym.cli import build_parser

HERE = Path(__file__).resolve().parent
SUBCOMMANDS = sorted(next(a for a in build_parser()._actions if a.dest == "command").choices)
#: (argv, what the one-line error must name)
NEEDS_AN_EXTRA = [
    (["train", "--total-timesteps", "8"], "[train]"),
    (["run", "--policy", "pretrained", "--max-time", "1"], "[train]"),
    (["sim-bridge", "--world", "simple_nav"], '".[ros]"'),
]
EPISODE = ["run", "--method", "none", "--max-time", "2", "--no-progress", "--out", "out"]


@pytest.fixture(scope="module")
def base_install(tmp_path_factory):
    """Every command of this file, run once in one process that cannot import any extra."""
    cwd = tmp_path_factory.mktemp("base")
    argvs = [["--version"], *([c, "--help"] for c in SUBCOMMANDS), *(a for a, _ in NEEDS_AN_EXTRA), EPISODE]
    res = subprocess.run([sys.executable, str(HERE / "_without_extras.py"), "--each", json.dumps(argvs)],
                         cwd=cwd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    results = json.loads(res.stdout.strip().splitlines()[-1])
    return cwd, {tuple(r["argv"]): r for r in results}


def test_the_blocker_blocks(tmp_path):
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import _without_extras as w;"
            "sys.meta_path.insert(0, w.BlockExtras()); import torch")
    res = subprocess.run([sys.executable, "-c", code, str(HERE)], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode != 0 and "No module named 'torch'" in res.stderr


def test_version_and_every_help(base_install):
    _, results = base_install
    version = results[("--version",)]
    assert version["code"] == 0 and version["stdout"].strip() == f"gpcbf-gym {__version__}"
    for command in SUBCOMMANDS:
        r = results[(command, "--help")]
        assert r["code"] == 0, (command, r["stderr"])
        assert r["stdout"].startswith(f"usage: gpcbf-gym {command}")


@pytest.mark.parametrize("argv, needs", NEEDS_AN_EXTRA, ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_what_needs_an_extra_names_it_in_one_line(base_install, argv, needs):
    r = base_install[1][tuple(argv)]
    assert r["code"] == 2, r["stderr"]
    lines = r["stderr"].strip().splitlines()
    assert len(lines) == 1, r["stderr"]
    assert needs in lines[0] and "pip install" in lines[0]
    if needs == "[train]":
        assert "torch==2.13.0" in lines[0]  # the pinned CPU wheel first


def test_run_runs_an_episode(base_install):
    cwd, results = base_install
    r = results[tuple(EPISODE)]
    assert r["code"] == 0, r["stderr"]
    assert "episode summary" in r["stdout"]
    assert (cwd / "out" / "SimpleNav_none_seed0.json").is_file()
    assert (cwd / "out" / "SimpleNav_none_seed0.png").is_file()
