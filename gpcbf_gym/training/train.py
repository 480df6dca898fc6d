"""Safe RL: train a navigation policy with stable-baselines3 behind the GP-CBF safety filter.

Each training sub-env is ``gym.make(env) → GPCBF → InterventionPenalty → [NavTask] → Monitor``
(``TrainConfig.task`` selects the learning task of :mod:`gpcbf_gym.policies.nav_task`): the policy
proposes an action, the filter (mapper → refineCBF value function → the QP of eq. (20)) replaces
it by the minimally modified safe one, and the env executes that. By default SB3 stores the
*policy's* action in its buffer (the shield is part of the environment from the learner's
view); ``buffer_action="executed"`` stores the executed one (:mod:`gpcbf_gym.training.safe_rl`). Every
sub-env of the vector env builds its own filter, so maps and value functions never mix.

:class:`SafetyStatsCallback` counts collisions from ``info["collision"]`` / ``info["cost"]`` on
every step (not only at episode ends), interventions, fallbacks and the filter's correction
‖a_nom − a_safe‖, and writes one row per finished episode to ``episodes.csv``; SB3's logger
writes ``progress.csv`` and TensorBoard events. At the end the model is evaluated with and
without the filter and the records are written to ``eval.json``.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .config import TrainConfig
from .envs import make_vec_env
from .evaluate import evaluate_policy_episodes

__all__ = ["train", "training_algorithm_class"]


def training_algorithm_class(config: TrainConfig) -> type:
    """The SB3 class to train: the algorithm's, or its executed-action variant (``buffer_action``)."""
    from ..policies.learned import algorithm_class

    if config.buffer_action == "executed":
        from .safe_rl import ExecutedActionPPO, ExecutedActionSAC

        return {"ppo": ExecutedActionPPO, "sac": ExecutedActionSAC}[config.algo]
    return algorithm_class(config.algo)


def _default_algo_kwargs(config: TrainConfig) -> dict[str, Any]:
    if config.algo == "ppo":
        # 1024 steps per update over all sub-envs: ~2 updates per 1000-step episode.
        return {"n_steps": max(1024 // config.n_envs, 64), "batch_size": 128, "n_epochs": 10, "gamma": 0.99, "ent_coef": 0.0}
    if config.algo == "sac":
        return {"learning_starts": 1000, "buffer_size": 100_000, "batch_size": 256}
    return {}


def train(config: TrainConfig) -> dict[str, Any]:
    """Train, checkpoint, save ``model.zip`` (+ ``model.json``), evaluate; returns the summary.

    Writes to ``config.out``: ``model.zip``, ``model.json`` (algo, env, filter config),
    ``progress.csv`` and TensorBoard events (SB3 logger), ``episodes.csv`` (one row per
    episode), ``monitor/<i>.monitor.csv``, ``checkpoints/``, ``eval.json`` and ``summary.json``.
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure

    from ..policies.learned import BoxScaledExtractor, load_model
    from .callbacks import DifficultyCurriculum, SafetyStatsCallback

    torch.set_num_threads(max(int(config.torch_threads), 1))
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "monitor").mkdir(exist_ok=True)
    venv = make_vec_env(config, monitor_dir=str(out / "monitor"))
    lagrange_cb = None
    if config.lagrangian is not None:
        from .safe_rl import LagrangeMultiplier, LagrangeUpdateCallback, LagrangianReward

        venv = LagrangianReward(venv, LagrangeMultiplier(**config.lagrangian))
        lagrange_cb = LagrangeUpdateCallback(venv)
    algo_kwargs = {**_default_algo_kwargs(config), **config.algo_kwargs}
    policy_kwargs = {**config.policy_kwargs, "features_extractor_class": BoxScaledExtractor, "net_arch": list(config.net_arch)}
    cls = training_algorithm_class(config)
    if config.init_model is not None:
        model = load_model(cls, config.init_model, env=venv, device="cpu", seed=config.seed, verbose=config.verbose, **algo_kwargs)
        if model.observation_space.shape != venv.observation_space.shape:
            raise ValueError(f"init_model {config.init_model} takes observations of shape {model.observation_space.shape}, "
                             f"the training env gives {venv.observation_space.shape}")
    else:
        model = cls("MlpPolicy", venv, seed=config.seed, device="cpu", verbose=config.verbose, policy_kwargs=policy_kwargs, **algo_kwargs)
    formats = ["csv"] + (["tensorboard"] if config.tensorboard else []) + (["stdout"] if config.verbose else [])
    model.set_logger(configure(str(out), formats))
    stats = SafetyStatsCallback(out / "episodes.csv")
    callbacks: list = [stats]
    if lagrange_cb is not None:
        callbacks.append(lagrange_cb)
    curriculum = None
    if config.curriculum is not None:
        curriculum = DifficultyCurriculum(**config.curriculum)
        callbacks.append(curriculum)
    if config.checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(max(config.checkpoint_freq // config.n_envs, 1), str(out / "checkpoints"), name_prefix=config.algo))
    t0 = time.perf_counter()
    model.learn(total_timesteps=config.total_timesteps, callback=CallbackList(callbacks), progress_bar=False,
                reset_num_timesteps=config.init_model is None)
    train_wall = time.perf_counter() - t0
    venv.close()
    model_path = out / "model.zip"
    model.save(str(model_path))
    task = config.task_config()
    meta = {
        "algo": config.algo,
        "env": config.env_id(),
        "world": config.world,
        "env_kwargs": config.make_kwargs(),
        "mix": None if config.mix is None else [config.family(i) for i in range(len(config.mix))],
        "max_episode_steps": config.max_episode_steps,
        "filtered": config.filtered,
        "filter_method": config.filter_method,
        "filter_config": config.filter_config,
        "observation_shape": list(venv.observation_space.shape),
        "observation": "task" if task is not None else "env",
        "task": None if task is None else task.to_dict(),
        "lidar_beams": int(config.lidar_beams),
        "buffer_action": config.buffer_action,
        "lagrangian": config.lagrangian,
        "curriculum_final_difficulty": None if curriculum is None else curriculum.difficulty,
        "total_timesteps": config.total_timesteps,
        "policy_kwargs": config.policy_kwargs,
        "init_model": config.init_model,
        "seed": config.seed,
    }
    model_path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=str))

    evaluation: dict[str, Any] = {}
    if config.eval_episodes > 0:
        t1 = time.perf_counter()
        evaluation = {cond: evaluate_policy_episodes(model_path, config, filtered=cond == "filtered",
                                                     episodes=config.eval_episodes, seed=config.eval_seed)
                      for cond in config.eval_conditions}
        evaluation["wall_time_s"] = time.perf_counter() - t1
        (out / "eval.json").write_text(json.dumps(evaluation, indent=2))
    summary = {
        "config": {**asdict(config), "net_arch": list(config.net_arch)},
        "training": {**stats.summary(), "wall_time_s": train_wall, "steps_per_s": config.total_timesteps / max(train_wall, 1e-9),
                     "lagrange": None if lagrange_cb is None else [list(h) for h in lagrange_cb.history],
                     "curriculum": None if curriculum is None else [list(h) for h in curriculum.history]},
        "model": str(model_path),
        "evaluation": {
            cond: {
                "goals_reached": [r["goals_reached"] for r in recs],
                "goals_total": [r["goals_total"] for r in recs],
                "goal_fraction": float(np.mean([r["goals_reached"] / max(r["goals_total"], 1) for r in recs])),
                "collisions": [r["collisions"] for r in recs],
                "min_clearance_m": [r["min_clearance_m"] for r in recs],
            }
            for cond, recs in evaluation.items() if isinstance(recs, list)
        },
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
