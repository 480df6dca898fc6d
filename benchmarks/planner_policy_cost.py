"""The planner policy's own cost: wall and CPU time per simulated second of a closed loop with
PlannerPolicy against the same loop with the paper's PD, side by side (interleaved repeats in
one process), alone and behind the Oracle filter; and the policy's per-call time.

Usage: python benchmarks/planner_policy_cost.py [--seconds 40] [--repeats 3] [--oracle-seconds 20]
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.policies import PDController, PlannerPolicy


def loop(env, policy, seconds: float, seed: int = 0) -> dict:
    """Run ``seconds`` of sim time (resetting after an episode ends); per-sim-second costs."""
    obs, info = env.reset(seed=seed)
    steps = int(seconds / env.unwrapped.dt)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            obs, info = env.reset(seed=seed)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"wall_ms_per_sim_s": 1e3 * wall / seconds, "cpu_ms_per_sim_s": 1e3 * cpu / seconds}


def side_by_side(make_env, seconds: float, repeats: int) -> dict:
    rows = {"pd": [], "planner": []}
    calls = []
    for _ in range(repeats):
        for name in ("pd", "planner"):
            env = make_env()
            policy = PDController(env) if name == "pd" else PlannerPolicy(env)
            rows[name].append(loop(env, policy, seconds))
            if name == "planner":
                calls += policy.call_times_s
    out = {}
    for name, rs in rows.items():
        out[name] = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
    out["ratio_wall"] = out["planner"]["wall_ms_per_sim_s"] / out["pd"]["wall_ms_per_sim_s"]
    out["ratio_cpu"] = out["planner"]["cpu_ms_per_sim_s"] / out["pd"]["cpu_ms_per_sim_s"]
    a = np.asarray(calls) * 1e6
    out["planner_call_us"] = {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
                              "p99": float(np.percentile(a, 99)), "mean": float(a.mean()), "calls": int(a.size)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--oracle-seconds", type=float, default=20.0, help="0 skips the Oracle loop")
    args = ap.parse_args()
    result = {"alone_simple_nav": side_by_side(lambda: gym.make("gpcbf_gym/SimpleNav-v0"), args.seconds, args.repeats)}
    if args.oracle_seconds > 0:
        from gpcbf_gym.baselines import Oracle

        result["oracle_simple_nav"] = side_by_side(lambda: Oracle(gym.make("gpcbf_gym/SimpleNav-v0")), args.oracle_seconds, 1)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
