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
- on ``gpcbf_gym/BARN-v0`` (:class:`BarnRecorder`): ``barn_index``, ``barn_success``,
  ``barn_outcome`` (``success`` | ``collision`` | ``timeout``), ``barn_time_s``, ``barn_score``
  (k = 2), ``barn_score_k4``, ``path_length_m``, ``barn_widest_radius_m`` and ``filter_steps``;
- ``series``: every ``sample_dt`` of sim time the pose and speed, and the minimum over the
  interval of the method's own safety value h (``None`` for methods without a barrier), the
  ground-truth safety value h*(x) (the Oracle's converged CBVF, eq. (18) on the exact SDF) and the
  true clearance — Fig. 3 (top);
- ``certified``: every ``fraction_dt`` the share of the 4-D grid with h ≥ 0 and, against the
  Oracle's converged safe set S* = {h* ≥ 0} on the same grid, ``coverage`` = |S ∩ S*| / |S*| and
  ``unsound`` = |S \\ S*| / |S*| (states certified that are not truly safe) — Fig. 3 (bottom);
- ``snapshots``: the certified (px, py) set (some heading at v = v_min) after chosen goals,
  bit-packed — Fig. 2.

The Oracle reference S* is a :class:`~gpcbf_gym.barriers.RefinedBarrier` converged on a
:class:`~gpcbf_gym.mapping.GroundTruthMapper` ℓ for the same world and grid, cached per (world,
grid, refine config) in memory and on disk (``$GPCBF_GYM_CACHE``, default
``~/.cache/gpcbf_gym``; ``GPCBF_GYM_CACHE=off`` disables the disk cache).

What a seed changes: the LiDAR noise only, unless ``start_jitter`` moves the start by a draw from
the seed (:func:`jittered_start`). A generated world is fixed by its own ``world_seed``.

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

from ..certified import certified_on_grid, certified_xy_mask
from ..envs.make import make_env
from ..episode import Recorder, run_loop
from ..methods import get_method, import_factory
from ..wrappers.filter_wrapper import filter_barrier

__all__ = [
    "EpisodeSpec",
    "OracleReference",
    "oracle_reference",
    "run_spec",
    "run_wrapped",
    "SafetyRecorder",
    "GoalRecorder",
    "BarnRecorder",
    "jittered_start",
    "make_spec_env",
    "build_method",
    "compare_records",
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
    "policy", "cost", "certified_unsafe_steps", "stalls",
    "barn_index", "barn_success", "barn_outcome", "barn_time_s", "barn_score", "barn_score_k4", "filter_steps",
)


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to run; picklable, so it travels to process-pool and Ray workers.

    :param method: a name in ``gpcbf_gym.methods.METHODS``.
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
        not registered (a spawned or Ray worker sees only what its imports register).
    :param policy: the nominal policy (``gpcbf_gym.policies``): a registered name or a model path.
    :param policy_config: keyword arguments of the policy's factory.
    :param generated: ``(kind, world_seed, difficulty)``: run on
        ``generate_world(kind, world_seed, difficulty)`` in ``Nav-v0`` (``env`` and ``world`` are
        then not used).
    :param start_jitter: ``(metres, radians)``: start from the world's start moved by up to that
        much, drawn from ``seed`` (:func:`jittered_start`); None: the world's start.
    :param stall_window_s: a stall (counted, the episode goes on) is this long without progress
        toward the current goal (:class:`GoalRecorder`).
    :param stall_progress_m: the progress (decrease of the shortest-path distance to the current
        goal) that resets the stall window, m.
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
    policy: str = "pd"
    policy_config: dict = field(default_factory=dict)
    generated: Optional[tuple[str, int, float]] = None
    start_jitter: Optional[tuple[float, float]] = None
    stall_window_s: float = 10.0
    stall_progress_m: float = 0.5

    def __post_init__(self) -> None:
        if not self.max_time > 0:
            raise ValueError(f"max_time must be > 0 s, got {self.max_time}")
        if not (self.sample_dt > 0 and self.fraction_dt > 0):
            raise ValueError(f"sample_dt and fraction_dt must be > 0, got {self.sample_dt}, {self.fraction_dt}")
        if self.stall_time is not None and not self.stall_time > 0:
            raise ValueError(f"stall_time must be > 0 s or None, got {self.stall_time}")
        if self.n_goals is not None and self.n_goals < 1:
            raise ValueError(f"n_goals must be >= 1, got {self.n_goals}")
        if self.start_jitter is not None:
            m, r = self.start_jitter
            if not (np.isfinite(m) and np.isfinite(r) and m >= 0 and r >= 0):
                raise ValueError(f"start_jitter must be (metres >= 0, radians >= 0), got {self.start_jitter}")
        if not (self.stall_window_s > 0 and self.stall_progress_m > 0):
            raise ValueError(f"stall_window_s and stall_progress_m must be > 0, got {self.stall_window_s}, {self.stall_progress_m}")
        if self.generated is not None and len(self.generated) != 3:
            raise ValueError(f"generated must be (kind, world_seed, difficulty), got {self.generated!r}")

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["snapshot_goals"] = list(self.snapshot_goals)
        for k in ("generated", "start_jitter"):
            if d[k] is not None:
                d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EpisodeSpec":
        """Inverse of :meth:`as_dict` (a record's ``spec``); unknown keys raise ``TypeError``.

        :param d: the dict.
        """
        d = dict(d)
        d["snapshot_goals"] = tuple(d.get("snapshot_goals", ()))
        for k in ("generated", "start_jitter"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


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
    from ..barriers import RefinedBarrier
    from ..reachability import RefineConfig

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
    method: the method's own barrier grid where it refines one (a ``RefinedBarrier``), else one
    built from its config keys."""
    from ..barriers import RefinedBarrier
    from ..filters.config import refine_keys
    from ..grid2d import Grid2D

    if isinstance(barrier, RefinedBarrier):
        return barrier.grid2d, barrier.config
    config, resolution = refine_keys(method_config)
    return Grid2D.from_bounds(base.world.bounds, resolution), config


# --- the episode loop ----------------------------------------------------------------------------
class SafetyRecorder(Recorder):
    """What ``bench`` records beyond the episode record: the safety series, the certified
    share of the Oracle's safe set over time and the certified-set snapshots (Figs. 2–3).

    The Oracle reference is computed (or loaded) when the recorder is made, before the episode.

    :param wrapped: the env as the method wrapped it.
    :param spec: the episode (its ``sample_dt``, ``fraction_dt``, ``snapshot_goals``, ``reference``).
    """

    def __init__(self, wrapped: Any, spec: EpisodeSpec) -> None:
        base = wrapped.unwrapped
        dt = float(base.dt)
        self.spec = spec
        self.barrier = filter_barrier(wrapped)
        self.reference: Optional[OracleReference] = None
        self.ref_shape: Optional[tuple[int, ...]] = None
        self.v_coords: Optional[np.ndarray] = None
        self.v_min = 0.1
        if spec.reference:
            grid2d, rcfg = _reference_grid(base, self.barrier, spec.method_config)
            self.reference = oracle_reference(base.world, grid2d, base.dynamics, rcfg)
            self.ref_shape = tuple(self.reference.barrier.grid.shape)
            self.v_coords = np.asarray(self.reference.barrier.grid.coordinate_vectors[3])
            self.v_min = float(rcfg.v_min)
        self.sample_every = max(1, int(round(spec.sample_dt / dt)))
        self.fraction_every = max(1, int(round(spec.fraction_dt / dt)))
        self.series: dict[str, list] = {k: [] for k in ("t", "x", "y", "theta", "v", "h", "h_true", "clearance")}
        self.certified: dict[str, list] = {k: [] for k in ("t", "safe_fraction", "coverage", "unsound")}
        self.snapshots: list[dict[str, Any]] = []
        self.min_h = self.min_h_true = np.inf
        # h ≤ v − v_min < 0 while the robot accelerates from rest (the deadlock-mitigation term of
        # ℓ), so the safety value that matters is the one after it first reaches v_min
        self.min_h_true_moving = np.inf
        self.moving = False
        self._bins = [np.inf, np.inf, np.inf]  # per sample interval: min h, min h*, min clearance
        self._goals = 0
        self._snap_at: set[int] = set()

    @staticmethod
    def _h(info: dict) -> Optional[float]:
        sf = info.get("safety_filter")
        return None if sf is None or sf.get("h") is None else float(sf["h"])

    def _sample(self, t: float, state: np.ndarray) -> None:
        s, (bin_h, bin_ht, bin_c) = self.series, self._bins
        s["t"].append(_r(t, 3))
        s["x"].append(_r(state[0]))
        s["y"].append(_r(state[1]))
        s["theta"].append(_r(state[2]))
        s["v"].append(_r(state[3]))
        s["h"].append(_r(bin_h) if np.isfinite(bin_h) else None)
        s["h_true"].append(_r(bin_ht) if np.isfinite(bin_ht) else None)
        s["clearance"].append(_r(bin_c))
        self._bins = [np.inf, np.inf, np.inf]

    def _measure_fraction(self, t: float) -> None:
        frac = cov = uns = None
        barrier, reference = self.barrier, self.reference
        if barrier is not None:
            try:
                frac = float(barrier.safe_fraction())
            except (AttributeError, RuntimeError):
                frac = None
        if reference is not None and barrier is not None and reference.n_safe > 0:
            mask = certified_on_grid(barrier, self.ref_shape, self.v_coords, self.v_min)
            if mask is not None:
                inter = int(np.count_nonzero(mask & reference.safe))
                cov = inter / reference.n_safe
                uns = (int(np.count_nonzero(mask)) - inter) / reference.n_safe
        c = self.certified
        c["t"].append(_r(t, 3))
        c["safe_fraction"].append(_r(frac, 6))
        c["coverage"].append(_r(cov, 6))
        c["unsound"].append(_r(uns, 6))

    def _snapshot(self, goals: int, t: float, step: int) -> None:
        got = certified_xy_mask(self.barrier) if self.barrier is not None else None
        self.snapshots.append({"goals_reached": goals, "t": _r(t, 3), "step": step,
                               "mask": None if got is None else encode_mask(got[0]),
                               "extent": None if got is None else got[1]})

    def reset(self, wrapped: Any, info: dict) -> None:
        n_goals = int(info["goals_total"])
        self._snap_at = {n_goals if g == -1 else int(g) for g in self.spec.snapshot_goals if (g == -1 or 1 <= g <= n_goals)}
        self._goals = int(info["goals_reached"])
        state = np.asarray(info["state"], dtype=float)
        h0 = self._h(info)
        if h0 is not None:
            self.min_h = self._bins[0] = h0
        if self.reference is not None:
            self.min_h_true = self._bins[1] = self.reference.value(state)
        self._bins[2] = float(info["clearance"])
        self._sample(0.0, state)
        self._measure_fraction(0.0)

    def step(self, wrapped: Any, info: dict, step: int, ended: bool) -> None:
        state = np.asarray(info["state"], dtype=float)
        t = float(info["sim_time"])
        self._bins[2] = min(self._bins[2], float(info["clearance"]))
        h = self._h(info)
        if h is not None:
            self.min_h = min(self.min_h, h)
            self._bins[0] = min(self._bins[0], h)
        if self.reference is not None:
            ht = self.reference.value(state)
            self.min_h_true = min(self.min_h_true, ht)
            self._bins[1] = min(self._bins[1], ht)
            self.moving = self.moving or state[3] >= self.v_min
            if self.moving:
                self.min_h_true_moving = min(self.min_h_true_moving, ht)
        goals = int(info["goals_reached"])
        if goals > self._goals and goals in self._snap_at:
            self._snapshot(goals, t, step)
        self._goals = goals
        if step % self.sample_every == 0 or ended:
            self._sample(t, state)
        if step % self.fraction_every == 0 or ended:
            self._measure_fraction(t)

    def fields(self, wrapped: Any, info: dict, step: int) -> dict[str, Any]:
        if not self.snapshots or self.snapshots[-1]["step"] != step:
            self._snapshot(int(info["goals_reached"]), float(info["sim_time"]), step)
        ref = self.reference
        return {
            "min_h": None if not np.isfinite(self.min_h) else float(self.min_h),
            "min_h_true": None if not np.isfinite(self.min_h_true) else float(self.min_h_true),
            "min_h_true_moving": None if not np.isfinite(self.min_h_true_moving) else float(self.min_h_true_moving),
            "oracle_reference": None if ref is None else {
                "grid_shape": list(self.ref_shape), "safe_fraction": ref.n_safe / ref.safe.size,
                "converged": ref.converged, "build_time_s": ref.build_time_s},
            "series": self.series,
            "certified": self.certified,
            "snapshots": self.snapshots,
            "spec": self.spec.as_dict(),
            "label": self.spec.label,
        }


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

    base = wrapped.unwrapped
    recorders = [SafetyRecorder(wrapped, spec), GoalRecorder(spec), BarnRecorder()]
    options = None
    if spec.start_jitter is not None:
        options = {"state": jittered_start(base.world, spec.seed, *spec.start_jitter)}
    controller = make_policy(spec.policy, wrapped, **dict(spec.policy_config))
    return run_loop(wrapped, method=spec.method, seed=spec.seed, max_time=spec.max_time, recorders=recorders,
                    controller=controller, policy=spec.policy, reset_options=options,
                    on_step=on_step, stall_time=spec.stall_time, stall_distance=spec.stall_distance,
                    stall_check_dt=spec.sample_dt, progress=progress,
                    desc=f"{spec.method} on {base.world.name} seed {spec.seed}")


#: The clearance a jittered start keeps, m (the generated worlds' start clearance is 0.5 m).
JITTER_MIN_CLEARANCE = 0.3
#: Draws of a jittered start before giving up.
JITTER_TRIES = 200


def jittered_start(world: Any, seed: int, metres: float, radians: float = 0.0,
                   min_clearance: float = JITTER_MIN_CLEARANCE) -> np.ndarray:
    """The start state ``[px, py, θ, 0]`` of ``world`` moved by a uniform draw in the disk of
    radius ``metres`` and turned by a uniform draw in ``[−radians, radians]``, from a generator
    seeded by ``seed`` alone (the same seed, the same start). A draw whose clearance is below
    ``min_clearance`` (or below the world start's own, where that is smaller) is redrawn.

    Without jitter a seed changes only the LiDAR noise: the world, start and goals are fixed.

    :param world: the world. :param seed: the episode's seed. :param metres: the largest shift, m.
    :param radians: the largest turn, rad. :param min_clearance: the clearance to keep, m.
    :raises ValueError: a negative or non-finite size, or no draw keeps the clearance.
    """
    if not (np.isfinite(metres) and np.isfinite(radians) and metres >= 0 and radians >= 0):
        raise ValueError(f"start jitter must be finite and >= 0, got {metres} m, {radians} rad")
    from ..dynamics import wrap_angle

    x0, y0, th0 = (float(c) for c in world.start)
    floor = min(float(min_clearance), float(world.clearance(np.array([x0, y0]))))
    # a stream of its own (the tag), so the jitter never shares draws with the LiDAR noise
    rng = np.random.default_rng([int(seed), 0x6A17])
    for _ in range(JITTER_TRIES):
        r = metres * np.sqrt(rng.uniform())
        phi = rng.uniform(-np.pi, np.pi)
        dth = rng.uniform(-radians, radians) if radians > 0 else 0.0
        xy = np.array([x0 + r * np.cos(phi), y0 + r * np.sin(phi)])
        if float(world.clearance(xy)) >= floor:
            return np.array([xy[0], xy[1], float(wrap_angle(th0 + dth)), 0.0])
    raise ValueError(f"no start within {metres} m of {world.name!r}'s start keeps {floor:.2f} m clearance "
                     f"in {JITTER_TRIES} draws; use a smaller --start-jitter")


class GoalRecorder(Recorder):
    """What the goal-completion benchmark counts in every episode.

    - ``cost``: the sum of ``info["cost"]`` over the steps (1 per step in collision), and
      ``cost_rate`` = cost per simulated second;
    - ``certified_unsafe_steps``: steps where the method certifies the robot's state
      (``info["safety_filter"]["h"] ≥ 0``) while its true clearance ``info["clearance"]`` is
      negative; None for a method without a safety value;
    - ``stalls``: stretches of ``spec.stall_window_s`` s in which the shortest-path distance to
      the current goal (through cells where the robot disk is free, 8-connected, on a 0.1 m
      grid) did not fall by ``spec.stall_progress_m``; each is counted once and the window
      starts again from where the robot is. A new goal starts a new window. The episode goes
      on (``spec.stall_time`` is what ends one);
    - for a generated world, ``world_kind``, ``world_seed``, ``difficulty``; and
      ``shortest_path_m`` (the legs' shortest-path lengths, ``worlds.shortest_path_lengths``).

    :param spec: the episode.
    :param resolution: the distance field's cell size, m.
    """

    def __init__(self, spec: EpisodeSpec, resolution: float = 0.1) -> None:
        self.spec = spec
        self.resolution = float(resolution)
        self.cost = 0.0
        self.unsafe: Optional[int] = None
        self.stalls = 0
        self._graph = None
        self._fields: dict[int, np.ndarray] = {}
        self._goal = -1
        self._best = np.inf
        self._t_best = 0.0

    def _distance(self, world: Any, goal_index: int, xy: np.ndarray) -> float:
        """The shortest-path distance from ``xy`` to goal ``goal_index``, m (inf: no path)."""
        if self._graph is None:
            self._graph = _free_graph(world, self.resolution)
        grid, free, graph = self._graph
        if goal_index not in self._fields:
            from scipy.sparse.csgraph import dijkstra

            nx, ny = free.shape
            src = int(np.ravel_multi_index(grid.cell(world.goals[goal_index]), (nx, ny)))
            self._fields[goal_index] = dijkstra(graph, directed=False, indices=src).reshape(nx, ny)
        field_ = self._fields[goal_index]
        i, j = grid.cell(xy)
        # the robot's cell may be one the grid counts as blocked (the disk touches a wall at
        # its centre): its free neighbours tell the distance
        patch = field_[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2]
        return float(np.min(patch))

    def reset(self, wrapped: Any, info: dict) -> None:
        self._goal = -1
        self._track(wrapped, info)

    def _track(self, wrapped: Any, info: dict) -> None:
        world = wrapped.unwrapped.world
        t = float(info["sim_time"])
        g = int(info["goal_index"])
        if int(info["goals_reached"]) >= int(info["goals_total"]):
            return
        d = self._distance(world, g, np.asarray(info["state"], float)[:2])
        if g != self._goal:
            self._goal, self._best, self._t_best = g, d, t
        elif d <= self._best - self.spec.stall_progress_m:
            self._best, self._t_best = d, t
        elif t - self._t_best >= self.spec.stall_window_s - 1e-9:
            self.stalls += 1
            self._best, self._t_best = d, t

    def step(self, wrapped: Any, info: dict, step: int, ended: bool) -> None:
        self.cost += float(info.get("cost", 0.0))
        sf = info.get("safety_filter")
        if sf is not None and sf.get("h") is not None:
            self.unsafe = (self.unsafe or 0) + int(float(sf["h"]) >= 0.0 and float(info["clearance"]) < 0.0)
        self._track(wrapped, info)

    def fields(self, wrapped: Any, info: dict, step: int) -> dict[str, Any]:
        from ..worlds import shortest_path_lengths

        t = float(info["sim_time"])
        out: dict[str, Any] = {
            "cost": self.cost,
            "cost_rate": self.cost / t if t > 0 else 0.0,
            "certified_unsafe_steps": self.unsafe,
            "stalls": self.stalls,
        }
        if self.spec.generated is not None:
            kind, world_seed, difficulty = self.spec.generated
            out.update(world_kind=str(kind), world_seed=int(world_seed), difficulty=float(difficulty),
                       shortest_path_m=[_r(v, 3) for v in shortest_path_lengths(wrapped.unwrapped.world)])
        return out


class BarnRecorder(Recorder):
    """The BARN challenge's record of an episode on ``gpcbf_gym/BARN-v0``, read from the env's
    ``info["barn"]`` (:class:`gpcbf_gym.envs.barn.BarnEnv`) at the last step; on any other env
    (no ``info["barn"]``) it adds nothing.

    - ``barn_index``: the world; ``barn_widest_radius_m``: its narrowest passage
      (:func:`gpcbf_gym.worlds.barn.barn_widest_radius`);
    - ``barn_success``: the goal within 1 m, no collision, before 100 s;
    - ``barn_outcome``: ``success``, ``collision`` (the robot touched an obstacle) or ``timeout``
      (anything else: the env's 100 s, a shorter ``max_time``, or a stall that ``stall_time`` ended);
    - ``barn_time_s``, ``barn_score`` (today's scale, k = 2, best 0.5), ``barn_score_k4`` (the
      older scale, k = 4, best 0.25) and ``path_length_m`` (the world's A* path, the score's OT);
    - ``filter_steps``: the steps a safety filter ran (those with ``info["safety_filter"]``), the
      denominator of fallbacks per 1,000 filter steps.
    """

    def __init__(self) -> None:
        self.barn: Optional[dict[str, Any]] = None
        self.filter_steps = 0

    def reset(self, wrapped: Any, info: dict) -> None:
        self.barn = info.get("barn")
        self.filter_steps = 0

    def step(self, wrapped: Any, info: dict, step: int, ended: bool) -> None:
        if "barn" in info:
            self.barn = info["barn"]
        self.filter_steps += int(info.get("safety_filter") is not None)

    def fields(self, wrapped: Any, info: dict, step: int) -> dict[str, Any]:
        from ..worlds.barn import barn_widest_radius

        barn = self.barn
        if barn is None:
            return {}
        index = int(barn["world_index"])
        outcome = "success" if barn["success"] else "collision" if barn["collided"] else "timeout"
        return {
            "barn_index": index,
            "barn_success": bool(barn["success"]),
            "barn_outcome": outcome,
            "barn_time_s": float(barn["time_s"]),
            "barn_score": float(barn["score"]),
            "barn_score_k4": float(barn["score_k4"]),
            "path_length_m": float(barn["path_length_m"]),
            "barn_widest_radius_m": barn_widest_radius(index),
            "filter_steps": self.filter_steps,
        }


def _free_graph(world: Any, resolution: float):
    """The 8-connected graph of the cells where the robot disk is free (no corner cutting):
    ``(ClearanceGrid, free mask, csr graph)``."""
    from scipy.sparse import coo_matrix

    from ..worlds import clearance_grid

    grid = clearance_grid(world, resolution)
    free = grid.values >= 0.0
    nx, ny = free.shape
    ids = np.arange(nx * ny).reshape(nx, ny)
    a0, a1, b0 = slice(None, -1), slice(1, None), slice(None)
    steps = [((a0, b0), (a1, b0), None, 1.0), ((b0, a0), (b0, a1), None, 1.0),
             ((a0, a0), (a1, a1), ((a1, a0), (a0, a1)), np.sqrt(2.0)),
             ((a0, a1), (a1, a0), ((a1, a1), (a0, a0)), np.sqrt(2.0))]
    rows, cols, w = [], [], []
    for sa, sb, sides, length in steps:
        ok = free[sa] & free[sb]
        if sides is not None:
            ok &= free[sides[0]] & free[sides[1]]
        rows.append(ids[sa][ok])
        cols.append(ids[sb][ok])
        w.append(np.full(int(ok.sum()), grid.resolution * length))
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(nx * ny, nx * ny)).tocsr()
    return grid, free, graph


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
