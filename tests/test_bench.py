"""The episode runner, the Table I/II renderers and the bench/ablation CLI on tiny configs."""
import json

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym import cli
from gpcbf_gym.envs.make import make_env
from gpcbf_gym.methods import METHODS, register_method
from gpcbf_gym.bench.reference import decode_mask, encode_mask, oracle_reference
from gpcbf_gym.bench.spec import EpisodeSpec
from gpcbf_gym.bench.runner import run_spec
from gpcbf_gym.bench.tables import PAPER_TABLE1, mean_std, table1_markdown, table2_markdown

TINY = {"map_resolution": 0.2, "n_theta": 16}
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    # one Oracle-reference cache for this test session, not the user's ~/.cache
    monkeypatch.setenv("GPCBF_GYM_CACHE", str(tmp_path_factory.getbasetemp() / "gpcbf_cache"))


def _rec(method, world, seed, goals, total, t, dist, coll=0, clear=0.3, term="all_goals"):
    return {"method": method, "world": world, "env": f"gpcbf_gym/{world}-v0", "seed": seed, "goals_reached": goals,
            "goals_total": total, "sim_time_s": t, "distance_m": dist, "collisions": coll, "min_clearance_m": clear,
            "termination": term, "spec": {"env_kwargs": {"lidar_range": 30.0, "lidar_noise_std": 0.05}}}


def test_table1_mean_std_and_paper_columns():
    recs = [_rec("gpcbf_paper", "SimpleNav", 0, 5, 5, 160.0, 60.0), _rec("gpcbf_paper", "SimpleNav", 1, 5, 5, 170.0, 66.0),
            _rec("gpsdf", "SimpleNav", 0, 4, 5, 50.0, 28.0, coll=1, clear=-0.01, term="collision"),
            _rec("gpsdf", "SimpleNav", 1, 3, 5, 40.0, 20.0, coll=1, clear=-0.02, term="collision"),
            {"method": "isdf", "env": "SimpleNav", "seed": 0, "error": "Traceback ..."}]
    md = table1_markdown(recs)
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in md.splitlines() if line.startswith("| GP")}
    t = np.array([160.0, 170.0])
    assert rows["GP-CBF (paper's bound)"][0] == "5/5"
    assert rows["GP-CBF (paper's bound)"][1] == "2/2" and rows["GP-SDF"][1] == "0/2"  # success: every goal, no collision
    assert rows["GP-CBF (paper's bound)"][2] == f"{t.mean():.0f} ± {t.std(ddof=1):.0f}"  # sample std over seeds
    assert rows["GP-CBF (paper's bound)"][9:] == ["5/5", "165", "63"]  # the paper's row
    assert rows["GP-SDF"][0] == "3.5 ± 0.7 / 5" and rows["GP-SDF"][2].endswith("†")
    assert rows["GP-SDF"][8] == "collision ×2" and rows["GP-SDF"][9:] == ["4/5", "56", "30"]
    assert list(rows) == ["GP-SDF", "GP-CBF (paper's bound)"]  # the paper's row order
    assert "Failed runs:\n- isdf on SimpleNav seed 0: Traceback ..." in md
    assert mean_std([]) == "–" and mean_std([2.0]) == "2"


def test_table2_reads_cells_from_env_kwargs():
    a = _rec("gpcbf_paper", "Warehouse", 0, 7, 7, 1000.0, 280.0)
    b = _rec("gpcbf_paper", "Warehouse", 0, 0, 7, 45.0, 9.0, term="stalled")
    b["spec"] = {"env_kwargs": {"lidar_range": 8.0, "lidar_noise_std": 0.01}}
    md = table2_markdown([b, a])
    lines = [line for line in md.splitlines() if line.startswith("| ") and "m, σ" in line]
    assert lines[0].startswith("| 30 m, σ = 0.05 | 7/7 | 1/1 | 1000 |") and lines[0].endswith("| 7/7 | 1780 | 422 |")
    assert lines[1].startswith("| 8 m, σ = 0.01 | 0/7 | 0/1 | 45 † |") and "stalled" in lines[1] and lines[1].endswith("| 0/7 | 48 | 10 |")
    assert PAPER_TABLE1["Warehouse"]["gpcbf_paper"] == (9, 9, 1780, 422)


def test_mask_roundtrip():
    rng = np.random.default_rng(0)
    m = rng.random((13, 7)) > 0.5
    enc = json.loads(json.dumps(encode_mask(m)))
    assert np.array_equal(decode_mask(enc), m)


def test_gpcbf_episode_record_against_the_oracle_reference():
    spec = EpisodeSpec(method="gpcbf", env="SimpleNav", seed=0, max_time=6.0, method_config=TINY, fraction_dt=1.0)
    rec = run_spec(spec)
    json.dumps(rec)  # JSON-serialisable as it is
    assert rec["termination"] == "time_budget" and rec["sim_time_s"] == pytest.approx(6.0)
    assert rec["goals_total"] == 5 and rec["completion_time_s"] is None and rec["collisions"] == 0
    s = rec["series"]
    assert len(s["t"]) == 6 / 0.25 + 1 and s["t"][-1] == pytest.approx(6.0)
    # per-interval minima: the smallest sample is the episode minimum
    assert min(s["clearance"]) == pytest.approx(rec["min_clearance_m"], abs=1e-4)
    # h* ≤ ℓ* ≤ true clearance (up to grid interpolation); at rest h* = v − v_min = −0.1
    assert all(ht <= c + 0.05 for ht, c in zip(s["h_true"], s["clearance"]))
    assert s["h_true"][0] == pytest.approx(-0.1, abs=1e-5) and rec["min_h_true_moving"] > 0
    c = rec["certified"]
    assert len(c["t"]) == 7
    assert all(0.0 < v <= 1.0 for v in c["coverage"]) and c["coverage"][-1] > c["coverage"][0]  # the safe set grows
    assert max(c["unsound"]) < 0.01  # the conservative GP-SDF bound certifies (almost) nothing outside S*
    # the reference is the ground-truth refineCBF on the method's own grid
    env = make_env("SimpleNav")
    wrapped = METHODS["gpcbf"](env, **TINY)
    b = wrapped.safety_filter.barrier
    ref = oracle_reference(env.unwrapped.world, b.grid2d, env.unwrapped.dynamics, b.config)
    assert list(ref.safe.shape) == rec["oracle_reference"]["grid_shape"] == [51, 51, 16, 11]
    assert ref.value(np.array([*env.unwrapped.world.start[:2], 0.0, 0.5])) > 0
    snap = rec["snapshots"][-1]
    mask = decode_mask(snap["mask"])
    assert mask.shape == (51, 51) and mask.any() and snap["extent"] == [0.0, 10.0, 0.0, 10.0]


class _Brake(gym.ActionWrapper):
    """Full brake, no turn: the robot never moves (a stuck method)."""

    def action(self, action):
        return np.array([-1.0, 0.0], dtype=np.float32)


def test_time_budget_and_stall_end_a_stuck_method():
    register_method("brake", lambda env, **kw: _Brake(env))
    try:
        rec = run_spec(EpisodeSpec(method="brake", env="SimpleNav", seed=0, max_time=10.0, stall_time=2.0, reference=False))
        assert rec["termination"] == "stalled" and rec["sim_time_s"] == pytest.approx(2.0, abs=0.3)
        assert rec["goals_reached"] == 0 and rec["distance_m"] == 0.0
        assert rec["series"]["h_true"][0] is None and rec["certified"]["coverage"][0] is None
        rec = run_spec(EpisodeSpec(method="brake", env="SimpleNav", seed=0, max_time=1.0, stall_time=None, reference=False))
        assert rec["termination"] == "time_budget" and rec["sim_time_s"] == pytest.approx(1.0)
    finally:
        METHODS.pop("brake")
    with pytest.raises(ValueError, match="max_time"):
        EpisodeSpec(method="none", max_time=0.0)


@pytest.mark.slow
def test_bench_command_writes_results_table_and_figures(tmp_path, capsys):
    argv = ["bench", "--methods", "none", "gpcbf_paper", "--envs", "SimpleNav", "--seeds", "0", "--max-time", "5",
            "--config", "map_resolution=0.2", "--config", "n_theta=16", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    recs = data["records"]
    assert [(r["method"], r["seed"]) for r in recs] == [("none", 0), ("gpcbf_paper", 0)]
    assert all("error" not in r and r["sim_time_s"] == pytest.approx(5.0) for r in recs)
    assert recs[1]["spec"]["method_config"] == {"map_resolution": 0.2, "n_theta": 16}
    # the reference grid follows the method config also for the filterless method
    assert recs[0]["oracle_reference"]["grid_shape"] == recs[1]["oracle_reference"]["grid_shape"] == [51, 51, 16, 11]
    table = (tmp_path / "table.md").read_text()
    assert "| GP-CBF (paper's bound) | 0/5 |" in table and "| 5/5 | 165 | 63 |" in table and "PD only" in table
    for name in ("fig2_SimpleNav.png", "fig3_SimpleNav.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    assert "GP-CBF (paper's bound)" in capsys.readouterr().out


def test_ablation_cli_grid_sets_lidar_range_and_noise(tmp_path):
    argv = ["ablation", "--method", "none", "--env", "SimpleNav", "--goals", "2", "--ranges", "8", "--noises", "0.01", "0.05",
            "--max-time", "2", "--workers", "1", "--no-reference", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    recs = json.loads((tmp_path / "results.json").read_text())["records"]
    assert [r["spec"]["env_kwargs"]["lidar_noise_std"] for r in recs] == [0.01, 0.05]
    assert all(r["spec"]["env_kwargs"]["lidar_range"] == 8.0 and r["goals_total"] == 2 for r in recs)
    table = (tmp_path / "table2.md").read_text()
    assert "| 8 m, σ = 0.01 | 0/2 |" in table and "| 8 m, σ = 0.05 | 0/2 |" in table
    assert cli.main(["ablation", "--method", "none", "--ranges", "8", "--out", str(tmp_path)]) == 2


def test_a_stopped_sweep_resumes_from_its_journal(tmp_path, monkeypatch):
    from gpcbf_gym.bench import parallel, runner

    argv = ["ablation", "--method", "none", "--env", "SimpleNav", "--goals", "2", "--ranges", "8", "--noises", "0.01", "0.03",
            "0.05", "--max-time", "2", "--workers", "1", "--no-reference", "--no-progress"]
    fresh = tmp_path / "fresh"
    assert cli.main(argv + ["--out", str(fresh)]) == 0
    lines = (fresh / "journal.jsonl").read_text().splitlines()
    assert len(lines) == 3  # one line per finished run, written as it finished

    # a sweep killed after its first run, mid-way through writing the second line
    stopped = tmp_path / "stopped"
    stopped.mkdir()
    (stopped / "journal.jsonl").write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    ran = []
    real = runner.run_spec
    monkeypatch.setattr(runner, "run_spec", lambda spec: ran.append(spec.env_kwargs["lidar_noise_std"]) or real(spec))
    assert cli.main(argv + ["--out", str(stopped), "--resume"]) == 0
    assert ran == [0.03, 0.05]  # only what the journal lacks
    strip = lambda d: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in d["records"]]  # noqa: E731
    res = json.loads((stopped / "results.json").read_text())
    assert strip(res) == strip(json.loads((fresh / "results.json").read_text()))
    assert res["meta"]["runs_from_journal"] == 1
    table = lambda p: (p / "table2.md").read_text().split("\n", 3)[3]  # noqa: E731  (below the header's wall time)
    assert table(stopped) == table(fresh)
    assert "1 taken from journal.jsonl" in (stopped / "table2.md").read_text()
    # a journal of other settings is not reused, and without --resume the journal starts empty
    ran.clear()
    assert cli.main([a if a != "0.05" else "0.07" for a in argv] + ["--out", str(stopped), "--resume"]) == 0
    assert ran == [0.07]
    ran.clear()
    assert cli.main(argv + ["--out", str(stopped)]) == 0
    assert ran == [0.01, 0.03, 0.05] and len((stopped / "journal.jsonl").read_text().splitlines()) == 3
    # a run that failed is run again on resume
    entry = json.loads(lines[2])
    entry["record"] = {**entry["record"], "error": "Traceback ..."}
    (stopped / "journal.jsonl").write_text(lines[0] + "\n" + lines[1] + "\n" + json.dumps(entry) + "\n")
    ran.clear()
    assert cli.main(argv + ["--out", str(stopped), "--resume"]) == 0
    assert ran == [0.05] and "error" not in json.loads((stopped / "results.json").read_text())["records"][2]
    assert parallel.Journal(stopped / "journal.jsonl", resume=True).record(EpisodeSpec(method="none", env="SimpleNav")) is None


def test_run_video_gif_frames(tmp_path):
    from PIL import Image

    gif = tmp_path / "ep.gif"
    argv = ["run", "--method", "none", "--max-time", "1", "--out", str(tmp_path), "--no-progress", "--video", str(gif), "--video-every", "10"]
    assert cli.main(argv) == 0
    with Image.open(gif) as im:
        assert im.n_frames == 5 and im.size[0] == 480  # steps 0, 10, 20, 30, 40
    from gpcbf_gym.bench.plots import VideoRecorder

    with pytest.raises(ValueError, match="gif or .mp4"):
        VideoRecorder(tmp_path / "ep.avi")
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(gym.error.DependencyNotInstalled, match="imageio-ffmpeg"):
            VideoRecorder(tmp_path / "ep.mp4")


def test_factory_import_path_runs_an_unregistered_method():
    spec = EpisodeSpec(method="plain", factory="gpcbf_gym.methods:no_filter", env="SimpleNav", max_time=0.5, reference=False)
    rec = run_spec(spec)
    assert rec["method"] == "plain" and rec["sim_time_s"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="module:attr"):
        run_spec(EpisodeSpec(method="plain", factory="gpcbf_gym.methods", max_time=0.5, reference=False))


def _specs(kind, argv):
    from gpcbf_gym.cli.bench import ablation_specs, bench_specs

    return (bench_specs if kind == "bench" else ablation_specs)(cli.build_parser().parse_args([kind, *argv]))


def test_bench_specs_from_flags():
    # --world replaces the envs' worlds: the episode runs once, not once per --envs entry
    specs = _specs("bench", ["--methods", "none", "--world", "simple_nav_hw", "--seeds", "0"])
    assert len(specs) == 1
    # --map-resolution reaches the filterless method too (its Oracle reference's grid)
    specs = _specs("bench", ["--methods", "none", "gpcbf", "--envs", "SimpleNav", "--seeds", "0", "--map-resolution", "0.2"])
    assert [s.method_config.get("map_resolution") for s in specs] == [0.2, 0.2]
    # ablation: Table II's 7 goals where the world has them, else all
    assert {s.n_goals for s in _specs("ablation", ["--method", "none", "--env", "Warehouse"])} == {7}
    assert {s.n_goals for s in _specs("ablation", ["--method", "none", "--env", "SimpleNav"])} == {None}
    # cutting the goals keeps the env the user named (its id and horizon) in the record
    from gpcbf_gym.bench.runner import make_spec_env

    env = make_spec_env(EpisodeSpec(method="none", env="Warehouse", n_goals=7))
    assert env.spec.id == "gpcbf_gym/Warehouse-v0" and len(env.unwrapped.world.goals) == 7


def test_none_takes_only_the_reference_grid_keys():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    assert METHODS["none"](env, map_resolution=0.2, n_theta=16) is env
    with pytest.raises(TypeError, match="bogus"):
        METHODS["none"](env, bogus=1)


def test_bad_input_is_one_line_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: b\nbounds: [0, 0, 5]\nstart: [1, 1, 0]\ngoals: [[4, 4]]\n")
    assert cli.main(["run", "--world", str(bad), "--max-time", "1", "--no-progress", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "field 'bounds'" in err and "Traceback" not in err
    # a bad --config key fails before any run, naming the key
    assert cli.main(["bench", "--methods", "gpcbf", "--envs", "SimpleNav", "--seeds", "0", "--max-time", "1",
                     "--config", "bogus_key=1", "--out", str(tmp_path), "--no-progress", "--no-reference"]) == 2
    assert "bogus_key" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_failed_runs_say_why_in_the_table():
    rec = {"method": "gpcbf", "env": "gpcbf_gym/SimpleNav-v0", "world": "SimpleNav", "seed": 0,
           "error": "Traceback (most recent call last):\n  ...\nTypeError: GPCBF got unknown config keys: ['x']\n"}
    table = table1_markdown([_rec("none", "SimpleNav", 0, 1, 5, 10.0, 3.0), rec])
    assert "gpcbf on gpcbf_gym/SimpleNav-v0 seed 0: TypeError: GPCBF got unknown config keys: ['x']" in table
