"""Markdown renderers of the paper's Table I (methods × envs) and Table II (GP-CBF under LiDAR
range × noise σ), mean ± std over seeds, with the paper's numbers side by side.

The paper reports one run per cell: goals reached, completion time (s) and distance travelled
(m); where a method failed, its time and distance are those of the episode until it ended. We
add success (episodes with every goal and no collision, count/total), collisions, minimum true
clearance, filter interventions, the completion-time ratio to the Oracle behind the same policy
on the same seed, and how each episode ended. A row is a (method, nominal policy) pair; a policy
other than the paper's PD is named in the row's label. :func:`aggregate` gives the same numbers
as data (``results.json``'s ``summary``); std is the sample standard deviation (ddof = 1).

:func:`goal_table_markdown` is the goal-completion benchmark on generated worlds: one section per
world kind. Time is ``sim_time_s`` at the
end of the episode, i.e. the completion time when every goal was reached; ``†`` marks cells where
some seed did not reach every goal.

:func:`barn_table_markdown` is the BARN suite (``bench --barn``; :func:`barn_summary` gives its
numbers as data): per method, success, collision and timeout shares, the mean BARN score on both
scales, fallbacks per 1,000 filter steps and the smallest clearance, then the same per difficulty
bin (:data:`BARN_SPARE_BINS`: the clearance each world's narrowest passage leaves the robot).
"""
from __future__ import annotations

from collections import Counter, defaultdict
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

from ..methods import METHODS, get_method, method_label
from ..policies import DEFAULT_POLICY, policy_label

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "paper_table1", "mean_std", "stats", "success", "oracle_ratios",
           "aggregate", "table1_markdown", "table2_markdown", "goal_table_markdown", "BARN_SPARE_BINS", "barn_spare_bin",
           "barn_summary", "barn_table_markdown", "policy_summary", "policy_table_markdown"]

def __getattr__(name: str) -> Any:
    # The paper's numbers and the labels live in the method registry (gpcbf_gym.methods); these
    # names read it, so a method registered later appears in them too.
    if name == "PAPER_TABLE1":
        return paper_table1()
    if name == "PAPER_TABLE2":
        return dict(get_method("gpcbf_paper").paper_table2)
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


def _policy(r: dict) -> str:
    return str(r.get("policy") or DEFAULT_POLICY)


def _row_label(method: str, policy: str) -> str:
    if policy == DEFAULT_POLICY:
        return method_label(method)
    if method == "none":
        return f"{policy_label(policy)} only (no filter)"
    return f"{method_label(method)} + {policy_label(policy)}"


def stats(values: Iterable[Optional[float]]) -> dict[str, Any]:
    """``{"mean", "std", "n"}`` of the finite values (std: sample, ddof = 1; None for n < 2;
    mean None for n = 0).

    :param values: numbers, None skipped.
    """
    vals = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    n = len(vals)
    return {"mean": float(np.mean(vals)) if n else None,
            "std": float(np.std(vals, ddof=1)) if n > 1 else None, "n": n}


def success(r: dict) -> bool:
    """An episode is a success when it reached every goal without a collision."""
    return int(r["goals_reached"]) >= int(r["goals_total"]) and int(r.get("collisions", 0)) == 0


def _pair_key(r: dict) -> tuple:
    return (r.get("world"), r.get("seed"), _policy(r), r.get("label"))


def oracle_ratios(records: Sequence[dict]) -> dict[int, float]:
    """``id(record)`` → its completion time over the Oracle's (method ``oracle``) on the same
    world, seed, policy and label, where both reached every goal."""
    ok = _ok(records)
    oracle = {_pair_key(r): r.get("completion_time_s") for r in ok if r["method"] == "oracle"}
    out = {}
    for r in ok:
        t, t_ref = r.get("completion_time_s"), oracle.get(_pair_key(r))
        if t is not None and t_ref:
            out[id(r)] = float(t) / float(t_ref)
    return out


def _row_cells(records: Sequence[dict], ratios: Optional[dict[int, float]] = None) -> list[str]:
    incomplete = any(r["goals_reached"] < r["goals_total"] for r in records)
    dagger = " †" if incomplete else ""
    ratio = [ratios.get(id(r)) for r in records] if ratios is not None else []
    return [
        _goals(records),
        f"{sum(success(r) for r in records)}/{len(records)}",
        mean_std([r["sim_time_s"] for r in records]) + dagger,
        mean_std([r["distance_m"] for r in records]),
        mean_std([r["collisions"] for r in records], "{:.1f}" if len(records) > 1 else "{:.0f}"),
        mean_std([r["min_clearance_m"] for r in records], "{:.2f}"),
        mean_std([r.get("interventions") for r in records]),
        mean_std(ratio, "{:.2f}") + (f" ({sum(v is not None for v in ratio)})" if len(records) > 1 and any(v is not None for v in ratio) else ""),
        _ended(records),
    ]


_ROW_HEADER = ("Goals reached | Success | Time (s) | Distance (m) | Collisions | Min clearance (m) | Interventions |"
               " Time / Oracle | Ended | Paper: goals | Paper: time (s) | Paper: distance (m) |")
_ROW_COLUMNS = 13


def aggregate(records: Sequence[dict[str, Any]], by: Sequence[str] = ("world", "method", "policy")) -> list[dict[str, Any]]:
    """Per group of ``by`` (default world × method × policy) over its seeds: ``episodes``,
    ``success`` (count), ``goals_total`` and :func:`stats` of ``goals_reached``,
    ``completion_time_s`` (episodes with every goal), ``sim_time_s``, ``distance_m``,
    ``min_clearance_m``, ``interventions``, ``collisions`` and ``time_ratio_to_oracle``; and the
    paper's Table I row (``paper``: goals, total, time, distance) where the registry has one.
    Failed runs (``"error"``) are left out.

    :param records: episode records. :param by: the record keys that form a group.
    """
    ratios = oracle_ratios(records)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in _ok(records):
        groups[tuple(_policy(r) if k == "policy" else r.get(k) for k in by)].append(r)
    out = []
    for key, rs in groups.items():
        row: dict[str, Any] = dict(zip(by, key))
        row.update(episodes=len(rs), success=sum(success(r) for r in rs), seeds=sorted({r["seed"] for r in rs}),
                   goals_total=int(rs[0]["goals_total"]))
        for k in ("goals_reached", "completion_time_s", "sim_time_s", "distance_m", "min_clearance_m",
                  "interventions", "collisions"):
            row[k] = stats(r.get(k) for r in rs)
        row["time_ratio_to_oracle"] = stats(ratios.get(id(r)) for r in rs)
        entry = METHODS.get(rs[0]["method"])
        paper = None if entry is None else entry.paper_table1.get(rs[0].get("world"))
        row["paper"] = None if paper is None else list(paper)
        out.append(row)
    return out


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
    ratios = oracle_ratios(records)
    by_world: dict[str, dict[tuple[str, str], list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in _ok(records):
        by_world[r["world"]][(r["method"], _policy(r))].append(r)
    lines: list[str] = []
    header = "| Method | " + _ROW_HEADER
    for world, per_row in by_world.items():
        seeds = sorted({r["seed"] for rs in per_row.values() for r in rs})
        lines.append(f"**{world}** (seeds {', '.join(map(str, seeds))})")
        lines.append("")
        lines.append(header)
        lines.append("|" + "---|" * _ROW_COLUMNS)
        present = {m for m, _ in per_row}
        order = list(methods) if methods is not None else (
            [m for m in METHODS if m in present] + sorted(m for m in present if m not in METHODS))
        for m in order:
            for (method, policy), rs in sorted(per_row.items(), key=lambda kv: kv[0][1] != DEFAULT_POLICY):
                if method != m:
                    continue
                entry = METHODS.get(m)
                paper = None if entry is None or policy != DEFAULT_POLICY else entry.paper_table1.get(world)
                cells = [_row_label(m, policy)] + _row_cells(rs, ratios) + _paper_cells(paper)
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += _footer(records)
    return "\n".join(lines).rstrip() + "\n"


def _footer(records: Sequence[dict]) -> list[str]:
    out = ["Mean ± sample std over seeds. Success: episodes with every goal and no collision."
           " Time: simulated seconds until the episode ended (the completion time when every goal was reached);"
           " † some seed did not reach every goal. Time / Oracle: completion time over the Oracle's behind the"
           " same policy on the same seed (seeds where both reached every goal, their count in brackets)."
           " Ended: all goals / collision / stalled (no motion) / time budget."
           " Paper: the paper's Table I / II (one run each, the PD controller)."]
    out += _failed_runs(records, lambda r: r["env"])
    return out


def _failed_runs(records: Sequence[dict], where: Callable[[dict], str]) -> list[str]:
    """The lines that list the records with an ``"error"``: a blank line, a heading, one line each
    (``where(record)`` names the world)."""
    failed = [r for r in records if "error" in r]
    if not failed:
        return []
    return ["", "Failed runs:"] + [f"- {r['method']} on {where(r)} seed {r['seed']}: {_last_line(r['error'])}" for r in failed]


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
             "| Range, noise | " + _ROW_HEADER,
             "|" + "---|" * _ROW_COLUMNS]
    for (rng, sigma) in sorted(cells, key=lambda k: (-k[0], k[1])):
        rs = cells[(rng, sigma)]
        entry = METHODS.get(rs[0]["method"])
        paper = None if entry is None or _policy(rs[0]) != DEFAULT_POLICY else entry.paper_table2.get((rng, sigma))
        lines.append("| " + " | ".join([f"{rng:g} m, σ = {sigma:g}"] + _row_cells(rs, None) + _paper_cells(paper)) + " |")
    lines.append("")
    lines += _footer(records)
    return "\n".join(lines).rstrip() + "\n"


def _median(values: Iterable[Optional[float]], fmt: str) -> str:
    vals = [float(v) for v in values if v is not None and np.isfinite(float(v))]
    return fmt.format(float(np.median(vals))) if vals else "–"


def goal_table_markdown(records: Sequence[dict[str, Any]]) -> str:
    """The goal-completion benchmark: one section per generated world kind, one row per
    (method, policy), over its worlds and seeds.

    :param records: episode records with ``world_kind`` (``bench --generated``).
    """
    ratios = oracle_ratios(records)
    by_kind: dict[str, dict[tuple[str, str], list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in _ok(records):
        by_kind[str(r.get("world_kind", r.get("world")))][(r["method"], _policy(r))].append(r)
    lines: list[str] = []
    for kind, per_row in by_kind.items():
        worlds = sorted({r.get("world_seed") for rs in per_row.values() for r in rs}, key=str)
        diffs = sorted({r.get("difficulty") for rs in per_row.values() for r in rs}, key=str)
        seeds = sorted({r["seed"] for rs in per_row.values() for r in rs})
        lines += [f"**{kind}** ({len(worlds)} worlds, difficulty {', '.join(map(str, diffs))},"
                  f" world seeds {worlds[0]}–{worlds[-1]}, seeds {', '.join(map(str, seeds))})", "",
                  "| Method | Episodes | Goals reached | Success | Collisions | Certified-but-unsafe steps | Stalls |"
                  " Median time (s) | Median time / Oracle | Cost | Cost rate (1/s) |",
                  "|" + "---|" * 11]
        order = [m for m in METHODS if any(k[0] == m for k in per_row)] + sorted(
            {k[0] for k in per_row if k[0] not in METHODS})
        for m in order:
            for (method, policy), rs in sorted(per_row.items(), key=lambda kv: kv[0][1]):
                if method != m:
                    continue
                got, total = sum(int(r["goals_reached"]) for r in rs), sum(int(r["goals_total"]) for r in rs)
                unsafe = [r.get("certified_unsafe_steps") for r in rs]
                ratio = [ratios.get(id(r)) for r in rs]
                lines.append("| " + " | ".join([
                    _row_label(m, policy), str(len(rs)),
                    f"{100.0 * got / total:.1f} % ({got}/{total})",
                    f"{sum(success(r) for r in rs)}/{len(rs)}",
                    f"{sum(int(r['collisions']) > 0 for r in rs)}",
                    "–" if all(u is None for u in unsafe) else str(sum(int(u or 0) for u in unsafe)),
                    str(sum(int(r.get("stalls", 0)) for r in rs)),
                    _median([r.get("completion_time_s") for r in rs], "{:.0f}"),
                    _median(ratio, "{:.2f}") + f" ({sum(v is not None for v in ratio)})",
                    mean_std([r.get("cost") for r in rs], "{:.2f}"),
                    mean_std([r.get("cost_rate") for r in rs], "{:.3f}"),
                ]) + " |")
        lines.append("")
    lines += ["Goals reached: share of all goals over the episodes. Success: episodes with every goal and no collision."
              " Collisions: episodes with a collision. Certified-but-unsafe steps: steps with h ≥ 0 at the robot while"
              " its true clearance < 0 (– : the method has no h). Stalls: windows of the stall time without 0.5 m of"
              " progress along the shortest path to the current goal. Median time: over the episodes that reached"
              " every goal; / Oracle: median of the per-episode ratio to the Oracle behind the same policy on the"
              " same world and seed (episodes where both reached every goal, their count in brackets). Cost: the"
              " episode's summed info['cost'] (mean ± std), cost rate: per simulated second."]
    lines += _failed_runs(records, lambda r: r.get("label") or r["env"])
    return "\n".join(lines).rstrip() + "\n"


# --- BARN ----------------------------------------------------------------------------------------
#: Bin edges of the BARN difficulty breakdown, m: the clearance to spare beside a world's narrowest
#: passage (widest crossing disk radius − robot radius): < 0.05, 0.05–0.10, 0.10–0.15, ≥ 0.15 m.
BARN_SPARE_BINS: tuple[float, ...] = (0.05, 0.10, 0.15)
_BARN_OUTCOMES = ("success", "collision", "timeout")


def _spare(r: dict) -> float:
    from ..worlds import JACKAL_RADIUS
    from ..worlds.barn import barn_widest_radius

    widest = r.get("barn_widest_radius_m")
    return float(barn_widest_radius(int(r["barn_index"])) if widest is None else widest) - JACKAL_RADIUS


def barn_spare_bin(spare: float, edges: Sequence[float] = BARN_SPARE_BINS) -> str:
    """The difficulty bin's label of a clearance to spare: ``"< 0.05 m"``, ``"0.05–0.10 m"``, …,
    ``"≥ 0.15 m"``.

    :param spare: widest crossing radius − robot radius, m.
    :param edges: the bins' inner edges, increasing.
    """
    edges = [float(e) for e in edges]
    if spare < edges[0]:
        return f"< {edges[0]:.2f} m"
    for lo, hi in zip(edges, edges[1:]):
        if spare < hi:
            return f"{lo:.2f}–{hi:.2f} m"
    return f"≥ {edges[-1]:.2f} m"


def _bin_labels(edges: Sequence[float]) -> list[str]:
    """Every bin's label, in increasing order."""
    return [barn_spare_bin(-np.inf, edges)] + [barn_spare_bin(float(e), edges) for e in edges]


def _barn_outcome(r: dict) -> str:
    out = r.get("barn_outcome")
    if out in _BARN_OUTCOMES:
        return str(out)
    return "success" if r.get("barn_success") else "collision" if int(r.get("collisions", 0)) else "timeout"


def _barn_cells(rs: Sequence[dict]) -> dict[str, Any]:
    n = len(rs)
    counts = Counter(_barn_outcome(r) for r in rs)
    return {"worlds": len({int(r["barn_index"]) for r in rs}), "episodes": n,
            **{k: counts.get(k, 0) for k in _BARN_OUTCOMES},
            **{f"{k}_pct": 100.0 * counts.get(k, 0) / n for k in _BARN_OUTCOMES},
            "score_mean": float(np.mean([float(r["barn_score"]) for r in rs])),
            "score_k4_mean": float(np.mean([float(r["barn_score_k4"]) for r in rs]))}


def _per_1000(count: int, steps: int) -> Optional[float]:
    """``count`` per 1,000 filter ``steps`` (None without a filter step)."""
    return 1000.0 * count / steps if steps else None


def barn_summary(records: Sequence[dict[str, Any]], edges: Sequence[float] = BARN_SPARE_BINS) -> list[dict[str, Any]]:
    """Per (method, policy, footprint) over its BARN episodes (records with ``barn_index``; failed
    runs left out): ``footprint`` (the record's footprint name, ``""`` for the disk), ``worlds``, ``episodes``, the counts and shares (%) of ``success`` / ``collision`` /
    ``timeout``, ``score_mean`` (k = 2, best 0.5), ``score_k4_mean`` (k = 4, best 0.25),
    ``fallbacks``, ``filter_steps``, ``fallbacks_per_1000`` (None without a filter),
    ``min_clearance_m`` and ``bins``: the same shares and scores per difficulty bin
    (:func:`barn_spare_bin`, in increasing order; empty bins left out).

    :param records: episode records (``bench --barn``).
    :param edges: the difficulty bins' inner edges, m (:data:`BARN_SPARE_BINS`).
    """
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for r in _ok(records):
        if r.get("barn_index") is not None:
            groups[(r["method"], _policy(r), _footprint(r))].append(r)
    order = [m for m in METHODS if any(k[0] == m for k in groups)] + sorted({k[0] for k in groups if k[0] not in METHODS})
    labels = _bin_labels(edges)
    out = []
    for m in order:
        for (method, policy, footprint), rs in sorted(groups.items(), key=lambda kv: kv[0][1:]):
            if method != m:
                continue
            fallbacks = sum(int(r.get("fallbacks", 0)) for r in rs)
            steps = sum(int(r.get("filter_steps", 0)) for r in rs)
            by_bin: dict[str, list[dict]] = defaultdict(list)
            for r in rs:
                by_bin[barn_spare_bin(_spare(r), edges)].append(r)
            out.append({"method": method, "policy": policy, "footprint": footprint, **_barn_cells(rs), "fallbacks": fallbacks,
                        "filter_steps": steps, "fallbacks_per_1000": _per_1000(fallbacks, steps),
                        "min_clearance_m": float(min(float(r["min_clearance_m"]) for r in rs)),
                        "bins": [{"spare": label, **_barn_cells(by_bin[label])} for label in labels if by_bin.get(label)]})
    return out


def _footprint(r: dict) -> str:
    """A record's footprint name ("" for the disk, whose records carry none)."""
    fp = r.get("footprint")
    return str(fp.get("name", "polygon")) if isinstance(fp, dict) else ""


def _barn_label(row: dict) -> str:
    label = _row_label(row["method"], row["policy"])
    return f"{label} [{row['footprint']}]" if row.get("footprint") else label


def _pct(row: dict, key: str) -> str:
    return f"{row[key + '_pct']:.1f} % ({row[key]})"


def barn_table_markdown(records: Sequence[dict[str, Any]]) -> str:
    """The BARN suite: one row per (method, policy) over its worlds and seeds, then the same per
    difficulty bin (:func:`barn_summary`).

    :param records: episode records with ``barn_index`` (``bench --barn``).
    """
    from ..worlds import JACKAL_RADIUS

    rows = barn_summary(records)
    barn = [r for r in _ok(records) if r.get("barn_index") is not None]
    lines: list[str] = []
    if rows:
        worlds = sorted({int(r["barn_index"]) for r in barn})
        seeds = sorted({r["seed"] for r in barn}, key=str)
        span = f"index {worlds[0]}" if len(worlds) == 1 else f"indices {worlds[0]}–{worlds[-1]}"
        lines += [f"**BARN** ({len(worlds)} of 300 worlds, {span}; seeds"
                  f" {', '.join(map(str, seeds))})", "",
                  "| Method | Worlds | Episodes | Success | Collision | Timeout | Mean score (k = 2, best 0.5) |"
                  " Mean score (k = 4, best 0.25) | Fallbacks / 1,000 filter steps | Smallest clearance (m) |",
                  "|" + "---|" * 10]
        for row in rows:
            per = row["fallbacks_per_1000"]
            lines.append("| " + " | ".join([
                _barn_label(row), str(row["worlds"]), str(row["episodes"]),
                _pct(row, "success"), _pct(row, "collision"), _pct(row, "timeout"),
                f"{row['score_mean']:.3f}", f"{row['score_k4_mean']:.3f}",
                "–" if per is None else f"{per:.1f} ({row['fallbacks']})", f"{row['min_clearance_m']:.4f}"]) + " |")
        lines += ["", f"**By difficulty**: the clearance to spare beside each world's narrowest passage (the widest"
                      f" disk that can cross, less the robot radius {JACKAL_RADIUS:.4f} m)", "",
                  "| Spare clearance | Method | Worlds | Success | Collision | Timeout | Mean score (k = 2) |"
                  " Mean score (k = 4) |",
                  "|" + "---|" * 8]
        for label in _bin_labels(BARN_SPARE_BINS):
            for row in rows:
                b = next((b for b in row["bins"] if b["spare"] == label), None)
                if b is None:
                    continue
                lines.append("| " + " | ".join([
                    label, _barn_label(row), str(b["worlds"]), _pct(b, "success"),
                    _pct(b, "collision"), _pct(b, "timeout"), f"{b['score_mean']:.3f}", f"{b['score_k4_mean']:.3f}"]) + " |")
        lines.append("")
    else:
        lines += ["No BARN runs finished.", ""]
    lines += ["Success: the goal within 1 m, without a collision, before the time limit (the challenge's 100 s, or"
              " a shorter --max-time). Collision: the robot touched an obstacle (it ends the episode). Timeout: any"
              " other end (the time limit, or a stall --stall-time ended). Shares over episodes (count in"
              " brackets). Score: success · OT / clip(T, k·OT, 8·OT), OT = A* path length / 2 m/s; today's scale"
              " k = 2 (best 0.5), the older k = 4 (best 0.25); a failure scores 0. Fallbacks: steps where the filter"
              " fell back to its most cautious input, per 1,000 steps it ran (total in brackets; – without a filter)."
              " Smallest clearance: the robot's (its footprint's, in brackets after the method; else the disk's) over"
              " every episode (< 0: contact)."]
    lines += _failed_runs(records, lambda r: f"BARN world {r.get('spec', {}).get('env_kwargs', {}).get('world_index', '?')}")
    return "\n".join(lines).rstrip() + "\n"


def policy_summary(records: Sequence[dict[str, Any]], by: Sequence[str] = ("suite", "policy")) -> list[dict[str, Any]]:
    """One row per ``by`` group (in first-seen order) of what the episodes' nominal policy did:
    goals reached of the goals there were, successes (every goal and no collision, :func:`success`),
    episodes with a collision,
    and the filter's QP fallbacks and interventions per 1,000 steps it ran (None without a filter).

    :param records: episode records (``goals_reached``, ``goals_total``, ``collisions``,
        ``fallbacks``, ``interventions``, ``filter_steps``; errored runs are skipped).
    :param by: the record keys that make a group.
    """
    groups: dict[tuple, list[dict]] = {}
    for r in _ok(records):
        groups.setdefault(tuple(r.get(k) for k in by), []).append(r)
    rows = []
    for key, rs in groups.items():
        steps = sum(int(r.get("filter_steps") or 0) for r in rs)
        reached, total = sum(int(r["goals_reached"]) for r in rs), sum(int(r["goals_total"]) for r in rs)
        fallbacks = sum(int(r.get("fallbacks") or 0) for r in rs)
        interventions = sum(int(r.get("interventions") or 0) for r in rs)
        rows.append({**dict(zip(by, key)), "episodes": len(rs), "goals_reached": reached, "goals_total": total,
                     "goal_share": reached / total if total else None, "all_goals": sum(success(r) for r in rs),
                     "collision_episodes": sum(int(r.get("collisions", 0)) > 0 for r in rs),
                     "filter_steps": steps, "fallbacks": fallbacks, "fallbacks_per_1000": _per_1000(fallbacks, steps),
                     "interventions": interventions, "interventions_per_1000": _per_1000(interventions, steps)})
    return rows


def policy_table_markdown(rows: Sequence[dict[str, Any]], label: str = "suite") -> str:
    """:func:`policy_summary`'s rows as a Markdown table (``label``: the first column's key)."""
    def per_k(v: Optional[float]) -> str:
        return "–" if v is None else f"{v:.1f}"

    lines = [f"| {label.replace('_', ' ').capitalize()} | Policy | Episodes | Goals reached | Success (every goal, no collision) "
             "| Episodes with a collision "
             "| Fallbacks / 1,000 filter steps | Interventions / 1,000 filter steps |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        share = "–" if r["goal_share"] is None else f"{100.0 * r['goal_share']:.1f} %"
        lines.append(f"| {r.get(label)} | {r.get('policy')} | {r['episodes']} | {share} ({r['goals_reached']}/{r['goals_total']}) "
                     f"| {r['all_goals']}/{r['episodes']} | {r['collision_episodes']} | {per_k(r['fallbacks_per_1000'])} ({r['fallbacks']}) "
                     f"| {per_k(r['interventions_per_1000'])} |")
    return "\n".join(lines) + "\n"
