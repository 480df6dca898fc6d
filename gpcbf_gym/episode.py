"""The episode loop that ``gpcbf-gym run``, ``bench``, ``ablation`` and the training evaluation
share, and the recorder that turns an episode's infos into its record.

:func:`run_loop` drives an already-wrapped env with a controller (default: the registered
nominal policy it names, ``gpcbf_gym.policies``; without a name the paper's PD controller)
through the goal sequence until every goal is reached, the env terminates (a collision) or truncates, the time budget ends, or (with ``stall_time``) the robot stalls. What
is recorded is done by recorder objects, each told of the reset and of every step:
:class:`EpisodeRecorder` (always first) keeps the episode record of docs/design.md (goals, time,
distance, collisions, clearance, interventions, fallbacks, how it ended); ``bench`` adds its own
recorder for the safety series and the certified sets.

:func:`run_episode` is the one-call form: wrap ``env`` with a registered method and run it.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Optional, Sequence

import gymnasium as gym
import numpy as np

from .methods import get_method
from .policies import DEFAULT_POLICY, make_policy
from .wrappers.filter_wrapper import active_filter, filter_timing

__all__ = ["Recorder", "EpisodeRecorder", "run_loop", "run_episode"]

#: How an episode ended.
TERMINATIONS: tuple[str, ...] = ("all_goals", "collision", "terminated", "truncated", "stalled", "time_budget")


class Recorder:
    """What the episode loop tells a recorder; subclasses override the parts they need.

    ``reset`` sees the wrapped env and the reset info; ``step`` every step's info (after the
    loop decided whether the episode ended: ``ended``); ``fields`` returns the recorder's part of
    the record at the end.
    """

    def reset(self, wrapped: gym.Env, info: dict) -> None:
        """After ``wrapped.reset``.

        :param wrapped: the env the loop drives. :param info: the reset info.
        """

    def step(self, wrapped: gym.Env, info: dict, step: int, ended: bool) -> None:
        """After every step.

        :param wrapped: the env. :param info: the step's info. :param step: 1, 2, ...
        :param ended: this is the episode's last step.
        """

    def fields(self, wrapped: gym.Env, info: dict, step: int) -> dict[str, Any]:
        """The recorder's fields of the record.

        :param wrapped: the env. :param info: the last info. :param step: the last step (0: none).
        """
        return {}


class EpisodeRecorder(Recorder):
    """The episode record from the infos of a gpcbf_gym env: ``state``, ``clearance``,
    ``collision``, ``sim_time``, ``goals_reached``, ``goals_total`` and, behind a filter,
    ``safety_filter`` (``intervened``, ``fallback``, ``status``: ``rate_misses`` counts the
    ``sampled_floor`` steps, ``init_time_s``, the map/refine counters).

    It also holds the state trajectory (``states``) and the goal times, which the loop's
    termination rules read.

    :param method: the method's name, copied into the record.
    :param seed: the reset seed, copied into the record.
    :param policy: the nominal policy's name (``gpcbf_gym.policies``), copied into the record.
    """

    def __init__(self, method: str, seed: Optional[int], policy: str = DEFAULT_POLICY) -> None:
        self.method = method
        self.seed = seed
        self.policy = policy
        self.states: list[np.ndarray] = []
        self.goal_times: list[float] = []
        self.min_clearance = np.inf
        self.collisions = 0
        self.interventions = 0
        self.fallbacks = 0
        self.rate_misses = 0
        self.init_time_s = 0.0
        self.goals_total = 0
        self.termination = "time_budget"
        self._goals = 0
        self.env_name = self.world_name = ""
        self.footprint: Optional[dict] = None  # the footprint's to_dict(); None: the default disk
        self._t0 = time.perf_counter()

    def reset(self, wrapped: gym.Env, info: dict) -> None:
        base = wrapped.unwrapped
        spec = base.spec if base.spec is not None else wrapped.spec
        self.start(info, env=spec.id if spec is not None else base.world.name, world=base.world.name,
                   timing=filter_timing(wrapped))
        fp = getattr(base, "footprint", None)
        self.footprint = None if fp is None or fp.is_default else fp.to_dict()

    def start(self, info: dict, env: str, world: str, timing: Optional[dict] = None) -> None:
        """Start from a reset info (what :meth:`reset` does, given the env's names instead of the env).

        :param info: the first info. :param env: the env's id, for the record.
        :param world: the world's name, for the record.
        :param timing: the filter's wall-clock times at the reset (``filter_timing``; they are
            not in ``info``), or None: ``info["safety_filter"]`` may carry ``init_time_s``.
        """
        self.env_name, self.world_name = env, world
        timing = info.get("safety_filter", {}) if timing is None else timing
        self.init_time_s = float(timing.get("init_time_s", 0.0))
        self.goals_total = int(info["goals_total"])
        self._goals = int(info["goals_reached"])
        self.states = [np.asarray(info["state"], dtype=float)]
        self.min_clearance = float(info["clearance"])
        self.collisions = int(info["collision"])

    def step(self, wrapped: gym.Env, info: dict, step: int, ended: bool) -> None:
        self.observe(info)

    def observe(self, info: dict) -> None:
        """Take one step's info (the loop calls it before it decides whether the episode ended,
        since the termination rules read the goal times and the trajectory).

        :param info: the step's info.
        """
        self.states.append(np.asarray(info["state"], dtype=float))
        self.min_clearance = min(self.min_clearance, float(info["clearance"]))
        self.collisions += int(info["collision"])
        sf = info.get("safety_filter")
        if sf is not None:
            self.interventions += int(bool(sf.get("intervened", False)))
            self.fallbacks += int(bool(sf.get("fallback", False)))
            # kept h at or above its floor, but not at the sampled-data condition's rate
            self.rate_misses += int(sf.get("status") == "sampled_floor")
        goals = int(info["goals_reached"])
        t = float(info["sim_time"])
        self.goal_times += [round(t, 3)] * (goals - self._goals)
        self._goals = goals

    @property
    def trajectory(self) -> np.ndarray:
        """The states so far, (T + 1, 4)."""
        return np.asarray(self.states)

    def fields(self, wrapped: gym.Env, info: dict, step: int) -> dict[str, Any]:
        return self.summary(info, timing=filter_timing(wrapped))

    def summary(self, info: dict, timing: Optional[dict] = None) -> dict[str, Any]:
        """The episode record as of ``info`` (the last info).

        :param info: the last info.
        :param timing: the filter's wall-clock times (``filter_timing``), merged over
            ``info["safety_filter"]`` for the record's map/refine times.
        """
        traj = self.trajectory
        t_end = float(info["sim_time"])
        record: dict[str, Any] = {
            "env": self.env_name,
            "world": self.world_name,
            "method": self.method,
            "policy": self.policy,
            "seed": None if self.seed is None else int(self.seed),
            "goals_reached": int(info["goals_reached"]),
            "goals_total": self.goals_total,
            "completion_time_s": t_end if self.termination == "all_goals" else None,
            "distance_m": float(np.sum(np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1))),
            "collisions": self.collisions,
            "min_clearance_m": self.min_clearance,
            "sim_time_s": t_end,
            "wall_time_s": time.perf_counter() - self._t0,
            "interventions": self.interventions,
            "fallbacks": self.fallbacks,
            "rate_misses": self.rate_misses,
            "init_time_s": self.init_time_s,
            "termination": self.termination,
            "goal_times_s": list(self.goal_times),
        }
        if self.footprint is not None:  # the default disk's records carry no footprint
            record["footprint"] = self.footprint
        sf = info.get("safety_filter")
        if sf is not None:
            sf = {**sf, **(timing or {})}
            for k in ("map_updates", "refine_updates", "map_time_s", "refine_time_s"):
                if k in sf:
                    record[k] = float(sf[k]) if k.endswith("_s") else int(sf[k])
        return record


class _Callback(Recorder):
    """``on_step(wrapped, info, step)`` after the reset (step 0) and every step."""

    def __init__(self, on_step: Callable[[gym.Env, dict, int], None]) -> None:
        self.on_step = on_step

    def reset(self, wrapped: gym.Env, info: dict) -> None:
        self.on_step(wrapped, info, 0)

    def step(self, wrapped: gym.Env, info: dict, step: int, ended: bool) -> None:
        self.on_step(wrapped, info, step)


def run_loop(
    wrapped: gym.Env,
    *,
    method: str,
    seed: Optional[int] = 0,
    max_time: float = 200.0,
    controller: Optional[Callable[[Any, dict], Any]] = None,
    policy: Optional[str] = None,
    policy_config: Optional[dict] = None,
    reset_options: Optional[dict] = None,
    recorders: Sequence[Recorder] = (),
    on_step: Optional[Callable[[gym.Env, dict, int], None]] = None,
    stall_time: Optional[float] = None,
    stall_distance: float = 0.5,
    stall_check_dt: float = 0.25,
    progress: bool = False,
    desc: Optional[str] = None,
) -> tuple[dict[str, Any], np.ndarray]:
    """Run one episode of ``wrapped``; returns the record and the state trajectory (T + 1, 4).

    :param wrapped: the env as the method wrapped it.
    :param method: the method's name, for the record.
    :param seed: the reset seed (drives the LiDAR noise).
    :param max_time: the time budget, simulated s.
    :param controller: ``action = controller(obs, info)`` proposing the nominal action; e.g. a
        learned policy from ``gpcbf_gym.policies.load_policy``. None: the registered nominal
        policy ``policy`` is made for ``wrapped``.
    :param policy: the nominal policy's name in ``gpcbf_gym.policies.POLICIES`` or a model path
        (None: ``pd``, the paper's PD controller); the record's ``policy``. With ``controller``
        it only names it (None: the controller's class name).
    :param policy_config: keyword arguments of the policy's factory (without ``controller``).
    :param reset_options: ``wrapped.reset(options=...)``, e.g. ``{"state": [px, py, θ, v]}``.
    :param recorders: further recorders, told of the reset and of every step after the
        :class:`EpisodeRecorder`; their ``fields`` are added to the record in this order.
    :param on_step: ``on_step(wrapped, info, step)`` after the reset (step 0) and every step,
        e.g. ``gpcbf_gym.bench.plots.VideoRecorder``.
    :param stall_time: end the episode as ``"stalled"`` when no goal was reached and the robot
        stayed within ``stall_distance`` of where it was this long ago, s (None: never).
    :param stall_distance: see ``stall_time``, m.
    :param stall_check_dt: simulated s between stall checks.
    :param progress: a tqdm bar over simulated time.
    :param desc: the bar's label.
    :raises ValueError: ``max_time`` is not positive.
    """
    from tqdm import tqdm

    if not max_time > 0:
        raise ValueError(f"max_time must be > 0 s, got {max_time}")
    base = wrapped.unwrapped
    dt = float(base.dt)
    steps = int(round(max_time / dt))
    if controller is None:
        policy = DEFAULT_POLICY if policy is None else str(policy)
        controller = make_policy(policy, wrapped, safety_filter=lambda: active_filter(wrapped), **(policy_config or {}))
    elif policy is None:
        policy = type(controller).__name__
    core = EpisodeRecorder(method, seed, policy)
    others = [*recorders] + ([_Callback(on_step)] if on_step is not None else [])
    every = [core, *others]
    check_every = max(1, int(round(stall_check_dt / dt)))
    stall_steps = None if stall_time is None else max(1, int(round(stall_time / dt)))

    obs, info = wrapped.reset(seed=seed, options=reset_options)
    for r in every:
        r.reset(wrapped, info)
    bar = tqdm(total=steps, desc=desc or f"{method} on {base.world.name}", unit="step", disable=not progress, leave=False)
    step = 0
    for step in range(1, steps + 1):
        obs, _, terminated, truncated, info = wrapped.step(controller(obs, info))
        bar.update(1)
        core.observe(info)
        t = float(info["sim_time"])
        if int(info["goals_reached"]) == core.goals_total:
            core.termination = "all_goals"
        elif terminated:
            core.termination = "collision" if info["collision"] else "terminated"
        elif truncated:
            core.termination = "truncated"
        elif (stall_steps is not None and step >= stall_steps and step % check_every == 0
              and (not core.goal_times or core.goal_times[-1] <= t - stall_time)):
            # no goal within the stall window and the robot stayed within stall_distance of
            # where the window began: a deadlock, not slow progress
            window = np.asarray(core.states[-1 - stall_steps:])[:, :2]
            if np.max(np.linalg.norm(window - window[0], axis=1)) < stall_distance:
                core.termination = "stalled"
        ended = core.termination != "time_budget" or step == steps
        for r in others:
            r.step(wrapped, info, step, ended)
        if ended:
            if step < steps:  # the bar is sized for the budget: an episode that ends early ends at 100 %
                bar.total = step
                bar.refresh()
            break
    bar.close()
    record: dict[str, Any] = {}
    for r in every:
        record.update(r.fields(wrapped, info, step))
    return record, core.trajectory


def run_episode(
    env: gym.Env,
    method: str = "none",
    seed: int = 0,
    max_time: float = 200.0,
    progress: bool = True,
    method_kwargs: Optional[dict] = None,
    keep_env: bool = False,
    controller: Optional[Callable[[Any, dict], Any]] = None,
    on_step: Optional[Callable[[gym.Env, dict, int], None]] = None,
    policy: Optional[str] = None,
    policy_config: Optional[dict] = None,
) -> tuple[dict[str, Any], np.ndarray]:
    """Wrap ``env`` with the registered ``method`` and run one episode (:func:`run_loop`).

    The episode ends when every goal is reached, on termination (a collision), on truncation
    or at ``max_time``. With ``keep_env`` the wrapped env is returned in ``record["_env"]`` (not
    JSON-serialisable; the caller pops it), e.g. to plot the filter's final safe set.

    :param env: a NavEnv (or a wrapper of one).
    :param method: a name in ``gpcbf_gym.methods.METHODS``.
    :param seed: reset seed (drives the LiDAR noise).
    :param max_time: stop after this much simulated time, s.
    :param progress: show a tqdm bar over simulated time.
    :param method_kwargs: the method's config keys.
    :param keep_env: return the wrapped env in the record.
    :param controller: see :func:`run_loop`.
    :param on_step: see :func:`run_loop`.
    :param policy: see :func:`run_loop` (None: ``pd``).
    :param policy_config: see :func:`run_loop`.
    :raises KeyError: an unknown method.
    """
    wrapped = get_method(method)(env, **(method_kwargs or {}))
    record, traj = run_loop(wrapped, method=method, seed=seed, max_time=max_time, controller=controller,
                            policy=policy, policy_config=policy_config, on_step=on_step, progress=progress)
    if keep_env:
        record["_env"] = wrapped
    return record, traj
