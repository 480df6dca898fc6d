"""The nominal, safety-agnostic PD goal-sequence controller of the paper's experiments.

Its public code: v_des = clip(0.3·dist, 0.1, 1), a = k_v (v_des − v), ω = k_ω wrap(bearing − θ).
That code clipped a with ω's bounds and ω with a's; here each is clipped to its own bound.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics import wrap_angle

__all__ = ["PDController", "pd_control"]


def pd_control(
    state: np.ndarray,
    goal: np.ndarray,
    u_lo: np.ndarray,
    u_hi: np.ndarray,
    k_v: float = 1.0,
    k_omega: float = 2.0,
    v_gain: float = 0.3,
    v_range: tuple[float, float] = (0.1, 1.0),
) -> np.ndarray:
    """Physical input [a, ω] driving ``state`` = [px, py, θ, v] toward ``goal`` = [gx, gy]."""
    px, py, theta, v = (float(s) for s in state[:4])
    dx, dy = float(goal[0]) - px, float(goal[1]) - py
    dist = float(np.hypot(dx, dy))
    heading_err = float(wrap_angle(np.arctan2(dy, dx) - theta))
    v_des = float(np.clip(v_gain * dist, *v_range))
    a = float(np.clip(k_v * (v_des - v), u_lo[0], u_hi[0]))
    omega = float(np.clip(k_omega * heading_err, u_lo[1], u_hi[1]))
    return np.array([a, omega])


@dataclass
class PDController:
    """``action = controller(obs, info)``: a normalized action in [−1, 1]² for a NavEnv.

    :param env: the (possibly wrapped) environment; its ``unwrapped`` provides the input box
        and the action mapping.
    :param k_v: speed-tracking gain.
    :param k_omega: heading gain.
    """

    env: object
    k_v: float = 1.0
    k_omega: float = 2.0

    def __post_init__(self) -> None:
        base = self.env.unwrapped
        self._dyn = base.dynamics
        self._to_action = base.control_to_action

    def control(self, state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Physical input [a, ω]."""
        return pd_control(state, goal, self._dyn.u_lo, self._dyn.u_hi, self.k_v, self.k_omega)

    def __call__(self, obs, info: dict) -> np.ndarray:
        u = self.control(np.asarray(info["state"]), np.asarray(info["goal"]))
        return np.asarray(self._to_action(u), dtype=np.float32)
