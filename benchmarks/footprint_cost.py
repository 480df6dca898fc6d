"""What the Jackal's footprint costs against the disk, side by side in one run: GP-CBF on one BARN
world behind the planner, the same seed and steps for each footprint.

Per footprint:

- ``reset_s``: the reset (first map, ℓ, the initial convergence);
- ``map_ms_per_update`` / ``refine_ms_per_update``: the filter's own map and refine wall times
  over the episode, per update (the map update includes building ℓ(x, y, θ) for the footprint);
- ``filter_us_median``: one 40 Hz filter call (lookup, L_f h, L_g h, the QP) inside the loop;
- ``constraint_ms``: ``RefinedBarrier.set_constraint`` alone on the episode's last map (20 calls):
  the footprint's ℓ(x, y, θ) and its upload, against the disk's 2-D upload;
- ``refine_window_ms``: one windowed refine of ``substeps_per_update`` substeps (20 calls).

Prints one JSON object as its last line, with the footprint / disk ratios.

    python benchmarks/footprint_cost.py [--world 0] [--seconds 20]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def measure(footprint: str, world: int, seconds: float) -> dict:
    import gymnasium as gym

    import gpcbf_gym  # noqa: F401
    from gpcbf_gym.policies.planner import PlannerPolicy
    from gpcbf_gym.wrappers import GPCBF
    from gpcbf_gym.wrappers.filter_wrapper import filter_barrier

    env = GPCBF(gym.make("gpcbf_gym/BARN-v0", world_index=world, footprint=footprint), timing=True)
    t0 = time.perf_counter()
    obs, info = env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    policy = PlannerPolicy(env)
    filt = env.safety_filter
    m0, r0 = filt.map_updates, filt.refine_updates
    tm0, tr0 = filt.map_time_s, filt.refine_time_s
    calls = []
    for _ in range(int(round(seconds / env.unwrapped.dt))):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        calls.append(info["safety_filter_timing"]["filter_time_s"])
        if term or trunc:
            break
    maps, refines = filt.map_updates - m0, filt.refine_updates - r0
    barrier = filter_barrier(env)
    l_sdf = np.array(filt.mapper.sdf, dtype=np.float32)
    t0 = time.perf_counter()
    for _ in range(20):
        barrier.set_constraint(l_sdf)
    constraint_ms = (time.perf_counter() - t0) / 20 * 1e3
    state = np.asarray(info["state"])
    barrier.refine(center=state)  # compiled already; one call to settle the buffers
    t0 = time.perf_counter()
    for _ in range(20):
        barrier.refine(center=state)
    barrier.values  # noqa: B018  (waits for the device)
    refine_ms = (time.perf_counter() - t0) / 20 * 1e3
    out = {"footprint": footprint, "reset_s": round(reset_s, 2), "steps": len(calls),
           "map_updates": int(maps), "refine_updates": int(refines),
           "map_ms_per_update": round((filt.map_time_s - tm0) / max(maps, 1) * 1e3, 2),
           "refine_ms_per_update": round((filt.refine_time_s - tr0) / max(refines, 1) * 1e3, 2),
           "filter_us_median": round(float(np.median(calls)) * 1e6, 1),
           "constraint_ms": round(constraint_ms, 2), "refine_window_ms": round(refine_ms, 2),
           "goals_reached": int(info["goals_reached"]), "interventions_share": None}
    env.close()
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", type=int, default=0, help="BARN world index")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per footprint")
    a = ap.parse_args(argv)
    rows = [measure(fp, a.world, a.seconds) for fp in ("disk", "jackal")]
    for r in rows:
        r.pop("interventions_share")
        print(r, file=sys.stderr)
    disk, fp = rows
    ratio = {k: round(fp[k] / disk[k], 2) for k in ("reset_s", "map_ms_per_update", "refine_ms_per_update",
                                                     "filter_us_median", "constraint_ms", "refine_window_ms")
             if disk[k]}
    out = {"benchmark": "footprint_cost", "world": a.world, "seconds": a.seconds, "disk": disk, "jackal": fp,
           "jackal_over_disk": ratio, "machine": {"cpus": os.cpu_count(), "processor": platform.processor()}}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
