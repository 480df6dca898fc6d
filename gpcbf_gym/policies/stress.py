"""Stress policies for safety claims: what a filter must survive, not what drives anywhere.

- :class:`RandomPolicy`: uniform random normalised actions, drawn from its own seeded generator,
  so an episode is reproducible from the seed.
- :class:`AdversarialPolicy`: full throttle at the nearest observed obstacle point, turning toward
  it: the action a filter must correct at every step near an obstacle.

Both read only ``info`` (the scan and the state), like every nominal policy.
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

__all__ = ["RandomPolicy", "AdversarialPolicy"]


class RandomPolicy:
    """``action = policy(obs, info)``: uniform in [-1, 1]².

    :param env: the env it drives (unused: kept so every policy is built as ``Policy(env)``).
    :param seed: seed of its generator.
    """

    def __init__(self, env: Any = None, seed: Optional[int] = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Restart the action sequence from the seed."""
        self.rng = np.random.default_rng(self.seed)

    def __call__(self, obs: Any, info: dict) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, 2).astype(np.float32)


class AdversarialPolicy:
    """``action = policy(obs, info)``: full throttle toward the nearest observed hit point.

    :param env: the env it drives (unused: kept so every policy is built as ``Policy(env)``).
    :param turn_gain: normalised turn command per radian of bearing error.
    """

    def __init__(self, env: Any = None, turn_gain: float = 3.0) -> None:
        if not np.isfinite(turn_gain) or turn_gain <= 0:
            raise ValueError(f"turn_gain must be a positive number, got {turn_gain!r}")
        self.turn_gain = float(turn_gain)

    def __call__(self, obs: Any, info: dict) -> np.ndarray:
        scan, state = info["scan"], np.asarray(info["state"], dtype=float)
        pts = np.asarray(scan["points"])[np.asarray(scan["hit"], bool)]
        if len(pts) == 0:  # nothing seen: straight ahead, full throttle
            return np.array([1.0, 0.0], dtype=np.float32)
        q = pts[np.argmin(np.linalg.norm(pts - state[:2], axis=1))]
        bearing = np.arctan2(q[1] - state[1], q[0] - state[0]) - state[2]
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        return np.array([1.0, np.clip(self.turn_gain * bearing, -1.0, 1.0)], dtype=np.float32)
