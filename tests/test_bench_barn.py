"""``gpcbf-gym bench --barn``: the BARN suite as a bench mode — its specs, the BARN recorder, the
table and its difficulty bins, the narrowest-passage measure, the journal resume and bad input —
on 2 s episodes of the unfiltered planner and on hand-made records."""
import json

import numpy as np
import pytest

from gpcbf_gym import cli
from gpcbf_gym.bench import runner
from gpcbf_gym.cli import bench as cli_bench
from gpcbf_gym.bench.recorders import BarnRecorder
from gpcbf_gym.bench.spec import EpisodeSpec
from gpcbf_gym.bench.runner import run_spec
from gpcbf_gym.bench.tables import BARN_SPARE_BINS, barn_spare_bin, barn_summary, barn_table_markdown
from gpcbf_gym.worlds import JACKAL_RADIUS, Box, World, barn_path_length, barn_world, widest_passage_radius
from gpcbf_gym.worlds.barn import BARN_WORLD_COUNT, barn_score, barn_widest_radius

PNG = b"\x89PNG\r\n\x1a\n"
FAST = ["--methods", "none", "--policy", "planner", "--max-time", "2", "--workers", "1", "--no-progress"]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("GPCBF_GYM_CACHE", str(tmp_path_factory.getbasetemp() / "gpcbf_cache"))


def _specs(*argv):
    return cli_bench.bench_specs(cli.build_parser().parse_args(["bench", *argv]))


# --- the specs -----------------------------------------------------------------------------------
def test_every_6th_gives_50_specs_per_method_under_the_challenges_rules():
    specs = _specs("--barn", "0-299:6", "--methods", "none", "gpcbf", "--policy", "planner")
    assert len(specs) == 100
    for method in ("none", "gpcbf"):
        mine = [s for s in specs if s.method == method]
        assert [s.env_kwargs["world_index"] for s in mine] == list(range(0, 300, 6))
    s = specs[0]
    assert (s.env, s.label, s.max_time, s.stall_time, s.reference, s.n_goals, s.policy) == (
        "gpcbf_gym/BARN-v0", "barn", 100.0, None, False, None, "planner")
    assert s.env_kwargs == {"lidar_beams": 360, "world_index": 0}
    # each (world, method, seed) once: the journal tells them apart by their specs
    from gpcbf_gym.bench.parallel import Journal

    assert len({Journal.key(s) for s in specs}) == 100
    # a stall time shorter than the time limit is kept, a shorter budget too; seeds multiply
    specs = _specs("--barn", "5-9", "--methods", "none", "--stall-time", "30", "--max-time", "60", "--seeds", "0", "1",
                   "--reference")
    assert len(specs) == 10 and {s.stall_time for s in specs} == {30.0} and {s.max_time for s in specs} == {60.0}
    assert all(s.reference for s in specs)
    assert len(_specs("--barn", "all", "--methods", "none")) == BARN_WORLD_COUNT


@pytest.mark.parametrize("argv, match", [
    (["--barn", "0", "--generated", "forest:1"], "--barn and --generated exclude each other"),
    (["--barn", "0", "--world", "simple_nav"], "--barn and --world exclude each other"),
    (["--barn", "0", "--envs", "SimpleNav"], "--barn and --envs exclude each other"),
    (["--barn", "0", "--goals", "1"], "--barn and --goals exclude each other"),
    (["--barn", "0-300"], "--barn: .*300 is outside 0–299"),
    (["--barn", "zero"], "--barn: .*cannot read 'zero'"),
    (["--barn", "9-5"], "--barn: .*empty range"),
    (["--barn", "0", "--max-time", "150"], r"--max-time with --barn must be in \(0, 100\]"),
])
def test_bad_barn_input_is_one_line(argv, match, tmp_path, capsys):
    with pytest.raises(SystemExit, match=match):
        _specs(*argv, "--methods", "none")
    assert cli.main(["bench", *argv, "--methods", "none", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gpcbf-gym bench: error: --") and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "results.json").exists()


def test_help_names_barn_with_an_example():
    bench = next(a for a in cli.build_parser()._actions if hasattr(a, "choices") and a.choices and "bench" in a.choices)
    text = " ".join(bench.choices["bench"].format_help().split())
    assert "--barn SPEC" in text and "'0-299:6'" in text and "barn_solved.png" in text
    assert "gpcbf-gym bench --barn 0-299:6" in text and "(None: SimpleNav Warehouse;" in text


# --- the recorder --------------------------------------------------------------------------------
def test_a_short_barn_run_records_the_barn_fields():
    spec = EpisodeSpec(method="none", env="gpcbf_gym/BARN-v0", env_kwargs={"world_index": 30, "lidar_beams": 60},
                       max_time=2.0, stall_time=None, reference=False, policy="planner", label="barn")
    rec = run_spec(spec)
    json.dumps(rec)
    assert rec["world"] == "barn-30" and rec["label"] == "barn" and rec["termination"] == "time_budget"
    assert (rec["barn_index"], rec["barn_success"], rec["barn_outcome"]) == (30, False, "timeout")
    assert rec["barn_time_s"] == pytest.approx(2.0) and rec["barn_score"] == rec["barn_score_k4"] == 0.0
    assert rec["path_length_m"] == barn_path_length(30) and rec["barn_widest_radius_m"] == barn_widest_radius(30)
    assert rec["filter_steps"] == 0 and rec["distance_m"] > 0.2 and rec["collisions"] == 0
    # on another env the recorder adds only the filter's step count (none here: no filter)
    other = run_spec(EpisodeSpec(method="none", env="SimpleNav", max_time=0.25, reference=False))
    assert not any(k.startswith("barn_") for k in other) and other["filter_steps"] == 0


def test_the_recorder_reads_the_last_barn_info_and_counts_filter_steps():
    def barn(success=False, collided=False, t=10.0):
        return {"world_index": 6, "success": success, "collided": collided, "time_s": t, "path_length_m": 12.0,
                "score": barn_score(success, t, 12.0), "score_k4": barn_score(success, t, 12.0, k=4)}

    rec = BarnRecorder()
    rec.reset(None, {"barn": barn(t=0.0)})
    rec.step(None, {"barn": barn(t=5.0), "safety_filter": {"fallback": False}}, 1, False)
    rec.step(None, {"barn": barn(t=10.0), "safety_filter": {"fallback": True}}, 2, False)
    rec.step(None, {"barn": barn(success=True, t=15.0)}, 3, True)
    out = rec.fields(None, {}, 3)
    # OT = 12 m / 2 m/s = 6 s; T = 15 s: k = 2 → 6 / 15, k = 4 → 6 / 24
    assert out["barn_outcome"] == "success" and out["barn_success"] and out["filter_steps"] == 2
    assert out["barn_score"] == pytest.approx(0.4) and out["barn_score_k4"] == pytest.approx(0.25)
    rec.step(None, {"barn": barn(collided=True, t=16.0)}, 4, True)
    assert rec.fields(None, {}, 4)["barn_outcome"] == "collision"
    empty = BarnRecorder()  # another env: only the filter's steps
    empty.reset(None, {})
    empty.step(None, {"safety_filter": {"fallback": False}}, 1, False)
    empty.step(None, {}, 2, True)
    assert empty.fields(None, {}, 2) == {"filter_steps": 1}


# --- the table -----------------------------------------------------------------------------------
def _rec(method, index, outcome, t=20.0, widest=0.40, fallbacks=0, steps=0, clearance=0.05, seed=0):
    success = outcome == "success"
    length = barn_path_length(index)
    return {"method": method, "policy": "planner", "seed": seed, "world": f"barn-{index}", "label": "barn",
            "barn_index": index, "barn_success": success, "barn_outcome": outcome,
            "barn_score": barn_score(success, t, length), "barn_score_k4": barn_score(success, t, length, k=4),
            "barn_widest_radius_m": widest, "fallbacks": fallbacks, "filter_steps": steps,
            "min_clearance_m": clearance, "collisions": int(outcome == "collision"), "goals_reached": int(success),
            "goals_total": 1}


def test_barn_table_numbers_on_hand_made_records():
    r = JACKAL_RADIUS
    recs = [
        _rec("gpcbf", 0, "success", t=10.0, widest=r + 0.02, fallbacks=3, steps=400, clearance=0.01),  # bin < 0.05
        _rec("gpcbf", 6, "collision", widest=r + 0.07, fallbacks=5, steps=600, clearance=-0.002),  # 0.05–0.10
        _rec("gpcbf", 12, "timeout", t=100.0, widest=r + 0.30, fallbacks=2, steps=4000),  # ≥ 0.15
        _rec("gpcbf", 18, "success", t=60.0, widest=r + 0.12, steps=1000),  # 0.10–0.15
        _rec("none", 0, "success", t=30.0, widest=r + 0.02),
        _rec("none", 6, "timeout", t=100.0, widest=r + 0.07),
        {"method": "gpcbf", "seed": 0, "env": "gpcbf_gym/BARN-v0", "error": "Traceback ...\nValueError: boom",
         "spec": {"env_kwargs": {"world_index": 24}}},
    ]
    rows = {row["method"]: row for row in barn_summary(recs)}
    g = rows["gpcbf"]
    assert (g["worlds"], g["episodes"], g["success"], g["collision"], g["timeout"]) == (4, 4, 2, 1, 1)
    assert (g["success_pct"], g["collision_pct"], g["timeout_pct"]) == (50.0, 25.0, 25.0)
    s2 = [barn_score(True, 10.0, barn_path_length(0)), barn_score(True, 60.0, barn_path_length(18))]
    s4 = [barn_score(True, 10.0, barn_path_length(0), k=4), barn_score(True, 60.0, barn_path_length(18), k=4)]
    assert s2[0] == 0.5 and s4[0] == 0.25  # 10 s is under 2·OT: the best score on both scales
    assert g["score_mean"] == pytest.approx(sum(s2) / 4) and g["score_k4_mean"] == pytest.approx(sum(s4) / 4)
    assert g["fallbacks_per_1000"] == pytest.approx(1000.0 * 10 / 6000) and g["min_clearance_m"] == -0.002
    assert [b["spare"] for b in g["bins"]] == ["< 0.05 m", "0.05–0.10 m", "0.10–0.15 m", "≥ 0.15 m"]
    assert [(b["worlds"], b["success_pct"], b["collision_pct"]) for b in g["bins"]] == [
        (1, 100.0, 0.0), (1, 0.0, 100.0), (1, 100.0, 0.0), (1, 0.0, 0.0)]
    n = rows["none"]
    assert n["fallbacks_per_1000"] is None and [b["spare"] for b in n["bins"]] == ["< 0.05 m", "0.05–0.10 m"]
    assert n["score_mean"] == pytest.approx(barn_score(True, 30.0, barn_path_length(0)) / 2)

    md = barn_table_markdown(recs)
    row = next(line for line in md.splitlines() if line.startswith("| GP-CBF (ours) + planner |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[1:6] == ["4", "4", "50.0 % (2)", "25.0 % (1)", "25.0 % (1)"]
    assert cells[6:] == [f"{sum(s2) / 4:.3f}", f"{sum(s4) / 4:.3f}", "1.7 (10)", "-0.0020"]
    assert "| planner only (no filter) | 2 | 2 | 50.0 % (1) | 0.0 % (0) | 50.0 % (1) |" in md and "| – |" in md
    assert "| 0.05–0.10 m | GP-CBF (ours) + planner | 1 | 0.0 % (0) | 100.0 % (1) | 0.0 % (0) |" in md
    assert "**BARN** (4 of 300 worlds, indices 0–18; seeds 0)" in md
    assert "- gpcbf on BARN world 24 seed 0: ValueError: boom" in md


def test_barn_table_rows_per_footprint():
    """The same method with the Jackal's box and with the disk: two rows, the box's labelled."""
    r = JACKAL_RADIUS
    recs = [_rec("oracle", 0, "success", t=20.0, widest=r + 0.02), _rec("oracle", 6, "timeout", widest=r + 0.07),
            {**_rec("oracle", 0, "success", t=20.0, widest=r + 0.02), "footprint": {"name": "jackal", "vertices": []}},
            {**_rec("oracle", 6, "success", t=30.0, widest=r + 0.07), "footprint": {"name": "jackal", "vertices": []}}]
    rows = {row["footprint"]: row for row in barn_summary(recs)}
    assert (rows[""]["success"], rows["jackal"]["success"]) == (1, 2)
    md = barn_table_markdown(recs)
    assert "| Oracle + planner [jackal] | 2 | 2 | 100.0 % (2) |" in md and "| Oracle + planner | 2 | 2 | 50.0 % (1) |" in md


def test_spare_bins_edges():
    assert BARN_SPARE_BINS == (0.05, 0.10, 0.15)
    assert [barn_spare_bin(v) for v in (-0.01, 0.0499, 0.05, 0.0999, 0.1, 0.15, 0.9)] == [
        "< 0.05 m", "< 0.05 m", "0.05–0.10 m", "0.05–0.10 m", "0.10–0.15 m", "≥ 0.15 m", "≥ 0.15 m"]


# --- the narrowest passage -----------------------------------------------------------------------
def _gap_world(gap):
    half = (6.0 - gap) / 2.0  # two walls from the room's sides, ``gap`` m apart in the middle
    return World(name="gap", bounds=(0.0, 0.0, 6.0, 6.0), start=(3.0, 1.0, 1.57), goals=((3.0, 5.0),),
                 obstacles=(Box((half / 2.0, 3.0), (half, 0.4)), Box((6.0 - half / 2.0, 3.0), (half, 0.4))))


def test_widest_passage_of_a_known_gap():
    tol = 0.05 * np.sqrt(2.0) / 2.0  # the grid's bound
    assert widest_passage_radius(_gap_world(1.0)) == pytest.approx(0.5, abs=tol)
    assert widest_passage_radius(_gap_world(1.0), resolution=0.02) == pytest.approx(0.5, abs=0.02 * np.sqrt(2.0) / 2.0)
    assert widest_passage_radius(_gap_world(0.8)) == pytest.approx(0.4, abs=tol)
    # a closed wall: no disk gets through; an empty room: the start's own distance to the walls bounds it
    assert widest_passage_radius(_gap_world(1e-9)) == 0.0
    empty = World(name="empty", bounds=(0.0, 0.0, 6.0, 6.0), start=(3.0, 1.0, 0.0), goals=((3.0, 5.0),))
    assert widest_passage_radius(empty) == pytest.approx(1.0, abs=tol)
    with pytest.raises(ValueError, match="resolution"):
        widest_passage_radius(empty, resolution=0.0)


def test_shipped_barn_passages_are_the_measure_and_match_the_known_facts():
    data = json.loads((runner.Path(cli_bench.__file__).parents[1] / "worlds" / "data" / "barn"
                       / "barn_passages.json").read_text())
    for i in (0, 299):  # the shipped value is the function's on the shipped grid
        assert barn_widest_radius(i) == pytest.approx(widest_passage_radius(barn_world(i), data["resolution_m"]), abs=1e-4)
    r = np.array([barn_widest_radius(i) for i in range(BARN_WORLD_COUNT)])
    # every world has a passage for the robot disk; quartiles as measured independently (0.387 / 0.538)
    assert r.min() > JACKAL_RADIUS and 0.36 < r.min() < 0.38
    q1, med, q3 = np.percentile(r, [25, 50, 75])
    assert q1 == pytest.approx(0.387, abs=0.02) and med == pytest.approx(0.445, abs=0.02) and q3 == pytest.approx(0.538, abs=0.02)
    assert int(np.sum(r - JACKAL_RADIUS < 0.15)) == 191


# --- the command, its files and the journal ------------------------------------------------------
def test_bench_barn_writes_table_figure_and_resumes_from_its_journal(tmp_path, monkeypatch, capsys):
    out = tmp_path / "fresh"
    assert cli.main(["bench", "--barn", "0,30", *FAST, "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert [r["barn_index"] for r in data["records"]] == [0, 30] and all(r["barn_outcome"] == "timeout" for r in data["records"])
    assert data["summary"][0]["method"] == "none" and data["summary"][0]["worlds"] == 2
    table = (out / "barn.md").read_text()
    assert "| planner only (no filter) | 2 | 2 | 0.0 % (0) | 0.0 % (0) | 100.0 % (2) | 0.000 | 0.000 | – |" in table
    assert (out / "barn_solved.png").read_bytes()[:8] == PNG
    assert "**BARN** (2 of 300 worlds" in capsys.readouterr().out
    lines = (out / "journal.jsonl").read_text().splitlines()
    assert len(lines) == 2 and [json.loads(line)["spec"]["env_kwargs"]["world_index"] for line in lines] == [0, 30]

    # stopped after world 0: a resume runs only world 30, and the records are the fresh run's
    stopped = tmp_path / "stopped"
    stopped.mkdir()
    (stopped / "journal.jsonl").write_text(lines[0] + "\n")
    ran = []
    real = runner.run_spec
    monkeypatch.setattr(runner, "run_spec", lambda spec: ran.append(spec.env_kwargs["world_index"]) or real(spec))
    assert cli.main(["bench", "--barn", "0,30", *FAST, "--no-plots", "--out", str(stopped), "--resume"]) == 0
    assert ran == [30] and not (stopped / "barn_solved.png").exists()
    strip = lambda d: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in d["records"]]  # noqa: E731
    res = json.loads((stopped / "results.json").read_text())
    assert strip(res) == strip(data) and res["meta"]["runs_from_journal"] == 1
    # another world list reuses the worlds the journal has
    ran.clear()
    assert cli.main(["bench", "--barn", "0,30,60", *FAST, "--no-plots", "--out", str(stopped), "--resume"]) == 0
    assert ran == [60]
