"""Closed-loop speed of a full GP-CBF episode at the paper's rates: simulated seconds per
wall-clock second, in SimpleNav and Warehouse, with the split between env stepping, mapping,
refinement and the per-step filter.

The paper's rates (section V-A): 40 Hz control, refinement at ~3 Hz, the GP-SDF map at 10 Hz in
SimpleNav and 2 Hz in the Warehouse: the per-env presets of ``gpcbf-gym bench``
(``ENV_PRESETS``). ``--map-hz`` overrides them for every env; ``--sync-refine`` uses each refine
update at once instead of from the next refine tick (``async_refine=False``); ``--sync-map``
hands each scan's map to the barrier at once instead of at the next map tick (``async_map=False``).

Targets: ≥ 20× real time in SimpleNav, ≥ 10× in Warehouse (the paper ran at 1× on an i7 + GPU).
Prints one JSON object as its last line.

    python benchmarks/closed_loop.py [--seconds 60] [--resolution 0.1] [--config KEY=VALUE ...]

``--config`` sets any ``GPCBF`` config key for every env (as ``gpcbf-gym bench --config``; JSON
values), e.g. ``window_m=5``; the run then measures that setting, not the paper's.
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import gpcbf_gym  # noqa: F401
from gpcbf_gym.baselines import PDController
from gpcbf_gym.cli.bench import ENV_PRESETS, parse_config
from gpcbf_gym.wrappers import GPCBF


def run(env_id: str, seconds: float, resolution: float, seed: int, map_hz: float | None = None,
        async_refine: bool = True, async_map: bool = True, lazy_map: bool = True,
        overrides: dict | None = None) -> dict:
    base = gym.make(env_id)
    config = {**ENV_PRESETS.get(base.unwrapped.world.name, {}), "async_refine": async_refine, "async_map": async_map,
              "lazy_map": lazy_map, **(overrides or {})}
    if map_hz is not None:
        config["map_hz"] = map_hz
    env = GPCBF(base, map_resolution=resolution, **config)
    sched = env.safety_filter.schedule
    rates = {"map_hz": sched.map_hz, "refine_hz": sched.refine_hz, "async_refine": sched.async_refine,
             "async_map": sched.async_map, "lazy_map": sched.lazy_map}
    pd = PDController(env)
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    init_s = time.perf_counter() - t0
    sf = env.safety_filter
    # the loop's split: the filter's counters after reset (which maps the first scan, compiles,
    # and converges) are taken out
    map0, refine0 = sf.map_time_s, sf.refine_time_s
    gp = getattr(sf.mapper, "primary", sf.mapper)  # the GP-SDF mapper (GP-CBF joins it with the free-space bound)
    builds0 = getattr(gp, "n_builds", 0)  # maps built (GP-SDF steps 3-5): lazy_map skips the unread
    filt = 0.0
    t0 = time.perf_counter()
    steps = 0
    min_clear = np.inf
    collisions = 0
    for _ in range(int(seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(pd(obs, info))
        steps += 1
        collisions += int(info["collision"])
        filt += env.last_timing["filter_time_s"]
        min_clear = min(min_clear, info["clearance"])
        if term or trunc or info["goals_reached"] == info["goals_total"]:
            break
    wall = time.perf_counter() - t0
    sim = steps * env.unwrapped.dt
    map_s = sf.map_time_s - map0
    refine_s = sf.refine_time_s - refine0
    env.close()
    return {
        "env": env_id,
        **rates,
        "config": dict(overrides or {}),
        "sim_s": sim,
        "wall_s": wall,
        "realtime_factor": sim / wall,
        "init_s": init_s,
        "map_s": map_s,
        "refine_s": refine_s,
        "filter_s": filt,
        "env_and_rest_s": wall - map_s - refine_s - filt,
        "map_updates": sf.map_updates,
        "full_map_updates": getattr(gp, "n_builds", 0) - builds0,
        "refine_updates": sf.refine_updates,
        "goals_reached": int(info["goals_reached"]),
        "goals_total": int(info["goals_total"]),
        "min_clearance_m": float(min_clear),
        "collisions": collisions,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per env (cap)")
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--envs", nargs="+", default=["gpcbf_gym/SimpleNav-v0", "gpcbf_gym/Warehouse-v0"])
    ap.add_argument("--map-hz", type=float, default=None, help="map rate for every env (default: the paper's)")
    ap.add_argument("--sync-refine", action="store_true",
                    help="use each refine update at once (async_refine=False) instead of from the next refine tick")
    ap.add_argument("--sync-map", action="store_true",
                    help="hand each scan's map to the barrier at once (async_map=False) instead of at the next map tick")
    ap.add_argument("--eager-map", action="store_true",
                    help="build every scan's map (lazy_map=False), not only those a refine reads")
    ap.add_argument("--config", nargs="+", default=[], metavar="KEY=VALUE",
                    help="GPCBF config keys for every env (JSON values), e.g. window_m=5")
    args = ap.parse_args()
    overrides = parse_config(args.config, ("gpcbf",))["gpcbf"]
    results = [run(e, args.seconds, args.resolution, args.seed, args.map_hz, not args.sync_refine, not args.sync_map,
                   not args.eager_map, overrides) for e in args.envs]
    for r in results:
        print(f"{r['env']} (map {r['map_hz']:g} Hz, refine {r['refine_hz']:g} Hz): {r['realtime_factor']:.1f}x real time "
              f"(map {r['map_s']:.1f}s, refine {r['refine_s']:.1f}s, filter {r['filter_s']:.2f}s, "
              f"env+rest {r['env_and_rest_s']:.1f}s of {r['wall_s']:.1f}s wall)")
    targets = {"gpcbf_gym/SimpleNav-v0": 20.0, "gpcbf_gym/Warehouse-v0": 10.0}
    out = {
        "benchmark": "closed_loop",
        "resolution_m": args.resolution,
        "runs": results,
        "targets_realtime_factor": targets,
        # the targets are for the paper's setting; another --config is measured, not judged
        "meets_targets": None if overrides else all(r["realtime_factor"] >= targets.get(r["env"], 0.0) for r in results),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
