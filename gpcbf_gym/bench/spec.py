"""One ``gpcbf-gym bench`` episode as data: method, env, seed, policy, config and what to record
(:class:`EpisodeSpec`), a JSON-serialisable spec that a journal matches runs by and a worker
rebuilds the episode from."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

__all__ = ["EpisodeSpec"]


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
