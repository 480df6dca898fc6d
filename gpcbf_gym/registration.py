"""The package's env ids and their registration with Gymnasium (``gymnasium.make`` finds them once
this module is imported; importing ``gpcbf_gym`` imports it). A module of its own, below the envs,
so that ``gpcbf_gym.envs.make`` can name the registered ids without an upward import (importing
this module still runs ``gpcbf_gym/__init__`` first, as any submodule import does).
"""
from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS"]

_STEPS_PER_S = 40  # 40 Hz control
#: The registered env ids and their truncation horizons (sim seconds; the paper's slowest
#: method took 1780 s on Warehouse, so the horizon leaves room for it).
_ENVS = {
    "gpcbf_gym/SimpleNav-v0": ({"world": "simple_nav"}, 600),
    "gpcbf_gym/SimpleNavHW-v0": ({"world": "simple_nav_hw"}, 600),
    "gpcbf_gym/Warehouse-v0": ({"world": "warehouse"}, 3600),
    "gpcbf_gym/Nav-v0": ({}, 3600),
    "gpcbf_gym/RandomNav-v0": ({}, 900),
    "gpcbf_gym/BARN-v0": ({}, 100),  # the challenge's time limit
}
_ENTRY_POINTS = {"gpcbf_gym/RandomNav-v0": "gpcbf_gym.envs.random_nav:RandomNavEnv",
                 "gpcbf_gym/BARN-v0": "gpcbf_gym.envs.barn:BarnEnv"}
ENV_IDS: tuple[str, ...] = tuple(_ENVS)

for _id, (_kwargs, _seconds) in _ENVS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=_ENTRY_POINTS.get(_id, "gpcbf_gym.envs.nav_env:NavEnv"),
            kwargs=_kwargs,
            max_episode_steps=_seconds * _STEPS_PER_S,
        )

# The real Jackal over ROS 2 (optional `ros` extra; rclpy is imported only when it is made).
# Not in ENV_IDS: making it needs a robot or `gpcbf-gym sim-bridge` on the DDS graph.
if "gpcbf_gym/JackalROS2-v0" not in registry:
    register(id="gpcbf_gym/JackalROS2-v0", entry_point="gpcbf_gym.envs.ros2.backend:JackalROS2Env")
