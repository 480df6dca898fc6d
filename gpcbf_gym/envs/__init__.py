"""Environments: ``NavEnv`` (pymunk + LiDAR), ``RandomNavEnv`` (a generated world per reset),
``BarnEnv`` (the BARN challenge) and the LiDAR model."""
from .navigation import GoalSequence
from .barn import BarnEnv
from .lidar import LidarConfig, RayCaster, beam_angles
from .make import make_env, resolve_env_id
from .nav_env import NavEnv, build_space, resolve_world
from .random_nav import RandomNavEnv

__all__ = ["NavEnv", "RandomNavEnv", "BarnEnv", "LidarConfig", "RayCaster", "beam_angles", "build_space", "resolve_world",
           "GoalSequence", "make_env", "resolve_env_id"]
