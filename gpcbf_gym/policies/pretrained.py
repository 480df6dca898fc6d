"""The policies shipped with the package: ``load_pretrained()`` and the ``pretrained`` policy entry.

``pretrained/<name>.zip`` is a stable-baselines3 model and ``pretrained/<name>.json`` its
``model.json`` (algorithm, the :class:`~gpcbf_gym.policies.nav_task.NavTask` observation it was
trained on, the training command, its training totals and the evaluation the run made, if any:
docs/results.md holds the measured one). The task observation is built from the env's ``info``
(and the planner of its path point, built for the env the controller is bound to), so the policy
drives any world, any LiDAR beam count and the ROS 2 backend; ``gpcbf-gym run --policy
pretrained`` runs it behind the filter.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Optional

import gymnasium as gym

from .learned import PolicyController, load_policy

__all__ = ["PRETRAINED_DIR", "PRETRAINED_POLICIES", "pretrained_path", "pretrained_metadata", "load_pretrained",
           "pretrained_policy", "evaluation_summary", "ship_run"]

#: Where the shipped models live (package data).
PRETRAINED_DIR: Path = Path(__file__).with_name("pretrained")

#: The shipped policies; the first is the default. ``nav_ppo_gpcbf`` is residual PPO trained behind
#: GP-CBF (its action corrects the action of a planner on the robot's own map); ``nav_ppo`` the same
#: task trained without a filter.
PRETRAINED_POLICIES: tuple[str, ...] = ("nav_ppo_gpcbf", "nav_ppo")


def pretrained_path(name: str = PRETRAINED_POLICIES[0]) -> Path:
    """The ``.zip`` of a shipped policy.

    :param name: a name in :data:`PRETRAINED_POLICIES`.
    :raises ValueError: an unknown name. :raises FileNotFoundError: the package lacks the file.
    """
    if name not in PRETRAINED_POLICIES:
        raise ValueError(f"unknown pretrained policy {name!r}; shipped: {', '.join(PRETRAINED_POLICIES)}")
    path = PRETRAINED_DIR / f"{name}.zip"
    if not path.is_file():
        raise FileNotFoundError(f"the pretrained policy {path} is missing from the installed package")
    return path


def pretrained_metadata(name: str = PRETRAINED_POLICIES[0]) -> dict[str, Any]:
    """The shipped policy's ``model.json`` (task, training command, evaluation)."""
    return json.loads(pretrained_path(name).with_suffix(".json").read_text())


def load_pretrained(name: str = PRETRAINED_POLICIES[0], deterministic: bool = True, env: Any = None) -> PolicyController:
    """The shipped policy as a controller: ``action = controller(obs, info)``.

    :param name: a name in :data:`PRETRAINED_POLICIES`.
    :param deterministic: the policy's mean action.
    :param env: the env it will drive. The shipped policies follow a planner's path point, so a
        controller loaded without one must be given it with ``controller.bind(env)`` before its
        first call (:func:`~gpcbf_gym.policies.load_policy`).
    """
    return load_policy(pretrained_path(name), deterministic=deterministic, env=env)


def pretrained_policy(env: gym.Env, name: str = PRETRAINED_POLICIES[0]) -> PolicyController:
    """Policy-registry entry: ``pretrained_policy(env)`` → the shipped controller for ``env``.

    Takes the env like ``PDController(env)`` does; the controller needs nothing from it (the
    observation is rebuilt from each step's ``info``), but the env must be a gpcbf_gym nav env.

    :param env: the env the controller will drive.
    :param name: a name in :data:`PRETRAINED_POLICIES`.
    :raises TypeError: an env that is not a :class:`~gpcbf_gym.envs.base.RobotEnv`.
    """
    from ..envs.base import check_robot_env

    check_robot_env(env.unwrapped, "the pretrained policy")
    return load_pretrained(name, env=env)


def evaluation_summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals of evaluation episode records (``eval.json``'s lists): goals, collisions, seeds.

    :param records: ``run_episode`` records of one condition.
    """
    seeds = [r.get("seed") for r in records]
    reached = sum(int(r["goals_reached"]) for r in records)
    total = sum(int(r["goals_total"]) for r in records)
    return {
        "episodes": len(records),
        "seeds": seeds if len(seeds) <= 3 else [seeds[0], "...", seeds[-1]],
        "goal_fraction": reached / max(total, 1),
        "goals_reached": reached,
        "goals_total": total,
        "episodes_with_collision": sum(int(r["collisions"]) > 0 for r in records),
        "all_goals_episodes": sum(int(r["goals_reached"]) == int(r["goals_total"]) for r in records),
        "min_clearance_m": min((float(r["min_clearance_m"]) for r in records), default=None),
    }


def ship_run(run_dir: str | Path, name: str, command: Optional[str] = None, dest: Optional[Path] = None) -> Path:
    """Copy a training run's model into the package as ``<name>.zip`` + ``<name>.json``.

    The ``.json`` is the run's ``model.json`` plus the command that trained it, its training
    totals (``summary.json``) and a summary of each ``eval.json`` condition
    (:func:`evaluation_summary`).

    :param run_dir: a ``train`` output directory (``model.zip``, ``model.json``, ``summary.json``).
    :param name: the shipped name. :param command: the training command line, recorded.
    :param dest: where to write (default :data:`PRETRAINED_DIR`).
    :returns: the written ``.zip``.
    :raises FileNotFoundError: the run lacks its model or summary.
    """
    run_dir, dest = Path(run_dir), Path(dest or PRETRAINED_DIR)
    for f in ("model.zip", "model.json", "summary.json"):
        if not (run_dir / f).is_file():
            raise FileNotFoundError(f"{run_dir / f} is missing: ship_run takes a finished train output directory")
    meta = json.loads((run_dir / "model.json").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    meta["command"] = command
    meta["training"] = {k: summary["training"][k] for k in ("steps", "episodes", "collisions", "interventions", "fallbacks",
                                                            "goals_reached_total", "wall_time_s", "steps_per_s")
                        if k in summary["training"]}
    evaluation = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").is_file() else {}
    horizon = summary.get("config", {}).get("eval_max_time")
    meta["evaluation"] = {cond: {"env": meta["env"], "env_kwargs": meta["env_kwargs"], "max_time_s": horizon,
                                 **evaluation_summary(recs)}
                          for cond, recs in evaluation.items() if isinstance(recs, list)}
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"{name}.zip"
    shutil.copyfile(run_dir / "model.zip", out)
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    return out
