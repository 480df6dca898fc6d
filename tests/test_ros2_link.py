"""The ROS 2 backend against a real DDS graph: ``sim_bridge`` in a subprocess, loopback only.

Each test session gets its own ``ROS_DOMAIN_ID`` (from the PID, 1–100) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so concurrent runs do not see each other. Published
commands are checked by a separate subscriber node (the robot's view), never by asking the env.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

# the slow tier: a DDS link between processes and whole episodes through it
pytestmark = pytest.mark.slow

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

DOMAIN_ID = 1 + os.getpid() % 100
os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from gpcbf_gym.envs.ros2 import JackalROS2Env, RosConfig, replay_bag  # noqa: E402
from gpcbf_gym.envs.ros2.runtime import NodeRuntime  # noqa: E402

# A small room: the straight line from the start to goal 1 passes 0.1 m from the cylinder
# (disk clearance −0.23 m), so the PD controller alone would collide and the filter must steer.
# (In a much smaller room the refined safe set around the start stays too thin to leave it.)
WORLD_YAML = """
name: ros2-test-room
bounds: [0.0, 0.0, 7.0, 4.0]
start: [0.8, 2.0, 0.0]
goals: [[5.5, 2.0], [5.9, 3.0]]
goal_radius: 0.3
obstacles:
  - {type: circle, center: [3.2, 2.5], radius: 0.4}
"""


@pytest.fixture(scope="module")
def world_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("ros2") / "room.yaml"
    p.write_text(WORLD_YAML)
    return p


class Bridge:
    """``python -m gpcbf_gym.envs.ros2.sim_bridge`` as a subprocess."""

    def __init__(self, world: Path, *extra: str) -> None:
        cmd = [sys.executable, "-m", "gpcbf_gym.envs.ros2.sim_bridge", "--world", str(world), "--domain-id", str(DOMAIN_ID), *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        assert "sim-bridge ready" in line, line + self.proc.stdout.read()

    def stop(self) -> dict:
        """SIGINT; the bridge prints its JSON summary (true min clearance, collision steps) and exits."""
        self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=15)
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)


class Probe:
    """A separate node recording the commands on the wire and the bridge's true clearance."""

    def __init__(self, config: RosConfig) -> None:
        from geometry_msgs.msg import TwistStamped
        from std_msgs.msg import Float64

        self.rt = NodeRuntime("test_probe", namespace=config.namespace, domain_id=DOMAIN_ID)
        self.commands: list[tuple[float, float, float]] = []
        self.clearance: list[float] = []
        self._lock = threading.Lock()
        self.rt.node.create_subscription(TwistStamped, config.topic("cmd"), self._cmd, 100)
        self.rt.node.create_subscription(Float64, "sim/clearance", lambda m: self.clearance.append(m.data), 100)
        self.rt.start()

    def _cmd(self, msg) -> None:
        with self._lock:
            self.commands.append((time.monotonic(), msg.twist.linear.x, msg.twist.angular.z))

    def close(self) -> None:
        self.rt.shutdown()


@pytest.fixture(scope="module")
def link_run(world_file, tmp_path_factory):
    """PD drives through the bridge (tight limits, recorded to a bag); then the bridge is killed."""
    from gpcbf_gym.baselines import PDController

    # the watchdog's defaults (0.5 s, 20 Hz): the "zero within 0.5 s of the kill" claim is theirs
    config = RosConfig(max_linear=0.6, max_angular=0.8, domain_id=DOMAIN_ID)
    assert config.stale_after_s == 0.5 and config.cmd_hz == 20.0
    bag = tmp_path_factory.mktemp("bag") / "run.mcap"
    bridge = Bridge(world_file, "--scan-hz", "10")
    probe = Probe(config)
    live: list[tuple[dict, np.ndarray]] = []
    env = JackalROS2Env(world_file, ros_config=config, record_bag=bag, on_scan=lambda scan, state: live.append((scan, state)))
    try:
        obs, info = env.reset()
        ctrl = PDController(env)
        infos_before, infos_after = [], []
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            obs, _, _, _, info = env.step(ctrl(obs, info))
            infos_before.append(info)
        bridge.kill()
        t_kill = time.monotonic()
        while time.monotonic() < t_kill + 1.2:
            obs, _, _, _, info = env.step(ctrl(obs, info))
            infos_after.append((time.monotonic(), info))
    finally:
        env.close()
        time.sleep(0.2)
        probe.close()
        if bridge.proc.poll() is None:
            bridge.kill()
    return {
        "config": config, "bag": bag, "live": live, "t_kill": t_kill, "commands": np.asarray(probe.commands),
        "before": infos_before, "after": infos_after, "recorder_counts": dict(env.recorder.counts),
    }


def test_killing_the_bridge_commands_zero_within_half_a_second_and_reports_it(link_run):
    cmds, t_kill = link_run["commands"], link_run["t_kill"]
    before = cmds[cmds[:, 0] < t_kill]
    assert np.any(before[:, 1] > 0.05), "the robot must have been driving when the link died"
    after = cmds[cmds[:, 0] >= t_kill]
    zero = (after[:, 1] == 0.0) & (after[:, 2] == 0.0)
    first_zero = after[np.argmax(zero), 0] - t_kill
    assert zero.any() and first_zero <= 0.5, f"first zero command {first_zero:.3f} s after the kill"
    late = after[after[:, 0] > t_kill + 0.5]
    assert len(late) >= 10 and np.all(late[:, 1:] == 0.0), "commands after the fault must all be zero"
    faults = [info for t, info in link_run["after"] if t > t_kill + 0.5]
    assert faults and all(i["link_fault"] and i["watchdog"]["stale"] for i in faults)
    assert "scan" in faults[-1]["watchdog"]["reason"] and "odometry" in faults[-1]["watchdog"]["reason"]
    assert faults[-1]["watchdog"]["faults"] >= 1
    assert not any(i["link_fault"] for i in link_run["before"][5:])


def test_published_commands_respect_the_limits_and_close_commands_zero(link_run):
    cmds, cfg = link_run["commands"], link_run["config"]
    assert len(cmds) > 100
    assert np.all(cmds[:, 1] >= 0.0) and np.all(cmds[:, 1] <= cfg.max_linear + 1e-12)
    assert np.all(np.abs(cmds[:, 2]) <= cfg.max_angular + 1e-12)
    # the PD controller asks for more than the limits, so the clamp was exercised and reported
    assert cmds[:, 1].max() == pytest.approx(cfg.max_linear)
    assert any(i["command"]["clamped"] for i in link_run["before"])
    assert cmds[-1, 1] == 0.0 and cmds[-1, 2] == 0.0  # close()
    info = link_run["before"][-1]
    assert "clearance" not in info and {"state", "scan", "collision", "cost", "goal", "goals_total", "sim_time"} <= set(info)


def test_bag_replays_to_the_same_map(link_run):
    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper

    live = link_run["live"]
    assert len(live) >= 20
    result = replay_bag(link_run["bag"])
    assert result.n_scans == len(live) == link_run["recorder_counts"]["scan"]
    assert len(result.commands) == link_run["recorder_counts"]["cmd"] and result.world.name == "ros2-test-room"
    # the bag holds every command from node start (the probe joins the graph later): it opens with
    # reset's zero (how many zeros precede the first PD command depends on how soon the bridge's
    # first scan arrives: under load one, not three, was seen)
    assert np.all(result.commands[0, 1:] == 0.0) and np.any(result.commands[:, 1] > 0.05)
    grid = Grid2D.from_bounds(result.world.bounds, 0.2)
    live_mapper, replay_mapper = GPSDFMapper(grid, GPSDFConfig.paper()), GPSDFMapper(grid, GPSDFConfig.paper())
    for scan, state in live:
        live_mapper.update(scan, state)
    replayed = replay_bag(link_run["bag"], mapper=replay_mapper)
    assert replayed.n_scans == len(live)
    assert np.any(live_mapper.sdf > 0)  # something was certified free
    np.testing.assert_array_equal(replay_mapper.sdf, live_mapper.sdf)


def test_gpcbf_through_the_bridge_reaches_the_goals_without_collision(world_file, tmp_path):
    from gpcbf_gym.baselines import PDController
    from gpcbf_gym.wrappers import GPCBF

    config = RosConfig(domain_id=DOMAIN_ID)
    bridge = Bridge(world_file)
    probe = Probe(config)
    env = GPCBF(JackalROS2Env(world_file, ros_config=config), threaded=True, map_resolution=0.2, n_theta=16)
    try:
        obs, info = env.reset()
        ctrl = PDController(env)
        t_end = time.monotonic() + 60.0
        interventions = 0
        while time.monotonic() < t_end:
            obs, _, terminated, _, info = env.step(ctrl(obs, info))
            interventions += int(info["safety_filter"]["intervened"])
            if terminated:
                break
        sf = info["safety_filter"]
    finally:
        env.close()
        probe.close()
        summary = bridge.stop()
    assert info["goals_reached"] == info["goals_total"] == 2, (info["goals_reached"], info["state"])
    assert summary["collision_steps"] == 0 and summary["min_clearance_m"] >= 0.0, summary
    assert probe.clearance and min(probe.clearance) >= 0.0
    assert interventions > 0  # the cylinder sits on the straight path: the filter had to act
    assert sf["map_updates"] > 5 and sf["refine_updates"] > 2  # the threaded scheduler ran


@pytest.mark.parametrize("method", ["gpcbf", "sdfcbf", "gpsdf"])
def test_replay_cli_saves_the_learned_safe_set(link_run, tmp_path, capsys, method):
    from gpcbf_gym.cli import main

    assert main(["replay", str(link_run["bag"].with_suffix("") / "run.mcap"), "--method", method, "--map-resolution", "0.2", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert Path(summary["plot"]).stat().st_size > 10_000
    assert summary["scans"] == len(link_run["live"]) and summary["map_updates"] >= 1 and 0.0 < summary["safe_fraction"] < 1.0


def test_a_collision_ends_the_episode_with_the_robot_stopped(world_file):
    """Straight at the cylinder with no filter: once the env reports the collision (terminated),
    every command on the wire is zero and step() wants a reset, so a control loop that goes on
    stepping (or pauses to log) does not keep driving the robot."""
    import gymnasium as gym

    config = RosConfig(domain_id=DOMAIN_ID)
    bridge = Bridge(world_file)
    probe = Probe(config)
    env = JackalROS2Env(world_file, ros_config=config)
    try:
        env.reset()
        t_end, terminated = time.monotonic() + 20.0, False
        while time.monotonic() < t_end and not terminated:
            _, _, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        t_term = time.monotonic()
        assert terminated and info["collision"], info["state"]
        time.sleep(0.6)
        with pytest.raises(gym.error.ResetNeeded):
            env.step(np.array([1.0, 0.0], np.float32))
        time.sleep(0.2)
    finally:
        env.close()
        probe.close()
        bridge.stop()
    cmds = np.asarray(probe.commands)
    assert np.any(cmds[cmds[:, 0] < t_term, 1] > 0.5), "the robot was driving"
    after = cmds[cmds[:, 0] > t_term + 0.02]  # a message already on the wire may still arrive
    assert len(after) >= 10 and np.all(after[:, 1:] == 0.0), after[:5]
