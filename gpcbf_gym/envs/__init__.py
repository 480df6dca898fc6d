"""Environments: ``NavEnv`` (pymunk + LiDAR), ``RandomNavEnv`` (a generated world per reset) and the LiDAR model."""
from .lidar import LidarConfig, RayCaster, beam_angles
from .nav_env import NavEnv, build_space, resolve_world
from .random_nav import RandomNavEnv

__all__ = ["NavEnv", "RandomNavEnv", "LidarConfig", "RayCaster", "beam_angles", "build_space", "resolve_world"]
