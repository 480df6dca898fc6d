"""ROS 2 backend, without a DDS graph: message round-trips, command integration and limits,
the link configuration, and the missing-extra error."""
from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.envs.ros2 import CommandIntegrator, RosConfig, resolve_topic
from gpcbf_gym.envs.ros2.conversions import (
    command_from_twist,
    compose_pose,
    laserscan_msg,
    odometry_msg,
    quaternion_from_yaw,
    scan_from_laserscan,
    state_from_odometry,
    twist_msg,
    yaw_from_quaternion,
)


def _sim_scan(seed=3):
    from gpcbf_gym.envs.nav_env import NavEnv

    env = NavEnv("simple_nav", lidar_range=4.0, lidar_beams=360)  # a 4 m range leaves beams without a return
    _, info = env.reset(seed=seed, options={"state": [2.0, 3.0, 0.7, 0.4]})
    return info["scan"]


def test_laserscan_roundtrip_through_cdr_matches_the_simulated_scan():
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import LaserScan

    scan = _sim_scan()
    assert 0 < scan["hit"].sum() < scan["hit"].size
    msg = deserialize_message(serialize_message(laserscan_msg(scan, 1_234_567_890_123, "laser")), LaserScan)
    assert np.all(np.isinf(np.asarray(msg.ranges)[~scan["hit"]]))  # REP 117: no return is +inf
    back = scan_from_laserscan(msg, scan["origin"], noise_std=scan["noise_std"])
    np.testing.assert_array_equal(back["hit"], scan["hit"])
    np.testing.assert_array_equal(back["ranges"][scan["hit"]], scan["ranges"][scan["hit"]].astype(np.float32).astype(float))
    np.testing.assert_array_equal(back["ranges"][~scan["hit"]], 4.0)
    np.testing.assert_allclose(back["angles"], scan["angles"], atol=1e-5)
    np.testing.assert_allclose(back["points"], scan["points"], atol=1e-4)  # float32 ranges and angles
    np.testing.assert_allclose(back["origin"], scan["origin"], atol=1e-12)
    assert back["stamp_ns"] == 1_234_567_890_123 and back["range_max"] == 4.0


def test_unreadable_returns_are_not_free_space():
    """REP 117: +inf (nothing within range) stays at range_max; NaN, −inf and readings under
    range_min say nothing of what is there (an obstacle may be at the sensor): range 0, no return,
    so no mapper takes the beam for free space."""
    pytest.importorskip("rclpy")
    from sensor_msgs.msg import LaserScan

    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.mapping.free_space import FreeSpaceMapper

    msg = LaserScan()
    msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max = -np.pi, 2 * np.pi / 360, 0.1, 4.0
    raw = np.full(360, 2.0, dtype=np.float32)
    raw[0:10] = np.inf
    raw[100:110] = np.nan
    raw[175:185] = 0.05  # under range_min, straight ahead of the robot
    raw[250:260] = -np.inf
    msg.ranges = raw.tolist()
    scan = scan_from_laserscan(msg, np.array([5.0, 5.0, 0.0]))
    assert np.all(scan["ranges"][0:10] == 4.0) and not scan["hit"][0:10].any()
    for sl in (slice(100, 110), slice(175, 185), slice(250, 260)):
        assert np.all(scan["ranges"][sl] == 0.0) and not scan["hit"][sl].any()
    m = FreeSpaceMapper(Grid2D.from_bounds((0.0, 0.0, 10.0, 10.0), 0.1))
    m.update(scan, None)
    assert float(m.query(np.array([6.2, 5.0]))) < 0.0  # ahead, where the too-close reading points
    assert float(m.query(np.array([4.43, 5.57]))) >= 0.0  # at 135°, between returns at 2 m


def test_rosbags_and_rclpy_deserialization_give_bit_identical_scans():
    """Replay reads with rosbags' typestore, the live backend with rclpy: the scans must agree exactly."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    scan = _sim_scan(seed=5)
    msg = laserscan_msg(scan, 42, "laser")
    ts = get_typestore(Stores.ROS2_JAZZY)
    other = ts.deserialize_cdr(bytes(serialize_message(msg)), "sensor_msgs/msg/LaserScan")
    a = scan_from_laserscan(msg, (1.0, -2.0, 0.3), 30.0, 0.05, (0.1, 0.0, 0.2))
    b = scan_from_laserscan(other, (1.0, -2.0, 0.3), 30.0, 0.05, (0.1, 0.0, 0.2))
    for k in ("ranges", "angles", "points", "hit", "origin"):
        np.testing.assert_array_equal(a[k], b[k])


def test_laser_offset_places_the_origin_in_the_world():
    pytest.importorskip("rclpy")
    scan = {"ranges": np.array([1.0]), "angles": np.array([0.0]), "hit": np.array([True]), "range_max": 10.0}
    s = scan_from_laserscan(laserscan_msg(scan, 0, "laser"), (1.0, 1.0, np.pi / 2), laser_offset=(0.2, 0.0, 0.0))
    np.testing.assert_allclose(s["origin"], [1.0, 1.2, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(s["points"][0], [1.0, 2.2], atol=1e-7)


def test_odometry_and_twist_roundtrip():
    pytest.importorskip("rclpy")
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0, 1)])
        back = state_from_odometry(odometry_msg(x, 5, "odom", "base_link", omega=0.3))
        np.testing.assert_allclose(back, x, atol=1e-12)
        v, w = rng.uniform(-1, 1, 2)
        for stamped in (True, False):
            assert command_from_twist(twist_msg(v, w, stamped, 7, "base_link")) == (float(v), float(w))
    msg = twist_msg(0.5, 0.1, True, 3_000_000_001, "base_link")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (3, 1, "base_link")


def test_odom_in_world_transform_and_pose_algebra():
    pytest.importorskip("rclpy")
    msg = odometry_msg([1.0, 0.0, 0.0, 0.2], 0, "odom", "base_link")
    np.testing.assert_allclose(state_from_odometry(msg, (2.0, 3.0, np.pi / 2)), [2.0, 4.0, np.pi / 2, 0.2], atol=1e-12)
    for yaw in (-3.0, -1.0, 0.0, 2.5):
        assert yaw_from_quaternion(*quaternion_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)
    a = (1.0, -2.0, 0.7)
    inv = compose_pose((0.0, 0.0, -a[2]), (-a[0], -a[1], 0.0))
    np.testing.assert_allclose(compose_pose(a, inv), [0.0, 0.0, 0.0], atol=1e-12)


def test_command_integrator_integrates_acceleration_and_reports_every_clamp():
    c = CommandIntegrator(v_max=0.6, omega_max=0.8, max_lead=0.25)
    v_meas = 0.0
    for k in range(4):
        v, w = c.step(0.5, 0.3, 0.1, v_meas)
        v_meas = v
    assert v == pytest.approx(0.2) and w == 0.3 and not c.last_clamped
    for _ in range(20):
        v, _ = c.step(0.5, 0.0, 0.1, v)
    assert v == 0.6 and c.last_clamped  # never above v_max, and said so
    assert c.step(0.0, 5.0, 0.1, 0.6)[1] == 0.8 and c.last_clamped
    assert c.step(-0.5, 0.0, 10.0, 0.6)[0] == pytest.approx(0.35) and c.last_lead_limited  # lead limit
    c.stop()
    assert (c.v, c.omega) == (0.0, 0.0)
    assert c.step(-0.5, 0.0, 0.1, 0.0)[0] == 0.0  # never reverses
    with pytest.raises(ValueError):
        c.step(float("nan"), 0.0, 0.1, 0.0)


def test_ros_config_defaults_validation_and_json():
    c = RosConfig()
    assert c.topic("cmd") == "/j100_0000/cmd_vel"
    assert c.topic("odom") == "/j100_0000/platform/odom/filtered"
    assert c.topic("scan") == "/j100_0000/sensors/lidar2d_0/scan"
    assert c.twist_stamped and c.stale_after_s == 0.5 and c.cmd_hz >= 10
    assert not RosConfig.clearpath_humble("j100_0042").twist_stamped
    assert resolve_topic("", "cmd_vel") == "/cmd_vel" and resolve_topic("robot", "/scan") == "/scan"
    assert RosConfig.from_json(RosConfig(laser_offset=(0.1, 0.0, 0.0)).to_json()) == RosConfig(laser_offset=(0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="cmd_hz"):
        RosConfig(cmd_hz=5.0)
    with pytest.raises(ValueError, match="stale_after_s"):
        RosConfig(stale_after_s=0.0)


def test_missing_rclpy_names_the_extra(monkeypatch):
    import gpcbf_gym  # noqa: F401  (registers the id)
    from gpcbf_gym.envs.ros2 import JackalROS2Env

    monkeypatch.setitem(sys.modules, "rclpy", None)  # makes `import rclpy` fail like an absent package
    with pytest.raises(gym.error.DependencyNotInstalled, match=r'pip install -e "\.\[ros\]"'):
        JackalROS2Env("simple_nav_hw")
    with pytest.raises(gym.error.DependencyNotInstalled, match=r'pip install -e "\.\[ros\]"'):
        gym.make("gpcbf_gym/JackalROS2-v0")
