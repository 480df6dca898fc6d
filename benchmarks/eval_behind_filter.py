"""A trained policy deployed behind GP-CBF (the training preset) on held-out RandomNav worlds.

For a run trained without the filter: how far its policy gets once the filter stands in front of
it. The worlds are those of the training runs' evaluation (RandomNav seeds ``--seed`` and up,
forest and rooms, difficulty 0, 90 simulated s each). Prints one JSON object as its last line.

    python benchmarks/eval_behind_filter.py RUN_DIR [--episodes 30] [--seed 10000]
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import gpcbf_gym  # noqa: F401
from gpcbf_gym.training import TrainConfig
from gpcbf_gym.policies.pretrained import evaluation_summary
from gpcbf_gym.training import evaluate_policy_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, help="a train output directory (its model.zip)")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=10_000, help="first evaluation seed")
    a = p.parse_args()
    cfg = TrainConfig(env="RandomNav", env_kwargs={"kind": ["forest", "rooms"], "difficulty": 0.0}, task={}, eval_max_time=90.0)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        recs = evaluate_policy_episodes(a.run_dir / "model.zip", cfg, filtered=True, episodes=a.episodes, seed=a.seed)
    print(json.dumps({"benchmark": "eval_behind_filter", "run": str(a.run_dir), "filter_config": cfg.filter_config,
                      "wall_s": round(time.perf_counter() - t0, 1), **evaluation_summary(recs)}))


if __name__ == "__main__":
    main()
