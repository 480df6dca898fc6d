"""The settings of a training run (:class:`TrainConfig`) and the filter config training uses.

They import neither torch nor stable-baselines3, so a config is built and checked without them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

from ..mapping.gp_sdf_config import SOUND_OVERRIDES

__all__ = ["BUFFER_ACTIONS", "FAST_FILTER_CONFIG", "TrainConfig"]

#: the keys of a ``TrainConfig.mix`` entry
_MIX_KEYS = frozenset({"env", "env_kwargs", "world", "filter_config"})

#: What the learner's buffer stores behind the filter (``TrainConfig.buffer_action``). It lives
#: here, not in :mod:`.safe_rl`, so a config is checked without importing torch.
BUFFER_ACTIONS: tuple[str, ...] = ("policy", "executed")

#: The filter settings used for training (documented in the README): a 0.2 m map/value grid
#: with 16 headings instead of the paper's 0.1 m / 24 (~8x fewer value-function nodes), and
#: mapping at 5 Hz / refining at 2 Hz instead of 10 / 3 Hz, with 90 LiDAR beams
#: (``TrainConfig.lidar_beams``): benchmarks/train_throughput.py measures what a filtered step
#: costs and where. Slower updates only make the filter more conservative: the GP-SDF bound
#: treats unseen space as unsafe and the safe set only grows between updates. The map's bound is
#: :data:`SOUND_OVERRIDES` (docs/soundness.md; ``gpcbf`` joins it with the free-space bound), not
#: the paper's: a policy in training probes the filter for thousands of episodes, and behind the
#: paper's bound a PPO run on RandomNav makes a collision 0.3 mm deep (docs/results.md, "How
#: training is set up").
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
    :param filter_method: the registered filter method behind which it trains and is evaluated
        (``gpcbf``, the default GP-CBF; ``gpcbf_sound`` on the GP-SDF bound alone, ...).
    :param filter_config: that method's config keys (default :data:`FAST_FILTER_CONFIG`).
    :param intervention_penalty: subtract this × ‖a_nom − a_safe‖₂ (normalised units) from
        each step's reward; 0 disables it.
    :param max_episode_steps: truncate training episodes after this many env steps (40 per s);
        None: the horizon the task defines (the task's ``max_episode_s`` and ``goal_timeout_s``,
        within the env's own registered limit), and without a task the env's registered limit
        (SimpleNav 600 s, 24,000 steps).
    :param lidar_beams: LiDAR beams (the observation is 7 + beams long); 90 (4° apart) for
        speed: the filter's mapping cost grows with the beams.
    :param env_kwargs: further ``gym.make`` kwargs.
    :param mix: train on several env families at once: a list of ``{"env": …, "env_kwargs": {…},
        "world": …, "filter_config": {…}}`` entries (all but ``env`` or ``world`` optional; the
        dicts are added to the run's ``env_kwargs`` and ``filter_config``), sub-env ``i`` on entry
        ``i mod len(mix)``; None: every sub-env on ``env``. It needs a ``task`` (the task
        observation is the same on every world) and at least one sub-env per entry.
    :param seed: seeds SB3 (torch, action sampling) and sub-env ``i`` with ``seed + i``.
    :param out: run directory (model, logs, checkpoints, eval.json).
    :param checkpoint_freq: save a checkpoint every this many total env steps (0: never).
    :param eval_episodes: evaluation episodes per condition (filtered, unfiltered); 0 skips.
    :param eval_max_time: evaluation horizon, simulated s.
    :param algo_kwargs: extra keyword arguments for the SB3 algorithm.
    :param net_arch: hidden layer sizes of the policy and value networks.
    :param policy_kwargs: further SB3 ``policy_kwargs`` of a fresh network (e.g. ``{"log_std_init":
        -1.6}``: PPO's initial action std e^−1.6 ≈ 0.2 instead of 1, so a residual policy starts
        near its planner); the features extractor and ``net_arch`` are set by the fields above.
    :param torch_threads: torch intra-op threads (1 leaves the other core to the filter's JAX).
    :param tensorboard: also write TensorBoard event files.
    :param verbose: SB3 verbosity (0 silent, 1 prints the logger table).
    :param task: :class:`~gpcbf_gym.policies.nav_task.NavTaskConfig` fields: train on the task
        observation / shaped reward / action repeat of :class:`~gpcbf_gym.policies.nav_task.NavTask`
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
    filter_method: str = "gpcbf"
    filter_config: dict = field(default_factory=lambda: dict(FAST_FILTER_CONFIG))
    intervention_penalty: float = 0.0
    max_episode_steps: Optional[int] = None
    lidar_beams: int = 90
    env_kwargs: dict = field(default_factory=dict)
    mix: Optional[list] = None
    seed: int = 0
    out: str = "runs/train"
    checkpoint_freq: int = 10_000
    eval_episodes: int = 1
    eval_max_time: float = 120.0
    algo_kwargs: dict = field(default_factory=dict)
    net_arch: tuple[int, ...] = (64, 64)
    policy_kwargs: dict = field(default_factory=dict)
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
        from ..policies.learned import ALGORITHMS

        if self.algo.lower() not in ALGORITHMS:
            raise ValueError(f"unknown algo {self.algo!r}; available: {', '.join(sorted(ALGORITHMS))}")
        self.algo = self.algo.lower()
        if self.total_timesteps < 1 or self.n_envs < 1 or (self.max_episode_steps is not None and self.max_episode_steps < 1):
            raise ValueError("total_timesteps, n_envs and max_episode_steps must be >= 1")
        self._check_mix()
        if self.vec_env not in ("dummy", "subproc"):
            raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}")
        if self.intervention_penalty < 0 or not math.isfinite(self.intervention_penalty):
            raise ValueError(f"intervention_penalty must be finite and >= 0, got {self.intervention_penalty}")
        if self.checkpoint_freq < 0 or self.eval_episodes < 0 or self.eval_max_time <= 0:
            raise ValueError("checkpoint_freq and eval_episodes must be >= 0, eval_max_time > 0")
        self.net_arch = tuple(int(n) for n in self.net_arch)
        self._check_policy_kwargs()
        from ..policies.nav_task import NavTaskConfig

        if self.buffer_action not in BUFFER_ACTIONS:
            raise ValueError(f"buffer_action must be one of {BUFFER_ACTIONS}, got {self.buffer_action!r}")
        if self.buffer_action == "executed" and self.algo not in ("ppo", "sac"):
            raise ValueError(f"buffer_action='executed' is implemented for ppo and sac, not {self.algo!r}")
        if self.task is not None:
            task = NavTaskConfig.from_dict(dict(self.task))  # a bad key or value fails here, not in a sub-env
            if task.residual and self.buffer_action == "executed":
                raise ValueError("buffer_action='executed' stores the executed action, but a residual policy outputs "
                                 "only the correction to its planner's: use buffer_action='policy'")
        if self.lagrangian is not None:
            from .safe_rl import LagrangeMultiplier  # torch: only a Lagrangian run needs it

            LagrangeMultiplier(**self.lagrangian)
        if self.curriculum is not None:
            from .callbacks import DifficultyCurriculum

            DifficultyCurriculum(**self.curriculum)
        from ..methods import METHODS

        if self.filter_method not in METHODS or self.filter_method == "none":
            raise ValueError(f"filter_method must be a registered filter method, got {self.filter_method!r}"
                             f" (one of {', '.join(m for m in METHODS if m != 'none')})")
        self.eval_conditions = tuple(self.eval_conditions)
        bad = set(self.eval_conditions) - {"filtered", "unfiltered"}
        if bad:
            raise ValueError(f"eval_conditions must be 'filtered' and/or 'unfiltered', got {sorted(bad)}")

    def _check_policy_kwargs(self) -> None:
        if not isinstance(self.policy_kwargs, dict):
            raise TypeError(f"policy_kwargs must be a dict, got {self.policy_kwargs!r}")
        fixed = {"features_extractor_class", "features_extractor_kwargs", "net_arch"} & set(self.policy_kwargs)
        if fixed:
            raise ValueError(f"policy_kwargs may not set {sorted(fixed)}: the task's features extractor is fixed "
                             "and net_arch is its own field")
        if self.policy_kwargs and self.init_model is not None:
            raise ValueError("policy_kwargs shape a fresh network; init_model brings its own: give one of them")
        if "policy_kwargs" in self.algo_kwargs:
            raise ValueError("give the network's policy_kwargs as policy_kwargs (--policy-kwargs), not in algo_kwargs")
        if "log_std_init" in self.policy_kwargs:
            v = self.policy_kwargs["log_std_init"]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"policy_kwargs['log_std_init'] must be a finite number, got {v!r}")
            # SAC reads it only with gSDE; TD3 and DDPG have deterministic actors
            if not (self.algo in ("ppo", "a2c") or (self.algo == "sac" and self.algo_kwargs.get("use_sde"))):
                raise ValueError(f"log_std_init sets the action std of ppo and a2c (sac with use_sde); {self.algo} "
                                 "has none to set")

    def _check_mix(self) -> None:
        if self.mix is None:
            return
        if not isinstance(self.mix, (list, tuple)) or not self.mix:
            raise ValueError(f"mix must be a non-empty list of {{'env': ..., 'env_kwargs': {{...}}}} entries, got {self.mix!r}")
        self.mix = [dict(e) if isinstance(e, dict) else e for e in self.mix]
        for k, e in enumerate(self.mix):
            if not isinstance(e, dict):
                raise TypeError(f"mix[{k}] must be a dict with 'env' (and optional 'env_kwargs', 'world'), got {e!r}")
            unknown = set(e) - _MIX_KEYS
            if unknown:
                raise ValueError(f"mix[{k}] has unknown key(s) {sorted(unknown)}; known: {', '.join(sorted(_MIX_KEYS))}")
            if "env" not in e and "world" not in e:
                raise ValueError(f"mix[{k}] names no env (or world): {e!r}")
            for key in ("env_kwargs", "filter_config"):
                if not isinstance(e.get(key, {}), dict):
                    raise TypeError(f"mix[{k}][{key!r}] must be a dict, got {e[key]!r}")
        if self.task is None:
            raise ValueError("mix needs a task (--task '{}'): the env's raw observation differs between env families")
        if self.n_envs < len(self.mix):
            raise ValueError(f"mix has {len(self.mix)} entries but n_envs is {self.n_envs}: every entry needs a sub-env")

    def family(self, rank: int = 0) -> dict[str, Any]:
        """What sub-env ``rank`` is made of: ``{"env": id, "world": …, "kwargs": gym.make kwargs,
        "filter_config": the filter's config keys}``."""
        from ..envs.make import resolve_env_id

        entry = {} if self.mix is None else self.mix[rank % len(self.mix)]
        env = entry.get("env", self.env if self.mix is None else "gpcbf_gym/Nav-v0")
        world = entry.get("world", self.world if self.mix is None else None)
        kw = {"lidar_beams": int(self.lidar_beams), **self.env_kwargs, **entry.get("env_kwargs", {})}
        if world is not None:
            kw["world"] = world
        return {"env": "gpcbf_gym/Nav-v0" if world is not None else resolve_env_id(env), "world": world, "kwargs": kw,
                "filter_config": {**self.filter_config, **entry.get("filter_config", {})}}

    def task_config(self):
        """The :class:`~gpcbf_gym.policies.nav_task.NavTaskConfig` (None: the raw env task)."""
        from ..policies.nav_task import NavTaskConfig

        return None if self.task is None else NavTaskConfig.from_dict(dict(self.task))

    def env_id(self, rank: int = 0) -> str:
        """The registered id that sub-env ``rank`` makes."""
        return self.family(rank)["env"]

    def make_kwargs(self, rank: int = 0) -> dict[str, Any]:
        """Sub-env ``rank``'s ``gym.make`` kwargs (world and LiDAR beams included)."""
        return self.family(rank)["kwargs"]
