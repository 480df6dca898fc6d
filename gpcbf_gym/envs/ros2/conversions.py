"""ROS 2 message ↔ gpcbf_gym data: LaserScan ↔ scan dict, Odometry ↔ state, Twist(Stamped) ↔ (v, ω).

The filter reads only ``info["state"]`` = [px, py, θ, v] and ``info["scan"]`` (the NavEnv
contract), so these functions are the whole interface between the paper's method and a real
Jackal: the LiDAR returns of section V become world-frame surface points for the GP-SDF mapper
(eqs. (11)–(15)), the EKF odometry becomes the state x of eq. (21), and the filtered input
[a, ω] leaves as a velocity command.

Readers (``*_from_*``) only use attribute access, so they accept rclpy messages and the
dataclasses ``rosbags`` deserializes alike (offline replay needs no rclpy). Writers
(``*_msg``) build rclpy messages and import the message packages lazily.

Conventions (REP 103/117): a beam with no return is ``+inf`` in a LaserScan and is reported here
as ``hit = False`` at ``range_max`` — exactly as the simulator does — never as an obstacle.
Beams below ``range_min`` or NaN are likewise not hits.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = [
    "yaw_from_quaternion",
    "quaternion_from_yaw",
    "stamp_to_ns",
    "ns_to_stamp",
    "compose_pose",
    "scan_from_laserscan",
    "laserscan_msg",
    "state_from_odometry",
    "odom_to_world",
    "odometry_msg",
    "command_from_twist",
    "twist_msg",
]


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a quaternion, rad in (−π, π]; roll and pitch are ignored (planar robot)."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a pure rotation by ``yaw`` about z."""
    return 0.0, 0.0, float(np.sin(0.5 * yaw)), float(np.cos(0.5 * yaw))


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Any:
    """Integer nanoseconds → ``builtin_interfaces/msg/Time`` (rclpy)."""
    from builtin_interfaces.msg import Time

    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def compose_pose(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Pose ``a ⊕ b`` in SE(2): ``b`` (x, y, θ) expressed in frame ``a`` → the same pose in ``a``'s parent frame."""
    ax, ay, at = (float(v) for v in a[:3])
    bx, by, bt = (float(v) for v in b[:3])
    c, s = np.cos(at), np.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, float(np.arctan2(np.sin(at + bt), np.cos(at + bt)))])


def scan_from_laserscan(
    msg: Any,
    pose: Sequence[float],
    range_cap: float | None = None,
    noise_std: float = 0.0,
    laser_offset: Sequence[float] = (0.0, 0.0, 0.0),
) -> dict[str, Any]:
    """A ``sensor_msgs/LaserScan`` taken at robot ``pose`` → the NavEnv scan dict.

    :param msg: the LaserScan (rclpy message or rosbags dataclass).
    :param pose: robot pose [x, y, θ] in the world frame when the scan was taken.
    :param range_cap: optional cap on the usable range, m (the scan's ``range_max`` otherwise).
    :param noise_std: the sensor's range noise σ, m, passed on to the mapper.
    :param laser_offset: the laser frame's pose (x, y, yaw) in the robot's base frame.
    :returns: dict with ``ranges`` (beams without a return within ``range_max`` at ``range_max``,
        unreadable ones at 0), ``angles`` (laser
        frame), ``points`` (N, 2) world frame, ``hit`` mask, ``origin`` (laser pose in the world),
        ``range_max``, ``noise_std``, ``stamp_ns``.
    """
    raw = np.asarray(msg.ranges, dtype=np.float32).astype(float)
    n = raw.size
    # LaserScan's fields are float32 on the wire, but an rclpy message built in-process holds
    # float64 until serialized: round first, then float64 arithmetic in one fixed order, so a
    # live, a replayed and a locally built message give bit-identical scans
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    angles = f32(msg.angle_min) + np.arange(n, dtype=float) * f32(msg.angle_increment)
    rmax = f32(msg.range_max)
    if range_cap is not None:
        rmax = min(rmax, float(range_cap))
    rmin = f32(msg.range_min)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(raw) & (raw >= rmin) & (raw < rmax)
        # nothing within range_max (+inf, or at or beyond it): at range_max; a reading that says
        # nothing of what is there (NaN, −inf, under range_min: an obstacle may be at the sensor) at 0
        no_return = np.isposinf(raw) | (np.isfinite(raw) & (raw >= rmax))
    ranges = np.where(hit, raw, np.where(no_return, rmax, 0.0))
    origin = compose_pose(pose, laser_offset)
    world_angles = origin[2] + angles
    points = np.stack([origin[0] + ranges * np.cos(world_angles), origin[1] + ranges * np.sin(world_angles)], axis=-1)
    return {
        "ranges": ranges,
        "angles": angles,
        "points": points,
        "hit": hit,
        "origin": origin,
        "range_max": rmax,
        "noise_std": float(noise_std),
        "stamp_ns": stamp_to_ns(msg.header.stamp),
    }


def laserscan_msg(scan: dict[str, Any], stamp_ns: int, frame_id: str, range_min: float = 0.0, scan_time: float = 0.0) -> Any:
    """The NavEnv scan dict → a ``sensor_msgs/LaserScan`` (beams without a return as ``+inf``, REP 117).

    The beam angles must be evenly spaced (LaserScan stores ``angle_min`` and an increment only).

    :param scan: dict with ``ranges``, ``angles`` (sensor frame, ascending, uniform), ``hit``, ``range_max``.
    :param stamp_ns: header stamp, ns. :param frame_id: the laser frame.
    :param range_min: the sensor's minimum range, m. :param scan_time: time between scans, s.
    """
    from ._deps import ros_messages

    m = ros_messages()
    angles = np.asarray(scan["angles"], dtype=float)
    if angles.size >= 2:
        inc = float(angles[1] - angles[0])
        if not np.allclose(np.diff(angles), inc, atol=1e-9):
            raise ValueError("laserscan_msg needs evenly spaced beam angles")
    else:
        inc = 0.0
    ranges = np.asarray(scan["ranges"], dtype=float)
    hit = np.asarray(scan.get("hit", np.ones(ranges.size, bool)), dtype=bool)
    msg = m.LaserScan()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = str(frame_id)
    msg.angle_min = float(angles[0]) if angles.size else 0.0
    msg.angle_max = float(angles[-1]) if angles.size else 0.0
    msg.angle_increment = inc
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = float(range_min)
    msg.range_max = float(scan["range_max"])
    msg.ranges = np.where(hit, ranges, np.inf).astype(np.float32).tolist()
    return msg


def state_from_odometry(msg: Any, odom_in_world: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A ``nav_msgs/Odometry`` → state [px, py, θ, v] in the world frame.

    v is the body-frame forward speed ``twist.twist.linear.x`` as measured (it may be slightly
    negative or above the model's box; the backend reports the clamp it applies).

    :param msg: the Odometry (rclpy message or rosbags dataclass).
    :param odom_in_world: pose (x, y, θ) of the odometry frame's origin in the world frame.
    """
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return odom_to_world((float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w), float(msg.twist.twist.linear.x)), odom_in_world)


def odom_to_world(state: Sequence[float], odom_in_world: Sequence[float]) -> np.ndarray:
    """An odometry-frame state [px, py, θ, v] → the same state in the world frame (v is body-frame, unchanged).

    :param state: [px, py, θ, v] in the odometry frame.
    :param odom_in_world: pose (x, y, θ) of the odometry frame's origin in the world frame.
    """
    pose = compose_pose(odom_in_world, state[:3])
    return np.array([pose[0], pose[1], pose[2], float(state[3])])


def odometry_msg(state: Sequence[float], stamp_ns: int, frame_id: str, child_frame_id: str, omega: float = 0.0) -> Any:
    """State [px, py, θ, v] (+ yaw rate ``omega``) → ``nav_msgs/Odometry`` with the twist in the child (body) frame."""
    from ._deps import ros_messages

    m = ros_messages()
    msg = m.Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = str(frame_id)
    msg.child_frame_id = str(child_frame_id)
    msg.pose.pose.position.x = float(state[0])
    msg.pose.pose.position.y = float(state[1])
    qx, qy, qz, qw = quaternion_from_yaw(float(state[2]))
    msg.pose.pose.orientation.x, msg.pose.pose.orientation.y = qx, qy
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, qw
    msg.twist.twist.linear.x = float(state[3])
    msg.twist.twist.angular.z = float(omega)
    return msg


def command_from_twist(msg: Any) -> tuple[float, float]:
    """``geometry_msgs/Twist`` or ``TwistStamped`` → (v, ω): forward speed, m/s, and yaw rate, rad/s."""
    twist = msg.twist if hasattr(msg, "twist") else msg
    return float(twist.linear.x), float(twist.angular.z)


def twist_msg(v: float, omega: float, stamped: bool, stamp_ns: int = 0, frame_id: str = "base_link") -> Any:
    """(v, ω) → ``geometry_msgs/TwistStamped`` (Clearpath on Jazzy) or ``Twist`` (Humble)."""
    from ._deps import ros_messages

    m = ros_messages()
    twist = m.Twist()
    twist.linear.x = float(v)
    twist.angular.z = float(omega)
    if not stamped:
        return twist
    msg = m.TwistStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = str(frame_id)
    msg.twist = twist
    return msg
