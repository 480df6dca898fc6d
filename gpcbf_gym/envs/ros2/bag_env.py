"""A recorded bag as a Gymnasium env, so that a method replays it through the one episode loop.

:class:`BagEnv` steps through the bag's odometry: step k is its k-th odometry message (at and
after the first scan), and its ``info`` holds the same keys as the live env's — ``state`` (the
odometry in the world frame), ``scan`` (the newest scan up to then, rebuilt with the newest
odometry before it, as the live backend rebuilt it), ``sim_time`` (bag time, s since its first
message), the true ``clearance`` and ``collision`` of the robot's footprint in the bag's world,
and the goal sequence. A safety filter wrapped around it therefore maps and refines on Algorithm
1's schedule in bag time, exactly as behind ``JackalROS2Env``, and certifies the same footprint.

The actions do not move anything: the robot's motion is the recorded one. What a filter is given
to filter is :meth:`BagEnv.recorded_action`, the command the robot was sent then, as the env's
normalised action (the commanded yaw rate, and the acceleration from one commanded speed to the
next, clipped to the input box), so the replay also counts where the filter would have changed
the command.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ...footprint import Footprint, FootprintSpec
from ...worlds.world import World
from ..navigation import GoalSequence, NormalisedActions, nav_observation, nav_observation_space

__all__ = ["BagEnv"]


class BagEnv(NormalisedActions, gym.Env):
    """``BagEnv(path)``: the bag at ``path`` (``run.mcap`` or its directory) as an env.

    :param path: the bag.
    :param world: the world, where the bag stores none (its bounds size a filter's map).
    :param dynamics: the robot model (default :class:`~gpcbf_gym.dynamics.Jackal4D`).
    :param dt: the nominal control period, s (the live env's 40 Hz); a step lasts until the next
        odometry message whatever it is.
    :param footprint: the robot's shape, which the filters built on this env certify
        (``env.footprint``) and ``clearance`` measures; None: the one the bag's meta stores, else
        the default disk.
    :raises ValueError: no world, no scan, or fewer than two odometry messages from the first scan on.
    """

    metadata = {"render_modes": []}
    world_varies = False

    def __init__(self, path: str | Path, world: Optional[World] = None, dynamics: Any = None, dt: float = 0.025,
                 footprint: FootprintSpec = None) -> None:
        from ...dynamics import Jackal4D
        from .bags import replay_bag

        scans: list[tuple[float, dict]] = []
        log = replay_bag(path, world=world, on_scan=lambda scan, state, t: scans.append((t, scan)))
        if log.world is None:
            raise ValueError(f"{path} stores no world; pass world=... (replay --world)")
        if not scans:
            raise ValueError(f"{path}: no scan in the bag")
        self.world = log.world
        self.log = log
        self.footprint: Footprint = Footprint.parse(footprint if footprint is not None else log.footprint)
        self.dynamics = dynamics if dynamics is not None else Jackal4D()
        self.dt = float(dt)
        self._u_lo = np.asarray(self.dynamics.u_lo, dtype=float)
        self._u_hi = np.asarray(self.dynamics.u_hi, dtype=float)
        self._scan_times = np.asarray([t for t, _ in scans])
        self._scans = [s for _, s in scans]
        #: the odometry messages the episode steps through: from the first scan on
        self._steps = np.flatnonzero(log.times >= self._scan_times[0])
        if len(self._steps) < 2:
            raise ValueError(f"{path}: fewer than two odometry messages at or after the first scan: nothing to step")
        scan0 = self._scans[0]
        self.observation_space = nav_observation_space(self.world.bounds, len(scan0["ranges"]), float(scan0["range_max"]))
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._goals = GoalSequence(self.world, progress_weight=0.0, goal_bonus=0.0)
        self._k = 0

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """The bag's world's bounds, m."""
        return tuple(float(b) for b in self.world.bounds)

    @property
    def steps(self) -> int:
        """Steps in an episode: the odometry messages after the first one it starts at."""
        return len(self._steps) - 1

    @property
    def state(self) -> np.ndarray:
        """The robot state now, [px, py, θ, v] (a copy)."""
        return np.array(self.log.states[self._steps[self._k]], dtype=float)

    def _info(self) -> dict[str, Any]:
        i = self._steps[self._k]
        t = float(self.log.times[i])
        state = np.asarray(self.log.states[i], dtype=float)
        scan = self._scans[int(np.searchsorted(self._scan_times, t, side="right")) - 1]
        clearance = self.footprint.clearance(self.world, state)
        return {"state": state.copy(), "scan": scan, "sim_time": t, "clearance": clearance,
                "collision": clearance < 0.0, **self._goals.info()}

    def _obs(self, info: dict) -> np.ndarray:
        return nav_observation(info["state"], info["goal"], np.asarray(info["scan"]["ranges"], float), self.observation_space)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Back to the first odometry message at or after the first scan (``seed`` and
        ``options`` change nothing: the bag is what it is)."""
        super().reset(seed=seed)
        self._k = 0
        self._goals.reset(self.state[:2])
        info = self._info()
        return self._obs(info), info

    def step(self, action):
        """The next odometry message; ``action`` is checked, then not used (the motion is recorded)."""
        self._checked_action(action)
        if self._k >= self.steps:
            raise gym.error.ResetNeeded("BagEnv: the bag has ended; call reset()")
        self._k += 1
        self._goals.advance(self.state[:2])
        info = self._info()
        return self._obs(info), 0.0, False, self._k >= self.steps, info

    def recorded_action(self, obs: Any = None, info: Optional[dict] = None) -> np.ndarray:
        """The command in effect now as the env's normalised action: a controller for the episode
        loop (``obs`` and ``info`` are not read)."""
        t = float(self.log.times[self._steps[self._k]])
        cmds = self.log.commands
        k = int(np.searchsorted(cmds[:, 0], t, side="right")) - 1 if len(cmds) else -1
        if k < 0:
            u = np.zeros(2)  # nothing commanded yet: the robot holds its speed
        else:
            t_k, v_k, w_k = cmds[k]
            if k > 0:
                t_prev, v_prev = cmds[k - 1, 0], cmds[k - 1, 1]
            else:
                t_prev, v_prev = t_k - self.dt, self.state[3]
            u = np.array([(v_k - v_prev) / max(t_k - t_prev, 1e-9), w_k])
        return np.asarray(self.control_to_action(np.clip(u, self._u_lo, self._u_hi)), dtype=np.float32)
