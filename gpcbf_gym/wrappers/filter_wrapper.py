"""Gymnasium wrappers that put a safety filter in front of any policy.

``SafetyFilterWrapper`` is a ``gym.ActionWrapper``: it caches ``info["state"]`` and
``info["scan"]`` from ``reset`` and every ``step``, filters each incoming action with that state
through a pure :class:`~gpcbf_gym.filters.SafetyFilter`, ticks Algorithm 1's scheduler in
simulation time after each step, and adds ``info["safety_filter"]``. ``GPCBF(env, **config)``
is the paper's configuration: GP-SDF mapper → refineCBF value function → OSQP filter QP.

``info["safety_filter"]`` is a function of the seed alone, so two same-seed runs give equal infos
(Gymnasium's ``check_env`` compares them). The wall-clock measurements (:data:`TIMING_KEYS`) are
kept apart: in ``wrapper.last_timing`` after every reset and step (:func:`filter_timing` finds it
along a wrapper chain) and, with ``timing=True``, in ``info["safety_filter_timing"]``.

``render()`` draws the env's frame with the certified safe set at the robot's speed, h at the
robot and the correction (u_nom against u_safe) over it (:mod:`gpcbf_gym.wrappers.rendering`).

Following a world change (an env such as ``RandomNav-v0`` draws a new world at every reset):
the filter's grids span the env's ``map_bounds`` (:func:`~gpcbf_gym.filters.compose.env_map_bounds`),
the box holding all its worlds, so they keep their shapes from world to world and a new world
compiles no new JAX kernel. When ``env.unwrapped.world`` is a new object after ``reset``, the
wrapper hands it to the filter's mapper (:meth:`~gpcbf_gym.mapping.Mapper.follow_world`: the
Oracle's ground-truth map takes the new world's SDF; a learned map has nothing to keep, its
``reset`` forgets the old one); the filter's own reset then clears the map and value function as
at every reset. Only when the map bounds themselves change (an env whose ``map_bounds`` follow
its world's size), or the filter has no mapper (its constraint is fixed), is the filter rebuilt
with ``make_filter`` (new shapes: that compiles).

A start the filter cannot certify (h < 0 at the start pose at every speed of the barrier's grid:
the filter can only brake or fall back, i.e. the robot stays put) is reported at reset in
``info["safety_filter"]`` (``start_certified``, ``start_h_max``) and by an
:class:`UncertifiedStartWarning`, never a silent freeze.

Action handling (documented, reported, never silent):
- NaN/inf actions raise ``ValueError`` (or, with ``nan_action="fallback"``, are replaced by the
  safe fallback u* and reported with ``status="nonfinite_action"``);
- actions outside ``[-1, 1]²`` are clipped to the box and reported with ``clipped=True``.
"""
from __future__ import annotations

import os
import sys
import time
import warnings
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np

from ..barriers.base import Barrier
from ..dynamics import ControlAffineDynamics
from ..filters.compose import build_gpcbf_filter, env_map_bounds
from ..filters.config import GPCBF_PARTS, sound_gp_sdf_keys
from ..filters.safety_filter import SafetyFilter
from ..filters.scheduler import ThreadedScheduler

__all__ = ["SafetyFilterWrapper", "ConfiguredFilterWrapper", "GPCBF", "build_gpcbf_filter", "TIMING_KEYS",
           "filter_timing", "find_filter_wrapper", "filter_barrier", "UncertifiedStartWarning", "start_certificate"]


class UncertifiedStartWarning(UserWarning):
    """The filter cannot certify the episode's start: h < 0 at the start pose at every speed, so
    it can only brake or fall back and the robot does not leave the start."""


def start_certificate(barrier: Barrier, dynamics: ControlAffineDynamics, state: np.ndarray, n_speeds: int = 11) -> tuple[bool, float]:
    """Whether some speed certifies the start pose: ``(max_v h(px, py, θ, v) >= 0, that max)``.

    The speeds are the barrier's speed nodes where it has a state grid (``has_value_grid`` and a
    ``grid``), else ``n_speeds`` points over the dynamics' speed box; a model without a speed
    state is judged by h at ``state`` alone.

    :param barrier: a :class:`~gpcbf_gym.barriers.Barrier` with a map. :param dynamics: the model
        (``state_names``, ``state_lo``, ``state_hi``). :param state: the start state.
    :param n_speeds: speeds to try without a barrier grid.
    """
    state = np.asarray(state, dtype=float)
    names = tuple(dynamics.state_names)
    if "v" not in names:
        h, _ = barrier.value_and_grad(state)
        return bool(h >= 0.0), float(h)
    k = names.index("v")
    coords = barrier.grid.coordinate_vectors if barrier.has_value_grid and barrier.grid is not None else None
    speeds = (np.asarray(coords[k], dtype=float) if coords is not None and len(coords) > k
              else np.linspace(dynamics.state_lo[k], dynamics.state_hi[k], int(n_speeds)))
    best = -np.inf
    x = state.copy()
    for v in speeds:
        x[k] = v
        best = max(best, float(barrier.value_and_grad(x)[0]))
    return bool(best >= 0.0), float(best)

#: The wall-clock keys of a filter record (s): per call ``qp_time_s`` and ``filter_time_s``, since
#: construction ``map_time_s`` and ``refine_time_s``, and the last reset's ``init_time_s``. They
#: differ between two runs of the same seed, so ``info["safety_filter"]`` leaves them out.
TIMING_KEYS: tuple[str, ...] = ("qp_time_s", "filter_time_s", "map_time_s", "refine_time_s", "init_time_s")


# A process forked after JAX started its runtime threads deadlocks in its first JAX call
# (gym.make_vec(..., vectorization_mode="async") forks by default, after building one env in the
# parent). Noticed at construction, it is a clear error instead of a hang.
_FORKED_AFTER_JAX = False


def _note_fork() -> None:
    global _FORKED_AFTER_JAX
    xla_bridge = sys.modules.get("jax._src.xla_bridge")  # None: JAX never imported here (and none is imported now)
    try:
        _FORKED_AFTER_JAX = _FORKED_AFTER_JAX or bool(xla_bridge is not None and xla_bridge.backends_are_initialized())
    except Exception:  # a JAX without this private helper: no check
        pass


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_note_fork)


def _check_not_forked_after_jax() -> None:
    if _FORKED_AFTER_JAX:
        raise RuntimeError(
            "this process was forked after JAX had started (its threads do not survive a fork, and the filter's first "
            "JAX call would hang). Use the 'spawn' start method, e.g. gym.make_vec(..., vectorization_mode='async', "
            "vector_kwargs={'context': 'spawn'}) or SubprocVecEnv(..., start_method='spawn')")


class SafetyFilterWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Filter every action of the wrapped NavEnv through a :class:`SafetyFilter`.

    :param env: a gpcbf_gym navigation env: its ``unwrapped`` is a
        :class:`~gpcbf_gym.envs.base.RobotEnv` (checked here) and its ``info`` has
        ``state`` and ``scan``.
    :param make_filter: ``make_filter(base_env) -> SafetyFilter``, called once per wrapper, so
        every sub-env of a vector env gets its own filter.
    :param threaded: run map and refine on the wall clock in background threads (the real-robot
        mode) instead of Algorithm 1's deterministic simulation-time schedule.
    :param timing: also put the wall-clock measurements (:data:`TIMING_KEYS`) in
        ``info["safety_filter_timing"]`` at reset and every step. They are always in
        ``last_timing``; off by default because they make two same-seed runs' infos differ.

    A world change at reset (``env.unwrapped.world`` a new object) is followed as the module
    docstring says: the mapper takes the new world (:meth:`~gpcbf_gym.mapping.Mapper.follow_world`)
    when the env's map bounds are unchanged, and ``make_filter`` is called again otherwise (or
    when the filter has no mapper).
    ``make_filter`` should size its grids by
    :func:`~gpcbf_gym.filters.compose.env_map_bounds` so the shapes, and the compiled kernels,
    stay. ``world_changes`` counts the changes followed.

    The reset's ``info["safety_filter"]`` has ``h``, ``safe_fraction``, ``intervened``,
    ``fallback``, ``start_certified`` (some speed has h ≥ 0 at the start pose,
    :func:`start_certificate`), ``start_h_max`` (that best h), ``start_substeps`` and
    ``start_converged`` (the refine substeps of the reset's convergence and whether it met
    ``convergence_eps`` before ``max_iterations``; None and False without a convergence); an
    uncertified start also warns (:class:`UncertifiedStartWarning`).
    """

    def __init__(self, env: gym.Env, make_filter: Callable[[Any], SafetyFilter], threaded: bool = False,
                 timing: bool = False):
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (2,):
            raise TypeError(f"SafetyFilterWrapper expects a Box action space of shape (2,), got {env.action_space}")
        from ..envs.base import check_robot_env  # here: importing the wrappers loads no simulator

        base = check_robot_env(env.unwrapped, "SafetyFilterWrapper")
        # the filter certifies base-env actions and hands them to `env`: an action wrapper in
        # between (RescaleAction, TransformAction, ...) would make the robot execute something else
        inner = env
        while inner is not base and isinstance(inner, gym.Wrapper):
            if isinstance(inner, gym.ActionWrapper) or inner.action_space != base.action_space:
                raise TypeError(
                    f"SafetyFilterWrapper must see the base env's actions, but {type(inner).__name__} below it changes "
                    "them; put action wrappers outside (on top of) the filter")
            inner = inner.env
        _check_not_forked_after_jax()
        if not isinstance(timing, (bool, np.bool_)):
            raise TypeError(f"timing must be a bool, got {timing!r}")
        gym.utils.RecordConstructorArgs.__init__(self, make_filter=make_filter, threaded=threaded, timing=timing)
        gym.ActionWrapper.__init__(self, env)
        self.safety_filter = make_filter(base)
        self._make_filter = make_filter
        # the world and map bounds the filter was built for (a reset on another world follows it)
        self._world = base.world
        self._bounds = env_map_bounds(base)
        #: the world changes followed at resets since construction
        self.world_changes = 0
        self.threaded = bool(threaded)
        self.timing = bool(timing)
        #: the wall-clock measurements of the last reset or step (keys: :data:`TIMING_KEYS`)
        self.last_timing: dict[str, float] = {}
        self._call_timing: dict[str, float] = {}
        self._info: dict = {}
        self._overlay = None
        self._scheduler: Optional[ThreadedScheduler] = ThreadedScheduler(self.safety_filter) if threaded else None
        self._state: Optional[np.ndarray] = None
        self._scan: Optional[dict] = None
        self._last: Optional[dict] = None
        self.interventions = 0
        self.fallbacks = 0

    @property
    def barrier(self) -> Barrier:
        """The filter's current barrier (read-only; a world change that rebuilds the filter
        replaces it). Its ``has_value_grid`` says whether it has a value grid to draw or count."""
        return self.safety_filter.barrier

    # --- data in ------------------------------------------------------------------------------
    def _cache(self, info: dict) -> None:
        if "state" not in info:
            raise KeyError("the wrapped env's info has no 'state'; SafetyFilterWrapper needs info['state'] and info['scan']")
        self._state = np.asarray(info["state"], dtype=float)
        self._scan = info.get("scan")
        self._info = info

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        if self._scheduler is not None:
            self._scheduler.stop()
        obs, info = self.env.reset(seed=seed, options=options)
        self._cache(info)
        t0 = time.perf_counter()
        base = self.env.unwrapped
        if base.world is not self._world:
            self._follow_world(base)
        self.safety_filter.reset(self._state, self._scan, t=float(info.get("sim_time", 0.0)))
        init_s = time.perf_counter() - t0
        self.interventions = 0
        self.fallbacks = 0
        barrier = self.barrier
        h, _ = barrier.value_and_grad(self._state)
        certified, h_max = start_certificate(barrier, self.safety_filter.dynamics, self._state)
        info["safety_filter"] = {
            "h": float(h),
            "safe_fraction": float(barrier.safe_fraction()),
            "intervened": False,
            "fallback": False,
            "start_certified": certified,
            "start_h_max": h_max,
            "start_substeps": self.safety_filter.start_convergence[0],
            "start_converged": self.safety_filter.start_convergence[1],
        }
        if not certified:
            warnings.warn(
                f"{type(self).__name__}: the start {np.round(self._state, 3).tolist()} is not certified (h < 0 at every "
                f"speed, best {h_max:.3f}): the filter can only brake or fall back, so the robot will not leave it. "
                "Move the start away from the obstacle, or check the map (info['safety_filter']['start_certified'])",
                UncertifiedStartWarning, stacklevel=2)
        self._last = None
        self._publish_timing(info, {"init_time_s": init_s})
        if self._scheduler is not None:
            self._scheduler.submit(self._state, self._scan)
            self._scheduler.start()
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _follow_world(self, base: Any) -> None:
        """Make the filter fit ``base.world``, the env's new world (see the class docstring)."""
        world = base.world
        bounds = env_map_bounds(base)
        if bounds == self._bounds and self.safety_filter.mapper is not None:
            self.safety_filter.mapper.follow_world(world)
        else:
            self.safety_filter = self._make_filter(base)
            if self._scheduler is not None:
                self._scheduler = ThreadedScheduler(self.safety_filter)
        self._world, self._bounds = world, bounds
        self.world_changes += 1
        if self._overlay is not None:  # drawn over the old world
            self._overlay.close()
            self._overlay = None

    def _publish_timing(self, info: dict, timing: dict) -> None:
        f = self.safety_filter
        # the counters as of after this step's scheduled updates, like the rest of the record
        timing.update(map_time_s=float(f.map_time_s), refine_time_s=float(f.refine_time_s))
        timing.setdefault("init_time_s", self.last_timing.get("init_time_s", 0.0))
        self.last_timing = timing
        if self.timing:
            info["safety_filter_timing"] = dict(timing)

    # --- the filter ---------------------------------------------------------------------------
    def action(self, action):
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float)
        if a.shape != (2,):  # as the env: a (1, 2) or (2, 1) action is a caller's bug, not a (2,) one
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        base = self.env.unwrapped
        finite = np.all(np.isfinite(a))
        if not finite and self.safety_filter.config.nan_action == "raise":
            raise ValueError(
                f"non-finite action {a}: actions must be finite (pass nan_action='fallback' to replace them by the safe fallback)"
            )
        clipped = bool(finite and (np.any(a < -1.0) or np.any(a > 1.0)))
        a_in = np.clip(a, -1.0, 1.0) if finite else a
        u_nom = np.asarray(base.action_to_control(a_in), dtype=float) if finite else np.full(2, np.nan)
        u_safe, finfo = self.safety_filter(self._state, u_nom)
        a_safe = np.clip(np.asarray(base.control_to_action(u_safe), dtype=np.float32), -1.0, 1.0)
        rec = finfo.as_dict()
        self._call_timing = {k: float(rec.pop(k)) for k in TIMING_KEYS if k in rec}
        rec["clipped"] = clipped
        rec["action_nom"] = a.astype(np.float32)
        rec["action_safe"] = a_safe
        self._last = rec
        self.interventions += int(finfo.intervened)
        self.fallbacks += int(finfo.fallback)
        return a_safe

    def step(self, action):
        a_safe = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(a_safe)
        self._cache(info)
        if self._scheduler is not None:
            self._scheduler.submit(self._state, self._scan)
            if self._scheduler.errors:
                raise RuntimeError("safety-filter background loop failed") from self._scheduler.errors[0]
        else:
            self.safety_filter.observe(float(info["sim_time"]), self._state, self._scan)
        rec = dict(self._last)
        # the filter's counters as of after this step's scheduled updates (the rest of the
        # record is the filter call's, made before the step)
        f = self.safety_filter
        rec.update(map_updates=f.map_updates, refine_updates=f.refine_updates, safe_fraction=f.safe_fraction)
        rec["interventions"] = self.interventions
        rec["fallbacks"] = self.fallbacks
        info["safety_filter"] = rec
        self._publish_timing(info, dict(self._call_timing))
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # --- rendering ----------------------------------------------------------------------------
    def render(self):
        """The env's frame with the filter drawn over it (see :mod:`gpcbf_gym.wrappers.rendering`):
        an RGB array in ``rgb_array`` mode, a window in ``human`` mode. Before the first reset, the
        wrapped env's own ``render()``."""
        from .rendering import FilterOverlay

        if self.render_mode is None or self._state is None:
            return self.env.render()
        if self._overlay is None:
            self._overlay = FilterOverlay(self.env.unwrapped.world, human=self.render_mode == "human",
                                          fps=int(self.metadata.get("render_fps", 40)))
        frame = self._overlay.draw(self, self._info, self.barrier)
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        try:
            if self._scheduler is not None:
                self._scheduler.stop()
            if self._overlay is not None:
                self._overlay.close()
                self._overlay = None
        finally:  # the inner env (e.g. a real robot's backend: command zero) is closed regardless
            super().close()


class ConfiguredFilterWrapper(SafetyFilterWrapper):
    """Base of the ``Wrapper(env, threaded=False, **config)`` classes (GPCBF and the baselines).

    It records the constructor arguments (first, so ``gym.make(env.spec)`` rebuilds the same
    filtered env: the first record wins) and builds the filter with ``build_gpcbf_filter``, the
    parts in ``_parts`` (its ``make_mapper`` / ``make_barrier`` / ``mapper_keys``) swapped in;
    errors are labelled with the class name. A subclass with another composition overrides
    ``_build_filter``.

    :param env: a gpcbf_gym NavEnv.
    :param threaded: wall-clock background map/refine loops instead of the sim-time schedule.
    :param timing: also report the wall-clock measurements in ``info["safety_filter_timing"]``.
    :param config: the composition's typed config (:class:`~gpcbf_gym.filters.config.GPCBFConfig`
        built for this env's map bounds), instead of flat keys.
    :param flat: the composition's config as flat keys; unknown keys raise ``TypeError``.
    :raises TypeError: both ``config`` and flat keys.
    """

    #: keyword arguments of ``build_gpcbf_filter`` that this wrapper swaps in
    _parts: dict = {}
    #: flat keys of this composition's preset, below the user's keys
    _defaults: dict = {}

    def __init__(self, env: gym.Env, threaded: bool = False, timing: bool = False, config: Any = None, **flat: Any):
        if config is not None and flat:
            raise TypeError(f"{type(self).__name__} takes config= or flat config keys, not both; got config= and "
                            f"{sorted(flat)}")
        record = dict(flat) if config is None else {"config": config}
        gym.utils.RecordConstructorArgs.__init__(self, threaded=threaded, timing=timing, **record)
        self._given_config = config  # None: built from the flat keys for each env wrapped
        self._flat = dict(flat)
        super().__init__(env, make_filter=self._build_filter, threaded=threaded, timing=timing)

    def _flat_with_defaults(self) -> dict:
        return {**self._defaults, **self._flat}

    def _build_filter(self, base_env) -> SafetyFilter:
        config = self._given_config if self._given_config is not None else self._flat_with_defaults()
        return build_gpcbf_filter(base_env, config, name=type(self).__name__, **self._parts)


class GPCBF(ConfiguredFilterWrapper):
    """The GP-CBF safety filter as a wrapper: ``GPCBF(env, **config)`` or
    ``GPCBF(env, config=GPCBFConfig.from_flat(env.unwrapped, {...}))``.

    The paper's composition (map → refineCBF → QP) with two sound lower bounds on the map,
    joined (:class:`~gpcbf_gym.mapping.union.BoundUnion`): the GP-SDF bound of
    ``GPSDFConfig.sound()`` (:data:`~gpcbf_gym.mapping.gp_sdf_config.SOUND_OVERRIDES`; on
    generated worlds nobody tuned, the paper's bound certified nodes that over-estimate the exact
    clearance, this one none) and the free-space bound of the space the beams crossed
    (:class:`~gpcbf_gym.mapping.free_space.FreeSpaceMapper`), which certifies around obstacles
    thinner than the GP's lattice (``docs/soundness.md``). :class:`GPCBFSound` is the GP-SDF bound
    alone; ``GPCBFSound(env, **PAPER_BOUND)`` (the method ``gpcbf_paper``) the paper's bound, for
    its tables.

    Config keys are the fields of ``RefineConfig``, ``GPSDFConfig``, ``FilterConfig`` and
    ``SchedulerConfig`` (e.g. ``gamma=0.2``, ``map_hz=10``, ``refine_hz=3``, ``n_theta=24``,
    ``beta=2.0``), plus ``map_resolution`` (m), ``threaded`` and ``timing``. Unknown keys raise
    ``TypeError``. ``sample_dt`` (the env's ``dt``) and ``clearance_margin`` (derived from the grid and
    the period) are set unless given as keys: ``sample_dt=None`` is the continuous-time row alone,
    ``clearance_margin=0`` no margin (:meth:`~gpcbf_gym.filters.config.GPCBFConfig.from_flat`).
    """

    _parts = GPCBF_PARTS


class GPCBFSound(ConfiguredFilterWrapper):
    """GP-CBF on the GP-SDF bound alone (``GPSDFConfig.sound()``), without the free-space bound:
    ``GPCBFSound(env, **config)``, config keys as :class:`GPCBF`'s. Its GP-SDF mapper pipelines
    (``async_map``); the joined map of ``GPCBF`` maps each scan at once."""

    _parts = {"mapper_keys": sound_gp_sdf_keys}


def find_filter_wrapper(env: gym.Env) -> Optional[SafetyFilterWrapper]:
    """The first :class:`SafetyFilterWrapper` in ``env``'s wrapper chain, or None (an unfiltered env).

    :param env: an env, filtered or not, possibly wrapped further.
    """
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, SafetyFilterWrapper):
            return e
        e = e.env
    return None


def filter_barrier(env: gym.Env) -> Optional[Barrier]:
    """The :attr:`SafetyFilterWrapper.barrier` of the first filter in ``env``'s wrapper chain, or
    None (an unfiltered env).

    :param env: an env, filtered or not, possibly wrapped further.
    """
    f = active_filter(env)
    return None if f is None else f.barrier


def active_filter(env: gym.Env) -> Optional[SafetyFilter]:
    """The :class:`SafetyFilter` of the first filter wrapper in ``env``'s wrapper chain as of now
    (a world change may rebuild it), or None (an unfiltered env).

    :param env: an env, filtered or not, possibly wrapped further.
    """
    wrapper = find_filter_wrapper(env)
    return None if wrapper is None else wrapper.safety_filter


def filter_timing(env: gym.Env) -> dict[str, float]:
    """The ``last_timing`` of the first :class:`SafetyFilterWrapper` in ``env``'s wrapper chain
    (a copy; keys :data:`TIMING_KEYS`), or ``{}`` when there is none (an unfiltered env).

    :param env: an env, filtered or not, possibly wrapped further.
    """
    wrapper = find_filter_wrapper(env)
    return {} if wrapper is None else dict(wrapper.last_timing)
