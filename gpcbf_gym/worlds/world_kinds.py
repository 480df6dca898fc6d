"""What a generated world is made of: ``WorldGenConfig``, the ``WorldKind`` entry and the registry
of kinds (``WORLD_KINDS``). The built-in kinds (``kinds.py``) register here, and ``generator.py``
reads the registry, so neither imports the other's importer."""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping, Optional

import numpy as np

from .._checks import check_integer, check_number
from .world import JACKAL_RADIUS, Obstacle

__all__ = ["WorldGenConfig", "WorldKind", "Layout", "WORLD_KINDS", "WorldGenerationError", "register_world_kind",
           "kind_entry"]


class WorldGenerationError(ValueError):
    """No feasible world within ``max_tries`` layouts (the setting is too tight to be sampled)."""


@dataclass(frozen=True)
class WorldGenConfig:
    """What a generated world looks like. ``world_config(kind, difficulty)`` fills it in per kind.

    :param size: ``(W, H)``, m; the world's bounds are ``(0, 0, W, H)``.
    :param density: clutter in [0, 1]; what it scales is the kind's (see ``WORLD_KINDS[k].description``).
    :param min_passage: narrowest gap the layout leaves (door, corridor, aisle, between trees), m.
    :param n_goals: number of goals.
    :param margin: clearance beyond ``JACKAL_RADIUS`` a cell needs to count as passable, m.
    :param start_clearance: clearance of the start, m (room for the filter to certify it at reset).
    :param goal_clearance: clearance of every goal, m.
    :param goal_spacing: a goal is at least this far from the previous goal (or the start), m,
        and half of it from every other goal.
    :param goal_radius: the world's goal radius, m.
    :param resolution: cell size of the feasibility grid, m.
    :param max_tries: layouts drawn before ``WorldGenerationError``.
    """

    size: tuple[float, float] = (14.0, 14.0)
    density: float = 0.5
    min_passage: float = 1.8
    n_goals: int = 4
    margin: float = 0.15
    start_clearance: float = 0.5
    goal_clearance: float = 0.2
    goal_spacing: float = 3.0
    goal_radius: float = 0.3
    resolution: float = 0.05
    max_tries: int = 20

    def __post_init__(self) -> None:
        if len(self.size) != 2:
            raise ValueError(f"size must be (W, H), got {self.size!r}")
        object.__setattr__(self, "size", tuple(check_number("size", s, positive=True) for s in self.size))
        for name in ("margin", "start_clearance", "goal_clearance", "goal_spacing"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))
        for name in ("min_passage", "goal_radius", "resolution"):
            object.__setattr__(self, name, check_number(name, getattr(self, name), positive=True))
        density = check_number("density", self.density)
        if density > 1.0:
            raise ValueError(f"density must be in [0, 1], got {self.density!r}")
        object.__setattr__(self, "density", density)
        object.__setattr__(self, "n_goals", check_integer("n_goals", self.n_goals, 1))
        object.__setattr__(self, "max_tries", check_integer("max_tries", self.max_tries, 1))
        if self.resolution > 0.2:
            raise ValueError(f"resolution must be at most 0.2 m (the grid must resolve a passage), got {self.resolution}")
        floor = 2.0 * (JACKAL_RADIUS + self.margin + self.resolution)
        if self.min_passage < floor:
            raise ValueError(
                f"min_passage {self.min_passage} m is too narrow: the robot needs its diameter "
                f"{2 * JACKAL_RADIUS:.3f} m + 2 × margin {self.margin} m + 2 grid cells of {self.resolution} m = {floor:.3f} m")
        if self.start_clearance < self.margin:
            raise ValueError(f"start_clearance {self.start_clearance} m must be at least margin {self.margin} m")
        w, h = self.size
        if 2.0 * (JACKAL_RADIUS + self.start_clearance) > min(w, h) / 2.0:
            raise ValueError(f"start_clearance {self.start_clearance} m does not fit a {w} × {h} m world")
        if self.n_goals * np.pi * (self.goal_spacing / 2.0) ** 2 > 0.5 * w * h:
            raise ValueError(f"{self.n_goals} goals {self.goal_spacing} m apart do not fit a {w} × {h} m world; "
                             "lower n_goals or goal_spacing")


#: A kind's layout: the obstacles in ``(0, 0, W, H)`` and, if it reserves one, the start (x, y).
Layout = tuple[tuple[Obstacle, ...], Optional[tuple[float, float]]]


@dataclass(frozen=True)
class WorldKind:
    """One registered kind of world.

    :param name: the ``kind`` argument that selects it.
    :param build: ``build(config, rng) -> (obstacles, start_xy | None)``, gaps ≥ ``config.min_passage``.
    :param size_range: allowed side lengths ``(lo, hi)``, m.
    :param difficulty: ``difficulty(d) -> dict`` of ``WorldGenConfig`` fields for d ∈ [0, 1].
    :param validate: raises ``ValueError`` for a config this kind cannot lay out.
    :param description: one paragraph, including what ``density`` scales.
    """

    name: str
    build: Callable[[WorldGenConfig, np.random.Generator], Layout]
    size_range: tuple[float, float]
    difficulty: Callable[[float], dict]
    validate: Callable[[WorldGenConfig], None]
    description: str


_KINDS: dict[str, WorldKind] = {}
#: The registered kinds by name (read-only; add one with ``register_world_kind``).
WORLD_KINDS: Mapping[str, WorldKind] = MappingProxyType(_KINDS)


def register_world_kind(kind: WorldKind) -> None:
    """Add (or replace) a kind; ``generate_world(kind.name, ...)`` and RandomNav-v0 then find it."""
    if not isinstance(kind, WorldKind):
        raise TypeError(f"register_world_kind takes a WorldKind, got {type(kind).__name__}")
    _KINDS[kind.name] = kind


def kind_entry(name: str) -> WorldKind:
    """The registered kind ``name``; ``ValueError`` naming the registered kinds otherwise."""
    try:
        return _KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown world kind {name!r}; registered kinds: {', '.join(sorted(_KINDS))}") from None
