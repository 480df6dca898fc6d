"""The learning task on top of a NavEnv: what the policy observes, the shaped reward, the horizon.

The env's own observation (world-frame position, 7 + beams raw ranges up to 30 m) and reward are
built for evaluation, not for learning across generated worlds: absolute positions do not
transfer between worlds, and 40 Hz acceleration commands make a goal several seconds away a
credit-assignment problem of hundreds of steps. :class:`NavTask` is a training-side wrapper
that leaves the env (and ``info``, and the env's reward, kept in ``info["task"]["env_reward"]``)
untouched and presents instead:

Observation (``NavTaskConfig.obs_dim`` entries, all in [−1, 1]; built only from ``info``, so the
same function drives a policy on any world file, any beam count and the ROS 2 backend):

| entries            | quantity                                                            |
|--------------------|---------------------------------------------------------------------|
| ``sectors``        | LiDAR min-pooled into equal angular sectors over 360° (sector 0     |
|                    | centred on the heading), ``min(r, range_clip) / range_clip``        |
| 3                  | goal: ``min(d, goal_clip) / goal_clip``, cos and sin of its bearing |
| 1                  | speed v (m/s, in [0, 1])                                            |
| 2                  | the previous (policy) action                                        |
| 2 (``filter_features``) | the filter's ``h`` at the state (clipped to ±1) and its last   |
|                    | correction ‖a_nom − a_safe‖ / 2√2                                   |
| 3 (``guide``)      | the path point a :class:`PathGuide` heads for: distance (over       |
|                    | ``goal_clip``), cos and sin of its bearing                          |
| 2 (``residual``)   | the guide's planner's own action (normalised)                       |

With ``guide``, a :class:`PathGuide` (``PlannerPolicy``'s occupancy map of the scans and its D* Lite
path to the goal, nothing of the true world) gives the point ``lookahead`` m on along its path, and
with ``progress="path"`` the reward's progress is the decrease of that path's remaining length
instead of the straight-line distance (a maze's goal behind a wall is reached by going away from it).
With ``residual`` the policy's action is a correction: the nominal action is the guide's planner's
action plus the policy's, clipped to [−1, 1]² (residual RL on a planner that already drives).

Action repeat: each policy action is held for ``action_repeat`` env steps (40 Hz → 10 Hz at 4).
Behind a filter every substep is still filtered; ``info["task"]["action_executed"]`` is the mean
executed action over the substeps (what ``--buffer-action executed`` stores).

Reward per policy step (summed over its substeps): ``progress_weight`` × decrease of the distance
to the current goal (m; with ``progress="path"`` the guide's remaining path, once per policy step,
at most ``PATH_PROGRESS_CAP_M`` either way, so a replan's jump is not a reward) + ``goal_bonus``
per goal reached − ``collision_penalty`` per substep in collision − ``time_penalty`` (− an
``InterventionPenalty`` wrapper's ``info["intervention_penalty"]`` per substep, when one sits under
the task) − ``residual_penalty`` × ‖a‖² (a residual policy's correction). Costs: ``info["cost"]``
becomes the substeps' summed cost and ``info["task"]["collisions"]`` the number of substeps in
collision, so per-step collision counts and the Lagrangian see every colliding env step.

Episode end: the env's termination (all goals, or a collision when the env terminates on it), or
truncation after ``max_episode_s`` simulated seconds, or after ``goal_timeout_s`` without reaching
a goal (a stuck policy stops costing samples).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Optional

import gymnasium as gym
import numpy as np

__all__ = ["NavTaskConfig", "NavTaskObserver", "NavTask", "PathGuide", "PATH_PROGRESS_CAP_M", "step_collisions"]

#: what the progress reward measures (``NavTaskConfig.progress``)
PROGRESS_MEASURES: tuple[str, ...] = ("goal", "path")
#: the most path progress one policy step is credited with, either way, m: a replan can change
#: the remaining path by metres at once, while the robot covers 0.1 m in a policy step of 4 env
#: steps at 1 m/s
PATH_PROGRESS_CAP_M: float = 0.5


class PathGuide:
    """The path a planner would follow, from the scans alone: ``PlannerPolicy``'s occupancy map
    and D* Lite path to the current goal, and the action its tracker would take.

    ``guide(info)`` updates the map and the plan from an env ``info`` (the NavEnv / ROS 2
    contract) and returns ``(point, remaining, action)``: the path point ``lookahead`` m on (the
    goal while there is no path), the remaining path length (inf: no path) and the planner's own
    normalised action. A new episode or world is told from ``info`` as the planner tells it.

    :param env: the env (or a wrapper of it): its dynamics and world bounds size the planner.
    :param config: ``PlannerConfig`` keys.
    """

    def __init__(self, env: gym.Env, **config: Any) -> None:
        from ..envs.base import check_robot_env
        from .planner import PlannerPolicy

        self.planner = PlannerPolicy(env, **config)
        self._to_action = check_robot_env(env.unwrapped, "PathGuide").control_to_action

    def reset(self) -> None:
        """Forget the map and the path."""
        self.planner.reset()

    def __call__(self, info: dict) -> tuple[tuple[float, float], float, np.ndarray]:
        # control(), not __call__: the guide keeps no per-call timings over a training run
        action = np.asarray(self._to_action(self.planner.control(info)), dtype=np.float32)
        return self.planner.lookahead_xy, self.planner.remaining_path_m, action


@dataclass(frozen=True)
class NavTaskConfig:
    """The learning task (observation, reward, horizon). Saved into ``model.json``.

    :param sectors: LiDAR sectors in the observation (min-pooled over 360°).
    :param range_clip: ranges beyond this (m) read as free; the normaliser of a sector.
    :param goal_clip: goal distances beyond this (m) read as far; the normaliser of the distance.
    :param filter_features: append the filter's ``h`` and last correction (needs a filtered env).
    :param action_repeat: env steps per policy action.
    :param progress_weight: reward per metre of progress toward the current goal.
    :param goal_bonus: reward per goal reached.
    :param collision_penalty: penalty per env step in collision.
    :param time_penalty: penalty per policy step.
    :param max_episode_s: truncate after this much simulated time, s.
    :param goal_timeout_s: truncate after this long without a goal, s (0 disables).
    :param guide: observe the :class:`PathGuide`'s path point (3 more entries).
    :param progress: ``"goal"`` (the straight-line distance) or ``"path"`` (the guide's remaining
        path; needs ``guide``) is what the progress reward measures.
    :param residual: the policy's action is added to the guide's planner's action (needs
        ``guide``; 2 more entries: that action).
    :param residual_penalty: with ``residual``, the reward per policy step loses this × ‖a‖², where
        a is the policy's correction clipped to [−1, 1]², so a correction is kept only where it earns
        more than it costs.
    """

    sectors: int = 32
    range_clip: float = 4.0
    goal_clip: float = 8.0
    filter_features: bool = False
    action_repeat: int = 4
    progress_weight: float = 1.0
    goal_bonus: float = 2.0
    collision_penalty: float = 5.0
    time_penalty: float = 0.002
    max_episode_s: float = 90.0
    goal_timeout_s: float = 30.0
    guide: bool = False
    progress: str = "goal"
    residual: bool = False
    residual_penalty: float = 0.0

    def __post_init__(self) -> None:
        for name in ("guide", "residual"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.residual and not self.guide:
            raise ValueError("residual adds the policy's action to the guide's planner's: set guide=True")
        if self.progress not in PROGRESS_MEASURES:
            raise ValueError(f"progress must be one of {PROGRESS_MEASURES}, got {self.progress!r}")
        if self.progress == "path" and not self.guide:
            raise ValueError("progress='path' measures the guide's path: set guide=True")
        for name in ("sectors", "action_repeat"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        for name in ("range_clip", "goal_clip", "max_episode_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("progress_weight", "goal_bonus", "collision_penalty", "time_penalty", "goal_timeout_s",
                     "residual_penalty"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.residual_penalty and not self.residual:
            raise ValueError("residual_penalty penalises a residual policy's correction: set residual=True")

    @property
    def obs_dim(self) -> int:
        """Length of the task observation."""
        return self.sectors + 6 + (2 if self.filter_features else 0) + (3 if self.guide else 0) + (2 if self.residual else 0)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "NavTaskConfig":
        """The config saved by :meth:`to_dict`; an unknown key is a one-line ``ValueError``."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown NavTaskConfig key(s) {sorted(unknown)}; known: {', '.join(sorted(names))}")
        return cls(**d)


class NavTaskObserver:
    """The task observation from an env ``info`` (the NavEnv/ROS 2 contract) and the last action.

    Stateless: everything comes from the arguments, so a controller and the training wrapper
    compute the same vector.

    :param config: the task.
    """

    def __init__(self, config: NavTaskConfig) -> None:
        self.config = config
        n = config.sectors
        self.space = gym.spaces.Box(-1.0, 1.0, (config.obs_dim,), dtype=np.float32)
        self._width = 2.0 * np.pi / n

    def sectors(self, scan: dict) -> np.ndarray:
        """Min range per sector, normalised to [0, 1] (1: nothing within ``range_clip``)."""
        c = self.config
        ranges = np.minimum(np.asarray(scan["ranges"], dtype=float), c.range_clip)
        angles = np.asarray(scan["angles"], dtype=float)
        idx = np.floor(((angles + 0.5 * self._width) % (2.0 * np.pi)) / self._width).astype(int) % c.sectors
        out = np.full(c.sectors, c.range_clip)
        np.minimum.at(out, idx, ranges)
        return out / c.range_clip

    def __call__(self, info: dict, prev_action: np.ndarray, filter_info: Optional[dict] = None,
                 waypoint: Optional[tuple[float, float]] = None, guide_action: Optional[np.ndarray] = None) -> np.ndarray:
        """The observation vector (float32, in [−1, 1]).

        :param info: an env info with ``state``, ``scan`` and ``goal``.
        :param prev_action: the previous policy action (zeros at reset).
        :param filter_info: ``info["safety_filter"]`` (needed with ``filter_features``).
        :param waypoint: the :class:`PathGuide`'s path point (needed with ``guide``).
        :param guide_action: its planner's action (needed with ``residual``).
        """
        c = self.config
        px, py, th, v = np.asarray(info["state"], dtype=float)
        d = np.asarray(info["goal"], dtype=float) - (px, py)
        dist = float(np.hypot(*d))
        bearing = math.atan2(d[1], d[0]) - th
        parts = [self.sectors(info["scan"]),
                 [min(dist, c.goal_clip) / c.goal_clip, math.cos(bearing), math.sin(bearing), v],
                 np.asarray(prev_action, dtype=float).reshape(2)]
        if c.filter_features:
            if filter_info is None:
                raise KeyError("filter_features needs info['safety_filter']: put the task behind a safety filter")
            h = float(filter_info.get("h", 0.0))
            corr = 0.0
            if "action_nom" in filter_info:
                corr = float(np.linalg.norm(np.asarray(filter_info["action_nom"], float) - np.asarray(filter_info["action_safe"], float)))
            parts.append([float(np.clip(h, -1.0, 1.0)), corr / (2.0 * math.sqrt(2.0))])
        if c.guide:
            if waypoint is None:
                raise KeyError("guide needs the PathGuide's waypoint")
            w = np.asarray(waypoint, dtype=float) - (px, py)
            wb = math.atan2(w[1], w[0]) - th
            parts.append([min(float(np.hypot(*w)), c.goal_clip) / c.goal_clip, math.cos(wb), math.sin(wb)])
        if c.residual:
            if guide_action is None:
                raise KeyError("residual needs the PathGuide's action")
            parts.append(np.asarray(guide_action, dtype=float).reshape(2))
        return np.clip(np.concatenate([np.ravel(p) for p in parts]), -1.0, 1.0).astype(np.float32)


class NavTask(gym.Wrapper):
    """The training task (observation, shaped reward, action repeat, horizon) over a NavEnv.

    Wrap it outside any safety filter: ``NavTask(GPCBF(gym.make(...)), config)``. See the module
    docstring for the observation, reward and episode end.

    :param env: a NavEnv / RandomNavEnv, possibly behind a ``SafetyFilterWrapper``.
    :param config: the task.
    """

    def __init__(self, env: gym.Env, config: NavTaskConfig = NavTaskConfig()) -> None:
        if not isinstance(config, NavTaskConfig):
            raise TypeError(f"config must be a NavTaskConfig, got {type(config).__name__}")
        from ..envs.base import check_robot_env

        super().__init__(env)
        self.config = config
        self.observer = NavTaskObserver(config)
        self.observation_space = self.observer.space
        self.dt = float(check_robot_env(env.unwrapped, "NavTask").dt)
        self._prev = np.zeros(2, dtype=np.float32)
        self.guide = PathGuide(env) if config.guide else None
        self._waypoint: Optional[tuple[float, float]] = None
        self._guide_action = np.zeros(2, dtype=np.float32)
        self._remaining = math.inf

    def set_difficulty(self, difficulty: float | tuple[float, float]) -> None:
        """Set a RandomNavEnv's ``difficulty`` (a number or a ``(lo, hi)`` range) for the next resets."""
        from ..envs.random_nav import RandomNavEnv

        base = self.env.unwrapped
        if not isinstance(base, RandomNavEnv):
            raise TypeError(f"{type(base).__name__} has no difficulty; use gpcbf_gym/RandomNav-v0")
        lo, hi = (float(difficulty),) * 2 if np.isscalar(difficulty) else (float(difficulty[0]), float(difficulty[1]))
        if not (0.0 <= lo <= hi <= 1.0):
            raise ValueError(f"difficulty must be in [0, 1] (lo <= hi), got {difficulty!r}")
        base.difficulty_range = (lo, hi)

    def _observe(self, info: dict) -> np.ndarray:
        return self.observer(info, self._prev, info.get("safety_filter"), self._waypoint, self._guide_action)

    def _follow(self, info: dict) -> float:
        """Update the guide (when there is one); the change of its remaining path, m."""
        if self.guide is None:
            return 0.0
        before = self._remaining
        self._waypoint, self._remaining, self._guide_action = self.guide(info)
        if not (math.isfinite(before) and math.isfinite(self._remaining)):
            return 0.0
        return float(np.clip(before - self._remaining, -PATH_PROGRESS_CAP_M, PATH_PROGRESS_CAP_M))

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.guide is not None:
            self.guide.reset()
            self._remaining = math.inf
            self._follow(info)
        self._prev = np.zeros(2, dtype=np.float32)
        self._steps = 0
        self._since_goal = 0.0
        self._goals = int(info.get("goals_reached", 0))
        self._dist = self._goal_distance(info)
        return self._observe(info), info

    @staticmethod
    def _goal_distance(info: dict) -> float:
        return float(np.hypot(*(np.asarray(info["goal"], float) - np.asarray(info["state"], float)[:2])))

    def step(self, action):
        c = self.config
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        nominal = np.clip(a + self._guide_action, -1.0, 1.0) if c.residual else a
        reward = -c.time_penalty - c.residual_penalty * float(a @ a)
        env_reward = cost = 0.0
        collisions = interventions = substeps = 0
        executed = np.zeros(2)
        terminated = truncated = False
        goals_before = self._goals
        by_path = c.progress == "path"
        info: dict = {}
        for _ in range(c.action_repeat):
            _, r, terminated, truncated, info = self.env.step(nominal)
            substeps += 1
            env_reward += float(r)
            cost += float(info.get("cost", 0.0))
            collisions += int(bool(info.get("collision", False)))
            sf = info.get("safety_filter")
            executed += np.asarray(sf["action_safe"], float) if sf is not None and "action_safe" in sf else nominal
            interventions += int(bool(sf.get("intervened", False))) if sf is not None else 0
            goals = int(info.get("goals_reached", 0))
            dist = self._goal_distance(info)
            if goals > self._goals:  # the goal switched: progress counts from the new one
                reward += c.goal_bonus * (goals - self._goals)
                self._goals = goals
                self._since_goal = 0.0
            else:
                if not by_path:
                    reward += c.progress_weight * (self._dist - dist)
                self._since_goal += self.dt
            self._dist = dist
            if info.get("collision", False):
                reward -= c.collision_penalty
            reward -= float(info.get("intervention_penalty", 0.0))
            if terminated or truncated:
                break
        self._steps += substeps
        t = self._steps * self.dt
        if not terminated and (t >= c.max_episode_s - 1e-9 or (c.goal_timeout_s > 0 and self._since_goal >= c.goal_timeout_s)):
            truncated = True
        self._prev = a
        if self.guide is not None:
            if self._goals != goals_before:
                self._remaining = math.inf  # a new goal: its path's length is not progress
            moved = self._follow(info)
            if by_path:
                reward += c.progress_weight * moved
        info["cost"] = cost
        info["collision"] = collisions > 0
        info["task"] = {"env_reward": env_reward, "collisions": collisions, "interventions": interventions,
                        "substeps": substeps, "action_executed": (executed / substeps).astype(np.float32),
                        "goal_fraction": self._goals / max(int(info.get("goals_total", 1)), 1)}
        return self._observe(info), float(reward), bool(terminated), bool(truncated), info


def step_collisions(info: dict) -> int:
    """Env steps in collision within one (possibly action-repeated) step's ``info``: a NavTask
    step's ``info["task"]["collisions"]``, else ``info["collision"]`` (or ``info["cost"] > 0``)."""
    task = info.get("task")
    if task is not None and "collisions" in task:
        return int(task["collisions"])
    return int(bool(info.get("collision", False)) or float(info.get("cost", 0.0)) > 0.0)
