"""The policy shipped with the package: ``load_pretrained()`` and the ``pretrained`` policy entry.

``pretrained/<name>.zip`` is a stable-baselines3 model and ``pretrained/<name>.json`` its
``model.json`` (algorithm, the :class:`~gpcbf_gym.training.task.NavTask` observation it was
trained on, the training command and its measured evaluation). The task observation is built
from the env's ``info`` only, so the policy drives any world, any LiDAR beam count and the ROS 2
backend; ``gpcbf-gym run --policy pretrained`` runs it behind the filter.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym

from .policies import PolicyController, load_policy

__all__ = ["PRETRAINED_DIR", "PRETRAINED_POLICIES", "pretrained_path", "pretrained_metadata", "load_pretrained", "pretrained_policy"]

#: Where the shipped models live (package data).
PRETRAINED_DIR: Path = Path(__file__).with_name("pretrained")

#: The shipped policies; the first is the default.
PRETRAINED_POLICIES: tuple[str, ...] = ("nav_ppo",)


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


def load_pretrained(name: str = PRETRAINED_POLICIES[0], deterministic: bool = True) -> PolicyController:
    """The shipped policy as a controller: ``action = controller(obs, info)``.

    :param name: a name in :data:`PRETRAINED_POLICIES`.
    :param deterministic: the policy's mean action.
    """
    return load_policy(pretrained_path(name), deterministic=deterministic)


def pretrained_policy(env: gym.Env, name: str = PRETRAINED_POLICIES[0]) -> PolicyController:
    """Policy-registry entry: ``pretrained_policy(env)`` → the shipped controller for ``env``.

    Takes the env like ``PDController(env)`` does; the controller needs nothing from it (the
    observation is rebuilt from each step's ``info``), but the env must be a gpcbf_gym nav env.

    :param env: the env the controller will drive.
    :param name: a name in :data:`PRETRAINED_POLICIES`.
    :raises TypeError: an env without the nav ``info`` contract (no ``world``/``lidar``).
    """
    base = env.unwrapped
    if not hasattr(base, "action_to_control"):
        raise TypeError(f"the pretrained policy drives gpcbf_gym nav envs; got {type(base).__name__}")
    return load_pretrained(name)
