"""Seeded world generator: a registry of world kinds and the pipeline that makes every world solvable.

A kind (``forest``, ``rooms``, ``maze``, ``warehouse``; ``WORLD_KINDS``) lays out obstacles in
``(0, 0, W, H)`` so that the free space inflated by the robot is connected by construction: every
gap it leaves is at least ``min_passage``, which must exceed the robot's diameter plus twice the
margin. This module then picks the start (clearance ≥ ``start_clearance``) and the goals
(clearance ≥ ``goal_clearance``, ``goal_spacing`` apart) in the start's connected component and
checks the result with ``check_world``; a layout that fails is redrawn at most ``max_tries``
times. All randomness comes from one ``numpy.random.Generator`` built from the seed.

The start's clearance (``start_clearance``, default 0.5 m beyond ``JACKAL_RADIUS``) is what lets
a safety filter certify the start at reset: the robot starts at rest, so it needs no braking
distance, but its map of the obstacles is uncertain and v ≥ v_min makes it creep forward while it
turns away from the nearest wall. Kinds that reserve a start (forest, rooms, warehouse) keep
obstacles ``JACKAL_RADIUS + start_clearance + 0.3`` m from it; the maze widens the start's
corridor to ``2 (JACKAL_RADIUS + start_clearance) + 0.1`` m.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Sequence

import numpy as np

from .._checks import check_integer, check_number
from .feasibility import check_world, clearance_grid, passable_components
from .kinds import (WORLD_KINDS, Layout, WorldGenConfig, WorldGenerationError, WorldKind, kind_entry,
                    register_world_kind)  # importing kinds registers the built-in kinds
from .world import Obstacle, World

__all__ = [
    "WorldGenConfig",
    "WorldKind",
    "Layout",
    "WORLD_KINDS",
    "WorldGenerationError",
    "register_world_kind",
    "world_config",
    "generate_world",
]


def world_config(kind: str, difficulty: float = 0.5, **overrides) -> WorldGenConfig:
    """The config of ``kind`` at ``difficulty`` ∈ [0, 1] (0: small, sparse, wide passages; 1: large,
    cluttered, narrow), with any ``WorldGenConfig`` field overridden by keyword.

    :param kind: a name in ``WORLD_KINDS``. :param difficulty: in [0, 1].
    """
    k = kind_entry(kind)
    d = check_number("difficulty", difficulty)
    if d > 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
    names = {f.name for f in fields(WorldGenConfig)}
    unknown = set(overrides) - names
    if unknown:
        raise TypeError(f"unknown WorldGenConfig field(s) {sorted(unknown)}; fields: {', '.join(sorted(names))}")
    values = {**k.difficulty(d), **overrides}
    if "size" in values and np.isscalar(values["size"]):
        values["size"] = (values["size"], values["size"])
    return WorldGenConfig(**values)


def _check_forkind_entry(k: WorldKind, cfg: WorldGenConfig) -> None:
    lo, hi = k.size_range
    if not all(lo <= s <= hi for s in cfg.size):
        raise ValueError(f"size {cfg.size} is outside the {k.name!r} range [{lo}, {hi}] m per side")
    k.validate(cfg)


def _heading(grid, start: np.ndarray, toward: np.ndarray) -> float:
    """The heading whose next 1.5 m is most open, ties broken toward the first goal."""
    angles = np.linspace(-np.pi, np.pi, 36, endpoint=False)
    s = np.linspace(0.1, 1.5, 15)
    pts = start + s[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[:, None, :]
    ij = np.floor((pts - np.asarray(grid.origin)) / grid.resolution).astype(int)
    ij[..., 0] = np.clip(ij[..., 0], 0, grid.values.shape[0] - 1)
    ij[..., 1] = np.clip(ij[..., 1], 0, grid.values.shape[1] - 1)
    score = grid.values[ij[..., 0], ij[..., 1]].min(axis=1)
    good = score >= 0.8 * score.max()
    goal_dir = np.arctan2(*(toward - start)[::-1])
    off = np.abs((angles - goal_dir + np.pi) % (2 * np.pi) - np.pi)
    return float(angles[good][np.argmin(off[good])])


def _place(cfg: WorldGenConfig, obstacles: tuple[Obstacle, ...], start_xy, rng: np.random.Generator, name: str):
    """Start, goals and heading for a layout, or None when they cannot be placed."""
    w, h = cfg.size
    bounds = (0.0, 0.0, float(w), float(h))
    grid = clearance_grid(_Geometry(bounds, obstacles), cfg.resolution,
                          cutoff=max(cfg.start_clearance, cfg.goal_clearance, cfg.margin) + 0.5)
    labels = passable_components(grid, cfg.margin)
    slack = 0.01  # rounding the coordinates to the millimetre must not cost the clearance
    if start_xy is None:
        cand = np.argwhere((grid.values >= cfg.start_clearance + slack) & (labels > 0))
        if len(cand) == 0:
            return None
        biggest = np.bincount(labels[labels > 0]).argmax()
        cand = cand[labels[cand[:, 0], cand[:, 1]] == biggest]
        if len(cand) == 0:
            return None
        start_xy = grid.centers(cand[rng.integers(len(cand))][None])[0]
    start_xy = np.round(np.asarray(start_xy, float), 3)
    lab = labels[grid.cell(start_xy)]
    if lab == 0:
        return None
    cand = np.argwhere((labels == lab) & (grid.values >= cfg.goal_clearance + slack))
    pts = np.round(grid.centers(cand), 3)
    goals: list[np.ndarray] = []
    prev = start_xy
    for _ in range(cfg.n_goals):
        ok = np.linalg.norm(pts - prev, axis=1) >= cfg.goal_spacing
        ok &= np.linalg.norm(pts - start_xy, axis=1) >= cfg.goal_spacing / 2.0
        for g in goals:
            ok &= np.linalg.norm(pts - g, axis=1) >= cfg.goal_spacing / 2.0
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return None
        prev = pts[idx[rng.integers(len(idx))]]
        goals.append(prev)
    theta = round(_heading(grid, start_xy, goals[0]), 4)
    world = World(name=name, bounds=bounds, start=(float(start_xy[0]), float(start_xy[1]), theta),
                  goals=tuple((float(g[0]), float(g[1])) for g in goals), obstacles=obstacles,
                  goal_radius=cfg.goal_radius)
    return world, grid


@dataclass(frozen=True)
class _Geometry:
    """Bounds and obstacles without a start or goals, for the clearance grid before they exist."""

    bounds: tuple[float, float, float, float]
    obstacles: tuple[Obstacle, ...]

    wall_distance = World.wall_distance


def generate_world(kind: str, seed: int | np.random.Generator | None = None, difficulty: float = 0.5,
                   config: WorldGenConfig | None = None, **overrides) -> World:
    """A feasible world of ``kind``: the same seed (and settings) gives the same world.

    :param kind: a name in ``WORLD_KINDS`` (``"forest"``, ``"rooms"``, ``"maze"``, ``"warehouse"``).
    :param seed: an int, a ``numpy.random.Generator`` (consumed), or None (fresh entropy).
    :param difficulty: in [0, 1], mapped to the config by ``world_config`` (ignored with ``config``).
    :param config: a full ``WorldGenConfig``; ``overrides`` still replace its fields.
    :param overrides: ``WorldGenConfig`` fields, e.g. ``size=(12, 12)``, ``min_passage=1.4``.
    :raises ValueError: an infeasible or unknown setting (before anything is drawn).
    :raises WorldGenerationError: no feasible world within ``max_tries`` layouts.
    """
    k = kind_entry(kind)
    if config is None:
        cfg = world_config(kind, difficulty, **overrides)
        tag = f"-d{float(difficulty):.2f}"
    else:
        if not isinstance(config, WorldGenConfig):
            raise TypeError(f"config must be a WorldGenConfig, got {type(config).__name__}")
        cfg = replace(config, **overrides) if overrides else config
        tag = ""
    _check_forkind_entry(k, cfg)
    if isinstance(seed, np.random.Generator):
        rng, name = seed, f"{kind}{tag}"
    else:
        if seed is not None:
            seed = check_integer("seed", seed, 0)
        rng = np.random.default_rng(seed)
        name = f"{kind}-s{seed}{tag}" if seed is not None else f"{kind}{tag}"
    last: Sequence[str] = ("the start or goals could not be placed",)
    for _ in range(cfg.max_tries):
        obstacles, start_xy = k.build(cfg, rng)
        placed = _place(cfg, tuple(ob.with_python_floats() for ob in obstacles), start_xy, rng, name)
        if placed is None:
            continue
        world, grid = placed
        report = check_world(world, margin=cfg.margin, start_clearance=cfg.start_clearance,
                             goal_clearance=cfg.goal_clearance, grid=grid)
        if report.feasible:
            return world
        last = report.problems
    raise WorldGenerationError(f"no feasible {kind!r} world in {cfg.max_tries} layouts ({last[0]}); "
                               "loosen density, min_passage, n_goals or goal_spacing")


