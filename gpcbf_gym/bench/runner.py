"""The episode runner behind ``gpcbf-gym bench`` / ``ablation``: one (method, env, seed, config)
episode driven by a nominal policy (``spec.policy``: the paper's PD controller by default, the
``planner``, a model file; ``gpcbf_gym.policies``) through the goal sequence (the shared loop,
:func:`gpcbf_gym.episode.run_loop`, with a :class:`SafetyRecorder` and a :class:`GoalRecorder`),
recorded as a JSON-serialisable dict.

What a record holds (paper section V, Table I and Figs. 2–3):

- the episode fields of docs/design.md (``env``, ``method``, ``seed``, ``goals_reached``, ``goals_total``,
  ``completion_time_s``, ``distance_m``, ``collisions``, ``min_clearance_m``, ``sim_time_s``,
  ``wall_time_s``) plus ``policy``, ``interventions``, ``fallbacks``, ``goal_times_s`` and
  ``termination`` (``all_goals`` | ``collision`` | ``time_budget`` | ``stalled`` | ``truncated``);
- ``cost``, ``cost_rate``, ``certified_unsafe_steps``, ``stalls`` (:class:`GoalRecorder`) and,
  on a generated world, ``world_kind``, ``world_seed``, ``difficulty``, ``shortest_path_m``;
- ``filter_steps`` (:class:`BarnRecorder`, on every env): the steps a safety filter ran;
- on ``gpcbf_gym/BARN-v0`` (:class:`BarnRecorder`): ``barn_index``, ``barn_success``,
  ``barn_outcome`` (``success`` | ``collision`` | ``timeout``), ``barn_time_s``, ``barn_score``
  (k = 2), ``barn_score_k4``, ``path_length_m`` and ``barn_widest_radius_m``;
- ``series``: every ``sample_dt`` of sim time the pose and speed, and the minimum over the
  interval of the method's own safety value h (``None`` for methods without a barrier), the
  ground-truth safety value h*(x) (the Oracle's converged CBVF, eq. (18) on the exact SDF) and the
  true clearance — Fig. 3 (top);
- ``certified``: every ``fraction_dt`` the share of the 4-D grid with h ≥ 0 and, against the
  Oracle's converged safe set S* = {h* ≥ 0} on the same grid, ``coverage`` = |S ∩ S*| / |S*| and
  ``unsound`` = |S \\ S*| / |S*| (states certified that are not truly safe) — Fig. 3 (bottom);
- ``snapshots``: the certified (px, py) set (some heading at v = v_min) after chosen goals,
  bit-packed — Fig. 2.

The recorders live in :mod:`gpcbf_gym.bench.recorders`. The Oracle reference S*
(:mod:`gpcbf_gym.bench.reference`) is a :class:`~gpcbf_gym.barriers.RefinedBarrier` converged on
a :class:`~gpcbf_gym.mapping.GroundTruthMapper` ℓ for the same world and grid, cached per
(world, grid, refine config) in memory and on disk (``$GPCBF_GYM_CACHE``, default
``~/.cache/gpcbf_gym``; ``GPCBF_GYM_CACHE=off`` disables the disk cache).

What a seed changes: the LiDAR noise only, unless ``start_jitter`` moves the start by a draw from
the seed (:func:`jittered_start`). A generated world is fixed by its own ``world_seed``.

A time budget in simulated seconds (``max_time``) ends a stuck method with "goals reached k/n";
``stall_time`` ends it earlier when the robot has not moved ``stall_distance`` in that long
(reported as ``termination="stalled"``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..envs.make import make_env
from ..episode import run_loop
from ..methods import get_method, import_factory
from .recorders import BarnRecorder, GoalRecorder, SafetyRecorder, jittered_start
from .spec import EpisodeSpec

__all__ = ["run_spec", "run_wrapped", "make_spec_env", "build_method", "compare_records",
           "DETERMINISTIC_KEYS"]

#: Record fields that are a function of the spec alone (same seed → same values); wall times
#: and timing counters are not.
DETERMINISTIC_KEYS: tuple[str, ...] = (
    "env", "world", "method", "seed", "goals_reached", "goals_total", "completion_time_s", "distance_m",
    "collisions", "min_clearance_m", "sim_time_s", "interventions", "fallbacks", "termination",
    "goal_times_s", "min_h", "min_h_true", "min_h_true_moving", "series", "certified",
    "policy", "cost", "certified_unsafe_steps", "stalls",
    "barn_index", "barn_success", "barn_outcome", "barn_time_s", "barn_score", "barn_score_k4", "filter_steps",
)


def run_wrapped(
    wrapped: Any,
    spec: EpisodeSpec,
    progress: bool = False,
    on_step: Optional[Callable[[Any, dict, int], None]] = None,
) -> tuple[dict[str, Any], np.ndarray]:
    """Run one episode of an already-wrapped env with the spec's nominal policy
    (:func:`gpcbf_gym.episode.run_loop` with a :class:`SafetyRecorder`, a :class:`GoalRecorder` and
    a :class:`BarnRecorder`).

    :param wrapped: the env as returned by the method factory.
    :param spec: what to record and for how long (``spec.method``/``seed`` label the record).
    :param progress: a tqdm bar over simulated time.
    :param on_step: ``on_step(wrapped, info, step)`` after reset (step 0) and every step, e.g.
        to grab video frames.
    :returns: the record and the full 40 Hz state trajectory, shape (T + 1, 4).
    """
    from ..policies import make_policy
    from ..wrappers.filter_wrapper import active_filter

    base = wrapped.unwrapped
    recorders = [SafetyRecorder(wrapped, spec), GoalRecorder(spec), BarnRecorder()]
    options = None
    if spec.start_jitter is not None:
        options = {"state": jittered_start(base.world, spec.seed, *spec.start_jitter)}
    controller = make_policy(spec.policy, wrapped, safety_filter=lambda: active_filter(wrapped), **dict(spec.policy_config))
    return run_loop(wrapped, method=spec.method, seed=spec.seed, max_time=spec.max_time, recorders=recorders,
                    controller=controller, policy=spec.policy, reset_options=options,
                    on_step=on_step, stall_time=spec.stall_time, stall_distance=spec.stall_distance,
                    stall_check_dt=spec.sample_dt, progress=progress,
                    desc=f"{spec.method} on {base.world.name} seed {spec.seed}")


def make_spec_env(spec: EpisodeSpec, render_mode: Optional[str] = None):
    """The base env of ``spec`` (its world cut to ``n_goals`` when set; a generated world in
    ``Nav-v0`` for ``spec.generated``)."""
    kwargs = dict(spec.env_kwargs)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if spec.generated is not None:
        from ..worlds import generate_world

        kind, world_seed, difficulty = spec.generated
        world = generate_world(str(kind), int(world_seed), float(difficulty))
        if spec.n_goals is not None:
            world = world.with_goals(world.goals[: spec.n_goals])
        return make_env("gpcbf_gym/Nav-v0", world=world, **kwargs)
    if spec.n_goals is None:
        return make_env(spec.env, spec.world, **kwargs)
    from ..worlds import get_world, load_world

    if spec.world is not None:
        world = load_world(spec.world) if Path(spec.world).exists() else get_world(spec.world)
    else:
        world = make_env(spec.env).unwrapped.world
    if spec.n_goals > len(world.goals):
        raise ValueError(f"n_goals={spec.n_goals} but world {world.name!r} has {len(world.goals)} goals")
    world = world.with_goals(world.goals[: spec.n_goals])
    if spec.world is not None:
        return make_env(spec.env, world=world, **kwargs)
    # the env the user named, its world's goals cut: the record keeps its id (and horizon)
    return make_env(spec.env, world_override=world, **kwargs)


def build_method(spec: EpisodeSpec, env):
    """The registered method ``spec.method`` (or the ``spec.factory`` import path) wrapped
    around ``env`` with ``spec.method_config``; an unknown name raises ``KeyError`` listing the
    registered ones.

    :param spec: the episode. :param env: its base env (``make_spec_env``).
    """
    if spec.factory is not None:
        return import_factory(spec.factory)(env, **dict(spec.method_config))
    return get_method(spec.method)(env, **dict(spec.method_config))


def run_spec(spec: EpisodeSpec, progress: bool = False, keep: bool = False,
             on_step: Optional[Callable[[Any, dict, int], None]] = None) -> dict[str, Any]:
    """Build the env and the method of ``spec``, run the episode, return its record.

    :param spec: the episode.
    :param progress: tqdm bar over simulated time.
    :param keep: also return the wrapped env and the 40 Hz trajectory under ``record["_env"]``
        and ``record["_traj"]`` (not JSON-serialisable; the caller pops them).
    :param on_step: see :func:`run_wrapped`.
    """
    env = make_spec_env(spec, render_mode="rgb_array" if on_step is not None else None)
    wrapped = build_method(spec, env)
    try:
        record, traj = run_wrapped(wrapped, spec, progress=progress, on_step=on_step)
    finally:
        if not keep:
            wrapped.close()
    if keep:
        record["_env"] = wrapped
        record["_traj"] = traj
    return record


def compare_records(a: dict[str, Any], b: dict[str, Any], keys: Sequence[str] = DETERMINISTIC_KEYS) -> list[str]:
    """Names of the deterministic fields in which two records of the same spec differ."""
    return [k for k in keys if a.get(k) != b.get(k)]
