"""Wall time of a BARN sweep: ``gpcbf-gym bench --barn SPEC`` for each method, one after the other.

Each method runs as its own ``bench`` call (the BARN worlds behind ``--policy``, ``--workers``
processes, a journal in ``OUT/METHOD/journal.jsonl``), so its wall time is the sweep's alone.
Reported per method: the sweep's wall time, the episodes, the mean wall time of an episode, the
sum of the episodes' wall times over the workers (the sweep's time if the workers were never
idle; with ``--resume`` the only figure that counts the episodes run earlier), and what the
episodes did (goals, contacts, QP fallbacks), so a faster sweep is seen to drive the same.
Prints one JSON object as its last line.

    python benchmarks/barn_sweep.py [--barn all] [--methods gpcbf] [--policy planner] [--workers 2]
        [--out runs/barn_sweep] [--resume] [--max-time 100]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

#: The issue's budget for one method over all 300 worlds with two workers.
TARGET_MIN = 45.0


def _records(journal: Path) -> list[dict]:
    if not journal.exists():
        return []
    out = []
    for line in journal.read_text().splitlines():
        line = line.strip()
        if line:
            rec = json.loads(line)
            out.append(rec.get("record", rec))
    return [r for r in out if isinstance(r, dict) and "error" not in r]


def sweep(method: str, args: argparse.Namespace) -> dict:
    from gpcbf_gym.cli import main as cli
    from gpcbf_gym.worlds.barn import parse_barn_indices

    out = Path(args.out) / method
    argv = ["bench", "--barn", args.barn, "--methods", method, "--policy", args.policy, "--workers", str(args.workers),
            "--out", str(out), "--no-progress", "--no-plots"]
    if args.max_time is not None:
        argv += ["--max-time", str(args.max_time)]
    for kv in args.config:
        argv += ["--config", kv]
    if args.resume:
        argv.append("--resume")
    t0 = time.perf_counter()
    rc = cli(argv)
    wall = time.perf_counter() - t0
    if rc not in (0, None):
        raise SystemExit(f"barn_sweep.py: gpcbf-gym {' '.join(argv)} exited with {rc}")
    # this spec's worlds only: a resumed journal may hold other worlds' episodes
    wanted = set(parse_barn_indices(args.barn))
    recs = [r for r in _records(out / "journal.jsonl") if r.get("method") == method and r.get("barn_index") in wanted]
    ep = [float(r["wall_time_s"]) for r in recs]
    res = {"method": method, "command": "gpcbf-gym " + " ".join(argv), "episodes": len(recs),
           "sweep_wall_s": round(wall, 1), "sweep_wall_min": round(wall / 60.0, 2),
           "episode_wall_s_mean": round(sum(ep) / len(ep), 2) if ep else None,
           "episodes_wall_over_workers_min": round(sum(ep) / args.workers / 60.0, 2) if ep else None,
           "successes": sum(bool(r.get("barn_success")) for r in recs),
           "contacts": sum(int(r.get("collisions", 0) or 0) > 0 for r in recs),
           "fallbacks": sum(int(r.get("fallbacks", 0) or 0) for r in recs),
           "solved": sorted(int(r["barn_index"]) for r in recs if r.get("barn_success")),
           "closest_m": round(min(float(r["min_clearance_m"]) for r in recs), 4) if recs else None,
           "filter_steps": sum(int(r.get("filter_steps", 0) or 0) for r in recs)}
    # the budget is for all 300 worlds: a sweep of them all counts its own wall time; a subset, or
    # a resumed sweep, its episodes' mean scaled to 300 worlds over the workers
    if len(recs) == 300 and not args.resume:
        per_300 = wall / 60.0
    else:
        per_300 = (sum(ep) / len(ep)) * 300 / args.workers / 60.0 if ep else None
    res["projected_all_300_min"] = round(per_300, 1) if per_300 is not None else None
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--barn", default="all", help="the BARN worlds (bench --barn SPEC)")
    ap.add_argument("--methods", nargs="+", default=["gpcbf"])
    ap.add_argument("--policy", default="planner")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-time", type=float, default=None, help="sim seconds per episode (None: BARN's own)")
    ap.add_argument("--out", default=os.path.join("runs", "barn_sweep"))
    ap.add_argument("--resume", action="store_true", help="keep the episodes the journals have")
    ap.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                    help="a method setting, passed to bench --config (repeatable)")
    args = ap.parse_args()
    runs = [sweep(m, args) for m in args.methods]
    for r in runs:
        print(f"{r['method']}: {r['episodes']} episodes in {r['sweep_wall_min']} min "
              f"(mean {r['episode_wall_s_mean']} s each; all 300 ≈ {r['projected_all_300_min']} min)", flush=True)
    print(json.dumps({"benchmark": "barn_sweep", "barn": args.barn, "policy": args.policy, "workers": args.workers,
                      "resumed": bool(args.resume), "machine": platform.node(), "cpu_count": os.cpu_count(),
                      "target_min_all_300": TARGET_MIN, "runs": runs,
                      "meets_target": all(r["projected_all_300_min"] is not None
                                          and r["projected_all_300_min"] <= TARGET_MIN for r in runs)}))


if __name__ == "__main__":
    main()
