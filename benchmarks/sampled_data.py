"""What the sampled-data condition and its slack do, on BARN worlds behind the planner.

For each world, the exact-map Oracle behind ``PlannerPolicy`` (100 s, seed 0) is run in three
filters: the continuous-time CBF row alone with no margin (the paper's filter), the sampled-data
condition with no slack, and the default (condition + 5 mm slack, with the derived margin). Per
run it reports the contacts, the smallest clearance, the fallbacks and, for the continuous-row
run, how often h fell over one held period by more than the row allows (h(x⁺) − h(x) below
−γ·h·dt on steps with h ≥ 0) and the worst such shortfall. The last line is one JSON object.

    python benchmarks/sampled_data.py --worlds 0 30 210 270
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import Oracle
from gpcbf_gym.policies import make_policy

#: the filters compared: the paper's, the condition without slack, the default
VARIANTS = {
    "continuous": {"sample_dt": None, "clearance_margin": 0.0},
    "sampled, no slack": {"sample_slack": 0.0},
    "default": {},
}


def run(world: int, config: dict, seconds: float) -> dict:
    env = Oracle(gym.make("gpcbf_gym/BARN-v0", world_index=world), **config)
    policy = make_policy("planner", env)
    obs, info = env.reset(seed=0)
    sf = env.safety_filter
    gamma, dt = sf.config.gamma, env.unwrapped.dt
    x0 = np.array(info["state"])
    short = steps = fallbacks = 0
    worst, min_clear, contact = 0.0, np.inf, False
    t0 = time.perf_counter()
    for _ in range(int(seconds / dt)):
        h0 = sf.barrier.value(x0)
        obs, _, term, trunc, info = env.step(policy(obs, info))
        x1 = np.array(info["state"])
        drop = sf.barrier.value(x1) - h0 + gamma * h0 * dt
        if h0 >= 0.0:
            steps += 1
            short += drop < -1e-5
            worst = min(worst, drop)
        fallbacks += bool(info["safety_filter"]["fallback"])
        min_clear = min(min_clear, float(info["clearance"]))
        contact |= bool(info["collision"])
        x0 = x1
        if term or trunc:
            break
    env.close()
    return {"world": world, "contact": contact, "min_clearance_m": min_clear, "fallbacks": fallbacks,
            "steps_h_nonneg": steps, "steps_short_of_the_row": int(short), "worst_shortfall": worst,
            "goal": info["goals_reached"] == info["goals_total"], "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, nargs="+", default=[0, 30, 210, 270])
    ap.add_argument("--seconds", type=float, default=100.0)
    args = ap.parse_args()
    out: dict = {}
    for name, config in VARIANTS.items():
        out[name] = [run(w, config, args.seconds) for w in args.worlds]
        for r in out[name]:
            print(f"{name:<18} world {r['world']:>3}: contact {r['contact']!s:<5} min clearance {r['min_clearance_m']:+.4f} m"
                  f"  fallbacks {r['fallbacks']:>3}  short of the row {r['steps_short_of_the_row']}/{r['steps_h_nonneg']}"
                  f" (worst {r['worst_shortfall']:+.4f})", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
