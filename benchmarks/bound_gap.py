"""Where the GP-SDF bound's gap to the truth comes from, on generated worlds.

For each world the ``PlannerPolicy`` drives ``RandomNav-v0`` (no filter) for ``--seconds`` of
simulated time while a ``GPSDFMapper`` (``GPSDFConfig.sound()``, or ``--paper``) maps its scans at
10 Hz. At the end, over the certified nodes (ℓ ≥ 0) whose exact clearance is at most 1 m, the gap
exact clearance − ℓ is split in two:

* *surface*: exact clearance − the clearance to the mapper's nearest surface point (the points the
  Log-GPIS distance is measured to: the q = τ contour of the occupancy map, the frontier of the
  observed space included);
* *bound*: that clearance − ℓ (the GP's distance, its confidence term and the hit cap).

It also reports where the surface points lie: their exact signed distance (> 0: in free space).
Medians per world and their mean; the last line printed is one JSON object.

    python benchmarks/bound_gap.py [--kinds forest rooms maze warehouse] [--seeds 0 1] [--seconds 15] [--paper]
"""
from __future__ import annotations

import argparse
import json
import platform

import gymnasium as gym
import numpy as np
from scipy.spatial import cKDTree

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper
from gpcbf_gym.policies import PlannerPolicy
from gpcbf_gym.worlds.world import JACKAL_RADIUS

NEAR_M = 1.0


def one_world(kind: str, seed: int, seconds: float, config: GPSDFConfig) -> dict:
    env = gym.make("gpcbf_gym/RandomNav-v0", kind=kind)
    obs, info = env.reset(seed=seed)
    world = env.unwrapped.world
    grid = Grid2D.from_bounds(world.bounds, 0.1)
    mapper = GPSDFMapper(grid, config)
    policy = PlannerPolicy(env)
    dt = env.unwrapped.dt
    for k in range(int(round(seconds / dt))):
        if k % int(round(0.1 / dt)) == 0:
            mapper.update(info["scan"], info["state"])
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            break
    env.close()
    nodes = grid.points()
    true = world.clearance(nodes)
    cert = (mapper.sdf >= 0) & (true <= NEAR_M)
    sp = mapper.surface_points
    row = {"kind": kind, "seed": seed, "world": world.name, "certified_near": int(cert.sum()), "surface_points": len(sp)}
    if len(sp) and cert.any():
        d_surf = cKDTree(sp).query(nodes[cert])[0] - JACKAL_RADIUS
        ell = mapper.sdf[cert]
        off = world.signed_distance(sp)
        row.update({"gap_median_m": float(np.median(true[cert] - ell)),
                    "surface_part_median_m": float(np.median(true[cert] - d_surf)),
                    "bound_part_median_m": float(np.median(d_surf - ell)),
                    "surface_offset_median_m": float(np.median(off)), "surface_offset_p90_m": float(np.percentile(off, 90))})
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=["forest", "rooms", "maze", "warehouse"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--paper", action="store_true", help="the paper's bound instead of GPSDFConfig.sound()")
    a = ap.parse_args()
    config = GPSDFConfig.paper() if a.paper else GPSDFConfig.sound()
    rows = []
    for kind in a.kinds:
        for seed in a.seeds:
            rows.append(one_world(kind, seed, a.seconds, config))
            r = rows[-1]
            if "gap_median_m" in r:
                print(f"{r['world']:>22}: gap {r['gap_median_m']:.3f}, surface part {r['surface_part_median_m']:.3f}, bound part "
                      f"{r['bound_part_median_m']:.3f} m (medians); surface points {r['surface_offset_median_m']:.3f} m into free "
                      f"space (p90 {r['surface_offset_p90_m']:.3f})", flush=True)
    keys = ("gap_median_m", "surface_part_median_m", "bound_part_median_m", "surface_offset_median_m", "surface_offset_p90_m")
    done = [r for r in rows if "gap_median_m" in r]
    mean = {k: round(float(np.mean([r[k] for r in done])), 3) for k in keys} if done else {}
    print(json.dumps({"benchmark": "bound_gap", "bound": "paper" if a.paper else "sound", "near_m": NEAR_M,
                      "seconds": a.seconds, "machine": platform.machine(), "worlds": rows, "mean_of_world_medians": mean}))


if __name__ == "__main__":
    main()
