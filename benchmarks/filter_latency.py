"""Per-step safety-filter latency: value/gradient lookup + L_f h, L_g h + the OSQP QP.

Runs a GP-CBF-filtered PD episode on SimpleNav (paper preset) and reports the wall time of every
``SafetyFilter.__call__`` (the 40 Hz path only, not map/refine updates), two ways:

- ``isolated``: the episode's (state, u_nom) pairs replayed back to back through the same filter
  (its final value function): what one filter call costs. The target (median ≤ 50 µs) is
  judged on this.
- ``in_loop``: the same calls as timed inside the episode, each right after an env step (and,
  every 4th / 13th step, a map / refine update). The same code then runs ~2× slower: the env
  step evicts its code and data from the caches (measured: ~70 µs median with mapping and
  refinement switched off, ~200-300 µs on the step right after a map or refine update).
  Reported so nobody mistakes one for the other.

Each is split into the steps where the nominal input was already safe and those where the QP
was solved. Prints one JSON object as its last line.

    python benchmarks/filter_latency.py [--seconds 30] [--resolution 0.1]
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import gpcbf_gym  # noqa: F401
from gpcbf_gym.baselines import PDController
from gpcbf_gym.wrappers import GPCBF

TARGET_US = 50.0


def _summary(times_s, statuses) -> dict:
    t = np.asarray(times_s) * 1e6
    solved = np.isin(np.asarray(statuses), ["solved", "repaired"])
    return {
        "median_us": float(np.median(t)),
        "p90_us": float(np.percentile(t, 90)),
        "p99_us": float(np.percentile(t, 99)),
        "median_us_nominal_steps": float(np.median(t[~solved])) if (~solved).any() else None,
        "median_us_qp_steps": float(np.median(t[solved])) if solved.any() else None,
        "qp_share": float(solved.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="passes of the isolated replay")
    args = ap.parse_args()
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), map_resolution=args.resolution)
    sf = env.safety_filter
    pd = PDController(env)
    obs, info = env.reset(seed=args.seed)
    base = env.unwrapped
    times, statuses, calls = [], [], []
    for _ in range(int(args.seconds / base.dt)):
        action = pd(obs, info)
        calls.append((np.array(info["state"]), np.asarray(base.action_to_control(np.clip(action, -1, 1)), float)))
        obs, _, term, trunc, info = env.step(action)
        times.append(info["safety_filter"]["filter_time_s"])
        statuses.append(info["safety_filter"]["status"])
        if term or trunc:
            break
    in_loop = _summary(times, statuses)
    iso_t, iso_s = [], []
    for _ in range(args.repeats):
        for state, u_nom in calls:
            _, finfo = sf(state, u_nom)
            iso_t.append(finfo.filter_time_s)
            iso_s.append(finfo.status)
    isolated = _summary(iso_t, iso_s)
    lookup = []
    for state, _ in calls:
        t0 = time.perf_counter()
        sf.barrier.value_and_grad(state)
        lookup.append(time.perf_counter() - t0)
    out = {
        "benchmark": "filter_latency",
        "steps": len(times),
        "median_us": isolated["median_us"],
        "isolated": isolated,
        "in_loop": in_loop,
        "lookup_median_us": float(np.median(lookup) * 1e6),
        "target_median_us": TARGET_US,
        "meets_target": bool(isolated["median_us"] <= TARGET_US),
        "meets_target_in_loop": bool(in_loop["median_us"] <= TARGET_US),
    }
    print(f"isolated: median {isolated['median_us']:.1f} us (QP steps {isolated['median_us_qp_steps']:.1f}, "
          f"QP share {isolated['qp_share']:.2f}); in the loop: median {in_loop['median_us']:.1f} us")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
