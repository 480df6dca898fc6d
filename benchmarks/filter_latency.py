"""Per-step safety-filter latency: value/gradient lookup + L_f h, L_g h + the OSQP QP.

Runs a GP-CBF-filtered PD episode on SimpleNav (paper preset) and reports the wall time of every
``SafetyFilter.__call__`` (the 40 Hz path only, not map/refine updates), two ways:

- ``isolated``: the episode's (state, u_nom) pairs replayed back to back through the same filter
  (its final value function): what one filter call costs. The target (median ≤ 50 µs) is
  judged on this.
- ``in_loop``: the same calls as timed inside the episode, each right after an env step (and,
  every 4th / 13th step, a map / refine update). The same code then runs 2–3× slower: the env
  step evicts its code and data from the caches (``--no-updates`` shows that alone), and the
  call right after a map or refine update is slower again (split out in the JSON). Reported so
  nobody mistakes one for the other.

Each is split into the steps where the nominal input was already safe and those where the QP
was solved. Prints one JSON object as its last line.

    python benchmarks/filter_latency.py [--seconds 30] [--resolution 0.1] [--no-updates]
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
    statuses = np.asarray(statuses)
    solved = np.isin(statuses, ["solved", "repaired"])
    # the sampled-data condition's own steps: re-linearisations and, at worst, the box corners
    sampled = np.char.startswith(statuses.astype(str), "sampled")
    nominal = ~solved & ~sampled
    return {
        "median_us": float(np.median(t)),
        "p90_us": float(np.percentile(t, 90)),
        "p99_us": float(np.percentile(t, 99)),
        "median_us_nominal_steps": float(np.median(t[nominal])) if nominal.any() else None,
        "median_us_qp_steps": float(np.median(t[solved])) if solved.any() else None,
        "median_us_sampled_steps": float(np.median(t[sampled])) if sampled.any() else None,
        "qp_share": float(solved.mean()),
        "sampled_share": float(sampled.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="passes of the isolated replay")
    ap.add_argument("--no-updates", action="store_true",
                    help="map and refine only at reset (the in-loop number then shows the env step's effect alone)")
    args = ap.parse_args()
    rates = dict(map_hz=1e-6, refine_hz=1e-6) if args.no_updates else {}
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), map_resolution=args.resolution, timing=True, **rates)
    sf = env.safety_filter
    pd = PDController(env)
    obs, info = env.reset(seed=args.seed)
    times, statuses, calls, after_update = [], [], [], []
    counts = None  # the filter's update counters as its previous call saw them
    for _ in range(int(args.seconds / env.unwrapped.dt)):
        state = np.array(info["state"])  # what the wrapper filters the next action with
        obs, _, term, trunc, info = env.step(pd(obs, info))
        rec = info["safety_filter"]
        calls.append((state, np.asarray(rec["u_nom"], float)))
        times.append(info["safety_filter_timing"]["filter_time_s"])
        statuses.append(rec["status"])
        # the counters moved since the previous call: a map/refine update ran just before this one
        seen = (rec["map_updates"], rec["refine_updates"])
        after_update.append(counts is not None and seen != counts)
        counts = seen
        if term or trunc:
            break
    in_loop = _summary(times, statuses)
    t_us, after = np.asarray(times) * 1e6, np.asarray(after_update)
    in_loop["median_us_right_after_an_update"] = float(np.median(t_us[after])) if after.any() else None
    in_loop["median_us_other_steps"] = float(np.median(t_us[~after]))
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
