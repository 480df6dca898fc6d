"""The training env of one sub-env, and the vector env of all of them.

Each sub-env is ``gym.make(env) → GPCBF → InterventionPenalty → [NavTask] → Monitor``; every
sub-env builds its own filter, so maps and value functions never mix.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Optional

import gymnasium as gym
import numpy as np

from .config import TrainConfig

__all__ = ["InterventionPenalty", "make_training_env", "make_vec_env"]


class InterventionPenalty(gym.Wrapper):
    """Subtract ``coef`` × ‖a_nom − a_safe‖₂ from the reward of a filtered env.

    The penalty teaches the policy to stay where the filter need not act (safe-RL "shield
    penalty"); ‖·‖ is in normalised action units, so it is 0 when the filter did not intervene.

    :param env: an env wrapped by a ``SafetyFilterWrapper`` (its info carries ``safety_filter``).
    :param coef: penalty weight, ≥ 0.
    """

    def __init__(self, env: gym.Env, coef: float) -> None:
        if not (coef >= 0 and math.isfinite(coef)):
            raise ValueError(f"coef must be finite and >= 0, got {coef}")
        super().__init__(env)
        self.coef = float(coef)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        sf = info.get("safety_filter")
        if sf is None:
            raise KeyError("InterventionPenalty needs info['safety_filter']: wrap the env in a safety filter first")
        correction = float(np.linalg.norm(np.asarray(sf["action_nom"], float) - np.asarray(sf["action_safe"], float)))
        penalty = self.coef * correction
        info["intervention_penalty"] = penalty
        return obs, float(reward) - penalty, terminated, truncated, info


def make_training_env(config: TrainConfig, rank: int = 0, filtered: Optional[bool] = None, monitor_dir: Optional[str] = None) -> gym.Env:
    """One training sub-env: ``gym.make`` (with ``max_episode_steps``) → GPCBF → penalty → NavTask → Monitor.

    Sub-env ``rank`` is made from ``config.family(rank)`` (its ``mix`` entry, if any).

    With a task, the task's reward replaces the env's, and the intervention penalty of each
    substep (``info["intervention_penalty"]``) is subtracted from it.

    Module-level (not a closure) so ``SubprocVecEnv`` can pickle ``functools.partial`` of it.

    :param config: the run's settings.
    :param rank: sub-env index (its Monitor file is ``<rank>.monitor.csv``).
    :param filtered: override ``config.filtered``.
    :param monitor_dir: where Monitor writes its CSV (None: no file).
    """
    from .. import registration  # noqa: F401  (registers the envs in a fresh subprocess)
    from stable_baselines3.common.monitor import Monitor

    fam = config.family(rank)
    env = gym.make(fam["env"], max_episode_steps=config.max_episode_steps, **fam["kwargs"])
    use_filter = config.filtered if filtered is None else filtered
    if use_filter:
        from ..methods import get_method

        env = get_method(config.filter_method)(env, **fam["filter_config"])
        if config.intervention_penalty > 0:
            env = InterventionPenalty(env, config.intervention_penalty)
    task = config.task_config()
    if task is not None:
        from ..policies.nav_task import NavTask

        env = NavTask(env, task)
    filename = None if monitor_dir is None else str(Path(monitor_dir) / str(rank))
    return Monitor(env, filename=filename, info_keywords=("goals_reached",))


def make_vec_env(config: TrainConfig, monitor_dir: Optional[str] = None):
    """The vector env of ``config.n_envs`` sub-envs, each with its own filter instance."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [functools.partial(make_training_env, config, i, None, monitor_dir) for i in range(config.n_envs)]
    if config.vec_env == "subproc" and config.n_envs > 1:
        # spawn, not fork: JAX's thread pools do not survive a fork.
        venv = SubprocVecEnv(fns, start_method="spawn")
    else:
        venv = DummyVecEnv(fns)
    venv.seed(config.seed)
    return venv
