"""Soak run: one long GP-CBF episode in the Warehouse, its 9 goals driven ``--laps`` times over,
with resident memory, wall time per simulated second and the filter's step latency sampled along
the way. None of them may grow: the map and value grid have fixed shapes, so a leak or a
slowdown as the map fills shows here first.

Every ``--window`` simulated seconds the run records the process's resident set size
(``/proc/self/status`` VmRSS; the peak ``ru_maxrss`` too), the wall time those simulated seconds
took, and the median and 99th percentile of the filter's per-step time (``filter_time_s`` of the
wrapper's ``last_timing``: lookup, QP, verification). The verdict compares memory at the end with
memory after the first ``--settle`` simulated seconds (target: within 10 %), and the wall time per
simulated second of the last third of the windows with the first third's (target: flat within the
run's noise, judged as a ratio ≤ 1.2).

    python benchmarks/soak.py [--laps 3] [--policy pd|planner] [--resolution 0.1] [--method gpcbf]
        [--config KEY=VALUE ...] [--plot docs/soak.png]

Prints one JSON object as its last line.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gpcbf_gym  # noqa: E402,F401  (registers the envs)
from gpcbf_gym.cli.bench import ENV_PRESETS  # noqa: E402
from gpcbf_gym.policies import make_policy  # noqa: E402
from gpcbf_gym.worlds import get_world  # noqa: E402
from gpcbf_gym.cli._common import parse_config  # noqa: E402
from gpcbf_gym.methods import get_method  # noqa: E402

MEMORY_TOLERANCE = 0.10
SLOWDOWN_TOLERANCE = 1.2


def rss_mib() -> float:
    """The process's resident set size now, MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def run(laps: int, policy: str, resolution: float, seed: int, window: float, settle: float,
        max_time: float, method: str = "gpcbf", config: dict | None = None) -> dict:
    world = get_world("warehouse")
    world = replace(world, goals=tuple(world.goals) * laps)
    base = gym.make("gpcbf_gym/Nav-v0", world=world, max_episode_steps=int(round(max_time * 40)))
    env = get_method(method)(base, map_resolution=resolution, **{**ENV_PRESETS["Warehouse"], **(config or {})})
    controller = make_policy(policy, env)
    t_start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    reset_s = time.perf_counter() - t_start
    dt = env.unwrapped.dt
    per_window = int(round(window / dt))
    samples, lat = [], []
    collisions, interventions, fallbacks = 0, 0, 0
    min_clear = np.inf
    t_win = time.perf_counter()
    step = 0
    ended = "time budget"
    while True:
        obs, _, term, trunc, info = env.step(controller(obs, info))
        step += 1
        lat.append(env.last_timing["filter_time_s"])
        collisions += int(info["collision"])
        sf = info.get("safety_filter", {})
        interventions += int(bool(sf.get("intervened", False)))
        fallbacks += int(bool(sf.get("fallback", False)))
        min_clear = min(min_clear, float(info["clearance"]))
        done = info["goals_reached"] == info["goals_total"]
        if step % per_window == 0 or done or term or trunc:
            now = time.perf_counter()
            sim = len(lat) * dt
            a = np.asarray(lat) * 1e6
            samples.append({"sim_s": round(step * dt, 3), "wall_s": round(now - t_start, 3),
                            "rss_mib": round(rss_mib(), 2),
                            "wall_per_sim_s": round((now - t_win) / sim, 5),
                            "filter_p50_us": round(float(np.percentile(a, 50)), 1),
                            "filter_p99_us": round(float(np.percentile(a, 99)), 1),
                            "goals_reached": int(info["goals_reached"]),
                            "partial": step % per_window != 0})
            lat.clear()
            t_win = now
            if done:
                ended = "all goals"
            elif term:
                ended = "collision" if info["collision"] else "terminated"
        if done or term or trunc:
            break
    env.close()
    wall = time.perf_counter() - t_start
    full = [s for s in samples if not s["partial"]] or samples  # a last, shorter window is noisier
    settled = next((s for s in samples if s["sim_s"] >= settle), samples[0])
    third = max(1, len(full) // 3)
    early = float(np.median([s["wall_per_sim_s"] for s in full[:third]]))
    late = float(np.median([s["wall_per_sim_s"] for s in full[-third:]]))
    rss_growth = samples[-1]["rss_mib"] / settled["rss_mib"] - 1.0
    return {
        "laps": laps, "policy": policy, "resolution_m": resolution, "seed": seed,
        "goals_reached": int(info["goals_reached"]), "goals_total": int(info["goals_total"]),
        "ended": ended, "sim_s": round(step * dt, 2), "wall_s": round(wall, 1), "reset_s": round(reset_s, 2),
        "collisions": collisions, "interventions": interventions, "fallbacks": fallbacks,
        "min_clearance_m": round(min_clear, 4),
        "rss_settled_mib": settled["rss_mib"], "rss_end_mib": samples[-1]["rss_mib"],
        "rss_growth": round(rss_growth, 4),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "wall_per_sim_s_first_third": round(early, 5), "wall_per_sim_s_last_third": round(late, 5),
        "slowdown": round(late / early, 3),
        "filter_p50_us_first_last": [samples[0]["filter_p50_us"], samples[-1]["filter_p50_us"]],
        "memory_ok": bool(rss_growth <= MEMORY_TOLERANCE),
        "speed_ok": bool(late / early <= SLOWDOWN_TOLERANCE),
        "samples": samples,
    }


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["samples"]
    t = np.array([x["sim_s"] for x in s]) / 60.0
    fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    ax[0].plot(t, [x["rss_mib"] for x in s], "k.-", ms=3)
    ax[0].set_ylabel("resident memory (MiB)")
    ax[1].plot(t, [x["wall_per_sim_s"] for x in s], "b.-", ms=3)
    ax[1].set_ylabel("wall s per sim s")
    ax[2].plot(t, [x["filter_p50_us"] for x in s], "g.-", ms=3, label="median")
    ax[2].plot(t, [x["filter_p99_us"] for x in s], "r.-", ms=3, label="99th percentile")
    ax[2].set_ylabel("filter step (µs)")
    ax[2].set_yscale("log")
    ax[2].legend(loc="upper right", fontsize=8)
    ax[2].set_xlabel("simulated time (min)")
    goals = np.array([x["goals_reached"] for x in s])
    for k in np.flatnonzero(np.diff(goals) > 0):
        for a in ax:
            a.axvline(t[k + 1], color="0.85", lw=0.6, zorder=0)
    fig.suptitle(f"Soak: Warehouse, {result['goals_total']} goals ({result['laps']} laps), GP-CBF + {result['policy']}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=3, help="times the 9 goals are driven")
    ap.add_argument("--policy", default="pd", help="nominal policy (a registered name)")
    ap.add_argument("--resolution", type=float, default=0.1, help="map / value grid spacing, m (paper: 0.1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=float, default=30.0, help="simulated s per sample")
    ap.add_argument("--settle", type=float, default=300.0, help="memory reference: after this many simulated s")
    ap.add_argument("--max-time", type=float, default=7200.0, help="time budget, simulated s")
    ap.add_argument("--plot", nargs="?", const="docs/soak.png", default=None)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--method", default="gpcbf", help="a registered filter method (gpcbf, gpcbf_sound, oracle, …)")
    ap.add_argument("--config", action="append", default=[], metavar="KEY=VALUE", help="a method setting (repeatable)")
    args = ap.parse_args(argv)
    if args.laps < 1 or args.window <= 0 or args.max_time <= 0:
        ap.error("--laps must be ≥ 1 and --window, --max-time positive")
    res = {"benchmark": "soak", "command": "python benchmarks/soak.py " + " ".join(argv or sys.argv[1:]),
           **run(args.laps, args.policy, args.resolution, args.seed, args.window, args.settle, args.max_time,
                 args.method, parse_config(args.config, [args.method])[args.method])}
    if args.plot:
        plot(res, args.plot)
    for s in res["samples"]:
        print(f"t={s['sim_s']:7.0f}s wall={s['wall_s']:7.1f}s rss={s['rss_mib']:7.1f}MiB "
              f"wall/sim={s['wall_per_sim_s']:.3f} filter p50={s['filter_p50_us']:.0f}us p99={s['filter_p99_us']:.0f}us "
              f"goals={s['goals_reached']}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    print(json.dumps({k: v for k, v in res.items() if k != "samples"}))
    return res


if __name__ == "__main__":
    main()
