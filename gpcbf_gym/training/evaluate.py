"""A trained policy's episodes through the episode loop, behind the filter or alone."""
from __future__ import annotations

from typing import Any, Optional

from .config import TrainConfig

__all__ = ["evaluate_policy_episodes"]


def evaluate_policy_episodes(
    policy: Any,
    config: TrainConfig,
    filtered: bool,
    episodes: int = 1,
    seed: int = 10_000,
    max_time: Optional[float] = None,
) -> list[dict[str, Any]]:
    """Episode records (``gpcbf_gym.episode.run_episode``) of ``policy`` on the run's env (with a
    ``mix``, its first entry's).

    :param policy: anything :func:`~gpcbf_gym.policies.load_policy` accepts.
    :param config: the run's settings (env, LiDAR beams, filter config).
    :param filtered: behind the training's filter (``config.filter_method``) or alone (``"none"``).
    :param episodes: number of episodes (seeds ``seed``, ``seed + 1`` …).
    :param max_time: simulated s per episode (default ``config.eval_max_time``).
    """
    from ..envs.make import make_env
    from ..episode import run_episode
    from ..policies.learned import load_policy

    controller = load_policy(policy)
    records = []
    for k in range(episodes):
        fam = config.family(0)
        env = make_env(fam["env"], fam["world"], **{k2: v for k2, v in fam["kwargs"].items() if k2 != "world"})
        controller.bind(env)  # a guided policy's planner follows this env
        rec, _ = run_episode(
            env, method=config.filter_method if filtered else "none", seed=seed + k, max_time=max_time or config.eval_max_time,
            progress=False, method_kwargs=dict(fam["filter_config"]) if filtered else {}, controller=controller,
        )
        env.close()
        rec["method"] = "policy+gpcbf" if filtered else "policy"
        records.append(rec)
    return records
