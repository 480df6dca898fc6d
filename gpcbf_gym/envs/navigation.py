"""The navigation task shared by ``NavEnv`` (simulation) and ``JackalROS2Env`` (ROS 2).

Both envs present the same Gymnasium contract: the normalised action ↔ u = [a, ω] of eq. (21),
the observation ``[px, py, cos θ, sin θ, v, goal in the robot frame, ranges]``, and the
goal-sequence reward and ``info`` keys. Keeping them here, once, is what keeps the two envs
interchangeable for policies and safety filters.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ..worlds.world import World

__all__ = ["NormalisedActions", "GoalSequence", "nav_observation_space", "nav_observation", "step_cost",
           "check_cost_margin"]


def check_cost_margin(cost_margin: float) -> float:
    """``cost_margin`` as a float; raises ``ValueError`` unless it is finite and >= 0 (m)."""
    if isinstance(cost_margin, bool) or not isinstance(cost_margin, (int, float, np.integer, np.floating)):
        raise TypeError(f"cost_margin must be a number of metres, got {cost_margin!r}")
    if not (np.isfinite(cost_margin) and cost_margin >= 0.0):
        raise ValueError(f"cost_margin must be a finite number >= 0 (m), got {cost_margin!r}")
    return float(cost_margin)


def step_cost(clearance: float, collision: bool, cost_margin: float) -> float:
    """The per-step safety cost: 1 on a collision step; else, inside the clearance margin, the
    share of the margin already used, 1 − clearance / cost_margin ∈ (0, 1); else 0.

    It is safety-gymnasium's hazard cost (``cost * (size − dist)`` on every step inside a hazard,
    linear in the depth) with the margin band around every obstacle as the hazard, normalised
    so a collision costs the most. ``cost_margin = 0`` pays collisions only.

    :param clearance: signed clearance of the robot to the nearest obstacle, m.
    :param collision: whether this step ends in collision.
    :param cost_margin: width of the cost band, m (>= 0).
    """
    if collision:
        return 1.0
    if cost_margin > 0.0 and clearance < cost_margin:
        return float(min(1.0, max(0.0, 1.0 - clearance / cost_margin)))
    return 0.0


class NormalisedActions:
    """Mixin: the linear map between the action Box(−1, 1, (2,)) and u = [a, ω] ∈ [u_lo, u_hi].

    The env sets ``_u_lo`` and ``_u_hi`` (the dynamics' input box).
    """

    _u_lo: np.ndarray
    _u_hi: np.ndarray

    def action_to_control(self, action) -> np.ndarray:
        """Normalised action in [−1, 1]² → physical input [a, ω] (linear, vectorized over leading axes)."""
        a = np.asarray(action, dtype=float)
        return self._u_lo + 0.5 * (a + 1.0) * (self._u_hi - self._u_lo)

    def control_to_action(self, u) -> np.ndarray:
        """Physical input [a, ω] → normalised action in [−1, 1]² (the inverse of ``action_to_control``)."""
        u = np.asarray(u, dtype=float)
        return 2.0 * (u - self._u_lo) / (self._u_hi - self._u_lo) - 1.0

    @staticmethod
    def _checked_action(action) -> np.ndarray:
        """``action`` as a float (2,) array; raises ``ValueError`` on a wrong shape or NaN/inf."""
        a = np.asarray(action, dtype=float)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()} (NaN/inf actions are a policy bug, not clipped)")
        return a


def nav_observation_space(bounds: tuple[float, float, float, float], beams: int, range_max: float) -> spaces.Box:
    """The observation Box of shape ``(7 + beams,)`` for a world with ``bounds``.

    :param bounds: ``(xmin, ymin, xmax, ymax)``, m. :param beams: number of range entries.
    :param range_max: the upper bound of a range entry, m.
    """
    xmin, ymin, xmax, ymax = bounds
    diag = float(np.hypot(xmax - xmin, ymax - ymin))
    low = np.concatenate([[xmin, ymin, -1.0, -1.0, 0.0, -diag, -diag], np.zeros(beams)]).astype(np.float32)
    high = np.concatenate([[xmax, ymax, 1.0, 1.0, 1.0, diag, diag], np.full(beams, range_max)]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def nav_observation(state: np.ndarray, goal: np.ndarray, ranges: np.ndarray, space: spaces.Box) -> np.ndarray:
    """``[px, py, cos θ, sin θ, v, goal in the robot frame, ranges]`` as float32, clipped to ``space``.

    :param state: [px, py, θ, v]. :param goal: (2,) world frame. :param ranges: (beams,) m.
    :param space: the env's observation space (from ``nav_observation_space``).
    """
    px, py, th, v = state
    d = goal - state[:2]
    c, s = np.cos(th), np.sin(th)
    head = np.array([px, py, c, s, v, c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    obs = np.concatenate([head, ranges]).astype(np.float32)
    return np.clip(obs, space.low, space.high)


class GoalSequence:
    """The world's goals visited in order, and the progress + goal-bonus part of the reward.

    :param world: its ``goals`` and ``goal_radius`` define the task.
    :param progress_weight: reward per metre of decrease in distance to the current goal.
    :param goal_bonus: reward per goal reached.
    """

    def __init__(self, world: World, progress_weight: float, goal_bonus: float) -> None:
        self.goals = world.goals
        self.goal_radius = float(world.goal_radius)
        self.progress_weight = float(progress_weight)
        self.goal_bonus = float(goal_bonus)
        self.index = 0
        self.reached = 0
        self._dist = 0.0

    @property
    def goal(self) -> np.ndarray:
        """The current goal (the last one once all are reached), (2,)."""
        return np.asarray(self.goals[min(self.index, len(self.goals) - 1)], dtype=float)

    def restart(self) -> None:
        """Back to the first goal, none reached (``reset`` also sets where progress counts from)."""
        self.index = 0
        self.reached = 0

    def reset(self, position: np.ndarray) -> None:
        """Restart at the first goal; progress counts from ``position`` (x, y)."""
        self.restart()
        self._dist = float(np.linalg.norm(self.goal - position[:2]))

    def advance(self, position: np.ndarray) -> tuple[float, bool]:
        """Move to ``position``: returns (progress + goal-bonus reward, whether the last goal was reached)."""
        dist = float(np.linalg.norm(self.goal - position[:2]))
        reward = self.progress_weight * (self._dist - dist)
        done = False
        if self.reached < len(self.goals) and dist <= self.goal_radius:
            self.reached += 1
            reward += self.goal_bonus
            if self.reached == len(self.goals):
                done = True
            else:
                self.index += 1
                dist = float(np.linalg.norm(self.goal - position[:2]))
        self._dist = dist
        return reward, done

    def info(self) -> dict[str, Any]:
        """The ``goal``, ``goal_index``, ``goals_reached`` and ``goals_total`` info keys."""
        return {
            "goal": self.goal,
            "goal_index": int(min(self.index, len(self.goals) - 1)),
            "goals_reached": int(self.reached),
            "goals_total": len(self.goals),
        }
