"""Making the package's envs by id, short name or world: what the command line, the benchmarks
and training share."""
from __future__ import annotations

from typing import Any

import gymnasium as gym

from ..registration import ENV_IDS  # importing it registers the envs

__all__ = ["resolve_env_id", "make_env"]


def resolve_env_id(name: str) -> str:
    """The registered env id of ``name``: an id (``gpcbf_gym/SimpleNav-v0``) or a short name
    (``SimpleNav``, ``gpcbf_gym/SimpleNav``).

    :param name: the id or short name.
    :raises ValueError: no registered env has that name.
    """
    if name in gym.registry:
        return name
    for candidate in (f"gpcbf_gym/{name}", f"gpcbf_gym/{name}-v0"):
        if candidate in gym.registry:
            return candidate
    raise ValueError(f"unknown env {name!r}; registered: {', '.join(ENV_IDS)}")


def make_env(env: str = "gpcbf_gym/SimpleNav-v0", world: Any = None, world_override: Any = None, **kwargs: Any) -> gym.Env:
    """``gym.make`` an env of the package.

    :param env: registered env id or short name.
    :param world: a world name, world file or ``World``: selects ``Nav-v0`` with that world.
    :param world_override: keeps the env's id and registration (horizon) but replaces its world
        (e.g. the same world with fewer goals).
    :param kwargs: further ``gym.make`` keyword arguments (``lidar_beams``, ``render_mode``, ...).
    """
    if world is not None:
        return gym.make("gpcbf_gym/Nav-v0", world=world, **kwargs)
    if world_override is not None:
        kwargs["world"] = world_override
    return gym.make(resolve_env_id(env), **kwargs)
