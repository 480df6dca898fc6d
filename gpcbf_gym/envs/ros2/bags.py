"""Record an episode's scans, odometry and commands to an MCAP bag, and replay a bag offline.

Recording stores the CDR bytes of every message exactly as received (``rclpy`` serialization,
written with ``rosbags``), in receive order, plus a ``/gpcbf/meta`` JSON message (world, link
configuration, odometry-to-world transform, and the robot's footprint where it is not the default
disk) at start and at every reset. Replaying reads the messages in that order and rebuilds each
scan dict with the newest odometry before it — the same pairing the live backend used — so a
mapper fed by the replay sees bit-identical input, and ℓ_sdf (eq. (15) of the paper) comes out
bit-identical. That is how a hardware run's learned safe set is inspected offline
(``gpcbf-gym replay bag.mcap --method gpcbf``, :mod:`gpcbf_gym.replay`).

Replay needs only ``rosbags`` (messages are deserialized by its typestore), not rclpy. A bag
recorded with ``ros2 bag record`` replays too: topics are found by message type; pass the world
(its bounds size the map) and the ``RosConfig`` when the bag has no ``/gpcbf/meta``.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from ...footprint import Footprint
from ...worlds.loaders import world_from_dict, world_to_dict
from ...worlds.world import World
from .conversions import command_from_twist, odom_to_world, scan_from_laserscan, state_from_odometry

__all__ = ["BagRecorder", "ReplayResult", "replay_bag", "world_from_bag", "bag_directory", "META_TOPIC"]

META_TOPIC = "/gpcbf/meta"
_TYPES = {
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "cmd_stamped": "geometry_msgs/msg/TwistStamped",
    "cmd": "geometry_msgs/msg/Twist",
    "meta": "std_msgs/msg/String",
}


def bag_directory(path: str | Path) -> Path:
    """The rosbag2 directory of ``path``: ``run.mcap`` → ``run/`` (holding ``run.mcap`` and ``metadata.yaml``).

    A path to the ``.mcap`` inside an existing bag directory gives that directory.
    """
    p = Path(path)
    if p.suffix == ".mcap":
        if p.is_file() and (p.parent / "metadata.yaml").exists():
            return p.parent
        return p.with_suffix("")
    return p


class BagRecorder:
    """Writes scans, odometry, commands and meta messages to an MCAP rosbag2 (thread-safe).

    :param path: ``run.mcap`` (a bag directory ``run/`` is created) or a directory name; must not exist.
    :param config: the link's ``RosConfig`` (topic names and command type).
    """

    def __init__(self, path: str | Path, config: Any) -> None:
        from ._deps import require_rclpy, require_rosbags

        require_rosbags()
        require_rclpy()
        from rclpy.serialization import serialize_message
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self._serialize = serialize_message
        self.directory = bag_directory(path)
        if self.directory.exists():
            raise FileExistsError(f"bag {self.directory} exists already; pick a new path")
        typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.directory, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        cmd_type = _TYPES["cmd_stamped"] if config.twist_stamped else _TYPES["cmd"]
        self._conn = {
            "scan": self._writer.add_connection(config.topic("scan"), _TYPES["scan"], typestore=typestore),
            "odom": self._writer.add_connection(config.topic("odom"), _TYPES["odom"], typestore=typestore),
            "cmd": self._writer.add_connection(config.topic("cmd"), cmd_type, typestore=typestore),
            "meta": self._writer.add_connection(META_TOPIC, _TYPES["meta"], typestore=typestore),
        }
        self._lock = threading.Lock()
        self._last_ns = 0
        self.counts = {k: 0 for k in self._conn}
        self._open = True

    def write(self, kind: str, msg: Any, t_ns: int) -> None:
        """Append ``msg`` (an rclpy message) as ``kind`` ∈ {scan, odom, cmd, meta} at log time ``t_ns``.

        Log times are made strictly increasing so that reading by time reproduces the write order.
        """
        data = self._serialize(msg)
        with self._lock:
            if not self._open:
                return
            t = max(int(t_ns), self._last_ns + 1)
            self._last_ns = t
            self._writer.write(self._conn[kind], t, data)
            self.counts[kind] += 1

    def write_meta(self, world: World, config: Any, odom_in_world, t_ns: Optional[int] = None, footprint: Any = None) -> None:
        """Store the world, the link configuration, the current odometry-to-world transform and,
        where it is not the default disk, the robot's footprint (its ``to_dict()``)."""
        from ._deps import ros_messages

        meta = {"world": world_to_dict(world), "ros_config": json.loads(config.to_json()), "odom_in_world": list(odom_in_world)}
        fp = Footprint.parse(footprint)
        if not fp.is_default:
            meta["footprint"] = fp.to_dict()
        text = json.dumps(meta)
        self.write("meta", ros_messages().String(data=text), time.time_ns() if t_ns is None else t_ns)

    @property
    def mcap_path(self) -> Path:
        """The ``.mcap`` file inside the bag directory."""
        return self.directory / f"{self.directory.name}.mcap"

    def close(self) -> None:
        with self._lock:
            if self._open:
                self._open = False
                self._writer.close()


@dataclass
class ReplayResult:
    """What a replay saw.

    :param times: log time of each odometry message, s since the first message.
    :param states: world-frame states [px, py, θ, v] from odometry, (T, 4).
    :param commands: published commands as rows [t, v, ω], (K, 3).
    :param n_scans: scans replayed. :param world: the world from the bag's meta (or as given).
    :param config: the ``RosConfig`` used to rebuild scans.
    :param footprint: the robot's footprint from the bag's meta (``Footprint.to_dict()``); None
        for the default disk or a bag without one.
    """

    times: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    n_scans: int
    world: Optional[World]
    config: Any
    scan_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    footprint: Optional[dict] = None


def replay_bag(
    path: str | Path,
    mapper: Any = None,
    world: Optional[World] = None,
    config: Any = None,
    on_scan: Optional[Callable[[dict, np.ndarray, float], None]] = None,
) -> ReplayResult:
    """Replay a bag: rebuild every scan with the newest odometry before it, as the live backend did.

    :param path: the bag (``run.mcap`` or its directory).
    :param mapper: a ``Mapper``; ``mapper.update(scan, state)`` for every scan, in order. (A method's
        safety filter replays a bag through the episode loop: :class:`~gpcbf_gym.envs.ros2.bag_env.BagEnv`.)
    :param world: overrides the world stored in the bag. :param config: overrides the stored ``RosConfig``.
    :param on_scan: ``on_scan(scan, state, t)`` for every scan.
    """
    from ._deps import require_rosbags
    from .config import RosConfig

    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    directory = bag_directory(path)
    if not (directory / "metadata.yaml").exists():
        raise FileNotFoundError(f"{path}: not a rosbag2 bag (no metadata.yaml in {directory})")
    times, states, commands, scan_times = [], [], [], []
    n_scans = 0
    cfg = config
    odom_in_world = tuple(config.odom_in_world) if config is not None else (0.0, 0.0, 0.0)
    raw = state = None
    t_first = None
    footprint = None
    with AnyReader([directory], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = list(reader.connections)
        for conn, t_ns, data in reader.messages(connections=conns):
            t_first = t_ns if t_first is None else t_first
            t = (t_ns - t_first) * 1e-9
            kind = conn.msgtype
            if kind == _TYPES["meta"] and conn.topic == META_TOPIC:
                meta = json.loads(reader.deserialize(data, kind).data)
                if world is None:
                    world = world_from_dict(meta["world"], source=str(directory))
                if config is None:
                    cfg = RosConfig.from_json(json.dumps(meta["ros_config"]))
                odom_in_world = tuple(meta["odom_in_world"])
                footprint = meta.get("footprint", footprint)
                if raw is not None:
                    state = odom_to_world(raw, odom_in_world)
                continue
            if cfg is None:
                cfg = RosConfig()
            if kind == _TYPES["odom"]:
                raw = state_from_odometry(reader.deserialize(data, kind))
                state = odom_to_world(raw, odom_in_world)
                times.append(t)
                states.append(state)
            elif kind == _TYPES["scan"]:
                if state is None:  # the backend drops scans before the first odometry, too
                    continue
                scan = scan_from_laserscan(reader.deserialize(data, kind), state[:3], cfg.scan_range_cap, cfg.scan_noise_std, cfg.laser_offset)
                n_scans += 1
                scan_times.append(t)
                if mapper is not None:
                    mapper.update(scan, state)
                if on_scan is not None:
                    on_scan(scan, state, t)
            elif kind in (_TYPES["cmd"], _TYPES["cmd_stamped"]):
                v, w = command_from_twist(reader.deserialize(data, kind))
                commands.append((t, v, w))
    return ReplayResult(
        times=np.asarray(times),
        states=np.asarray(states).reshape(-1, 4),
        commands=np.asarray(commands).reshape(-1, 3),
        n_scans=n_scans,
        world=world,
        config=cfg,
        scan_times=np.asarray(scan_times),
        footprint=footprint,
    )


def world_from_bag(path: str | Path) -> Optional[World]:
    """The world stored in the bag's first ``/gpcbf/meta`` message, or None.

    :param path: the bag (``run.mcap`` or its directory).
    """
    from ._deps import require_rosbags

    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    directory = bag_directory(path)
    with AnyReader([directory], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == META_TOPIC]
        for conn, _, data in reader.messages(connections=conns):
            return world_from_dict(json.loads(reader.deserialize(data, conn.msgtype).data)["world"], source=str(directory))
    return None
