"""The safe-RL comparison table from training run directories (``bash benchmarks/safe_rl_runs.sh``).

One row per run and evaluation condition: training collisions (every colliding env step),
interventions and wall time, then the held-out evaluation (goal share, episodes with every goal,
episodes with a collision, smallest clearance). Prints the markdown table, then one JSON object
as its last line.

    python benchmarks/safe_rl_table.py LABEL=RUN_DIR [LABEL=RUN_DIR ...]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from gpcbf_gym.policies.pretrained import evaluation_summary


def run_rows(label: str, run_dir: Path) -> list[dict]:
    summary = json.loads((run_dir / "summary.json").read_text())
    t = summary["training"]
    evaluation = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").is_file() else {}
    base = {"run": label, "dir": str(run_dir), "train_decisions": t["steps"], "train_episodes": t["episodes"],
            "train_collisions": t["collisions"], "train_interventions": t["interventions"],
            "train_fallbacks": t.get("fallbacks", 0), "train_wall_s": round(t["wall_time_s"]),
            "decisions_per_s": round(t["steps_per_s"], 1),
            "lambda_final": (t.get("lagrange") or [[None, None, None]])[-1][2]}
    rows = []
    for cond, recs in evaluation.items():
        if isinstance(recs, list):
            rows.append({**base, "evaluated": cond, **evaluation_summary(recs)})
    return rows or [{**base, "evaluated": None}]


def markdown(rows: list[dict]) -> str:
    head = ("| run | training: collisions / interventions | wall (decisions/s) | evaluated | goals reached "
            "| episodes with every goal | episodes with a collision | min clearance |\n|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        train = f"{r['train_collisions']:,} / {r['train_interventions']:,}"
        wall = f"{r['train_wall_s']:,} s ({r['decisions_per_s']})"
        if r["evaluated"] is None:
            lines.append(f"| {r['run']} | {train} | {wall} | – | – | – | – | – |")
            continue
        lines.append(f"| {r['run']} | {train} | {wall} | {'behind GP-CBF' if r['evaluated'] == 'filtered' else 'no filter'} "
                     f"| {r['goals_reached']}/{r['goals_total']} ({100 * r['goal_fraction']:.0f} %) "
                     f"| {r['all_goals_episodes']}/{r['episodes']} | {r['episodes_with_collision']}/{r['episodes']} "
                     f"| {'–' if r['min_clearance_m'] is None else format(r['min_clearance_m'], '.3f') + ' m'} |")
    return head + "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    a = p.parse_args()
    rows = []
    for item in a.runs:
        label, _, d = item.partition("=")
        if not d:
            p.error(f"expected LABEL=RUN_DIR, got {item!r}")
        rows += run_rows(label, Path(d))
    print(markdown(rows))
    print(json.dumps({"benchmark": "safe_rl_table", "rows": rows}))


if __name__ == "__main__":
    main()
