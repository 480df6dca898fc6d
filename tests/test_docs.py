"""The documentation: the README's front-door commands and links, and the generated performance page.

``benchmarks/report.py`` is tested on canned benchmark output (the key names each script prints),
not by running the benchmarks: rendering must put every number beside the command that made it.
"""
from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _report():
    spec = importlib.util.spec_from_file_location("gpcbf_report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


report = _report()

MACHINE = {"cpu": "Test CPU 9000", "cores": 2, "os": "Linux 6", "python": "3.11.9", "numpy": "2.1.0",
           "jax": "0.10.0", "jaxlib": "0.10.0", "osqp": "1.1.3"}

_CLOSED_RUN = {"env": "gpcbf_gym/SimpleNav-v0", "map_hz": 10.0, "refine_hz": 3.0, "sim_s": 60.0, "wall_s": 6.1,
               "realtime_factor": 9.87, "init_s": 7.2, "map_s": 4.9, "refine_s": 0.5, "filter_s": 0.22,
               "env_and_rest_s": 1.0, "map_updates": 600, "full_map_updates": 180, "refine_updates": 180,
               "goals_reached": 4, "goals_total": 5, "min_clearance_m": 0.24, "collisions": 0}
_BUDGET_RUN = {"env": "gpcbf_gym/Warehouse-v0", "map_hz": 2.0, "refine_hz": 3.0, "lazy_map": True, "sim_s": 30.0,
               "map_ticks": 60, "full_map_updates": 60, "mapper_host_ms": 35.0, "gp_kernels_ms": 24.5,
               "refine_ms": 66.0, "filter_ms": 4.0, "env_ms": 21.0, "total_ms": 150.4, "host_thread_ms": 60.0,
               "cores": 2, "bhm_update_ms": 20.0, "bhm_features_ms": 6.0, "max_realtime_factor": 13.29}
_SUMMARY = {"median_us": 32.5, "p90_us": 59.0, "p99_us": 120.0, "median_us_nominal_steps": 20.0,
            "median_us_qp_steps": 40.0, "qp_share": 0.56}

_FP = {"reset_s": 10.3, "map_ms_per_update": 23.7, "constraint_ms": 0.65, "refine_ms_per_update": 8.1,
       "refine_window_ms": 35.0, "filter_us_median": 168.0}
CANNED = {
    "env_speed": {"steps_per_s": {"gpcbf_gym/SimpleNav-v0@360": 5182.3, "gpcbf_gym/SimpleNav-v0@1024": 2920.0},
                  "scan_ms": {"gpcbf_gym/SimpleNav-v0@360": 0.14, "gpcbf_gym/SimpleNav-v0@1024": 0.28}, "steps": 5000},
    "refine_speed": {"config": {"xy_resolution": 0.1, "n_theta": 24, "n_v": 11, "substeps_per_update": 10,
                                "window_m": 8.0},
                     "simplenav_grid": {"shape": [101, 101, 24, 11], "points": 2692924},
                     "ours_full": {"s_per_substep": 0.0028, "Mpts_per_s": 978.0, "per_call_overhead_s": 0.009},
                     "bandwidth": {"copy_GBps": 14.4, "floor_s_per_substep": 0.0022, "floor_Mpts_per_s": 1203.0,
                                   "ours_over_floor": 1.27},
                     "hj_low": {"s_per_substep": 0.26, "Mpts_per_s": 10.3},
                     "hj_high": {"s_per_substep": 0.824, "Mpts_per_s": 3.3}, "speedup_vs_hj_low": 95.0,
                     "update_simplenav": {"s_per_update": 0.0206}, "update_warehouse": {"s_per_update": 0.0238},
                     "warehouse_over_simplenav": 1.16, "lookup_us": 5.9,
                     "targets": {"speedup_vs_hj_low>=20": True, "within_3x_floor": True}},
    "mapper_rate": {"benchmark": "mapper_rate", "beams": 360, "scans": 40, "resolution_m": 0.1,
                    "SimpleNav": {"updates_per_s": 52.04, "median_update_ms": 18.5, "p95_update_ms": 23.8,
                                  "first_update_s_incl_jit": 3.1, "mean_refits_per_update": 2.0,
                                  "query_grid_points_per_s": 1.6e7, "query_model_points_per_s": 2e5,
                                  "unsound_share": 0.0008, "certified_free_share": 0.61,
                                  "per_mapper": {"gp_sdf": {"median_update_ms": 18.5},
                                                 "occupancy_edt": {"median_update_ms": 3.5},
                                                 "isdf": {"median_update_ms": 118.0}}},
                    "target_hz": 50, "meets_target": True},
    "filter_latency": {"benchmark": "filter_latency", "steps": 1200, "median_us": 32.5, "isolated": _SUMMARY,
                       "in_loop": {**_SUMMARY, "median_us": 91.0, "median_us_right_after_an_update": 154.0,
                                   "median_us_other_steps": 68.0},
                       "lookup_median_us": 6.1, "target_median_us": 50.0, "meets_target": True},
    "closed_loop": {"benchmark": "closed_loop", "resolution_m": 0.1, "runs": [_CLOSED_RUN],
                    "targets_realtime_factor": {"gpcbf_gym/SimpleNav-v0": 20.0, "gpcbf_gym/Warehouse-v0": 10.0},
                    "meets_targets": False},
    "cpu_budget": {"benchmark": "cpu_budget", "resolution_m": 0.1, "runs": [_BUDGET_RUN]},
    "train_throughput": {"benchmark": "train_throughput", "filter_config": {"map_resolution": 0.2}, "n_envs": 4,
                         "beams": 90,
                         "unfiltered": {"decisions": 4096, "vec_env": "dummy", "wall_s": 3.8, "decisions_per_s": 1083.3,
                                        "episodes": 19, "collisions": 12, "interventions": 0},
                         "filtered": {"decisions": 4096, "vec_env": "dummy", "wall_s": 34.4, "decisions_per_s": 119.0,
                                      "episodes": 16, "collisions": 0, "interventions": 6400},
                         "ratio_filtered_to_unfiltered": 0.11,
                         "filtered_breakdown": {"decisions": 2000, "env_steps": 8000, "resets": 9, "wall_s": 11.7,
                                                "seconds": {"reset": 4.56, "map_updates": 4.12},
                                                "share": {"reset": 0.389, "map_updates": 0.353},
                                                "ms_per_env_step": 1.463}},
    "reset_training": {"benchmark": "world_change_reset", "kinds": ["forest", "rooms"], "preset": "training",
                       "beams": 90, "methods": {"gpcbf": {"worlds": [{}] * 20, "first_reset_s": 3.7,
                                                          "later_reset_s_median": 0.44, "later_reset_s_max": 1.06,
                                                          "compiles_first_world": 18, "compiles_later_worlds": 0,
                                                          "uncertified_starts": [], "substeps_median": 940.0,
                                                          "substeps_max": 3000, "unconverged_starts": [3]}}},
    "barn_sweep": {"benchmark": "barn_sweep", "barn": "all", "policy": "planner", "workers": 2, "resumed": False,
                   "target_min_all_300": 45.0, "meets_target": False,
                   "runs": [{"method": "gpcbf", "episodes": 300, "sweep_wall_min": 46.2, "episode_wall_s_mean": 18.3,
                             "episodes_wall_over_workers_min": 45.75, "projected_all_300_min": 46.2, "successes": 9,
                             "contacts": 0, "fallbacks": 41}]},
    "footprint_cost": {"benchmark": "footprint_cost", "world": 0, "seconds": 20.0, "disk": _FP,
                       "jackal": {**_FP, "constraint_ms": 25.3, "map_ms_per_update": 30.6},
                       "jackal_over_disk": {"constraint_ms": 38.91, "map_ms_per_update": 1.29}}
}


def _record(name: str, result: dict | None = None, error: str | None = None) -> dict:
    entry = next(e for e in report.ENTRIES if e.name == name)
    rec = {"name": name, "script": entry.script, "label": entry.label, "command": " ".join(entry.argv(False)),
           "quick": False, "machine": MACHINE, "wall_s": 12.0}
    if result is not None:
        rec["result"] = result
    if error is not None:
        rec["error"] = error
    return rec


def _records() -> list[dict]:
    return [_record(name, CANNED[name]) for name in CANNED]


def test_the_page_puts_every_number_beside_its_command_and_names_the_machine():
    page = report.render_page(_records())
    for name in CANNED:
        entry = next(e for e in report.ENTRIES if e.name == name)
        assert f"`{' '.join(entry.argv(False))}`" in page, name
    # the machine, and one number from each benchmark, as the tables render them
    assert "Test CPU 9000" in page and "| 2 |" in page and "0.10.0" in page
    for number in ("5,182", "0.14 / 0.28", "95×", "1.16", "52.0", "0.08 %", "118.0", "32.5", "154",
                   "**9.9×**", "180 / 600", "4/5", "**150**", "13.3× on 2", "1,083", "**0.110**", "39 %",
                   "| 0.44 |", "**46.2**", "| 940 / 3,000 | 1 |", "**38.91×**", "| 25.30 |"):
        assert number in page, number
    for target in ("filtered >= 0.5× unfiltered: not met", "training preset: median reset <= 0.3 s: not met",
                   "no compiles after the first world: met", "all 300 worlds <= 45 min per method: not met"):
        assert target in page, target
    # the section order is the page's, and the generator is named so nobody edits the page by hand
    titles = re.findall(r"^## (.+)$", page, flags=re.M)
    assert titles == ["Machine", "Env", "Refine engine", "GP-SDF mapper", "Filter step", "Closed loop", "CPU budget",
                      "Training behind the filter", "Reset on a new world", "Footprint", "BARN sweep"]
    assert "python benchmarks/report.py" in page
    assert "Smoke run" not in page
    # no dates on the page
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", page)


def test_a_failed_or_quick_run_is_shown_as_such():
    recs = _records()
    recs[0] = _record("env_speed", error="exit status 1: ImportError: no module named pymunk")
    recs[1] = {**recs[1], "quick": True, "command": "python benchmarks/refine_speed.py --quick"}
    page = report.render_page(recs)
    assert "**failed**, exit status 1: ImportError" in page
    assert "steps/s, 360 beams" not in page  # no table for a run without a result
    assert "Smoke run" in page and "`python benchmarks/refine_speed.py --quick` (quick)" in page


def test_several_variants_of_one_script_share_its_table():
    eager = _record("closed_loop_eager_map", {**CANNED["closed_loop"], "meets_targets": None,
                                              "runs": [{**_CLOSED_RUN, "realtime_factor": 7.3}]})
    page = report.render_page([_record("closed_loop", CANNED["closed_loop"]), eager])
    table = page.split("## Closed loop", 1)[1]
    assert "| `default` |" in table and "| `--eager-map` |" in table and "**7.3×**" in table
    assert "SimpleNav >= 20× (paper's setting): not met" in table


def test_main_renders_stored_json_and_only_reruns_what_it_names(tmp_path):
    stored = tmp_path / "performance.json"
    stored.write_text(json.dumps(_records()))
    out = tmp_path / "performance.md"
    assert report.main(["--render-only", "--json", str(stored), "--out", str(out)]) == 0
    assert out.read_text() == report.render_page(_records())
    with pytest.raises(SystemExit, match="unknown benchmark nope"):
        report.main(["--only", "nope", "--json", str(stored), "--out", str(out)])
    with pytest.raises(SystemExit, match="does not exist"):
        report.main(["--render-only", "--json", str(tmp_path / "missing.json"), "--out", str(out)])


def test_every_entry_passes_flags_its_script_declares():
    for entry in report.ENTRIES:
        source = (ROOT / "benchmarks" / f"{entry.script}.py").read_text()
        for flag in {*entry.args, *entry.quick_args}:
            if flag.startswith("--"):
                assert f'"{flag}"' in source, f"{entry.name}: {entry.script}.py has no {flag}"
    assert len({e.name for e in report.ENTRIES}) == len(report.ENTRIES)


def test_quick_runs_each_script_once_and_only_runs_what_it_names():
    quick = report._select(None, quick=True)
    assert sorted(e.script for e in quick) == sorted({e.script for e in report.ENTRIES})
    assert len(report._select(None)) == len(report.ENTRIES)
    assert [e.name for e in report._select(["closed_loop_eager_map"], quick=True)] == ["closed_loop_eager_map"]
    assert {e.script for e in report._select(["cpu_budget"])} == {"cpu_budget"} and len(report._select(["cpu_budget"])) > 1


def test_machine_info_names_cpu_cores_and_versions():
    info = report.machine_info()
    assert info["cores"] >= 1 and info["cpu"]
    assert re.match(r"\d+\.\d+", info["python"]) and re.match(r"\d+\.\d+", info["numpy"])


# ------------------------------------------------------------------------------------------------
# README and docs/


README = (ROOT / "README.md").read_text()


def test_readme_is_short_and_keeps_the_front_door_commands():
    assert len(README.splitlines()) <= 200
    assert "pip install -e . && gpcbf-gym run" in README
    assert 'pip install torch==2.13.0 && pip install -e ".[test,train,ros]" && python -m pytest' in README
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python -m pip install torch==2.13.0" in ci and 'python -m pip install -e ".[test,train,ros]"' in ci
    assert re.search(r"^python -m pytest$", ci, flags=re.M)  # CI runs every tier
    assert 'python -m pytest -m "not slow"' in README


def test_readme_and_docs_link_only_to_files_that_exist_and_carry_no_dates_or_hashes():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert {p.name for p in pages} >= {"README.md", "design.md", "guarantees.md", "results.md", "performance.md"}
    for page in pages:
        text = page.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if target.startswith(("http://", "https://")):
                continue
            assert (page.parent / target).exists(), f"{page.name} links to missing {target}"
        assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), f"{page.name} carries a date"
        assert not re.search(r"\bcommit [0-9a-f]{7,40}\b|\bat [0-9a-f]{7}\b", text), f"{page.name} names a commit"


# ------------------------------------------------------------------------------------------------
# the API reference (docs/build_api.py, pdoc)


def test_api_reference_builds_and_lists_the_public_names(tmp_path):
    """Two pages of ``python docs/build_api.py``, through pdoc's Python API. ``gpcbf_gym.barriers``
    imports RefinedBarrier lazily (a module ``__getattr__``), which pdoc alone would leave off the page."""
    pytest.importorskip("pdoc")
    spec = importlib.util.spec_from_file_location("gpcbf_build_api", ROOT / "docs" / "build_api.py")
    build_api = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build_api)
    assert {"gpcbf_gym.wrappers", "gpcbf_gym.envs", "gpcbf_gym.methods", "gpcbf_gym.filters", "gpcbf_gym.mapping",
            "gpcbf_gym.worlds"} <= set(build_api.MODULES)

    documented, skipped = build_api.build(tmp_path, ["gpcbf_gym.wrappers", "gpcbf_gym.barriers"])
    assert documented == ["gpcbf_gym.wrappers", "gpcbf_gym.barriers"] and skipped == {}
    wrappers = (tmp_path / "gpcbf_gym" / "wrappers.html").read_text()
    assert 'id="GPCBF"' in wrappers and 'id="filter_timing"' in wrappers
    assert 'id="RefinedBarrier"' in (tmp_path / "gpcbf_gym" / "barriers.html").read_text()
    assert (tmp_path / "index.html").exists()

    # a module whose optional extra is absent is skipped, naming the package; a broken module of ours is an error
    from gymnasium.error import DependencyNotInstalled

    assert build_api._optional_missing(ModuleNotFoundError("No module named 'torch'", name="torch")) == "torch"
    assert build_api._optional_missing(ModuleNotFoundError("no", name="gpcbf_gym.nope")) is None
    try:
        try:
            raise ModuleNotFoundError("No module named 'rclpy'", name="rclpy")
        except ModuleNotFoundError as e:
            raise DependencyNotInstalled("the ROS 2 backend needs the [ros] extra") from e
    except DependencyNotInstalled as e:
        assert build_api._optional_missing(e) == "rclpy"
    # the output folder of the real build is not committed
    assert "docs/api/" in (ROOT / ".gitignore").read_text().splitlines()
