"""The real-Jackal backend over ROS 2: the NavEnv API on a Clearpath Jackal (or the sim bridge).

- ``JackalROS2Env`` / ``RosConfig`` (``backend``): scans + odometry in, velocity commands out,
  with a link watchdog; registered as ``gpcbf_gym/JackalROS2-v0``.
- ``conversions``: LaserScan ↔ scan dict, Odometry ↔ state, Twist(Stamped) ↔ (v, ω).
- ``SimBridge`` (``sim_bridge``): the pymunk simulation as a Jackal-like ROS 2 node.
- ``BagRecorder`` / ``replay_bag`` (``bags``): MCAP record and offline replay; ``BagEnv``
  (``bag_env``): a bag as an env, which a method replays through the episode loop
  (``gpcbf_gym.replay.replay_method``).

Importing this package does not import rclpy (the optional ``ros`` extra); constructing a node
does, and raises ``gymnasium.error.DependencyNotInstalled`` naming the extra when it is missing.
"""
from .backend import CommandIntegrator, JackalROS2Env, RosConfig, resolve_topic
from .bag_env import BagEnv
from .bags import BagRecorder, ReplayResult, replay_bag, world_from_bag

__all__ = [
    "JackalROS2Env",
    "RosConfig",
    "CommandIntegrator",
    "resolve_topic",
    "BagRecorder",
    "BagEnv",
    "ReplayResult",
    "replay_bag",
    "world_from_bag",
    "SimBridge",
]


def __getattr__(name: str):
    # the bridge pulls in pymunk; import it only when asked for
    if name == "SimBridge":
        from .sim_bridge import SimBridge

        return SimBridge
    raise AttributeError(f"module 'gpcbf_gym.envs.ros2' has no attribute {name!r}")
