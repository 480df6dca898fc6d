"""Wall time of the full Table I: the six methods × {SimpleNav, Warehouse} × 1 seed through
``gpcbf-gym bench`` (local process pool, 2 workers). Target: ≤ 20 minutes on 2 cores.

It is a real bench run: ``OUT/results.json``, ``OUT/table.md`` and the Fig. 2/3 PNGs are what the
README's Results section is generated from. Methods not registered yet are listed as missing.

    python benchmarks/table1_walltime.py [--out bench_table1] [--map-resolution 0.2] [--seeds 0] [-- extra bench args]

Prints one JSON object as its last line.
"""
from __future__ import annotations

import argparse
import json
import time

from gpcbf_gym import baselines
from gpcbf_gym import cli
from gpcbf_gym.methods import METHODS
from gpcbf_gym.cli.bench import PAPER_METHODS, run_bench

TARGET_S = 20 * 60.0
_CLASSES = {"oracle": "Oracle", "gpsdf": "GPSDF", "sdfcbf": "SDFCBF", "dstar": "DStarLite", "isdf": "ISDF", "gpcbf": "GPCBF"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench_table1")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--map-resolution", type=float, default=0.2,
                    help="map/value grid spacing for every method, m (0.1 is the paper preset; 0.2 fits the 20-min target)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray", default=None)
    ap.add_argument("extra", nargs=argparse.REMAINDER, help="further `gpcbf-gym bench` arguments after --")
    args = ap.parse_args()
    methods, missing = [], []
    for m in PAPER_METHODS:
        if m in METHODS:
            methods.append(m)
        elif hasattr(baselines, _CLASSES[m]):  # written but not registered by name yet
            methods.append(f"{m}=gpcbf_gym.baselines:{_CLASSES[m]}")
        else:
            missing.append(m)
    argv = ["bench", "--methods", *methods, "--envs", "SimpleNav", "Warehouse", "--seeds", *map(str, args.seeds),
            "--map-resolution", str(args.map_resolution), "--workers", str(args.workers), "--out", args.out]
    if args.ray:
        argv += ["--ray", args.ray]
    argv += [a for a in args.extra if a != "--"]
    bench_args = cli.build_parser().parse_args(argv)
    t0 = time.perf_counter()
    res = run_bench(bench_args, argv)
    wall = time.perf_counter() - t0
    print(res["table"])
    runs = [{k: r.get(k) for k in ("method", "world", "seed", "goals_reached", "goals_total", "sim_time_s", "distance_m",
                                   "collisions", "min_clearance_m", "termination", "wall_time_s", "init_time_s")}
            | ({"error": r["error"].strip().splitlines()[-1]} if "error" in r else {}) for r in res["records"]]
    print(json.dumps({
        "benchmark": "table1_walltime",
        "command": "gpcbf-gym " + " ".join(argv),
        "wall_s": wall,
        "target_s": TARGET_S,
        "meets_target": wall <= TARGET_S and not missing,
        "methods": methods,
        "missing_methods": missing,
        "n_runs": len(runs),
        "sum_episode_wall_s": sum(r["wall_time_s"] or 0.0 for r in runs),
        "runs": runs,
        "out": args.out,
    }))


if __name__ == "__main__":
    main()
