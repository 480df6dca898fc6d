"""Markdown renderers of the paper's Table I (methods × envs) and Table II (GP-CBF under LiDAR
range × noise σ), mean ± std over seeds, with the paper's numbers side by side.

The paper reports one run per cell: goals reached, completion time (s) and distance travelled
(m); where a method failed, its time and distance are those of the episode until it ended. We
add collisions, minimum true clearance and how each episode ended. Time is ``sim_time_s`` at the
end of the episode, i.e. the completion time when every goal was reached; ``†`` marks cells where
some seed did not reach every goal.
"""
from __future__ import annotations

from collections import Counter, defaultdict
import warnings
from typing import Any, Iterable, Optional, Sequence

import numpy as np

from ..methods import METHODS, get_method, method_label

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "paper_table1", "mean_std", "table1_markdown", "table2_markdown"]

def __getattr__(name: str) -> Any:
    # The paper's numbers and the labels live in the method registry (gpcbf_gym.methods); these
    # names read it, so a method registered later appears in them too.
    if name == "PAPER_TABLE1":
        return paper_table1()
    if name == "PAPER_TABLE2":
        return dict(get_method("gpcbf").paper_table2)
    if name == "METHOD_LABELS":
        warnings.warn("gpcbf_gym.bench.tables.METHOD_LABELS is deprecated: use gpcbf_gym.methods.method_label "
                      "or METHODS[name].label", DeprecationWarning, stacklevel=2)
        return {m.name: m.label for m in METHODS.values()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def paper_table1() -> dict[str, dict[str, tuple[int, int, float, float]]]:
    """The paper's Table I from the registry: world → method → (goals reached, goals total,
    completion time s, distance m)."""
    out: dict[str, dict[str, tuple[int, int, float, float]]] = {}
    for m in METHODS.values():
        for world, row in m.paper_table1.items():
            out.setdefault(world, {})[m.name] = row
    return out


def mean_std(values: Sequence[float], fmt: str = "{:.0f}") -> str:
    """``"m ± s"`` (sample std over seeds), ``"m"`` for one value, ``"–"`` for none."""
    vals = [float(v) for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return "–"
    m = float(np.mean(vals))
    if len(vals) == 1:
        return fmt.format(m)
    return f"{fmt.format(m)} ± {fmt.format(float(np.std(vals, ddof=1)))}"


def _goals(records: Sequence[dict]) -> str:
    got = [int(r["goals_reached"]) for r in records]
    total = int(records[0]["goals_total"])
    if len(set(got)) == 1:
        return f"{got[0]}/{total}"
    return f"{mean_std(got, '{:.1f}')} / {total}"


def _ended(records: Sequence[dict]) -> str:
    names = {"all_goals": "all goals", "time_budget": "time budget", "collision": "collision",
             "stalled": "stalled", "truncated": "env horizon", "terminated": "terminated"}
    c = Counter(names.get(r.get("termination", "?"), str(r.get("termination"))) for r in records)
    return ", ".join(k if n == 1 and len(records) == 1 else f"{k} ×{n}" for k, n in c.most_common())


def _row_cells(records: Sequence[dict]) -> list[str]:
    incomplete = any(r["goals_reached"] < r["goals_total"] for r in records)
    dagger = " †" if incomplete else ""
    return [
        _goals(records),
        mean_std([r["sim_time_s"] for r in records]) + dagger,
        mean_std([r["distance_m"] for r in records]),
        mean_std([r["collisions"] for r in records], "{:.1f}" if len(records) > 1 else "{:.0f}"),
        mean_std([r["min_clearance_m"] for r in records], "{:.2f}"),
        _ended(records),
    ]


def _paper_cells(p: Optional[tuple]) -> list[str]:
    if p is None:
        return ["–", "–", "–"]
    return [f"{p[0]}/{p[1]}", f"{p[2]:g}", f"{p[3]:g}"]


def _ok(records: Iterable[dict]) -> list[dict]:
    return [r for r in records if "error" not in r]


def table1_markdown(records: Sequence[dict[str, Any]], methods: Optional[Sequence[str]] = None) -> str:
    """Table I: one section per world, one row per method (mean ± std over seeds).

    :param records: episode records (``runner.run_spec``); records with ``"error"`` are listed
        as failed runs below the table.
    :param methods: row order (default: the registry's order, then any unregistered others).
    """
    by_world: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in _ok(records):
        by_world[r["world"]][r["method"]].append(r)
    lines: list[str] = []
    header = ("| Method | Goals reached | Time (s) | Distance (m) | Collisions | Min clearance (m) | Ended |"
              " Paper: goals | Paper: time (s) | Paper: distance (m) |")
    for world, per_method in by_world.items():
        seeds = sorted({r["seed"] for rs in per_method.values() for r in rs})
        lines.append(f"**{world}** (seeds {', '.join(map(str, seeds))})")
        lines.append("")
        lines.append(header)
        lines.append("|" + "---|" * 10)
        order = list(methods) if methods is not None else (
            [m for m in METHODS if m in per_method] + sorted(m for m in per_method if m not in METHODS))
        for m in order:
            rs = per_method.get(m)
            if not rs:
                continue
            entry = METHODS.get(m)
            paper = None if entry is None else entry.paper_table1.get(world)
            cells = [method_label(m)] + _row_cells(rs) + _paper_cells(paper)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += _footer(records)
    return "\n".join(lines).rstrip() + "\n"


def _footer(records: Sequence[dict]) -> list[str]:
    out = ["Time: simulated seconds until the episode ended (the completion time when every goal was reached);"
           " † some seed did not reach every goal. Ended: all goals / collision / stalled (no motion)"
           " / time budget. Paper: the paper's Table I / II (one run each)."]
    failed = [r for r in records if "error" in r]
    if failed:
        out.append("")
        out.append("Failed runs:")
        out += [f"- {r['method']} on {r['env']} seed {r['seed']}: {_last_line(r['error'])}" for r in failed]
    return out


def _last_line(error: Any) -> str:
    lines = [ln for ln in str(error).strip().splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "(no message)"


def _cell_key(r: dict) -> tuple[float, float]:
    kw = r.get("spec", {}).get("env_kwargs", {})
    return float(kw.get("lidar_range", 30.0)), float(kw.get("lidar_noise_std", 0.05))


def table2_markdown(records: Sequence[dict[str, Any]]) -> str:
    """Table II: one row per (LiDAR range, noise σ) cell, read from each record's env kwargs."""
    cells: dict[tuple[float, float], list[dict]] = defaultdict(list)
    for r in _ok(records):
        cells[_cell_key(r)].append(r)
    if not cells:
        return "No successful runs.\n" + "\n".join(_footer(records)) + "\n"
    any_r = next(iter(cells.values()))[0]
    seeds = sorted({r["seed"] for rs in cells.values() for r in rs})
    lines = [f"**{any_r['world']}**, method {method_label(any_r['method'])} (seeds {', '.join(map(str, seeds))})", "",
             "| Range, noise | Goals reached | Time (s) | Distance (m) | Collisions | Min clearance (m) | Ended |"
             " Paper: goals | Paper: time (s) | Paper: distance (m) |",
             "|" + "---|" * 10]
    for (rng, sigma) in sorted(cells, key=lambda k: (-k[0], k[1])):
        rs = cells[(rng, sigma)]
        entry = METHODS.get(rs[0]["method"])
        paper = None if entry is None else entry.paper_table2.get((rng, sigma))
        lines.append("| " + " | ".join([f"{rng:g} m, σ = {sigma:g}"] + _row_cells(rs) + _paper_cells(paper)) + " |")
    lines.append("")
    lines += _footer(records)
    return "\n".join(lines).rstrip() + "\n"
