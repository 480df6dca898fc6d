"""The drawn and published robot is its footprint: env frames, the filter overlay, the run plot,
and the ROS 2 backend's ``footprint`` (the bridge's and the bags' too)."""
from __future__ import annotations

import os

import numpy as np
import pytest
from matplotlib.patches import Circle, Polygon

from gpcbf_gym.envs.nav_env import NavEnv
from gpcbf_gym.footprint import Footprint
from gpcbf_gym.worlds.world import JACKAL_RADIUS

STATE = [2.0, 3.0, 0.7, 0.4]


def _robot_patches(ax):
    """The robot's body: the patches drawn at the robot's z-order (5)."""
    return [p for p in ax.patches if p.get_zorder() == 5]


def _rendered(footprint):
    env = NavEnv("simple_nav", render_mode="rgb_array", footprint=footprint)
    env.reset(seed=0, options={"state": STATE})
    frame = env.render()
    return env, frame


def test_a_jackal_frame_draws_the_rectangle_at_the_robot_pose():
    env, frame = _rendered("jackal")
    try:
        assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        (body,) = _robot_patches(env.unwrapped._renderer.ax)
        assert isinstance(body, Polygon)
        expected = Footprint.jackal().world_vertices(env.unwrapped.state)
        np.testing.assert_allclose(body.get_xy()[:4], expected, atol=1e-12)
    finally:
        env.close()


def test_the_default_frame_draws_the_disk():
    env, frame = _rendered(None)
    try:
        assert isinstance(frame, np.ndarray) and frame.ndim == 3
        (body,) = _robot_patches(env.unwrapped._renderer.ax)
        assert isinstance(body, Circle)
        assert body.radius == pytest.approx(0.3328, abs=1e-4) and body.radius == JACKAL_RADIUS
        np.testing.assert_allclose(body.center, STATE[:2])
    finally:
        env.close()


def test_the_heading_tick_reaches_the_front_of_the_footprint():
    from gpcbf_gym.envs.rendering import _front_reach

    assert _front_reach(Footprint.disk()) == JACKAL_RADIUS
    assert _front_reach(Footprint.jackal()) == pytest.approx(0.508 / 2)
    assert _front_reach(Footprint.polygon([(-0.2, -0.3), (0.5, 0.0), (-0.2, 0.3)])) == pytest.approx(0.5)


def test_the_filter_overlay_draws_the_env_footprint():
    from gpcbf_gym.wrappers.rendering import FilterOverlay

    env = NavEnv("simple_nav", footprint="jackal")
    _, info = env.reset(seed=0, options={"state": STATE})
    overlay = FilterOverlay(env.world)
    try:
        frame = overlay.draw(env, info)
        assert frame.ndim == 3 and frame.dtype == np.uint8
        (body,) = _robot_patches(overlay.renderer.ax)
        assert isinstance(body, Polygon)
        np.testing.assert_allclose(body.get_xy()[:4], Footprint.jackal().world_vertices(info["state"]), atol=1e-12)
    finally:
        overlay.close()


def test_the_trajectory_plot_draws_the_record_footprint(monkeypatch, tmp_path):
    import gpcbf_gym.envs.rendering as rendering
    from gpcbf_gym.bench.plots import save_trajectory_plot

    drawn = []
    real = rendering.draw_robot
    monkeypatch.setattr(rendering, "draw_robot", lambda ax, state, **kw: (drawn.append(kw.get("footprint")), real(ax, state, **kw)))
    env = NavEnv("simple_nav")
    traj = np.array([STATE, STATE])
    record = {"world": "simple_nav", "method": "none", "seed": 0, "goals_reached": 0, "goals_total": len(env.world.goals),
              "collisions": 0, "min_clearance_m": 1.0}
    save_trajectory_plot(env.world, traj, record, tmp_path / "disk.png")
    save_trajectory_plot(env.world, traj, {**record, "footprint": Footprint.jackal().to_dict()}, tmp_path / "jackal.png")
    assert drawn[0] is None
    assert Footprint.parse(drawn[1]) == Footprint.jackal()
    assert (tmp_path / "jackal.png").stat().st_size > 0


def test_the_lidar_estimate_measures_the_footprint():
    from gpcbf_gym.envs.ros2.backend import _footprint_clearance, _measured_body, _signed_distances

    pts = np.array([[0.3, 0.0], [0.0, 0.25], [0.1, 0.1], [-0.5, 0.4]])
    box = _footprint_clearance(pts, 0.508, 0.430)
    np.testing.assert_allclose(np.min(_signed_distances(pts, Footprint.jackal())), box, atol=1e-12)
    d = _signed_distances(pts, Footprint.disk(0.2))
    np.testing.assert_allclose(d, np.linalg.norm(pts, axis=1) - 0.2)
    assert _measured_body(Footprint.parse(None)) == (0.508, 0.430)  # the default disk: the real box inside it
    assert _measured_body(Footprint.jackal()) is None and _measured_body(Footprint.disk(0.2)) is None


@pytest.fixture
def ros_localhost(monkeypatch):
    pytest.importorskip("rclpy")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return 1 + (os.getpid() + 37) % 100


def test_the_ros2_env_takes_a_footprint(ros_localhost, tmp_path):
    from gpcbf_gym.envs.ros2 import JackalROS2Env, RosConfig

    config = RosConfig(namespace="gpcbf_footprint_test", node_name="gpcbf_footprint_test", domain_id=ros_localhost)
    for spec, expected in ((None, Footprint.disk()), ("jackal", Footprint.jackal())):
        env = JackalROS2Env("simple_nav_hw", ros_config=config, footprint=spec)
        try:
            assert env.footprint == expected
        finally:
            env.close()
    with pytest.raises(ValueError, match="unknown footprint"):
        JackalROS2Env("simple_nav_hw", ros_config=config, footprint="tricycle")


def test_the_sim_bridge_simulates_the_footprint(ros_localhost):
    import argparse

    from gpcbf_gym.envs.ros2.sim_bridge import add_bridge_arguments, bridge_from_args

    parser = argparse.ArgumentParser()
    add_bridge_arguments(parser)
    assert parser.parse_args(["--world", "simple_nav"]).footprint is None
    args = parser.parse_args(["--world", "simple_nav", "--footprint", "jackal", "--domain-id", str(ros_localhost),
                              "--namespace", "gpcbf_footprint_test"])
    bridge = bridge_from_args(args)
    try:
        assert bridge.env.footprint == Footprint.jackal()
    finally:
        bridge.shutdown()


def test_a_bag_keeps_the_footprint(ros_localhost, tmp_path):
    pytest.importorskip("rosbags")
    from gpcbf_gym.envs.ros2 import BagRecorder, RosConfig, replay_bag
    from gpcbf_gym.worlds.builtin import get_world

    world = get_world("simple_nav_hw")
    for name, spec, expected in (("disk", None, None), ("jackal", "jackal", Footprint.jackal().to_dict())):
        rec = BagRecorder(tmp_path / name, RosConfig())
        rec.write_meta(world, RosConfig(), (0.0, 0.0, 0.0), footprint=spec)
        rec.close()
        assert replay_bag(tmp_path / name).footprint == expected
