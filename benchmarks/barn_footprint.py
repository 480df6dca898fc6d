"""BARN behind the planner with the Jackal's box against the disk, for each filter: one
``gpcbf-gym bench --barn SPEC --methods M --footprint F`` per (method, footprint), journalled in
``OUT/M_F`` (``--resume`` picks a stopped sweep up), then one table over all of them, the worlds
the box solves and the disk does not (and the reverse), and the box's successes by the disk's
spare clearance. Prints one JSON object as its last line.

    python benchmarks/barn_footprint.py [--barn all] [--methods oracle gpcbf] [--workers 2]
        [--out runs/barn_footprint] [--resume] [--markdown OUT.md]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

FOOTPRINTS = ("disk", "jackal")


def _records(journal: Path) -> list[dict]:
    if not journal.exists():
        return []
    out = []
    for line in journal.read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            rec = rec.get("record", rec)
            if isinstance(rec, dict) and "error" not in rec:
                out.append(rec)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--barn", default="all", help="BARN worlds, as bench --barn takes them")
    ap.add_argument("--methods", nargs="+", default=["oracle", "gpcbf"])
    ap.add_argument("--footprints", nargs="+", default=list(FOOTPRINTS))
    ap.add_argument("--policy", default="planner")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="runs/barn_footprint")
    ap.add_argument("--resume", action="store_true", help="keep the journals' episodes, run only the rest")
    ap.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                    help="a method setting, passed to bench --config (repeatable)")
    ap.add_argument("--markdown", default=None, help="also write the table and the lists here")
    ap.add_argument("--no-run", action="store_true", help="only summarise the journals in --out")
    a = ap.parse_args(argv)

    from gpcbf_gym.bench.tables import barn_table_markdown
    from gpcbf_gym.cli import main as cli
    from gpcbf_gym.worlds.barn import parse_barn_indices

    wanted = set(parse_barn_indices(a.barn))
    commands, records = [], {}
    for m in a.methods:
        for fp in a.footprints:
            out = Path(a.out) / f"{m}_{fp}"
            argv_ = ["bench", "--barn", a.barn, "--methods", m, "--policy", a.policy, "--workers", str(a.workers),
                     "--out", str(out), "--no-progress", "--no-plots"]
            if fp != "disk":
                argv_ += ["--footprint", fp]
            for kv in a.config:
                argv_ += ["--config", kv]
            if a.resume:
                argv_.append("--resume")
            commands.append("gpcbf-gym " + " ".join(argv_))
            if not a.no_run:
                rc = cli(argv_)
                if rc not in (0, None):
                    raise SystemExit(f"barn_footprint.py: {commands[-1]} exited with {rc}")
            records[(m, fp)] = [r for r in _records(out / "journal.jsonl")
                                if r.get("method") == m and r.get("barn_index") in wanted]
    every = [r for rs in records.values() for r in rs]
    table = barn_table_markdown(every)
    summary: dict = {"benchmark": "barn_footprint", "barn": a.barn, "policy": a.policy, "workers": a.workers,
                     "commands": commands, "methods": {}}
    lines = [table]
    for m in a.methods:
        solved = {fp: {int(r["barn_index"]) for r in records.get((m, fp), []) if r.get("barn_success")}
                  for fp in a.footprints}
        row: dict = {fp: {"episodes": len(records.get((m, fp), [])), "successes": len(solved[fp]),
                          "contacts": sum(int(r.get("collisions", 0)) > 0 for r in records.get((m, fp), [])),
                          "fallbacks": sum(int(r.get("fallbacks", 0)) for r in records.get((m, fp), [])),
                          "score_mean": round(sum(float(r["barn_score"]) for r in records.get((m, fp), []))
                                              / max(len(records.get((m, fp), [])), 1), 4)}
                     for fp in a.footprints}
        if "disk" in solved and "jackal" in solved:
            only_box = sorted(solved["jackal"] - solved["disk"])
            only_disk = sorted(solved["disk"] - solved["jackal"])
            row["box_not_disk"], row["disk_not_box"] = only_box, only_disk
            lines.append(f"**{m}**: the box solves {len(only_box)} worlds the disk does not"
                         f" ({', '.join(map(str, only_box)) or 'none'}); the disk solves {len(only_disk)} the box"
                         f" does not ({', '.join(map(str, only_disk)) or 'none'}).")
        summary["methods"][m] = row
    text = "\n\n".join(lines) + "\n"
    print(text, file=sys.stderr)
    if a.markdown:
        Path(a.markdown).write_text(text)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
