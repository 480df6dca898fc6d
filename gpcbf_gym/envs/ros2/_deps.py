"""Lazy imports of the optional ROS 2 stack (the ``ros`` extra).

Nothing in ``gpcbf_gym`` imports rclpy at import time: the ROS 2 wheels are an optional extra,
and a user who only simulates must not need them. Every ROS entry point calls these helpers,
which turn a missing package into ``gymnasium.error.DependencyNotInstalled`` naming the extra.
"""
from __future__ import annotations

from types import ModuleType
from typing import Any

from gymnasium.error import DependencyNotInstalled

from ..._extras import install_hint

__all__ = ["INSTALL_HINT", "require_rclpy", "ros_messages", "require_rosbags"]

INSTALL_HINT = install_hint("ros")


def require_rclpy() -> ModuleType:
    """Import and return ``rclpy``; raise ``DependencyNotInstalled`` naming the extra if absent."""
    try:
        import rclpy  # noqa: PLC0415 (lazy on purpose)
        import rclpy.executors  # noqa: F401
        import rclpy.qos  # noqa: F401
    except ImportError as exc:
        raise DependencyNotInstalled(
            f"the ROS 2 backend needs rclpy and the message packages ({exc}); install them with: {INSTALL_HINT}"
        ) from exc
    return rclpy


def ros_messages() -> Any:
    """The message classes we use, as a namespace: LaserScan, Odometry, Twist, TwistStamped, Float64, String."""
    require_rclpy()
    try:
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import Float64, String
    except ImportError as exc:
        raise DependencyNotInstalled(
            f"the ROS 2 backend needs sensor_msgs, nav_msgs and geometry_msgs ({exc}); install them with: {INSTALL_HINT}"
        ) from exc

    class _Msgs:
        pass

    m = _Msgs()
    m.LaserScan, m.Odometry, m.Twist, m.TwistStamped, m.Float64, m.String = LaserScan, Odometry, Twist, TwistStamped, Float64, String
    return m


def require_rosbags() -> ModuleType:
    """Import and return ``rosbags``; raise ``DependencyNotInstalled`` naming the extra if absent."""
    try:
        import rosbags  # noqa: PLC0415
        import rosbags.highlevel  # noqa: F401
        import rosbags.rosbag2  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError as exc:
        raise DependencyNotInstalled(f"bag record/replay needs rosbags ({exc}); install it with: {INSTALL_HINT}") from exc
    return rosbags
