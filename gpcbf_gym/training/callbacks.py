"""What training logs beside stable-baselines3's own: safety statistics per episode and the
difficulty curriculum.
"""
from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..policies.nav_task import step_collisions
from .plots import EPISODE_FIELDS

__all__ = ["EPISODE_FIELDS", "SafetyStatsCallback", "DifficultyCurriculum"]

try:
    from stable_baselines3.common.callbacks import BaseCallback as _BaseCallback
except ImportError:  # pragma: no cover
    _BaseCallback = object  # type: ignore[assignment,misc]


class SafetyStatsCallback(_BaseCallback):
    """Collisions, interventions and goals during training, logged every step.

    Collisions are counted on every env step of every sub-env (``safe_rl.step_collisions``: a
    NavTask step's substeps in collision, else ``info["collision"]`` or ``info["cost"] > 0``), so
    a collision that does not end the episode (``terminate_on_collision=False``) still counts. Episode rows go to ``episodes_csv``; running totals go to SB3's logger
    (``safety/collisions``, ``safety/interventions``, ``safety/intervention_rate``,
    ``safety/correction_mean``, ``rollout/goals_reached_mean`` …).

    :param episodes_csv: path of the per-episode CSV.
    """

    def __init__(self, episodes_csv: Path, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.episodes_csv = Path(episodes_csv)
        self.collisions = 0
        self.interventions = 0
        self.fallbacks = 0
        self.correction_sum = 0.0
        self.steps = 0
        self.episodes = 0
        self.goals_reached_total = 0
        self.t_start = time.perf_counter()
        self._recent_goals: list[int] = []
        self._recent_returns: list[float] = []

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._ep = [self._blank() for _ in range(n)]
        self.episodes_csv.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.episodes_csv, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=EPISODE_FIELDS)
        self._writer.writeheader()

    @staticmethod
    def _blank() -> dict[str, Any]:
        return {"collisions": 0, "interventions": 0, "fallbacks": 0, "correction_sum": 0.0, "min_clearance_m": math.inf, "ret": 0.0, "len": 0}

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        rewards = self.locals.get("rewards")
        for i, info in enumerate(infos):
            ep = self._ep[i]
            hit = step_collisions(info)
            ep["collisions"] += hit
            self.collisions += hit
            if "clearance" in info:
                ep["min_clearance_m"] = min(ep["min_clearance_m"], float(info["clearance"]))
            sf = info.get("safety_filter")
            if sf is not None and "action_nom" in sf:
                c = float(np.linalg.norm(np.asarray(sf["action_nom"], float) - np.asarray(sf["action_safe"], float)))
                # a NavTask step holds several filtered substeps; it reports their interventions
                n_int = int(info["task"]["interventions"]) if "task" in info else int(sf["intervened"])
                ep["interventions"] += n_int
                ep["fallbacks"] += int(sf["fallback"])
                ep["correction_sum"] += c
                self.interventions += n_int
                self.fallbacks += int(sf["fallback"])
                self.correction_sum += c
            if rewards is not None:
                ep["ret"] += float(rewards[i])
            ep["len"] += 1
            self.steps += 1
            if dones[i]:
                self._end_episode(i, info)
        self.logger.record("safety/collisions", self.collisions)
        self.logger.record("safety/interventions", self.interventions)
        self.logger.record("safety/fallbacks", self.fallbacks)
        self.logger.record("safety/intervention_rate", self.interventions / max(self.steps, 1))
        self.logger.record("safety/correction_mean", self.correction_sum / max(self.steps, 1))
        return True

    def _end_episode(self, i: int, info: dict) -> None:
        ep = self._ep[i]
        mon = info.get("episode", {})
        self.episodes += 1
        goals = int(info.get("goals_reached", 0))
        self.goals_reached_total += goals
        row = {
            "timesteps": self.num_timesteps,
            "episode": self.episodes,
            "env_index": i,
            "return": float(mon.get("r", ep["ret"])),
            "length": int(mon.get("l", ep["len"])),
            "goals_reached": goals,
            "goals_total": int(info.get("goals_total", 0)),
            "collisions": ep["collisions"],
            "interventions": ep["interventions"],
            "fallbacks": ep["fallbacks"],
            "correction_sum": round(ep["correction_sum"], 6),
            "min_clearance_m": ep["min_clearance_m"],
            "sim_time_s": float(info.get("sim_time", 0.0)),
            "wall_time_s": round(time.perf_counter() - self.t_start, 3),
        }
        self._writer.writerow(row)
        self._fh.flush()
        self._recent_goals = (self._recent_goals + [goals])[-20:]
        self._recent_returns = (self._recent_returns + [row["return"]])[-20:]
        self.logger.record("rollout/goals_reached_mean", float(np.mean(self._recent_goals)))
        self.logger.record("rollout/episode_return_mean", float(np.mean(self._recent_returns)))
        self.logger.record("safety/episodes", self.episodes)
        self._ep[i] = self._blank()

    def _on_training_end(self) -> None:
        self._fh.close()

    def summary(self) -> dict[str, Any]:
        """Totals over the whole run."""
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "collisions": self.collisions,
            "interventions": self.interventions,
            "fallbacks": self.fallbacks,
            "intervention_rate": self.interventions / max(self.steps, 1),
            "correction_mean": self.correction_sum / max(self.steps, 1),
            "goals_reached_total": self.goals_reached_total,
        }


class DifficultyCurriculum(_BaseCallback):
    """Raise RandomNav's ``difficulty`` by ``step`` whenever the goal fraction (goals reached /
    goals of the world) of the last ``window`` finished episodes averages at least ``threshold``.

    Sets every sub-env's difficulty through ``NavTask.set_difficulty`` (``env_method``), so it
    works for in-process and subprocess vector envs; logs ``curriculum/difficulty``.

    :param start: difficulty at the start. :param step: increment. :param max: the last level.
    :param threshold: mean goal fraction that promotes. :param window: episodes averaged.
    """

    def __init__(self, start: float = 0.0, step: float = 0.1, max: float = 1.0, threshold: float = 0.7,
                 window: int = 40, verbose: int = 0) -> None:
        if not (0.0 <= start <= max <= 1.0) or not step > 0 or not (0.0 < threshold <= 1.0) or window < 1:
            raise ValueError("curriculum needs 0 <= start <= max <= 1, step > 0, 0 < threshold <= 1, window >= 1")
        super().__init__(verbose)
        self.difficulty = float(start)
        self.step_size, self.max, self.threshold, self.window = float(step), float(max), float(threshold), int(window)
        self._recent: list[float] = []
        self.history: list[tuple[int, float]] = []

    def _on_training_start(self) -> None:
        self.training_env.env_method("set_difficulty", self.difficulty)
        self.history.append((self.num_timesteps, self.difficulty))

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self._recent = (self._recent + [int(info.get("goals_reached", 0)) / max(int(info.get("goals_total", 1)), 1)])[-self.window:]
        if len(self._recent) >= self.window and np.mean(self._recent) >= self.threshold and self.difficulty < self.max:
            self.difficulty = min(self.difficulty + self.step_size, self.max)
            self.training_env.env_method("set_difficulty", self.difficulty)
            self.history.append((self.num_timesteps, self.difficulty))
            self._recent = []
        self.logger.record("curriculum/difficulty", self.difficulty)
        return True
