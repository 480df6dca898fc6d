"""Filtered against unfiltered training throughput, in one run, and where a filtered step's time goes.

Part 1 trains PPO with :func:`gpcbf_gym.training.train` twice on the same task (RandomNav
forest/rooms, the NavTask observation, 4 sub-envs, the safe-RL runs' settings), once behind
GP-CBF at the training preset and once without, and reports the training steps (policy
decisions) per second of each and their ratio. Part 2 drives one filtered sub-env with random
actions and splits its wall time into the filter's reset (new world: map reset and the first
refine), scheduled map updates, scheduled refines, the per-step filter call (value lookup and
QP) and the rest (physics, LiDAR, the task wrapper). Prints one JSON object as its last line.

    python benchmarks/train_throughput.py [--decisions 4096] [--n-envs 4] [--breakdown-decisions 2000]
        [--filter-config '{"map_hz": 2.0}'] [--beams 90] [--vec-env dummy|subproc]

``--vec-env`` picks the vector env of both runs; ``--filtered-vec-env`` that of the filtered run
alone (each run at its best: an unfiltered step is too cheap to gain from subprocesses).
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings

import numpy as np

import gpcbf_gym  # noqa: F401
from gpcbf_gym.training import FAST_FILTER_CONFIG, TrainConfig, train
from gpcbf_gym.training import make_training_env
from gpcbf_gym.wrappers import UncertifiedStartWarning, filter_timing

ENV_KWARGS = {"kind": ["forest", "rooms"], "difficulty": 0.0}
ALGO_KWARGS = {"n_steps": 512, "batch_size": 256, "n_epochs": 5}


def config_for(filtered: bool, decisions: int, n_envs: int, beams: int, filter_config: dict, out: str,
               vec_env: str = "dummy") -> TrainConfig:
    return TrainConfig(env="RandomNav", env_kwargs=dict(ENV_KWARGS), task={}, n_envs=n_envs, total_timesteps=decisions,
                       vec_env=vec_env,
                       seed=0, filtered=filtered, filter_config={**FAST_FILTER_CONFIG, **filter_config},
                       lidar_beams=beams, algo_kwargs=dict(ALGO_KWARGS), eval_episodes=0, checkpoint_freq=0,
                       tensorboard=False, out=out)


def training_rate(filtered: bool, decisions: int, n_envs: int, beams: int, filter_config: dict,
                  vec_env: str = "dummy") -> dict:
    with tempfile.TemporaryDirectory() as out:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UncertifiedStartWarning)
            s = train(config_for(filtered, decisions, n_envs, beams, filter_config, out, vec_env))
    t = s["training"]
    return {"decisions": decisions, "vec_env": vec_env, "wall_s": round(t["wall_time_s"], 2),
            "decisions_per_s": round(t["steps_per_s"], 2), "episodes": t["episodes"], "collisions": t["collisions"],
            "interventions": t["interventions"]}


def breakdown(decisions: int, beams: int, filter_config: dict, seed: int = 0) -> dict:
    """Wall-time split of one filtered sub-env under random actions (new worlds at each reset)."""
    cfg = config_for(True, decisions, 1, beams, filter_config, tempfile.gettempdir())
    env = make_training_env(cfg, 0, True, None)
    rng = np.random.default_rng(seed)
    reset_s = step_filter_s = 0.0
    resets = env_steps = 0
    t_all = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UncertifiedStartWarning)
        t0 = time.perf_counter()
        env.reset(seed=seed)
        reset_s += time.perf_counter() - t0
        resets += 1
        tm = filter_timing(env)
        map_s, refine_s = 0.0, 0.0
        map0, refine0 = tm["map_time_s"], tm["refine_time_s"]
        for k in range(decisions):
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
            env_steps += int(info["task"]["substeps"])
            tm = filter_timing(env)
            # the last substep's call stands for the decision's substeps (the calls differ little)
            step_filter_s += tm.get("filter_time_s", 0.0) * int(info["task"]["substeps"])
            if term or trunc:
                map_s += tm["map_time_s"] - map0
                refine_s += tm["refine_time_s"] - refine0
                t0 = time.perf_counter()
                env.reset(seed=seed + 1000 + k)
                reset_s += time.perf_counter() - t0
                resets += 1
                tm = filter_timing(env)
                # a reset's own map update and convergence count in reset_s, not in the deltas
                map0, refine0 = tm["map_time_s"], tm["refine_time_s"]
        tm = filter_timing(env)
        map_s += tm["map_time_s"] - map0
        refine_s += tm["refine_time_s"] - refine0
    total = time.perf_counter() - t_all
    env.close()
    rest = total - reset_s - map_s - refine_s - step_filter_s
    parts = {"reset": reset_s, "map_updates": map_s, "refines": refine_s, "filter_call": step_filter_s, "env_and_task": rest}
    return {"decisions": decisions, "env_steps": env_steps, "resets": resets, "wall_s": round(total, 2),
            "seconds": {k: round(v, 2) for k, v in parts.items()},
            "share": {k: round(v / total, 3) for k, v in parts.items()},
            "ms_per_env_step": round(1e3 * total / max(env_steps, 1), 3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--decisions", type=int, default=4096, help="PPO decisions (4 env steps each) per training run")
    p.add_argument("--n-envs", type=int, default=4)
    p.add_argument("--beams", type=int, default=90)
    p.add_argument("--breakdown-decisions", type=int, default=2000, help="random-action decisions of the time split (0: skip)")
    p.add_argument("--filter-config", type=json.loads, default={}, help="GPCBF keys over the training preset, JSON")
    p.add_argument("--vec-env", choices=("dummy", "subproc"), default="dummy", help="the vector env of both runs")
    p.add_argument("--filtered-vec-env", choices=("dummy", "subproc"), default=None,
                   help="the vector env of the filtered run (default: --vec-env)")
    a = p.parse_args()
    res = {"benchmark": "train_throughput", "machine": platform.node(), "filter_config": {**FAST_FILTER_CONFIG, **a.filter_config},
           "n_envs": a.n_envs, "beams": a.beams}
    res["unfiltered"] = training_rate(False, a.decisions, a.n_envs, a.beams, a.filter_config, a.vec_env)
    res["filtered"] = training_rate(True, a.decisions, a.n_envs, a.beams, a.filter_config, a.filtered_vec_env or a.vec_env)
    res["ratio_filtered_to_unfiltered"] = round(res["filtered"]["decisions_per_s"] / res["unfiltered"]["decisions_per_s"], 3)
    print(f"unfiltered {res['unfiltered']['decisions_per_s']} decisions/s, filtered {res['filtered']['decisions_per_s']}: "
          f"ratio {res['ratio_filtered_to_unfiltered']}", flush=True)
    if a.breakdown_decisions > 0:
        res["filtered_breakdown"] = breakdown(a.breakdown_decisions, a.beams, a.filter_config)
        print("filtered step, share of wall time:", res["filtered_breakdown"]["share"], flush=True)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
