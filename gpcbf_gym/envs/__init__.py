"""Environments: ``NavEnv`` (pymunk + LiDAR) and its LiDAR model."""
from ._task import GoalSequence
from .lidar import LidarConfig, RayCaster, beam_angles
from .make import make_env, resolve_env_id
from .nav_env import NavEnv, build_space, resolve_world

__all__ = ["NavEnv", "LidarConfig", "RayCaster", "beam_angles", "build_space", "resolve_world", "GoalSequence",
           "make_env", "resolve_env_id"]
