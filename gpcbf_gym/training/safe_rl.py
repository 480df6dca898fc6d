"""What the learner stores behind a filter, and a Lagrangian-constrained PPO, on stable-baselines3.

**Buffer action** (``buffer_action="policy" | "executed"``). Behind a safety filter the env
executes ``a_safe``, not the policy's ``a_nom``. With ``"policy"`` (SB3's default) the buffer
holds ``a_nom`` and the filter is part of the environment from the learner's view. With
``"executed"`` it holds the action that was executed, read from
``info["task"]["action_executed"]`` (the :class:`~gpcbf_gym.policies.nav_task.NavTask` mean over its
substeps) or else ``info["safety_filter"]["action_safe"]``:

- PPO (:class:`ExecutedActionPPO`): the rollout buffer's action is replaced by the executed one
  and its log-probability is recomputed under the policy that collected the rollout, so the
  importance ratio of the PPO update is that of the executed action.
- SAC (:class:`ExecutedActionSAC`): the replay buffer stores the executed action (SAC's
  critic then learns Q of what happened).

**PPO-Lagrangian** (:class:`LagrangeMultiplier`, :class:`LagrangianReward`,
:class:`LagrangeUpdateCallback`). It follows OmniSafe's ``common/lagrange.py`` and
``algorithms/on_policy/naive_lagrange/ppo_lag.py``:

- λ is a scalar parameter updated once per rollout, before the policy update, by gradient
  descent (Adam, ``lambda_lr``) on OmniSafe's loss ``−λ (J_c − cost_limit)``, where ``J_c`` is the
  mean *episodic* cost (sum of ``info["cost"]`` over an episode) of the episodes that finished in
  the rollout; λ rises while ``J_c`` exceeds the limit and falls below it;
- λ is projected to ``[0, upper_bound]`` after each step (OmniSafe's ``clamp_``);
- the reward and cost combine as OmniSafe's ``_compute_adv_surrogate``, ``(r − λ c) / (1 + λ)``.

One deliberate difference: OmniSafe combines the reward and cost *advantages* from two critics;
here the combination is applied to the per-step reward (a single SB3 critic learns the combined
value), and the λ used for a rollout is the one updated after the previous rollout. With a
fixed λ the two are the same objective; the critic lags a λ change by a rollout.
"""
from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from ..policies.nav_task import step_collisions

__all__ = [
    "executed_actions",
    "ExecutedActionPPO",
    "ExecutedActionSAC",
    "LagrangeMultiplier",
    "LagrangianReward",
    "LagrangeUpdateCallback",
    "CollisionCounter",
]



def executed_actions(infos: list[dict], fallback: np.ndarray) -> np.ndarray:
    """The executed action of each sub-env's step (rows of ``fallback`` where none is reported).

    :param infos: the vector env's step infos.
    :param fallback: (n_envs, 2) actions to use where an info reports no executed action.
    """
    out = np.array(fallback, dtype=np.float32, copy=True)
    for i, info in enumerate(infos):
        task = info.get("task")
        if task is not None and "action_executed" in task:
            out[i] = task["action_executed"]
            continue
        sf = info.get("safety_filter")
        if sf is not None and "action_safe" in sf:
            out[i] = sf["action_safe"]
    return out


import torch as th
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

# --- buffer action ------------------------------------------------------------------------------


class _ExecutedRolloutBuffer(RolloutBuffer):
    """A rollout buffer that stores the executed action (set by :class:`_CaptureExecuted`) with
    its log-probability recomputed under ``policy``."""

    policy: Any = None
    pending: Optional[np.ndarray] = None

    def add(self, obs, action, reward, episode_start, value, log_prob) -> None:  # type: ignore[override]
        if self.pending is not None:
            action = self.pending.reshape(action.shape)
            with th.no_grad():
                obs_t = th.as_tensor(obs, device=self.device).float()
                act_t = th.as_tensor(action, device=self.device).float()
                _, log_prob, _ = self.policy.evaluate_actions(obs_t, act_t)
            self.pending = None
        super().add(obs, action, reward, episode_start, value, log_prob)


class _CaptureExecuted(BaseCallback):
    """Hands each step's executed actions to the rollout buffer (called between env.step and add)."""

    def _on_step(self) -> bool:
        buf = self.model.rollout_buffer
        buf.policy = self.model.policy
        buf.pending = executed_actions(self.locals["infos"], self.locals["clipped_actions"])
        return True


class ExecutedActionPPO(PPO):
    """PPO whose rollout buffer holds the executed (filtered) action, log-prob recomputed.

    Same arguments as ``stable_baselines3.PPO``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["rollout_buffer_class"] = _ExecutedRolloutBuffer
        super().__init__(*args, **kwargs)

    def _init_callback(self, callback, progress_bar: bool = False):
        from stable_baselines3.common.callbacks import ConvertCallback

        if callback is None:
            callbacks: list = []
        elif isinstance(callback, list):
            callbacks = list(callback)
        else:
            callbacks = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
        # capture last: the buffer's pending action must be the one of this step
        return super()._init_callback(callbacks + [_CaptureExecuted()], progress_bar)


class ExecutedActionSAC(SAC):
    """SAC whose replay buffer stores the executed (filtered) action.

    Same arguments as ``stable_baselines3.SAC``.
    """

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:  # type: ignore[override]
        # the action space is Box(−1, 1), so the executed action is already in SAC's scaled units
        super()._store_transition(replay_buffer, executed_actions(infos, buffer_action), new_obs, reward, dones, infos)


# --- PPO-Lagrangian -----------------------------------------------------------------------------


class LagrangeMultiplier:
    """OmniSafe's ``Lagrange``: λ ≥ 0 by Adam on ``−λ (J_c − cost_limit)``, clamped to ``[0, upper_bound]``.

    :param cost_limit: the episodic cost budget.
    :param init: initial λ (≥ 0).
    :param lr: Adam step size for λ.
    :param upper_bound: largest λ (None: unbounded).
    """

    def __init__(self, cost_limit: float, init: float = 0.001, lr: float = 0.035, upper_bound: Optional[float] = None) -> None:
        for name, v in (("cost_limit", cost_limit), ("init", init), ("lr", lr)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if upper_bound is not None and not upper_bound > 0:
            raise ValueError(f"upper_bound must be > 0 or None, got {upper_bound!r}")
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self.param = th.nn.Parameter(th.as_tensor(float(init)), requires_grad=True)
        self.optimizer = th.optim.Adam([self.param], lr=float(lr))

    @property
    def value(self) -> float:
        """The current λ."""
        return float(self.param.item())

    def update(self, mean_episode_cost: float) -> float:
        """One Adam step on ``−λ (J_c − cost_limit)``, then the projection; returns λ."""
        if not math.isfinite(mean_episode_cost):
            raise ValueError(f"mean_episode_cost must be finite, got {mean_episode_cost!r}")
        self.optimizer.zero_grad()
        loss = -self.param * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        self.param.data.clamp_(0.0, self.upper_bound)
        return self.value


class LagrangianReward(VecEnvWrapper):
    """Rewards ``(r − λ c) / (1 + λ)`` with c = ``info["cost"]``; records finished episodes' costs.

    :param venv: the vector env. :param lagrange: the multiplier.
    """

    def __init__(self, venv, lagrange: LagrangeMultiplier) -> None:
        super().__init__(venv)
        self.lagrange = lagrange
        self._ep_cost = np.zeros(venv.num_envs)
        self.finished_costs: list[float] = []

    def reset(self):
        self._ep_cost[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        cost = np.array([float(info.get("cost", 0.0)) for info in infos])
        self._ep_cost += cost
        lam = self.lagrange.value
        for i, info in enumerate(infos):
            info["reward_unpenalised"] = float(rewards[i])
            if dones[i]:
                self.finished_costs.append(float(self._ep_cost[i]))
                self._ep_cost[i] = 0.0
        return obs, ((rewards - lam * cost) / (1.0 + lam)).astype(np.float32), dones, infos

    def pop_finished(self) -> list[float]:
        """The episodic costs finished since the last call."""
        out, self.finished_costs = self.finished_costs, []
        return out


class LagrangeUpdateCallback(BaseCallback):
    """At each rollout end: λ ← update(mean episodic cost of the rollout's finished episodes).

    A rollout in which no episode finished leaves λ unchanged. Logs ``lagrange/lambda`` and
    ``lagrange/episode_cost``.

    :param wrapper: the :class:`LagrangianReward` around the training env.
    """

    def __init__(self, wrapper: LagrangianReward, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.wrapper = wrapper
        self.history: list[tuple[int, float, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        costs = self.wrapper.pop_finished()
        if not costs:
            return
        jc = float(np.mean(costs))
        lam = self.wrapper.lagrange.update(jc)
        self.history.append((self.num_timesteps, jc, lam))
        self.logger.record("lagrange/lambda", lam)
        self.logger.record("lagrange/episode_cost", jc)


class CollisionCounter(BaseCallback):
    """Collisions on every env step of every sub-env: ``info["task"]["collisions"]`` (the
    substeps of a :class:`~gpcbf_gym.policies.nav_task.NavTask` step in collision), else
    ``info["collision"]``. ``per_env`` holds the counts per sub-env."""

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.total = 0
        self.per_env: Optional[np.ndarray] = None

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        if self.per_env is None:
            self.per_env = np.zeros(len(infos), dtype=int)
        for i, info in enumerate(infos):
            n = step_collisions(info)
            self.per_env[i] += n
            self.total += n
        self.logger.record("safety/collisions_per_step_total", self.total)
        return True
