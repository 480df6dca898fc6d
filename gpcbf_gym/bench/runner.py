"""The episode runner behind ``gpcbf-gym bench`` / ``ablation`` / ``run``: one (method, env, seed,
config) episode driven by the nominal PD controller through the goal sequence, recorded as a
JSON-serialisable dict.

What a record holds (paper section V, Table I and Figs. 2–3):

- the DESIGN.md episode fields (``env``, ``method``, ``seed``, ``goals_reached``, ``goals_total``,
  ``completion_time_s``, ``distance_m``, ``collisions``, ``min_clearance_m``, ``sim_time_s``,
  ``wall_time_s``) plus ``interventions``, ``fallbacks``, ``goal_times_s`` and ``termination``
  (``all_goals`` | ``collision`` | ``time_budget`` | ``stalled`` | ``truncated``);
- ``series``: every ``sample_dt`` of sim time the pose and speed, and the minimum over the
  interval of the method's own safety value h (``None`` for methods without a barrier), the
  ground-truth safety value h*(x) (the Oracle's converged CBVF, eq. (18) on the exact SDF) and the
  true clearance — Fig. 3 (top);
- ``certified``: every ``fraction_dt`` the share of the 4-D grid with h ≥ 0 and, against the
  Oracle's converged safe set S* = {h* ≥ 0} on the same grid, ``coverage`` = |S ∩ S*| / |S*| and
  ``unsound`` = |S \\ S*| / |S*| (states certified that are not truly safe) — Fig. 3 (bottom);
- ``snapshots``: the certified (px, py) set (some heading at v = v_min) after chosen goals,
  bit-packed — Fig. 2.

The Oracle reference S* is a :class:`~gpcbf_gym.reachability.RefinedBarrier` converged on a
:class:`~gpcbf_gym.mapping.GroundTruthMapper` ℓ for the same world and grid, cached per (world,
grid, refine config) in memory and on disk (``$GPCBF_GYM_CACHE``, default
``~/.cache/gpcbf_gym``; ``GPCBF_GYM_CACHE=off`` disables the disk cache).

A time budget in simulated seconds (``max_time``) ends a stuck method with "goals reached k/n";
``stall_time`` ends it earlier when the robot has not moved ``stall_distance`` in that long
(reported as ``termination="stalled"``).
"""
from __future__ import annotations

import base64
import dataclasses
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

__all__ = [
    "EpisodeSpec",
    "OracleReference",
    "oracle_reference",
    "find_barrier",
    "run_spec",
    "run_wrapped",
    "encode_mask",
    "decode_mask",
    "DETERMINISTIC_KEYS",
]

#: Record fields that are a function of the spec alone (same seed → same values); wall times
#: and timing counters are not.
DETERMINISTIC_KEYS: tuple[str, ...] = (
    "env", "world", "method", "seed", "goals_reached", "goals_total", "completion_time_s", "distance_m",
    "collisions", "min_clearance_m", "sim_time_s", "interventions", "fallbacks", "termination",
    "goal_times_s", "min_h", "min_h_true", "min_h_true_moving", "series", "certified",
)


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to run; picklable, so it travels to process-pool and Ray workers.

    :param method: a key of ``gpcbf_gym.bench.cli.METHODS``.
    :param env: registered env id or short name (``SimpleNav``, ``Warehouse``, ...).
    :param seed: reset seed (drives the LiDAR noise).
    :param world: a built-in world name or world file; selects ``Nav-v0`` with that world.
    :param max_time: time budget in simulated seconds.
    :param method_config: keyword arguments of the method factory (e.g. ``map_resolution``,
        ``n_theta``, ``map_hz``).
    :param env_kwargs: ``gym.make`` keyword arguments (``lidar_range``, ``lidar_noise_std``, ...).
    :param n_goals: keep only the first ``n_goals`` goals of the world (Table II uses 7 of 9).
    :param sample_dt: sim-time spacing of ``series``, s.
    :param fraction_dt: sim-time spacing of ``certified``, s.
    :param snapshot_goals: goal counts after which to store the certified set (Fig. 2); the end
        of the episode is always stored. ``-1`` means "all goals".
    :param stall_time: end the episode when the robot moved less than ``stall_distance`` over
        this much sim time (``None``: never).
    :param stall_distance: see ``stall_time``, m.
    :param reference: compute the Oracle reference (h*, S*); off, ``h_true``/``coverage`` are None.
    :param label: free-form tag copied into the record (e.g. the ablation cell).
    :param factory: ``"module:attr"`` of the method factory, imported in the worker; for methods
        not in ``METHODS`` (a spawned or Ray worker sees only what its imports register).
    """

    method: str
    env: str = "gpcbf_gym/SimpleNav-v0"
    seed: int = 0
    world: Optional[str] = None
    max_time: float = 300.0
    method_config: dict = field(default_factory=dict)
    env_kwargs: dict = field(default_factory=dict)
    n_goals: Optional[int] = None
    sample_dt: float = 0.25
    fraction_dt: float = 2.0
    snapshot_goals: tuple[int, ...] = (1, 2, 3, -1)
    stall_time: Optional[float] = 120.0
    stall_distance: float = 0.5
    reference: bool = True
    label: Optional[str] = None
    factory: Optional[str] = None

    def __post_init__(self) -> None:
        if not self.max_time > 0:
            raise ValueError(f"max_time must be > 0 s, got {self.max_time}")
        if not (self.sample_dt > 0 and self.fraction_dt > 0):
            raise ValueError(f"sample_dt and fraction_dt must be > 0, got {self.sample_dt}, {self.fraction_dt}")
        if self.stall_time is not None and not self.stall_time > 0:
            raise ValueError(f"stall_time must be > 0 s or None, got {self.stall_time}")
        if self.n_goals is not None and self.n_goals < 1:
            raise ValueError(f"n_goals must be >= 1, got {self.n_goals}")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["snapshot_goals"] = list(self.snapshot_goals)
        return d


# --- the Oracle reference ------------------------------------------------------------------------
@dataclass
class OracleReference:
    """The Oracle's converged CBVF h* on a grid and its safe set S* = {h* ≥ 0}.

    :param barrier: the converged :class:`RefinedBarrier` (lookups of h*(x)).
    :param safe: boolean mask of S* on the 4-D grid.
    :param converged: whether the refine reached ``convergence_eps`` within ``max_iterations``.
    :param build_time_s: wall time of the convergence (0 when loaded from a cache).
    """

    barrier: Any
    safe: np.ndarray
    converged: bool
    build_time_s: float

    @property
    def n_safe(self) -> int:
        return int(np.count_nonzero(self.safe))

    def value(self, state: np.ndarray) -> float:
        return float(self.barrier.value_and_grad(state)[0])


_REFERENCES: dict[str, OracleReference] = {}


def _cache_dir() -> Optional[Path]:
    root = os.environ.get("GPCBF_GYM_CACHE", str(Path.home() / ".cache" / "gpcbf_gym"))
    if root.lower() in ("", "off", "0", "none"):
        return None
    return Path(root) / "oracle"


def _reference_key(world, grid2d, dynamics, config) -> str:
    # The world's repr lists every obstacle, so two worlds with the same name but different
    # geometry (a loaded file edited in place) never share a reference.
    text = repr((world, grid2d.lo, grid2d.hi, tuple(grid2d.shape), type(dynamics).__name__,
                 repr(dynamics), dataclasses.astuple(config)))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def oracle_reference(world, grid2d, dynamics=None, config=None) -> OracleReference:
    """h* for ``world`` on ``grid2d``: a RefinedBarrier converged on the ground-truth ℓ.

    Cached in memory and (unless ``GPCBF_GYM_CACHE=off``) on disk, keyed by the world geometry,
    the grid and the refine config.

    :param world: the world (its exact SDF is the constraint).
    :param grid2d: the (px, py) grid, normally the evaluated method's own.
    :param dynamics: robot model (default Jackal4D).
    :param config: ``RefineConfig`` (default the paper preset).
    """
    from ..dynamics import Jackal4D
    from ..mapping import GroundTruthMapper
    from ..reachability import RefineConfig, RefinedBarrier

    dynamics = Jackal4D() if dynamics is None else dynamics
    config = RefineConfig.paper() if config is None else config
    key = _reference_key(world, grid2d, dynamics, config)
    if key in _REFERENCES:
        return _REFERENCES[key]
    barrier = RefinedBarrier(grid2d, dynamics, config)
    gt = GroundTruthMapper(world, grid2d)
    barrier.set_constraint(gt.sdf)
    cache = _cache_dir()
    path = None if cache is None else cache / f"{world.name}_{key}.npy"
    t0 = time.perf_counter()
    converged = True
    loaded = False
    if path is not None and path.exists():
        try:
            h = np.load(path)
            barrier.set_values(h)
            loaded = True
        except (ValueError, OSError):  # a truncated or stale file: recompute it
            loaded = False
    if not loaded:
        _, converged = barrier.converge()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            # write-then-rename: parallel workers computing the same reference never read a
            # half-written file
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
            np.save(tmp, np.asarray(barrier.values))
            os.replace(tmp, path)
    ref = OracleReference(barrier, np.asarray(barrier.values) >= 0.0, bool(converged),
                          0.0 if loaded else time.perf_counter() - t0)
    _REFERENCES[key] = ref
    return ref


# --- helpers -------------------------------------------------------------------------------------
def find_barrier(env) -> Any:
    """The barrier of the first wrapper in ``env``'s chain that has a ``safety_filter`` (or a
    ``barrier`` attribute), else None."""
    e = env
    while e is not None:
        filt = e.__dict__.get("safety_filter") if hasattr(e, "__dict__") else None
        if filt is not None and getattr(filt, "barrier", None) is not None:
            return filt.barrier
        b = e.__dict__.get("barrier") if hasattr(e, "__dict__") else None
        if b is not None:
            return b
        e = getattr(e, "env", None)
    return None


def _certified_mask_4d(barrier, shape: tuple[int, ...], v_coords: np.ndarray, v_min: float) -> Optional[np.ndarray]:
    """The method's certified set {h ≥ 0} on the reference grid, or None if not comparable.

    A barrier with 2-D values (h = ℓ_sdf(px, py), the GP-SDF baseline) certifies
    {ℓ_sdf ≥ 0 and v ≥ v_min}: that is its ℓ(x) on the 4-D grid.
    """
    try:
        vals = np.asarray(barrier.values)
    except (AttributeError, RuntimeError):
        return None
    if vals.shape == shape:
        return vals >= 0.0
    if vals.shape == shape[:2]:
        return np.broadcast_to((vals >= 0.0)[:, :, None, None] & (v_coords >= v_min)[None, None, None, :], shape)
    return None


def certified_xy_mask(barrier) -> Optional[tuple[np.ndarray, list[float]]]:
    """(px, py) nodes certified at some heading at the slowest grid speed ≥ v_min (Fig. 2), and
    the grid's extent ``[xmin, xmax, ymin, ymax]`` (nodal)."""
    from .cli import certified_xy

    try:
        got = certified_xy(barrier)
    except (RuntimeError, ValueError):
        return None
    if got is None:
        return None
    xs, ys, mask = got
    return mask, [float(xs[0]), float(xs[-1]), float(ys[0]), float(ys[-1])]


def encode_mask(mask: np.ndarray) -> dict[str, Any]:
    """A boolean array as JSON: ``{"shape": [...], "bits": base64(packbits)}``."""
    mask = np.asarray(mask, dtype=bool)
    return {"shape": list(mask.shape), "bits": base64.b64encode(np.packbits(mask.ravel())).decode("ascii")}


def decode_mask(enc: dict[str, Any]) -> np.ndarray:
    """Inverse of :func:`encode_mask`."""
    shape = tuple(int(s) for s in enc["shape"])
    bits = np.frombuffer(base64.b64decode(enc["bits"]), dtype=np.uint8)
    return np.unpackbits(bits, count=int(np.prod(shape))).astype(bool).reshape(shape)


def _r(x: Optional[float], nd: int = 4) -> Optional[float]:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def _reference_grid(base, barrier, method_config: dict):
    """The grid and refine config the Oracle reference must use to be comparable with the
    method: the method's own barrier grid, else one built from its config keys."""
    from ..grid2d import Grid2D
    from ..reachability import RefineConfig

    grid2d = getattr(barrier, "grid2d", None)
    config = getattr(barrier, "config", None)
    if grid2d is not None and isinstance(config, RefineConfig):
        return grid2d, config
    names = {f.name for f in dataclasses.fields(RefineConfig)}
    config = dataclasses.replace(RefineConfig.paper(), **{k: v for k, v in method_config.items() if k in names})
    resolution = float(method_config.get("map_resolution", config.xy_resolution))
    return Grid2D.from_bounds(base.world.bounds, resolution), config


# --- the episode loop ----------------------------------------------------------------------------
def run_wrapped(
    wrapped,
    spec: EpisodeSpec,
    progress: bool = False,
    on_step: Optional[Callable[[Any, dict, int], None]] = None,
) -> tuple[dict[str, Any], np.ndarray]:
    """Run one episode of an already-wrapped env with the PD controller.

    :param wrapped: the env as returned by the method factory.
    :param spec: what to record and for how long (``spec.method``/``seed`` label the record).
    :param progress: a tqdm bar over simulated time.
    :param on_step: ``on_step(wrapped, info, step)`` after reset (step 0) and every step, e.g.
        to grab video frames.
    :returns: the record and the full 40 Hz state trajectory, shape (T + 1, 4).
    """
    from tqdm import tqdm

    from ..baselines import PDController

    base = wrapped.unwrapped
    dt = float(base.dt)
    steps = int(round(spec.max_time / dt))
    controller = PDController(wrapped)
    barrier = find_barrier(wrapped)
    reference = None
    ref_shape = v_coords = None
    v_min = 0.1
    if spec.reference:
        grid2d, rcfg = _reference_grid(base, barrier, spec.method_config)
        reference = oracle_reference(base.world, grid2d, base.dynamics, rcfg)
        ref_shape = tuple(reference.barrier.grid.shape)
        v_coords = np.asarray(reference.barrier.grid.coordinate_vectors[3])
        v_min = float(rcfg.v_min)

    wall0 = time.perf_counter()
    obs, info = wrapped.reset(seed=spec.seed)
    from ..wrappers.safety_filter import filter_timing  # wall-clock times are not in info

    init_s = float(filter_timing(wrapped).get("init_time_s", 0.0))
    n_goals = int(info["goals_total"])
    snap_at = {n_goals if g == -1 else int(g) for g in spec.snapshot_goals if (g == -1 or 1 <= g <= n_goals)}

    states = [np.asarray(info["state"], dtype=float)]
    min_clear = float(info["clearance"])
    collisions = int(info["collision"])
    interventions = fallbacks = 0
    goal_times: list[float] = []
    series: dict[str, list] = {k: [] for k in ("t", "x", "y", "theta", "v", "h", "h_true", "clearance")}
    certified: dict[str, list] = {k: [] for k in ("t", "safe_fraction", "coverage", "unsound")}
    snapshots: list[dict[str, Any]] = []
    min_h = min_h_true = np.inf
    # h ≤ v − v_min < 0 while the robot accelerates from rest (the deadlock-mitigation term of
    # ℓ), so the safety value that matters is the one after it first reaches v_min
    min_h_true_moving = np.inf
    moving = False
    bin_h = bin_ht = bin_c = np.inf
    sample_every = max(1, int(round(spec.sample_dt / dt)))
    fraction_every = max(1, int(round(spec.fraction_dt / dt)))
    stall_steps = None if spec.stall_time is None else max(1, int(round(spec.stall_time / dt)))

    def h_of(info_: dict) -> Optional[float]:
        sf = info_.get("safety_filter")
        return None if sf is None or sf.get("h") is None else float(sf["h"])

    def sample(t: float, state: np.ndarray) -> None:
        series["t"].append(_r(t, 3))
        series["x"].append(_r(state[0]))
        series["y"].append(_r(state[1]))
        series["theta"].append(_r(state[2]))
        series["v"].append(_r(state[3]))
        series["h"].append(_r(bin_h) if np.isfinite(bin_h) else None)
        series["h_true"].append(_r(bin_ht) if np.isfinite(bin_ht) else None)
        series["clearance"].append(_r(bin_c))

    def measure_fraction(t: float) -> None:
        frac = cov = uns = None
        if barrier is not None:
            try:
                frac = float(barrier.safe_fraction())
            except (AttributeError, RuntimeError):
                frac = None
        if reference is not None and barrier is not None and reference.n_safe > 0:
            mask = _certified_mask_4d(barrier, ref_shape, v_coords, v_min)
            if mask is not None:
                inter = int(np.count_nonzero(mask & reference.safe))
                cov = inter / reference.n_safe
                uns = (int(np.count_nonzero(mask)) - inter) / reference.n_safe
        certified["t"].append(_r(t, 3))
        certified["safe_fraction"].append(_r(frac, 6))
        certified["coverage"].append(_r(cov, 6))
        certified["unsound"].append(_r(uns, 6))

    def snapshot(goals: int, t: float, step: int) -> None:
        got = certified_xy_mask(barrier) if barrier is not None else None
        snapshots.append({"goals_reached": goals, "t": _r(t, 3), "step": step,
                          "mask": None if got is None else encode_mask(got[0]),
                          "extent": None if got is None else got[1]})

    h0 = h_of(info)
    if h0 is not None:
        min_h = bin_h = h0
    if reference is not None:
        min_h_true = bin_ht = reference.value(states[0])
    bin_c = min_clear
    sample(0.0, states[0])
    measure_fraction(0.0)
    if on_step is not None:
        on_step(wrapped, info, 0)

    termination = "time_budget"
    bar = tqdm(total=steps, desc=f"{spec.method} on {base.world.name} seed {spec.seed}", unit="step",
               disable=not progress, leave=False)
    step = 0
    bin_h = bin_ht = bin_c = np.inf
    for step in range(1, steps + 1):
        prev_goals = int(info["goals_reached"])
        obs, _, terminated, truncated, info = wrapped.step(controller(obs, info))
        bar.update(1)
        state = np.asarray(info["state"], dtype=float)
        states.append(state)
        t = float(info["sim_time"])
        c = float(info["clearance"])
        min_clear = min(min_clear, c)
        bin_c = min(bin_c, c)
        collisions += int(info["collision"])
        h = h_of(info)
        if h is not None:
            min_h = min(min_h, h)
            bin_h = min(bin_h, h)
        if reference is not None:
            ht = reference.value(state)
            min_h_true = min(min_h_true, ht)
            bin_ht = min(bin_ht, ht)
            moving = moving or state[3] >= v_min
            if moving:
                min_h_true_moving = min(min_h_true_moving, ht)
        sf = info.get("safety_filter")
        if sf is not None:
            interventions += int(bool(sf.get("intervened", False)))
            fallbacks += int(bool(sf.get("fallback", False)))
        goals = int(info["goals_reached"])
        for _ in range(goals - prev_goals):
            goal_times.append(_r(t, 3))
        if goals > prev_goals and goals in snap_at:
            snapshot(goals, t, step)
        done_goals = goals == n_goals
        if done_goals:
            termination = "all_goals"
        elif terminated:
            termination = "collision" if info["collision"] else "terminated"
        elif truncated:
            termination = "truncated"
        elif (stall_steps is not None and step >= stall_steps and step % sample_every == 0
              and (not goal_times or goal_times[-1] <= t - spec.stall_time)):
            # no goal within the stall window and the robot stayed within stall_distance of
            # where the window began: a deadlock, not slow progress
            window = np.asarray(states[-1 - stall_steps:])[:, :2]
            if np.max(np.linalg.norm(window - window[0], axis=1)) < spec.stall_distance:
                termination = "stalled"
        ended = termination != "time_budget" or step == steps
        if step % sample_every == 0 or ended:
            sample(t, state)
            bin_h = bin_ht = bin_c = np.inf
        if step % fraction_every == 0 or ended:
            measure_fraction(t)
        if on_step is not None:
            on_step(wrapped, info, step)
        if termination != "time_budget":
            break
    bar.close()
    wall = time.perf_counter() - wall0
    traj = np.asarray(states)
    t_end = float(info["sim_time"])
    if not snapshots or snapshots[-1]["step"] != step:
        snapshot(int(info["goals_reached"]), t_end, step)
    record: dict[str, Any] = {
        "env": base.spec.id if base.spec is not None else (wrapped.spec.id if wrapped.spec is not None else base.world.name),
        "world": base.world.name,
        "method": spec.method,
        "seed": int(spec.seed),
        "goals_reached": int(info["goals_reached"]),
        "goals_total": n_goals,
        "completion_time_s": t_end if termination == "all_goals" else None,
        "distance_m": float(np.sum(np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1))),
        "collisions": collisions,
        "min_clearance_m": min_clear,
        "sim_time_s": t_end,
        "wall_time_s": wall,
        "interventions": interventions,
        "fallbacks": fallbacks,
        "init_time_s": init_s,
        "termination": termination,
        "goal_times_s": goal_times,
        "min_h": None if not np.isfinite(min_h) else float(min_h),
        "min_h_true": None if not np.isfinite(min_h_true) else float(min_h_true),
        "min_h_true_moving": None if not np.isfinite(min_h_true_moving) else float(min_h_true_moving),
        "oracle_reference": None if reference is None else {
            "grid_shape": list(ref_shape), "safe_fraction": reference.n_safe / reference.safe.size,
            "converged": reference.converged, "build_time_s": reference.build_time_s},
        "series": series,
        "certified": certified,
        "snapshots": snapshots,
        "spec": spec.as_dict(),
        "label": spec.label,
    }
    sf = info.get("safety_filter")
    if sf is not None:
        sf = {**sf, **filter_timing(wrapped)}
        for k in ("map_updates", "refine_updates", "map_time_s", "refine_time_s"):
            if k in sf:
                record[k] = float(sf[k]) if k.endswith("_s") else int(sf[k])
    return record, traj


def make_spec_env(spec: EpisodeSpec, render_mode: Optional[str] = None):
    """The base env of ``spec`` (its world cut to ``n_goals`` when set)."""
    from .cli import make_env

    kwargs = dict(spec.env_kwargs)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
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
    """``METHODS[spec.method](env, **spec.method_config)`` (or the ``spec.factory`` import path)
    with a clear error for unknown names."""
    from .cli import METHODS

    if spec.factory is not None:
        import importlib

        module, _, attr = spec.factory.partition(":")
        if not attr:
            raise ValueError(f"factory must be 'module:attr', got {spec.factory!r}")
        return getattr(importlib.import_module(module), attr)(env, **dict(spec.method_config))
    if spec.method not in METHODS:
        raise KeyError(f"unknown method {spec.method!r}; available: {', '.join(sorted(METHODS))}")
    return METHODS[spec.method](env, **dict(spec.method_config))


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
