"""``RosConfig``: the topics, frames, rates and limits of the ROS 2 link, shared by the backend,
the sim bridge and the bag reader (and stored in every bag)."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["RosConfig", "resolve_topic"]


def resolve_topic(namespace: str, name: str) -> str:
    """``name`` under ``namespace`` unless it is absolute (starts with ``/``)."""
    if name.startswith("/"):
        return name
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


@dataclass(frozen=True)
class RosConfig:
    """Topics, frames, rates and limits of the ROS 2 link (defaults: Clearpath Jackal J100, ROS 2 Jazzy).

    :param namespace: robot namespace (Clearpath: the serial, ``j100_XXXX``); relative topics resolve under it.
    :param cmd_topic: velocity command topic (Clearpath: ``/<ns>/cmd_vel``).
    :param odom_topic: EKF odometry (Clearpath: ``/<ns>/platform/odom/filtered``).
    :param scan_topic: the LaserScan (Clearpath 2-D LiDAR: ``/<ns>/sensors/lidar2d_0/scan``).
    :param twist_stamped: publish ``TwistStamped`` (Jazzy) instead of ``Twist`` (Humble).
    :param base_frame: the robot frame, stamped on commands and odometry's child frame.
    :param odom_frame: odometry's frame. :param laser_frame: the scan's frame (sim bridge).
    :param laser_offset: laser pose (x, y, yaw) in ``base_frame``.
    :param odom_in_world: pose of the odometry origin in the world (map) frame of the env's world file.
    :param cmd_hz: command publishing rate, Hz (≥ 10; the Jackal base stops after a 0.25–0.5 s gap).
    :param stale_after_s: the watchdog limit on the age of the newest scan and odometry, s: the
        zero command goes out no later than this after the newest message (the watchdog, which
        runs at ``cmd_hz``, trips one command period early so that its tick cannot overshoot).
    :param control_timeout_s: command zero when ``step`` has not been called for this long, s.
    :param max_linear: forward speed command limit, m/s (also capped by the model's v ≤ 1).
    :param max_angular: yaw-rate command limit, rad/s.
    :param max_velocity_lead: most the commanded speed may lead or lag the measured one, m/s
        (stops integrator wind-up when the base lags, so the command stays near the state the
        filter certified).
    :param scan_range_cap: usable LiDAR range, m (the paper: 30 m); None keeps the sensor's.
    :param scan_noise_std: the sensor's range noise σ handed to the mapper, m.
    :param domain_id: DDS domain; None takes ``ROS_DOMAIN_ID``.
    :param node_name: this node's name.
    :param wait_for_data_s: how long ``reset`` waits for the first scan and odometry, s.
    :param stop_speed: ``reset`` waits until the measured speed is below this, m/s.
    :param stop_timeout_s: ... for at most this long, s (then ``info["stopped"]`` is False).
    """

    namespace: str = "j100_0000"
    cmd_topic: str = "cmd_vel"
    odom_topic: str = "platform/odom/filtered"
    scan_topic: str = "sensors/lidar2d_0/scan"
    twist_stamped: bool = True
    base_frame: str = "base_link"
    odom_frame: str = "odom"
    laser_frame: str = "lidar2d_0_laser"
    laser_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    odom_in_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cmd_hz: float = 20.0
    stale_after_s: float = 0.5
    control_timeout_s: float = 0.5
    max_linear: float = 1.0
    max_angular: float = 1.5
    max_velocity_lead: float = 0.25
    scan_range_cap: Optional[float] = 30.0
    scan_noise_std: float = 0.05
    domain_id: Optional[int] = None
    node_name: str = "gpcbf_jackal"
    wait_for_data_s: float = 10.0
    stop_speed: float = 0.02
    stop_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not (self.cmd_hz >= 10.0 and np.isfinite(self.cmd_hz)):
            raise ValueError(f"RosConfig.cmd_hz must be >= 10 Hz (the base stops after a 0.25-0.5 s gap), got {self.cmd_hz}")
        for name in ("stale_after_s", "control_timeout_s", "max_linear", "max_angular", "wait_for_data_s", "stop_timeout_s"):
            value = getattr(self, name)
            if not (value > 0 and np.isfinite(value)):
                raise ValueError(f"RosConfig.{name} must be a positive finite number, got {value}")
        if not self.stale_after_s > 1.0 / self.cmd_hz:
            raise ValueError(f"RosConfig.stale_after_s must exceed one command period (1/cmd_hz = {1.0 / self.cmd_hz:.3f} s), "
                             f"got {self.stale_after_s}")
        if not self.max_velocity_lead >= 0:
            raise ValueError(f"RosConfig.max_velocity_lead must be >= 0, got {self.max_velocity_lead}")
        if self.domain_id is not None and not (0 <= int(self.domain_id) <= 232):
            raise ValueError(f"RosConfig.domain_id must be in [0, 232], got {self.domain_id}")
        for name in ("laser_offset", "odom_in_world"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"RosConfig.{name} must be (x, y, yaw), got {getattr(self, name)}")

    @classmethod
    def clearpath_jazzy(cls, namespace: str = "j100_0000", **overrides: Any) -> "RosConfig":
        """Clearpath ROS 2 Jazzy: ``TwistStamped`` on ``/<ns>/cmd_vel``."""
        return cls(namespace=namespace, twist_stamped=True, **overrides)

    @classmethod
    def clearpath_humble(cls, namespace: str = "j100_0000", **overrides: Any) -> "RosConfig":
        """Clearpath ROS 2 Humble: plain ``Twist`` on ``/<ns>/cmd_vel``."""
        return cls(namespace=namespace, twist_stamped=False, **overrides)

    def topic(self, which: str) -> str:
        """Fully resolved name of ``"cmd"``, ``"odom"`` or ``"scan"``."""
        return resolve_topic(self.namespace, getattr(self, f"{which}_topic"))

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "RosConfig":
        data = json.loads(text)
        for k in ("laser_offset", "odom_in_world"):
            if k in data:
                data[k] = tuple(data[k])
        return cls(**data)
