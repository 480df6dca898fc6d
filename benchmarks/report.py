"""Run the speed benchmarks and write ``docs/performance.md`` from their JSON.

Every number on the page is the output of a command printed beside it: each benchmark script in
this folder prints one JSON object as its last line, this script runs them (one subprocess each,
one after the other so they do not compete for the cores), keeps the raw JSON in
``docs/performance.json`` and renders the page from it, with the machine it ran on.

    python benchmarks/report.py                      # every benchmark at full size, then the page
    python benchmarks/report.py --quick              # small sizes, each script once: a smoke run
    python benchmarks/report.py --only closed_loop   # rerun some (an entry or a script name); keep the rest
    python benchmarks/report.py --render-only        # rewrite the page from docs/performance.json

Run it on an otherwise idle machine: the benchmarks measure wall time, so anything else running
on the cores shows up in every number.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

__all__ = ["Entry", "ENTRIES", "machine_info", "run_entry", "render_page", "main"]

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Entry:
    """One benchmark run on the page.

    :param name: unique key (``--only`` takes it, or the script's name for all its entries).
    :param script: the file in ``benchmarks/`` (without ``.py``).
    :param args: its arguments at full size.
    :param quick_args: its arguments for ``--quick``.
    :param label: how the run is named in its table (its variant, e.g. ``--eager-map``).
    :param in_quick: part of a ``--quick`` run (the variants are not: a smoke run runs each script once).
    """

    name: str
    script: str
    args: tuple[str, ...] = ()
    quick_args: tuple[str, ...] = ()
    label: str = "default"
    in_quick: bool = True

    def argv(self, quick: bool) -> list[str]:
        """The command line, relative to the repository root."""
        return ["python", f"benchmarks/{self.script}.py", *(self.quick_args if quick else self.args)]


_SIMPLENAV = ("--envs", "gpcbf_gym/SimpleNav-v0")
_CHEAPER = ("--config", "window_m=5", "substeps_per_update=5")
_CHEAPEST = ("--config", "window_m=5", "substeps_per_update=5", "free_samples_per_beam=3", "near_samples_per_beam=2")

#: Everything the page shows, in page order. A cheaper method setting is a variant of the same
#: script (``--config``), so what it would allow is measured with the same code as the default.
ENTRIES: tuple[Entry, ...] = (
    Entry("env_speed", "env_speed", ("--steps", "5000"), ("--steps", "500")),
    Entry("refine_speed", "refine_speed", (), ("--quick",)),
    Entry("mapper_rate", "mapper_rate", ("--scans", "40"), ("--scans", "6")),
    Entry("filter_latency", "filter_latency", ("--seconds", "30"), ("--seconds", "4", "--repeats", "1")),
    Entry("filter_latency_no_updates", "filter_latency", ("--seconds", "30", "--no-updates"),
          ("--seconds", "4", "--repeats", "1", "--no-updates"), "--no-updates", in_quick=False),
    Entry("closed_loop", "closed_loop", ("--seconds", "60"), ("--seconds", "4")),
    Entry("closed_loop_eager_map", "closed_loop", ("--seconds", "60", "--eager-map"),
          ("--seconds", "4", "--eager-map"), "--eager-map", in_quick=False),
    Entry("closed_loop_coarse", "closed_loop", ("--seconds", "60", "--resolution", "0.2"),
          ("--seconds", "4", "--resolution", "0.2"), "--resolution 0.2", in_quick=False),
    Entry("closed_loop_cheaper", "closed_loop", ("--seconds", "60", *_SIMPLENAV, *_CHEAPER),
          ("--seconds", "4", *_SIMPLENAV, *_CHEAPER), " ".join(_CHEAPER), in_quick=False),
    Entry("closed_loop_cheapest", "closed_loop", ("--seconds", "60", *_SIMPLENAV, *_CHEAPEST),
          ("--seconds", "4", *_SIMPLENAV, *_CHEAPEST), " ".join(_CHEAPEST), in_quick=False),
    Entry("cpu_budget", "cpu_budget", ("--seconds", "30"), ("--seconds", "4")),
    Entry("cpu_budget_eager_map", "cpu_budget", ("--seconds", "30", "--eager-map"),
          ("--seconds", "4", "--eager-map"), "--eager-map", in_quick=False),
    Entry("cpu_budget_cheaper", "cpu_budget", ("--seconds", "30", *_SIMPLENAV, *_CHEAPER),
          ("--seconds", "4", *_SIMPLENAV, *_CHEAPER), " ".join(_CHEAPER), in_quick=False),
    Entry("cpu_budget_cheapest", "cpu_budget", ("--seconds", "30", *_SIMPLENAV, *_CHEAPEST),
          ("--seconds", "4", *_SIMPLENAV, *_CHEAPEST), " ".join(_CHEAPEST), in_quick=False),
    Entry("train_throughput", "train_throughput", (), ("--decisions", "512", "--breakdown-decisions", "100")),
    Entry("reset_training", "world_change_reset", ("--training", "--methods", "gpcbf"),
          ("--training", "--methods", "gpcbf", "--worlds", "3", "--steps", "5"), "--training"),
    Entry("reset_paper", "world_change_reset", ("--methods", "gpcbf", "--worlds", "4"),
          ("--methods", "gpcbf", "--worlds", "2", "--steps", "5", "--kinds", "forest"), "paper preset", in_quick=False),
    Entry("footprint_cost", "footprint_cost", ("--seconds", "20"), ("--seconds", "3")),
    # the longest entry by far (one method over the 300 worlds): `--only barn_sweep` reruns it alone
    Entry("barn_sweep", "barn_sweep", ("--barn", "all", "--methods", "gpcbf", "--out", "runs/barn_sweep"),
          ("--barn", "0", "--methods", "gpcbf", "--max-time", "5", "--out", "runs/barn_sweep_quick")),
)


# --------------------------------------------------------------------------------------------
# running


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(module: str) -> str:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:  # not installed: say so on the page rather than fail the report
        return "not installed"


def machine_info() -> dict[str, Any]:
    """The machine the benchmarks run on: CPU model, cores, Python and the numeric libraries."""
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "osqp": _version("osqp"),
    }


def _last_json(stdout: str) -> dict:
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line:
            return json.loads(line)
    raise ValueError("no output")


def run_entry(entry: Entry, quick: bool, timeout_s: float) -> dict[str, Any]:
    """Run one benchmark and return its record: the command, its JSON or its error, the wall time.

    :param entry: what to run.
    :param quick: use ``entry.quick_args``.
    :param timeout_s: wall-clock limit of the subprocess.
    """
    argv = entry.argv(quick)
    record: dict[str, Any] = {"name": entry.name, "script": entry.script, "label": entry.label,
                              "command": " ".join(argv), "quick": quick, "machine": machine_info()}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, *argv[1:]], cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout_s, env={**os.environ, "PYTHONPATH": str(ROOT)})
    except subprocess.TimeoutExpired:
        record["error"] = f"timed out after {timeout_s:g} s"
        return record
    record["wall_s"] = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["(no output)"]
        record["error"] = f"exit status {proc.returncode}: {tail[0]}"
        return record
    try:
        record["result"] = _last_json(proc.stdout)
    except ValueError as exc:
        record["error"] = f"the last line of its output is not a JSON object ({exc})"
    return record


# --------------------------------------------------------------------------------------------
# rendering


def _f(x: Any, digits: int = 1, scale: float = 1.0) -> str:
    """A number for a table cell; '–' when the benchmark did not report it."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float)):
        return "–"
    v = x * scale
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    return f"{v:.{digits}f}"


def _pct(x: Any, digits: int = 2) -> str:
    return "–" if not isinstance(x, (int, float)) else f"{100 * x:.{digits}f} %"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _short_env(env_id: str) -> str:
    return env_id.split("/")[-1].removesuffix("-v0")


def _env_speed(recs: list[dict]) -> list[str]:
    r = recs[0]["result"]
    sps, scan = r.get("steps_per_s", {}), r.get("scan_ms", {})
    envs = list(dict.fromkeys(k.rsplit("@", 1)[0] for k in sps))
    rows = [[_short_env(e), _f(sps.get(f"{e}@360"), 0), _f(sps.get(f"{e}@1024"), 0),
             f"{_f(scan.get(f'{e}@360'), 2)} / {_f(scan.get(f'{e}@1024'), 2)}"] for e in envs]
    return _table(["env", "steps/s, 360 beams", "steps/s, 1024 beams", "scan ms (360 / 1024)"], rows)


def _refine_speed(recs: list[dict]) -> list[str]:
    r = recs[0]["result"]
    cfg, grid = r.get("config", {}), r.get("simplenav_grid", {})
    ours, bw = r.get("ours_full", {}), r.get("bandwidth", {})
    rows = [["ours (fused JAX kernel)", _f(ours.get("s_per_substep"), 4), _f(ours.get("Mpts_per_s"), 0)]]
    for acc in ("low", "high"):
        hj = r.get(f"hj_{acc}")
        if isinstance(hj, dict):
            rows.append([f'hj_reachability "{acc}"', _f(hj.get("s_per_substep"), 4), _f(hj.get("Mpts_per_s"), 1)])
    rows.append([f"memory-bandwidth floor (12 B/point at {_f(bw.get('copy_GBps'), 1)} GB/s copy)",
                 _f(bw.get("floor_s_per_substep"), 4), _f(bw.get("floor_Mpts_per_s"), 0)])
    shape = " × ".join(str(n) for n in grid.get("shape", [])) or "–"
    out = [f"One Euler substep of eq. (18) on the SimpleNav grid ({shape} = {_f(grid.get('points'), 0)} points, "
           f"{cfg.get('xy_resolution', '–')} m), every solver on the same grid, dynamics and scheme order.", ""]
    out += _table(["", "s / substep", "M points/s"], rows)
    us, uw = r.get("update_simplenav", {}), r.get("update_warehouse", {})
    out += ["", *_table(["quantity", "value"], [
        ["speed-up over hj_reachability \"low\"", f"{_f(r.get('speedup_vs_hj_low'), 0)}×"],
        ["ours / bandwidth floor", f"{_f(bw.get('ours_over_floor'), 2)}×"],
        [f"fixed cost per kernel call (`per_call_overhead_s`: a call of {ours.get('per_call_overhead_substeps', 2)} "
         "substeps, an upper bound)", f"{_f(ours.get('per_call_overhead_s'), 1, 1e3)} ms"],
        [f"scheduled refine update ({cfg.get('substeps_per_update', '–')} substeps, "
         f"{cfg.get('window_m', '–')} m window), SimpleNav", f"{_f(us.get('s_per_update'), 1, 1e3)} ms"],
        ["the same in the 30 × 50 m Warehouse", f"{_f(uw.get('s_per_update'), 1, 1e3)} ms"],
        ["Warehouse / SimpleNav update", f"{_f(r.get('warehouse_over_simplenav'), 2)}"],
        ["value + gradient lookup", f"{_f(r.get('lookup_us'), 1)} µs"],
    ])]
    return out + _targets(r.get("targets"))


def _mapper_rate(recs: list[dict]) -> list[str]:
    r = recs[0]["result"]
    worlds = [w for w in ("SimpleNav", "Warehouse") if isinstance(r.get(w), dict)]
    rows = [[w, _f(r[w].get("updates_per_s"), 1), _f(r[w].get("median_update_ms"), 1), _f(r[w].get("p95_update_ms"), 1),
             _f(r[w].get("first_update_s_incl_jit"), 1), _f(r[w].get("mean_refits_per_update"), 1),
             _pct(r[w].get("unsound_share")), _pct(r[w].get("certified_free_share"), 1),
             f"{_f(r[w].get('query_grid_points_per_s'), 1, 1e-6)} / {_f(r[w].get('query_model_points_per_s'), 2, 1e-6)}"]
            for w in worlds]
    out = [f"GP-SDF updates with a {r.get('beams', '–')}-beam scan on the {r.get('resolution_m', '–')} m grid, "
           f"{r.get('scans', '–')} scans along a collision-free path (σ = 0.05 m); the first update (JIT) apart.", ""]
    out += _table(["world", "updates/s", "median ms", "p95 ms", "first update s", "local GPs refitted / update",
                   "unsound nodes", "certified free", "queries M/s (grid / model)"], rows)
    per = [(w, r[w]["per_mapper"]) for w in worlds if isinstance(r[w].get("per_mapper"), dict)]
    if per:
        names = list(per[0][1])
        out += ["", "Every mapper on the same scans (median ms per update):", ""]
        out += _table(["world", *names], [[w, *(_f(p.get(n, {}).get("median_update_ms"), 1) for n in names)]
                                          for w, p in per])
    if "target_hz" in r:
        out += _targets({f"updates_per_s>={r['target_hz']}": r.get("meets_target")})
    return out


def _filter_latency(recs: list[dict]) -> list[str]:
    rows = []
    for rec in recs:
        r = rec["result"]
        for part in ("isolated", "in_loop"):
            s = r.get(part, {})
            rows.append([f"`{rec['label']}`", part.replace("_", " "), _f(s.get("median_us"), 1),
                         _f(s.get("median_us_nominal_steps"), 1), _f(s.get("median_us_qp_steps"), 1),
                         _f(s.get("p90_us"), 0), _f(s.get("p99_us"), 0), _pct(s.get("qp_share"), 0),
                         _f(s.get("median_us_right_after_an_update"), 0), _f(s.get("median_us_other_steps"), 0)])
    out = _table(["run", "timed", "median µs", "u_nom already safe", "QP solved", "p90", "p99", "QP share",
                  "right after an update", "other steps"], rows)
    first = recs[0]["result"]
    out += ["", f"Value + gradient lookup alone: {_f(first.get('lookup_median_us'), 1)} µs (median)."]
    return out + _targets({f"isolated median <= {_f(first.get('target_median_us'), 0)} µs": first.get("meets_target")})


def _runs(recs: list[dict]) -> list[tuple[dict, dict]]:
    return [(rec, run) for rec in recs for run in rec["result"].get("runs", [])]


def _closed_loop(recs: list[dict]) -> list[str]:
    rows = []
    for rec, r in _runs(recs):
        rows.append([f"`{rec['label']}`", f"{_short_env(r['env'])}, {rec['result'].get('resolution_m', '–')} m",
                     f"{_f(r.get('map_hz'), 0)} / {_f(r.get('refine_hz'), 0)}", f"**{_f(r.get('realtime_factor'), 1)}×**",
                     _f(r.get("sim_s"), 0), _f(r.get("init_s"), 1), _f(r.get("map_s"), 2), _f(r.get("refine_s"), 2),
                     _f(r.get("filter_s"), 2), _f(r.get("env_and_rest_s"), 2),
                     f"{r.get('full_map_updates', '–')} / {r.get('map_updates', '–')}", str(r.get("refine_updates", "–")),
                     f"{r.get('goals_reached', '–')}/{r.get('goals_total', '–')}", str(r.get("collisions", "–")),
                     _f(r.get("min_clearance_m"), 2)])
    out = _table(["run", "world, grid", "map / refine Hz", "× real time", "sim s", "start s", "mapping s", "refine s",
                  "filter s", "env + rest s", "maps built / scans", "refines", "goals", "collisions",
                  "min clearance m"], rows)
    base = next((rec["result"] for rec in recs if rec["result"].get("meets_targets") is not None), None)
    if base is not None:
        t = base.get("targets_realtime_factor", {})
        out += _targets({f"{_short_env(k)} >= {v:g}× (paper's setting)": all(
            r["realtime_factor"] >= v for r in base.get("runs", []) if r["env"] == k) for k, v in t.items()
            if any(r["env"] == k for r in base.get("runs", []))})
    return out


def _cpu_budget(recs: list[dict]) -> list[str]:
    rows = []
    for rec, r in _runs(recs):
        rows.append([f"`{rec['label']}`", _short_env(r["env"]), _f(r.get("mapper_host_ms"), 0),
                     _f(r.get("bhm_update_ms"), 0), _f(r.get("bhm_features_ms"), 0), _f(r.get("gp_kernels_ms"), 0),
                     _f(r.get("refine_ms"), 0), _f(r.get("filter_ms"), 1), _f(r.get("env_ms"), 0),
                     f"**{_f(r.get('total_ms'), 0)}**", _f(r.get("host_thread_ms"), 0),
                     f"{r.get('full_map_updates', '–')} / {r.get('map_ticks', '–')}",
                     f"{_f(r.get('max_realtime_factor'), 1)}× on {r.get('cores', '–')}"])
    return _table(["run", "world", "mapper (host)", "of it BHM update", "BHM features", "GP kernels", "refine",
                   "filter", "env + rest", "total", "host thread", "maps built / scans", "at most"], rows)


def _train_throughput(recs: list[dict]) -> list[str]:
    r = recs[0]["result"]
    unf, fil = r.get("unfiltered", {}), r.get("filtered", {})
    rows = [[name, str(run.get("vec_env", "–")), _f(run.get("decisions_per_s"), 1), _f(run.get("wall_s"), 1),
             str(run.get("episodes", "–")), str(run.get("collisions", "–")), str(run.get("interventions", "–"))]
            for name, run in (("unfiltered", unf), ("behind GP-CBF", fil))]
    out = [f"PPO on RandomNav (forest and rooms), {r.get('n_envs', '–')} sub-envs, {r.get('beams', '–')} beams, "
           f"the training preset `{json.dumps(r.get('filter_config', {}))}`.", ""]
    out += _table(["run", "vector env", "decisions/s", "wall s", "episodes", "collisions", "interventions"], rows)
    out += ["", f"Filtered / unfiltered: **{_f(r.get('ratio_filtered_to_unfiltered'), 3)}**."]
    b = r.get("filtered_breakdown")
    if isinstance(b, dict):
        sec, share = b.get("seconds", {}), b.get("share", {})
        out += ["", f"Where one filtered sub-env's wall time goes ({b.get('decisions', '–')} random-action decisions, "
                    f"{b.get('env_steps', '–')} env steps, {b.get('resets', '–')} resets on new worlds, "
                    f"{_f(b.get('ms_per_env_step'), 2)} ms per env step):", ""]
        out += _table(["part", "s", "share"], [[k.replace("_", " "), _f(sec.get(k), 2), _pct(share.get(k), 0)]
                                                 for k in sec])
    ratio = r.get("ratio_filtered_to_unfiltered")
    return out + _targets({"filtered >= 0.5× unfiltered": None if ratio is None else ratio >= 0.5})


def _world_change_reset(recs: list[dict]) -> list[str]:
    rows, targets = [], {}
    for rec in recs:
        r = rec["result"]
        for name, m in r.get("methods", {}).items():
            rows.append([f"`{rec['label']}`", name, str(r.get("beams", "–")), ", ".join(r.get("kinds", [])),
                         str(len(m.get("worlds", []))), _f(m.get("first_reset_s"), 2), _f(m.get("later_reset_s_median"), 2),
                         _f(m.get("later_reset_s_max"), 2), str(m.get("compiles_first_world", "–")),
                         str(m.get("compiles_later_worlds", "–")), str(len(m.get("uncertified_starts", []))),
                         f"{_f(m.get('substeps_median'), 0)} / {_f(m.get('substeps_max'), 0)}",
                         str(len(m.get("unconverged_starts", [])))])
            if r.get("preset") == "training" and name == "gpcbf":
                med = m.get("later_reset_s_median")
                targets["training preset: median reset <= 0.3 s"] = None if med is None else med <= 0.3
                targets["no compiles after the first world"] = m.get("compiles_later_worlds") == 0
    out = _table(["run", "method", "beams", "kinds", "worlds", "first reset s", "later resets: median s", "max s",
                  "compiles, first world", "compiles, later worlds", "uncertified starts",
                  "convergence substeps (median / max)", "stopped at the cap"], rows)
    return out + _targets(targets)


def _barn_sweep(recs: list[dict]) -> list[str]:
    rows, r0 = [], recs[0]["result"]
    for rec in recs:
        for run in rec["result"].get("runs", []):
            rows.append([run["method"], str(run.get("episodes", "–")), _f(run.get("sweep_wall_min"), 1),
                         _f(run.get("episode_wall_s_mean"), 1), _f(run.get("episodes_wall_over_workers_min"), 1),
                         f"**{_f(run.get('projected_all_300_min'), 1)}**", str(run.get("successes", "–")),
                         str(run.get("contacts", "–")), str(run.get("fallbacks", "–"))])
    out = [f"`--barn {r0.get('barn', '–')}` behind `--policy {r0.get('policy', '–')}`, {r0.get('workers', '–')} workers"
           + (" (resumed: the sweep's wall time counts only what this run did)" if r0.get("resumed") else "") + ".", ""]
    out += _table(["method", "episodes", "sweep min", "mean episode s", "episodes' wall / workers, min",
                   "all 300 worlds, min", "goals", "episodes with a contact", "QP fallbacks"], rows)
    return out + _targets({f"all 300 worlds <= {_f(r0.get('target_min_all_300'), 0)} min per method":
                           r0.get("meets_target")})


def _footprint_cost(recs: list[dict]) -> list[str]:
    r = recs[0]["result"]
    keys = (("reset_s", "reset s", 2, 1.0), ("map_ms_per_update", "map update ms", 2, 1.0),
            ("constraint_ms", "ℓ alone (set_constraint) ms", 2, 1.0),
            ("refine_ms_per_update", "refine update ms", 2, 1.0), ("refine_window_ms", "windowed refine ms", 2, 1.0),
            ("filter_us_median", "filter call µs (median)", 1, 1.0))
    rows = [[label, _f(r["disk"].get(k), d), _f(r["jackal"].get(k), d), f"**{_f(r['jackal_over_disk'].get(k), 2)}×**"]
            for k, label, d, _ in keys]
    out = [f"BARN world {r.get('world', '–')}, {_f(r.get('seconds'), 0)} simulated s each, the same seed and steps.", ""]
    return out + _table(["", "disk", "Jackal box", "box / disk"], rows)


def _targets(targets: Optional[dict]) -> list[str]:
    if not targets:
        return []
    items = [f"{k}: {'met' if v else 'not met' if v is not None else '–'}" for k, v in targets.items()]
    return ["", "Targets: " + "; ".join(items) + "."]


@dataclass(frozen=True)
class _Section:
    script: str
    title: str
    intro: str
    render: Callable[[list[dict]], list[str]]


_SECTIONS: tuple[_Section, ...] = (
    _Section("env_speed", "Env", "Raw `NavEnv` steps per second: random actions, no rendering, no filter.", _env_speed),
    _Section("refine_speed", "Refine engine",
             "The fused kernel of eq. (18) against hj_reachability, and the windowed update whose cost does not "
             "grow with the map (the Warehouse / SimpleNav ratio). The fixed cost per kernel call is XLA's copies "
             "around the substep loop, not substeps. The copy bandwidth the floor is computed from varies between "
             "runs, so read the ratio to the floor with that in mind.", _refine_speed),
    _Section("mapper_rate", "GP-SDF mapper",
             "One update per scan: BHM update, marching squares, Log-GPIS refits of the changed local cells, "
             "eq. (15) on the changed nodes. *Unsound nodes*: share of map nodes where ℓ exceeds the true clearance. "
             "The paper ran GP-SDF at 10 Hz (SimpleNav) and 2 Hz (Warehouse) on an i7 with a GPU.",
             _mapper_rate),
    _Section("filter_latency", "Filter step",
             "The 40 Hz path of a GP-CBF PD episode in SimpleNav: lookup of h and ∇h, L_f h / L_g h, the OSQP QP and "
             "its verification. *Isolated*: the episode's calls replayed back to back (what one call costs). *In "
             "loop*: the same calls timed inside the episode, each right after an env step, which evicts the "
             "filter's code and data from the caches; `--no-updates` maps and refines only at reset, so its in-loop "
             "number shows the env step's effect alone.", _filter_latency),
    _Section("closed_loop", "Closed loop",
             "A full GP-CBF PD episode at the paper's rates (40 Hz control, refine at 3 Hz, map at 10 Hz in SimpleNav "
             "and 2 Hz in the Warehouse). The split leaves out the start (first scan, JIT compiles, initial "
             "convergence: *start s*). `--eager-map` builds every scan's map instead of only those a refine reads; "
             "`--config …` runs a cheaper method setting (a smaller refine window, fewer substeps, fewer samples "
             "per beam), measured here, not used by default, since the robot reaches fewer goals with it.",
             _closed_loop),
    _Section("cpu_budget", "CPU budget",
             "The same episodes with every part waited for on its own, so nothing overlaps: CPU milliseconds per "
             "simulated second. *At most* is 1000 / max(total / cores, host thread): even with perfect overlap the "
             "loop needs that much wall time per simulated second. On an otherwise idle machine a kernel waited for "
             "alone gets every core, so the bound is optimistic. The work is what every scan or refine tick needs: "
             "the BHM update of every scan at the map rate (two EM iterations of conjugate gradients over the "
             "scan's samples × basis functions) and its features, the refine updates of the window around the "
             "robot (with the copy into the lookup's host mirror), and the surface, contours and eq. (15) of the "
             "maps a refine reads. A smaller window, fewer substeps or fewer samples per beam (the `--config` "
             "rows) cut it, but they change the method, not its implementation: compare the goals column of the "
             "closed-loop rows with the same flags.", _cpu_budget),
    _Section("train_throughput", "Training behind the filter",
             "Training steps (policy decisions of 4 env steps) per second with and without the filter, on the same "
             "task, policy and seed, in one run; then one filtered sub-env under random actions with its wall time "
             "split into the filter's resets on new worlds (the first map and the convergence of h), the scheduled "
             "map updates and refines, the per-step filter call and the rest (physics, LiDAR, the task).",
             _train_throughput),
    _Section("world_change_reset", "Reset on a new world",
             "The filter reset on consecutive new `RandomNav-v0` worlds: the first scan's map and the convergence "
             "of h on the certified region (Algorithm 1, line 2), with the XLA compiles counted. The first world "
             "pays the compiles; the grids are sized by the env's fixed `map_bounds`, so the later ones compile "
             "nothing. The convergence is most of a reset: its substeps are set by how slowly h settles "
             "(max |Δh| < 1e-4 per substep), and each sweeps the refine windows that tile the certified box.",
             _world_change_reset),
    _Section("footprint_cost", "Footprint",
             "GP-CBF behind the planner with the Jackal's 0.508 × 0.430 m box against the 0.3328 m disk, one run. "
             "The box's ℓ(x, y, θ) is built from the map on every map update a refine reads (24 headings, one "
             "cover of six disks each), so the map update pays for it. The refine and the filter call run the same "
             "kernels on the same grid shapes, so their box / disk ratios are this run's spread (the two run one "
             "after the other in one process, the disk first).",
             _footprint_cost),
    _Section("barn_sweep", "BARN sweep",
             "One method over the BARN worlds behind the planner, as `gpcbf-gym bench --barn` runs it (one episode "
             "per world, 100 simulated s at most). *All 300 worlds* is the sweep's own wall time when it ran all "
             "300, else its episodes' mean scaled to 300 worlds over the workers.", _barn_sweep),
)


def _machine_lines(machine: dict) -> list[str]:
    return _table(["CPU", "cores", "OS", "Python", "numpy", "jax", "jaxlib", "osqp"],
                  [[str(machine.get(k, "–")) for k in ("cpu", "cores", "os", "python", "numpy", "jax", "jaxlib", "osqp")]])


def render_page(records: Sequence[dict]) -> str:
    """The Markdown page for benchmark records (as :func:`run_entry` returns them).

    :param records: one per entry; a record with ``"error"`` is shown as a failed run.
    """
    by_script: dict[str, list[dict]] = {}
    for rec in records:
        by_script.setdefault(rec["script"], []).append(rec)
    machines = []
    for rec in records:
        if rec.get("machine") and rec["machine"] not in machines:
            machines.append(rec["machine"])
    lines = ["# Performance", "",
             "<!-- Generated by `python benchmarks/report.py`; edit the script, not this page. -->", "",
             "Every number below is the output of the command above its table (each benchmark prints one JSON object "
             "as its last line; the raw objects are in `docs/performance.json`). Regenerate the page with "
             "`python benchmarks/report.py` on an otherwise idle machine, or one section with `--only NAME`. "
             "Absolute numbers belong to the machine; ratios measured within one run travel better.", ""]
    if any(rec.get("quick") for rec in records):
        lines += ["> **Smoke run** (`--quick`, or some sections): small sizes and short episodes, so start-up costs "
                  "weigh more and the numbers are not the ones to quote. Sections run that way say so.", ""]
    lines += ["## Machine", ""]
    for m in machines:
        lines += _machine_lines(m) + [""]
    if len(machines) > 1:
        lines += ["(The sections ran on more than one machine; each names its own CPU.)", ""]
    known = {s.script for s in _SECTIONS}
    for section in _SECTIONS:
        recs = by_script.get(section.script)
        if not recs:
            continue
        lines += [f"## {section.title}", "", section.intro, ""]
        for rec in recs:
            note = " (quick)" if rec.get("quick") else ""
            if len(machines) > 1:
                note += f" on {rec.get('machine', {}).get('cpu', '?')}"
            wall = f", {rec['wall_s']:.0f} s" if isinstance(rec.get("wall_s"), (int, float)) else ""
            lines.append(f"- `{rec['command']}`{note}{wall}" + (f": **failed**, {rec['error']}" if "error" in rec else ""))
        ok = [rec for rec in recs if "result" in rec and "error" not in rec]
        lines.append("")
        if ok:
            lines += section.render(ok) + [""]
    for script in by_script:
        if script not in known:
            raise ValueError(f"no section renders the benchmark {script!r}")
    return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------------------------
# command line


def _select(only: Optional[Sequence[str]], quick: bool = False) -> list[Entry]:
    if not only:
        return [e for e in ENTRIES if e.in_quick or not quick]
    names = {e.name for e in ENTRIES} | {e.script for e in ENTRIES}
    unknown = [n for n in only if n not in names]
    if unknown:
        raise SystemExit(f"report.py: unknown benchmark {', '.join(unknown)}; known: {', '.join(e.name for e in ENTRIES)}")
    return [e for e in ENTRIES if e.name in only or e.script in only]


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (fewer scans, steps, seconds): a smoke run")
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    help="run only these entries (or every entry of these scripts); the others keep their stored JSON")
    ap.add_argument("--render-only", action="store_true", help="run nothing; rewrite the page from the stored JSON")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md", help="the page")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "performance.json", help="the stored raw JSON")
    ap.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit per benchmark, s")
    args = ap.parse_args(argv)
    stored: dict[str, dict] = {}
    if args.json.exists():
        stored = {rec["name"]: rec for rec in json.loads(args.json.read_text())}
    elif args.render_only:
        raise SystemExit(f"report.py: {args.json} does not exist; run the benchmarks first")
    if args.only is None and not args.render_only:
        stored = {}  # a full run replaces every entry
    order = {e.name: i for i, e in enumerate(ENTRIES)}

    def write() -> list[dict]:  # after every benchmark, so a long run that stops keeps what it measured
        records = sorted(stored.values(), key=lambda rec: order.get(rec["name"], len(order)))
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(records, indent=1) + "\n")
        args.out.write_text(render_page(records))
        return records

    failed = 0
    if not args.render_only:
        for entry in _select(args.only, args.quick):
            print(f"[report] {' '.join(entry.argv(args.quick))}", file=sys.stderr, flush=True)
            rec = run_entry(entry, args.quick, args.timeout)
            failed += "error" in rec
            print(f"[report]   {rec.get('error') or 'ok'} ({rec.get('wall_s', 0):.0f} s)", file=sys.stderr, flush=True)
            stored[entry.name] = rec
            write()
    records = write()
    print(f"[report] wrote {args.out} ({len(records)} runs, {failed} failed)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
