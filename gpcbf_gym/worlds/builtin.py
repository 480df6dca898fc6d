"""Built-in worlds of the paper (section V) and the name → world registry.

The paper does not publish its maps, so these are our reconstructions from its description:
SimpleNav (10 × 10 m, four cylinders, 5 goals), SimpleNav-hardware (five rectangles, 6 goals)
and Warehouse (30 × 50 m, shelving rows and pillars forming corridors, 9 goals, several of them
hidden behind shelving from the start). Every goal is reachable by the robot disk with margin
(``tests/test_worlds.py`` flood-fills the free space to check it).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .world import Box, Circle, World

__all__ = ["simple_nav", "simple_nav_hw", "warehouse", "get_world", "list_worlds", "register_world"]


def simple_nav() -> World:
    """SimpleNav (simulation): a 10 × 10 m room, four cylinders, 5 goals."""
    return World(
        name="SimpleNav",
        bounds=(0.0, 0.0, 10.0, 10.0),
        start=(1.0, 1.0, 0.0),
        goals=((8.5, 1.5), (8.0, 8.5), (5.0, 5.0), (1.5, 8.5), (1.5, 4.5)),
        obstacles=(
            Circle((3.5, 3.0), 0.8),
            Circle((6.5, 3.5), 0.7),
            Circle((6.5, 6.8), 0.9),
            Circle((3.2, 7.0), 0.75),
        ),
    )


def simple_nav_hw() -> World:
    """SimpleNav (hardware): an 8 × 8 m lab with five rectangular obstacles and 6 goals."""
    return World(
        name="SimpleNavHW",
        bounds=(0.0, 0.0, 8.0, 8.0),
        start=(1.0, 1.0, 0.0),
        goals=((6.8, 1.2), (6.8, 6.8), (4.0, 4.0), (1.2, 6.8), (4.0, 6.9), (1.2, 3.8)),
        obstacles=(
            Box((3.0, 2.2), (1.2, 0.6)),
            Box((5.6, 3.0), (0.6, 1.6)),
            Box((5.4, 5.6), (1.0, 1.0), angle=np.pi / 6),
            Box((2.4, 5.4), (0.8, 1.4)),
            Box((4.0, 1.0), (0.5, 0.5)),
        ),
    )


#: Warehouse layout: shelving is 1.2 m deep; racks are 3.2 m apart, so aisles are 2.0 m wide
#: (≥ 1.5 m: the filter inflates obstacles by the robot radius and needs margin beyond it).
_SHELF_DEPTH = 1.2
_SHELF_PITCH = 3.2
_SHELF_X0 = 3.5
_SHELF_COUNT = 8
_SHELF_BANDS = ((8.0, 20.0), (28.0, 40.0))  # y-extent of the two banks of racks


def warehouse() -> World:
    """Warehouse: 30 × 50 m, two banks of eight shelving rows with 2 m aisles, pillars, 9 goals."""
    obstacles: list = []
    for y0, y1 in _SHELF_BANDS:
        for k in range(_SHELF_COUNT):
            x = _SHELF_X0 + k * _SHELF_PITCH
            obstacles.append(Box((x, 0.5 * (y0 + y1)), (_SHELF_DEPTH, y1 - y0)))
    # Structural pillars in the cross aisles, off the aisle axes so they narrow but do not block.
    for y in (4.0, 24.0, 44.0):
        for x in (6.7, 13.1, 19.5):
            obstacles.append(Circle((x, y), 0.35))
    # A loading-bay partition near the far wall.
    obstacles.append(Box((24.0, 46.5), (6.0, 0.4)))
    xs = [_SHELF_X0 + (k + 0.5) * _SHELF_PITCH for k in range(_SHELF_COUNT - 1)]  # aisle centres
    goals = (
        (xs[1], 14.0),  # in an aisle of the first bank: hidden behind shelving from the start
        (xs[4], 10.0),
        (27.5, 24.0),
        (xs[5], 34.0),  # second bank
        (xs[2], 38.0),
        (15.0, 48.0),
        (27.0, 48.5),  # behind the loading-bay partition
        (1.8, 30.0),
        (xs[0], 17.0),
    )
    return World(
        name="Warehouse",
        bounds=(0.0, 0.0, 30.0, 50.0),
        start=(1.5, 1.5, np.pi / 2),
        goals=goals,
        obstacles=tuple(obstacles),
        goal_radius=0.3,
    )


_REGISTRY: dict[str, Callable[[], World]] = {}


def register_world(name: str, factory: Callable[[], World]) -> None:
    """Make ``get_world(name)`` (case- and ``_``/``-``-insensitive) return ``factory()``."""
    _REGISTRY[_key(name)] = factory


def _key(name: str) -> str:
    return name.lower().replace("-", "").replace("_", "")


def list_worlds() -> list[str]:
    """Names of the registered worlds."""
    return sorted(_REGISTRY)


def get_world(name: str) -> World:
    """A registered built-in world by name, e.g. ``"simple_nav"``, ``"SimpleNavHW"``, ``"warehouse"``."""
    try:
        return _REGISTRY[_key(name)]()
    except KeyError:
        raise KeyError(f"unknown world {name!r}; registered worlds: {', '.join(list_worlds())} "
                       "(or a world file: .yaml, .yml, .json, or a Gazebo .world/.sdf)") from None


register_world("simplenav", simple_nav)
register_world("simplenavhw", simple_nav_hw)
register_world("warehouse", warehouse)
