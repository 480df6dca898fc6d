"""The recorders ``gpcbf-gym bench`` adds to the episode loop: the safety series and certified
sets (:class:`SafetyRecorder`, against the Oracle reference), the goal sequence's cost and stalls
(:class:`GoalRecorder`), the BARN score (:class:`BarnRecorder`), and the seeded start jitter.
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from ..certified import certified_on_grid, certified_xy_mask
from ..episode import Recorder
from ..wrappers.filter_wrapper import filter_barrier
from .reference import OracleReference, encode_mask, oracle_reference, reference_grid
from .spec import EpisodeSpec

__all__ = ["SafetyRecorder", "GoalRecorder", "BarnRecorder", "jittered_start", "JITTER_MIN_CLEARANCE", "JITTER_TRIES"]


def _r(x: Optional[float], nd: int = 4) -> Optional[float]:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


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
            grid2d, rcfg = reference_grid(base, self.barrier, spec.method_config)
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
    (no ``info["barn"]``) it adds ``filter_steps`` alone.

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
            return {"filter_steps": self.filter_steps}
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
