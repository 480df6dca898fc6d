"""Safe RL: train a navigation policy with stable-baselines3 behind the GP-CBF safety filter.

Each training sub-env is ``gym.make(env) → GPCBF → InterventionPenalty → [NavTask] → Monitor``
(``TrainConfig.task`` selects the learning task of :mod:`gpcbf_gym.training.task`): the policy
proposes an action, the filter (mapper → refineCBF value function → the QP of eq. (20)) replaces
it by the minimally modified safe one, and the env executes that. By default SB3 stores the
*policy's* action in its buffer (the shield is part of the environment from the learner's
view); ``buffer_action="executed"`` stores the executed one (:mod:`gpcbf_gym.training.safe_rl`). Every
sub-env of the vector env builds its own filter, so maps and value functions never mix.

:class:`SafetyStatsCallback` counts collisions from ``info["collision"]`` / ``info["cost"]`` on
every step (not only at episode ends), interventions, fallbacks and the filter's correction
‖a_nom − a_safe‖, and writes one row per finished episode to ``episodes.csv``; SB3's logger
writes ``progress.csv`` and TensorBoard events. At the end the model is evaluated with and
without the filter and the records are written to ``eval.json``.
"""
from __future__ import annotations

import csv
import functools
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional

import gymnasium as gym
import numpy as np

from ..mapping.gp_sdf_config import SOUND_OVERRIDES
from .task import step_collisions

#: What the learner's buffer stores behind the filter (``TrainConfig.buffer_action``). It lives
#: here, not in :mod:`.safe_rl`, so a config is checked without importing torch.
BUFFER_ACTIONS: tuple[str, ...] = ("policy", "executed")

__all__ = [
    "BUFFER_ACTIONS",
    "FAST_FILTER_CONFIG",
    "TrainConfig",
    "InterventionPenalty",
    "SafetyStatsCallback",
    "DifficultyCurriculum",
    "make_training_env",
    "training_algorithm_class",
    "make_vec_env",
    "train",
    "evaluate_policy_episodes",
    "plot_training_curves",
]

#: The filter settings used for training (documented in the README): a 0.2 m map/value grid
#: with 16 headings instead of the paper's 0.1 m / 24 (~8x fewer value-function nodes), and
#: mapping at 5 Hz / refining at 2 Hz instead of 10 / 3 Hz, with 90 LiDAR beams
#: (``TrainConfig.lidar_beams``): benchmarks/train_throughput.py measures what a filtered step
#: costs and where. Slower updates only make the filter more conservative: the GP-SDF bound
#: treats unseen space as unsafe and the safe set only grows between updates. The map's bound is
#: :data:`SOUND_OVERRIDES` (docs/soundness.md), not the paper's: a policy in training probes the
#: filter for thousands of episodes, and behind the paper's bound a PPO run on RandomNav makes a
#: collision 0.3 mm deep (docs/results.md, "How training is set up").
FAST_FILTER_CONFIG: dict[str, Any] = {"map_resolution": 0.2, "n_theta": 16, "map_hz": 5.0, "refine_hz": 2.0,
                                      **SOUND_OVERRIDES}


@dataclass
class TrainConfig:
    """Everything a training run needs; the CLI's options map one-to-one onto the fields.

    :param env: a registered env id or short name (``SimpleNav``, ``Warehouse`` …).
    :param world: a built-in world name or a world file; selects ``gpcbf_gym/Nav-v0``.
    :param algo: ``"ppo"`` or ``"sac"`` (any name in ``policies.ALGORITHMS`` works).
    :param total_timesteps: training steps summed over the sub-envs: env steps, or with a
        ``task`` policy steps of ``action_repeat`` env steps each.
    :param n_envs: sub-envs of the vector env, each with its own filter.
    :param vec_env: ``"dummy"`` (in-process, the default on a 2-core machine) or ``"subproc"``.
    :param filtered: put the GP-CBF filter in front of the policy.
    :param filter_config: ``GPCBF`` config keys (default :data:`FAST_FILTER_CONFIG`).
    :param intervention_penalty: subtract this × ‖a_nom − a_safe‖₂ (normalised units) from
        each step's reward; 0 disables it.
    :param max_episode_steps: truncate training episodes after this many steps (40 per s).
    :param lidar_beams: LiDAR beams (the observation is 7 + beams long); 90 (4° apart) for
        speed: the filter's mapping cost grows with the beams.
    :param env_kwargs: further ``gym.make`` kwargs.
    :param seed: seeds SB3 (torch, action sampling) and sub-env ``i`` with ``seed + i``.
    :param out: run directory (model, logs, checkpoints, eval.json).
    :param checkpoint_freq: save a checkpoint every this many total env steps (0: never).
    :param eval_episodes: evaluation episodes per condition (filtered, unfiltered); 0 skips.
    :param eval_max_time: evaluation horizon, simulated s.
    :param algo_kwargs: extra keyword arguments for the SB3 algorithm.
    :param net_arch: hidden layer sizes of the policy and value networks.
    :param torch_threads: torch intra-op threads (1 leaves the other core to the filter's JAX).
    :param tensorboard: also write TensorBoard event files.
    :param verbose: SB3 verbosity (0 silent, 1 prints the logger table).
    :param task: :class:`~gpcbf_gym.training.task.NavTaskConfig` fields: train on the task
        observation / shaped reward / action repeat of :class:`~gpcbf_gym.training.task.NavTask`
        (``{}`` for its defaults); None trains on the env's raw observation and reward.
    :param buffer_action: ``"policy"`` (the buffer stores the policy's action) or ``"executed"``
        (the filtered action that was executed; see :mod:`gpcbf_gym.training.safe_rl`).
    :param lagrangian: PPO-Lagrangian on ``info["cost"]``: ``{"cost_limit": …, "lr": …, "init": …,
        "upper_bound": …}`` (:class:`~gpcbf_gym.training.safe_rl.LagrangeMultiplier`); None: off.
    :param curriculum: raise RandomNav's difficulty with the goal fraction:
        ``{"start": 0.0, "step": 0.1, "max": 1.0, "threshold": 0.7, "window": 40}``
        (:class:`DifficultyCurriculum`); None: the env's own difficulty.
    :param eval_conditions: which of ``"filtered"`` / ``"unfiltered"`` the final evaluation runs.
    :param init_model: a saved model (``.zip`` of the same algorithm and observation) to continue
        training from instead of a fresh network; ``algo_kwargs`` still apply.
    :param eval_seed: first evaluation seed (evaluation worlds are drawn from ``eval_seed + k``,
        disjoint from the training sub-envs' seeds ``seed + i``).
    """

    env: str = "gpcbf_gym/SimpleNav-v0"
    world: Optional[str] = None
    algo: str = "ppo"
    total_timesteps: int = 50_000
    n_envs: int = 2
    vec_env: str = "dummy"
    filtered: bool = True
    filter_config: dict = field(default_factory=lambda: dict(FAST_FILTER_CONFIG))
    intervention_penalty: float = 0.0
    max_episode_steps: int = 1000
    lidar_beams: int = 90
    env_kwargs: dict = field(default_factory=dict)
    seed: int = 0
    out: str = "runs/train"
    checkpoint_freq: int = 10_000
    eval_episodes: int = 1
    eval_max_time: float = 120.0
    algo_kwargs: dict = field(default_factory=dict)
    net_arch: tuple[int, ...] = (64, 64)
    torch_threads: int = 1
    tensorboard: bool = True
    verbose: int = 0
    task: Optional[dict] = None
    buffer_action: str = "policy"
    lagrangian: Optional[dict] = None
    curriculum: Optional[dict] = None
    eval_conditions: tuple[str, ...] = ("filtered", "unfiltered")
    eval_seed: int = 10_000
    init_model: Optional[str] = None

    def __post_init__(self) -> None:
        from .policies import ALGORITHMS

        if self.algo.lower() not in ALGORITHMS:
            raise ValueError(f"unknown algo {self.algo!r}; available: {', '.join(sorted(ALGORITHMS))}")
        self.algo = self.algo.lower()
        if self.total_timesteps < 1 or self.n_envs < 1 or self.max_episode_steps < 1:
            raise ValueError("total_timesteps, n_envs and max_episode_steps must be >= 1")
        if self.vec_env not in ("dummy", "subproc"):
            raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}")
        if self.intervention_penalty < 0 or not math.isfinite(self.intervention_penalty):
            raise ValueError(f"intervention_penalty must be finite and >= 0, got {self.intervention_penalty}")
        if self.checkpoint_freq < 0 or self.eval_episodes < 0 or self.eval_max_time <= 0:
            raise ValueError("checkpoint_freq and eval_episodes must be >= 0, eval_max_time > 0")
        self.net_arch = tuple(int(n) for n in self.net_arch)
        from .task import NavTaskConfig

        if self.buffer_action not in BUFFER_ACTIONS:
            raise ValueError(f"buffer_action must be one of {BUFFER_ACTIONS}, got {self.buffer_action!r}")
        if self.buffer_action == "executed" and self.algo not in ("ppo", "sac"):
            raise ValueError(f"buffer_action='executed' is implemented for ppo and sac, not {self.algo!r}")
        if self.task is not None:
            NavTaskConfig.from_dict(dict(self.task))  # a bad key or value fails here, not in a sub-env
        if self.lagrangian is not None:
            from .safe_rl import LagrangeMultiplier  # torch: only a Lagrangian run needs it

            LagrangeMultiplier(**self.lagrangian)
        if self.curriculum is not None:
            DifficultyCurriculum(**self.curriculum)
        self.eval_conditions = tuple(self.eval_conditions)
        bad = set(self.eval_conditions) - {"filtered", "unfiltered"}
        if bad:
            raise ValueError(f"eval_conditions must be 'filtered' and/or 'unfiltered', got {sorted(bad)}")

    def task_config(self):
        """The :class:`~gpcbf_gym.training.task.NavTaskConfig` (None: the raw env task)."""
        from .task import NavTaskConfig

        return None if self.task is None else NavTaskConfig.from_dict(dict(self.task))

    def env_id(self) -> str:
        """The registered id that will be made."""
        from ..envs.make import resolve_env_id

        return "gpcbf_gym/Nav-v0" if self.world is not None else resolve_env_id(self.env)

    def make_kwargs(self) -> dict[str, Any]:
        """``gym.make`` kwargs (world and LiDAR beams included)."""
        kw = {"lidar_beams": int(self.lidar_beams), **self.env_kwargs}
        if self.world is not None:
            kw["world"] = self.world
        return kw


class InterventionPenalty(gym.Wrapper):
    """Subtract ``coef`` × ‖a_nom − a_safe‖₂ from the reward of a filtered env.

    The penalty teaches the policy to stay where the filter need not act (safe-RL "shield
    penalty"); ‖·‖ is in normalised action units, so it is 0 when the filter did not intervene.

    :param env: an env wrapped by a ``SafetyFilterWrapper`` (its info carries ``safety_filter``).
    :param coef: penalty weight, ≥ 0.
    """

    def __init__(self, env: gym.Env, coef: float) -> None:
        if not (coef >= 0 and math.isfinite(coef)):
            raise ValueError(f"coef must be finite and >= 0, got {coef}")
        super().__init__(env)
        self.coef = float(coef)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        sf = info.get("safety_filter")
        if sf is None:
            raise KeyError("InterventionPenalty needs info['safety_filter']: wrap the env in a safety filter first")
        correction = float(np.linalg.norm(np.asarray(sf["action_nom"], float) - np.asarray(sf["action_safe"], float)))
        penalty = self.coef * correction
        info["intervention_penalty"] = penalty
        return obs, float(reward) - penalty, terminated, truncated, info


def make_training_env(config: TrainConfig, rank: int = 0, filtered: Optional[bool] = None, monitor_dir: Optional[str] = None) -> gym.Env:
    """One training sub-env: ``gym.make`` (with ``max_episode_steps``) → GPCBF → penalty → NavTask → Monitor.

    With a task, the task's reward replaces the env's, and the intervention penalty of each
    substep (``info["intervention_penalty"]``) is subtracted from it.

    Module-level (not a closure) so ``SubprocVecEnv`` can pickle ``functools.partial`` of it.

    :param config: the run's settings.
    :param rank: sub-env index (its Monitor file is ``<rank>.monitor.csv``).
    :param filtered: override ``config.filtered``.
    :param monitor_dir: where Monitor writes its CSV (None: no file).
    """
    from .. import registration  # noqa: F401  (registers the envs in a fresh subprocess)
    from stable_baselines3.common.monitor import Monitor

    env = gym.make(config.env_id(), max_episode_steps=config.max_episode_steps, **config.make_kwargs())
    use_filter = config.filtered if filtered is None else filtered
    if use_filter:
        from ..wrappers import GPCBF

        env = GPCBF(env, **config.filter_config)
        if config.intervention_penalty > 0:
            env = InterventionPenalty(env, config.intervention_penalty)
    task = config.task_config()
    if task is not None:
        from .task import NavTask

        env = NavTask(env, task)
    filename = None if monitor_dir is None else str(Path(monitor_dir) / str(rank))
    return Monitor(env, filename=filename, info_keywords=("goals_reached",))


def make_vec_env(config: TrainConfig, monitor_dir: Optional[str] = None):
    """The vector env of ``config.n_envs`` sub-envs, each with its own filter instance."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [functools.partial(make_training_env, config, i, None, monitor_dir) for i in range(config.n_envs)]
    if config.vec_env == "subproc" and config.n_envs > 1:
        # spawn, not fork: JAX's thread pools do not survive a fork.
        venv = SubprocVecEnv(fns, start_method="spawn")
    else:
        venv = DummyVecEnv(fns)
    venv.seed(config.seed)
    return venv


try:
    from stable_baselines3.common.callbacks import BaseCallback as _BaseCallback
except ImportError:  # pragma: no cover
    _BaseCallback = object  # type: ignore[assignment,misc]

EPISODE_FIELDS = (
    "timesteps", "episode", "env_index", "return", "length", "goals_reached", "goals_total",
    "collisions", "interventions", "fallbacks", "correction_sum", "min_clearance_m", "sim_time_s", "wall_time_s",
)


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


def training_algorithm_class(config: TrainConfig) -> type:
    """The SB3 class to train: the algorithm's, or its executed-action variant (``buffer_action``)."""
    from .policies import algorithm_class

    if config.buffer_action == "executed":
        from .safe_rl import ExecutedActionPPO, ExecutedActionSAC

        return {"ppo": ExecutedActionPPO, "sac": ExecutedActionSAC}[config.algo]
    return algorithm_class(config.algo)


def _default_algo_kwargs(config: TrainConfig) -> dict[str, Any]:
    if config.algo == "ppo":
        # 1024 steps per update over all sub-envs: ~2 updates per 1000-step episode.
        return {"n_steps": max(1024 // config.n_envs, 64), "batch_size": 128, "n_epochs": 10, "gamma": 0.99, "ent_coef": 0.0}
    if config.algo == "sac":
        return {"learning_starts": 1000, "buffer_size": 100_000, "batch_size": 256}
    return {}


def evaluate_policy_episodes(
    policy: Any,
    config: TrainConfig,
    filtered: bool,
    episodes: int = 1,
    seed: int = 10_000,
    max_time: Optional[float] = None,
) -> list[dict[str, Any]]:
    """Episode records (``gpcbf_gym.episode.run_episode``) of ``policy`` on the run's env.

    :param policy: anything :func:`~gpcbf_gym.training.policies.load_policy` accepts.
    :param config: the run's settings (env, LiDAR beams, filter config).
    :param filtered: behind the GP-CBF filter (``method="gpcbf"``) or alone (``"none"``).
    :param episodes: number of episodes (seeds ``seed``, ``seed + 1`` …).
    :param max_time: simulated s per episode (default ``config.eval_max_time``).
    """
    from ..envs.make import make_env
    from ..episode import run_episode
    from .policies import load_policy

    controller = load_policy(policy)
    records = []
    for k in range(episodes):
        env = make_env(config.env, config.world, **{k2: v for k2, v in config.make_kwargs().items() if k2 != "world"})
        rec, _ = run_episode(
            env, method="gpcbf" if filtered else "none", seed=seed + k, max_time=max_time or config.eval_max_time,
            progress=False, method_kwargs=dict(config.filter_config) if filtered else {}, controller=controller,
        )
        env.close()
        rec["method"] = "policy+gpcbf" if filtered else "policy"
        records.append(rec)
    return records


def train(config: TrainConfig) -> dict[str, Any]:
    """Train, checkpoint, save ``model.zip`` (+ ``model.json``), evaluate; returns the summary.

    Writes to ``config.out``: ``model.zip``, ``model.json`` (algo, env, filter config),
    ``progress.csv`` and TensorBoard events (SB3 logger), ``episodes.csv`` (one row per
    episode), ``monitor/<i>.monitor.csv``, ``checkpoints/``, ``eval.json`` and ``summary.json``.
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.logger import configure

    from .policies import BoxScaledExtractor

    torch.set_num_threads(max(int(config.torch_threads), 1))
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "monitor").mkdir(exist_ok=True)
    venv = make_vec_env(config, monitor_dir=str(out / "monitor"))
    lagrange_cb = None
    if config.lagrangian is not None:
        from .safe_rl import LagrangeMultiplier, LagrangeUpdateCallback, LagrangianReward

        venv = LagrangianReward(venv, LagrangeMultiplier(**config.lagrangian))
        lagrange_cb = LagrangeUpdateCallback(venv)
    algo_kwargs = {**_default_algo_kwargs(config), **config.algo_kwargs}
    policy_kwargs = {"features_extractor_class": BoxScaledExtractor, "net_arch": list(config.net_arch)}
    cls = training_algorithm_class(config)
    if config.init_model is not None:
        model = cls.load(config.init_model, env=venv, device="cpu", seed=config.seed, verbose=config.verbose, **algo_kwargs)
        if model.observation_space.shape != venv.observation_space.shape:
            raise ValueError(f"init_model {config.init_model} takes observations of shape {model.observation_space.shape}, "
                             f"the training env gives {venv.observation_space.shape}")
    else:
        model = cls("MlpPolicy", venv, seed=config.seed, device="cpu", verbose=config.verbose, policy_kwargs=policy_kwargs, **algo_kwargs)
    formats = ["csv"] + (["tensorboard"] if config.tensorboard else []) + (["stdout"] if config.verbose else [])
    model.set_logger(configure(str(out), formats))
    stats = SafetyStatsCallback(out / "episodes.csv")
    callbacks: list = [stats]
    if lagrange_cb is not None:
        callbacks.append(lagrange_cb)
    curriculum = None
    if config.curriculum is not None:
        curriculum = DifficultyCurriculum(**config.curriculum)
        callbacks.append(curriculum)
    if config.checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(max(config.checkpoint_freq // config.n_envs, 1), str(out / "checkpoints"), name_prefix=config.algo))
    t0 = time.perf_counter()
    model.learn(total_timesteps=config.total_timesteps, callback=CallbackList(callbacks), progress_bar=False,
                reset_num_timesteps=config.init_model is None)
    train_wall = time.perf_counter() - t0
    venv.close()
    model_path = out / "model.zip"
    model.save(str(model_path))
    task = config.task_config()
    meta = {
        "algo": config.algo,
        "env": config.env_id(),
        "world": config.world,
        "env_kwargs": config.make_kwargs(),
        "filtered": config.filtered,
        "filter_config": config.filter_config,
        "observation_shape": list(venv.observation_space.shape),
        "observation": "task" if task is not None else "env",
        "task": None if task is None else task.to_dict(),
        "lidar_beams": int(config.lidar_beams),
        "buffer_action": config.buffer_action,
        "lagrangian": config.lagrangian,
        "curriculum_final_difficulty": None if curriculum is None else curriculum.difficulty,
        "total_timesteps": config.total_timesteps,
        "init_model": config.init_model,
        "seed": config.seed,
    }
    model_path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=str))

    evaluation: dict[str, Any] = {}
    if config.eval_episodes > 0:
        t1 = time.perf_counter()
        evaluation = {cond: evaluate_policy_episodes(model_path, config, filtered=cond == "filtered",
                                                     episodes=config.eval_episodes, seed=config.eval_seed)
                      for cond in config.eval_conditions}
        evaluation["wall_time_s"] = time.perf_counter() - t1
        (out / "eval.json").write_text(json.dumps(evaluation, indent=2))
    summary = {
        "config": {**asdict(config), "net_arch": list(config.net_arch)},
        "training": {**stats.summary(), "wall_time_s": train_wall, "steps_per_s": config.total_timesteps / max(train_wall, 1e-9),
                     "lagrange": None if lagrange_cb is None else [list(h) for h in lagrange_cb.history],
                     "curriculum": None if curriculum is None else [list(h) for h in curriculum.history]},
        "model": str(model_path),
        "evaluation": {
            cond: {
                "goals_reached": [r["goals_reached"] for r in recs],
                "goals_total": [r["goals_total"] for r in recs],
                "goal_fraction": float(np.mean([r["goals_reached"] / max(r["goals_total"], 1) for r in recs])),
                "collisions": [r["collisions"] for r in recs],
                "min_clearance_m": [r["min_clearance_m"] for r in recs],
            }
            for cond, recs in evaluation.items() if isinstance(recs, list)
        },
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _read_episodes(run_dir: Path) -> dict[str, np.ndarray]:
    with open(Path(run_dir) / "episodes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.asarray([float(r[k]) for r in rows]) for k in EPISODE_FIELDS} if rows else {k: np.zeros(0) for k in EPISODE_FIELDS}


def plot_training_curves(runs: dict[str, str | Path], path: str | Path, window: int = 5) -> Path:
    """Goals per episode, episode return, cumulative training collisions and interventions vs.
    training steps for labelled runs, one figure of four panels.

    Goals per episode are the fraction of the episode's goals reached (worlds of RandomNav have
    3–5 goals). Collisions count every colliding env step (``SafetyStatsCallback``).

    :param runs: label → run directory (each with an ``episodes.csv``).
    :param path: output PNG.
    :param window: moving-average window (episodes) for the goal fraction and the return.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14.0, 3.5), dpi=120)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4)

    def smooth(y: np.ndarray) -> np.ndarray:
        if len(y) < window:
            return y
        return np.convolve(y, np.ones(window) / window, mode="valid")

    for label, run_dir in runs.items():
        ep = _read_episodes(Path(run_dir))
        if len(ep["timesteps"]) == 0:
            continue
        t = ep["timesteps"]
        ts = t[window - 1:] if len(t) >= window else t
        frac = ep["goals_reached"] / np.maximum(ep["goals_total"], 1)
        axes[0].plot(ts, smooth(frac), label=label)
        axes[1].plot(ts, smooth(ep["return"]), label=label)
        summ = Path(run_dir) / "summary.json"
        total = json.loads(summ.read_text())["training"]["collisions"] if summ.exists() else int(ep["collisions"].sum())
        axes[2].step(t, np.cumsum(ep["collisions"]), where="post", label=f"{label} (total {total})")
        axes[3].step(t, np.cumsum(ep["interventions"]), where="post", label=label)
    axes[0].set_title(f"goals reached per episode, fraction ({window}-ep. mean)", fontsize=9)
    axes[1].set_title(f"episode return ({window}-episode mean)", fontsize=9)
    axes[2].set_title("collisions during training (cumulative)", fontsize=9)
    axes[3].set_title("filter interventions during training (cumulative)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
