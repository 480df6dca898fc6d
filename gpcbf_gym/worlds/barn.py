"""BARN: the 300 static worlds of the ICRA BARN Navigation Challenge, its rules and its score.

BARN (Benchmark for Autonomous Robot Navigation, Perille et al., 2020) is the suite of Gazebo
worlds on which the ICRA BARN Navigation Challenge (``github.com/Daffan/the-barn-challenge``)
compares navigation stacks for a Clearpath Jackal, our robot. Each of its 300 static worlds is a
4.5 × 9.6 m field of cylinders, radius 0.075 m, on a 0.15 m grid (centres x ∈ [−4.425, −0.075],
y ∈ [0.075, 9.525]), with full walls of cylinders on the left column, the right column and the
bottom row; the top (y > 9.6 m) is open toward the goal.

The data, ``data/barn/barn_worlds.json``, holds every world's cylinder centres (read from the
challenge's ``jackal_helper/worlds/BARN/world_<i>.world``) and the length of its A* path (from
``path_files/path_<i>.npy``, start and goal included, as the challenge's ``run.py`` sums it).
It is the challenge's work under the MIT License, Copyright (c) 2022 Zifan Xu; the notice is
``data/barn/LICENSE-BARN``, which ships with the data and must go wherever the data goes.

The rules, as the challenge's ``run.py`` applies them to worlds 0–299:

- start (−2.25, 3) heading +y (``run.py`` writes 1.57 rad; we use π/2 exactly);
- goal (−2.25, 13), 10 m ahead of the start; success when the robot is within 1 m of it,
  without a collision, before 100 s;
- score = success · OT / clip(T, k·OT, 8·OT), OT = path length / 2 m/s, T the time taken.

Two scales of the clip's lower multiple k are in use: the challenge's ``run.py`` has k = 2 (the
best score, reached by any T ≤ 2·OT, is 0.5), and older papers quote k = 4 (best 0.25).
:func:`barn_score` takes k. A run at our Jackal's 1 m/s cap along the A* path takes
T = 2·OT and so scores the best, 0.5, on today's scale.

How hard a world is: :func:`barn_widest_radius` is the radius of the widest disk that can travel
from the start into the goal region (``data/barn/barn_passages.json``, computed once by
``benchmarks/barn_passages.py`` with :func:`gpcbf_gym.worlds.widest_passage_radius` on a 0.025 m
grid). For our robot disk (0.3328 m) it is 0.36–1.49 m over the 300 worlds, median 0.438, and
191 worlds leave less than 0.15 m to spare beside it.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any, Sequence

import numpy as np

from .world import Circle, Obstacle, World

__all__ = [
    "BARN_WORLD_COUNT",
    "BARN_START",
    "BARN_GOAL",
    "BARN_GOAL_TOLERANCE_M",
    "BARN_TIME_LIMIT_S",
    "BARN_CYLINDER_RADIUS_M",
    "BARN_BOUNDS",
    "BARN_OPTIMAL_SPEED",
    "BARN_TEST_INDICES",
    "BARN_TRAIN_INDICES",
    "BarnResult",
    "barn_world",
    "barn_path_length",
    "barn_widest_radius",
    "check_barn_index",
    "barn_score",
    "is_barn_layout",
    "parse_barn_indices",
]

#: Worlds 0–299 (the challenge's indices 300–359 are DynaBARN, moving obstacles: not here).
BARN_WORLD_COUNT: int = 300
#: The challenge's own local test set: every 6th world (0, 6, …, 294). A policy that is tested
#: there never trains there (``parse_barn_indices("test")``).
BARN_TEST_INDICES: tuple[int, ...] = tuple(range(0, BARN_WORLD_COUNT, 6))
#: The other 250 worlds, the ones to train on (``parse_barn_indices("train")``).
BARN_TRAIN_INDICES: tuple[int, ...] = tuple(i for i in range(BARN_WORLD_COUNT) if i % 6)
#: Start pose (x, y, θ): heading +y.
BARN_START: tuple[float, float, float] = (-2.25, 3.0, math.pi / 2)
#: The goal, 10 m ahead of the start.
BARN_GOAL: tuple[float, float] = (-2.25, 13.0)
#: Success within this distance of the goal (robot centre), m.
BARN_GOAL_TOLERANCE_M: float = 1.0
#: An episode that has not succeeded by this time is a timeout, s.
BARN_TIME_LIMIT_S: float = 100.0
#: Radius of every BARN cylinder, m.
BARN_CYLINDER_RADIUS_M: float = 0.075
#: The speed that defines the optimal time OT = path length / speed, m/s.
BARN_OPTIMAL_SPEED: float = 2.0
#: Our bounds (xmin, ymin, xmax, ymax), m, for every BARN world. Gazebo has no walls here, but our
#: worlds stand in walls. The cylinder field spans x ∈ [−4.5, 0], y ∈ [0, 9.6]; 0.5 m beyond its
#: left, right and bottom walls of cylinders is narrower than the robot disk (0.67 m), so the
#: robot can no more get round the field than through its walls, as in Gazebo; above the field
#: the free area reaches 1.5 m past the goal (y = 13) and 2.75 m to either side of it, so the goal
#: circle (1 m) and a robot overshooting it are clear of our walls. Kept this small because the
#: filters' value grids span the bounds: 5.5 × 15 m is 55 × 150 nodes at 0.1 m, fewer than SimpleNav.
BARN_BOUNDS: tuple[float, float, float, float] = (-5.0, -0.5, 0.5, 14.5)

#: The cylinder grid: column i, row j at (x0 + i·pitch, y0 + j·pitch).
_GRID_X0, _GRID_Y0, _GRID_PITCH = -4.425, 0.075, 0.15
_GRID_COLUMNS, _GRID_ROWS = 30, 64
_DATA = ("data", "barn", "barn_worlds.json")
_PASSAGES = ("data", "barn", "barn_passages.json")


@lru_cache(maxsize=1)
def _barn_data() -> dict[str, Any]:
    """The shipped ``barn_worlds.json``, read once."""
    path = resources.files("gpcbf_gym.worlds").joinpath(*_DATA)
    data = json.loads(path.read_text(encoding="utf-8"))
    if [w["index"] for w in data["worlds"]] != list(range(BARN_WORLD_COUNT)):
        raise RuntimeError(f"{path}: the BARN data must list worlds 0–{BARN_WORLD_COUNT - 1} in order")
    return data


def check_barn_index(index: Any) -> int:
    """``index`` as an int, checked to be a BARN world index.

    :param index: an ``int`` (or NumPy integer) in 0–299.
    :raises ValueError: a bool, float, string or other non-integer, or an integer outside 0–299.
    """
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
        raise ValueError(f"BARN world index must be an integer in 0–{BARN_WORLD_COUNT - 1}, got {index!r}")
    if not 0 <= int(index) < BARN_WORLD_COUNT:
        raise ValueError(f"BARN world index must be in 0–{BARN_WORLD_COUNT - 1}, got {int(index)}")
    return int(index)


def barn_world(index: int) -> World:
    """BARN world ``index`` (0–299) as a ``World`` named ``barn-<index>``: its cylinders, the BARN
    start, goal and 1 m tolerance, and :data:`BARN_BOUNDS`.

    The same index gives the same (frozen) object, so an env that reloads it is seen not to change world.

    :param index: the challenge's world index.
    :raises ValueError: ``index`` is not an integer in 0–299.
    """
    return _barn_world(check_barn_index(index))


@lru_cache(maxsize=None)
def _barn_world(index: int) -> World:
    data = _barn_data()
    radius = float(data["cylinder_radius_m"])
    circles = tuple(Circle((float(x), float(y)), radius) for x, y in data["worlds"][index]["cylinders"])
    return World(name=f"barn-{index}", bounds=BARN_BOUNDS, start=BARN_START, goals=(BARN_GOAL,), obstacles=circles,
                 goal_radius=BARN_GOAL_TOLERANCE_M)


def barn_path_length(index: int) -> float:
    """The length of BARN world ``index``'s A* path from start to goal, m (what the score's OT needs).

    :param index: the challenge's world index (0–299).
    :raises ValueError: ``index`` is not an integer in 0–299.
    """
    return float(_barn_data()["worlds"][check_barn_index(index)]["path_length_m"])


@lru_cache(maxsize=1)
def _barn_passages() -> tuple[float, ...]:
    path = resources.files("gpcbf_gym.worlds").joinpath(*_PASSAGES)
    radii = tuple(float(r) for r in json.loads(path.read_text(encoding="utf-8"))["widest_radius_m"])
    if len(radii) != BARN_WORLD_COUNT:
        raise RuntimeError(f"{path}: must hold {BARN_WORLD_COUNT} radii, holds {len(radii)}")
    return radii


def barn_widest_radius(index: int) -> float:
    """The radius of the widest disk that can travel from BARN world ``index``'s start into its
    goal region, m: the world's narrowest passage (shipped data, from
    :func:`gpcbf_gym.worlds.widest_passage_radius` on a 0.025 m grid, within 0.018 m of the
    continuous value). Less the robot radius, it is the clearance that passage leaves to spare.

    :param index: the challenge's world index (0–299).
    :raises ValueError: ``index`` is not an integer in 0–299.
    """
    return _barn_passages()[check_barn_index(index)]


def barn_score(success: bool, time_s: float, path_length_m: float, k: float = 2.0) -> float:
    """The challenge's navigation metric: success · OT / clip(T, k·OT, 8·OT), OT = path length / 2 m/s.

    Any T ≤ k·OT scores the best, 1/k; any T ≥ 8·OT scores 1/8; a failure scores 0.

    :param success: the goal was reached within the time limit, without a collision.
    :param time_s: T, the episode's time, s.
    :param path_length_m: the world's A* path length, m (:func:`barn_path_length`).
    :param k: the clip's lower multiple: 2 is today's scale (best 0.5), 4 the older one (best 0.25).
    :raises ValueError: a negative or non-finite time, a non-positive path length, k outside (0, 8].
    """
    if not (math.isfinite(time_s) and time_s >= 0.0):
        raise ValueError(f"time_s must be a finite number >= 0, got {time_s!r}")
    if not (math.isfinite(path_length_m) and path_length_m > 0.0):
        raise ValueError(f"path_length_m must be a positive finite number, got {path_length_m!r}")
    if not (math.isfinite(k) and 0.0 < k <= 8.0):
        raise ValueError(f"k must be in (0, 8] (the clip is [k·OT, 8·OT]), got {k!r}")
    if not success:
        return 0.0
    optimal = path_length_m / BARN_OPTIMAL_SPEED
    return float(optimal / min(max(time_s, k * optimal), 8.0 * optimal))


@dataclass(frozen=True)
class BarnResult:
    """One BARN episode's outcome and its scores.

    :param world_index: the world, 0–299.
    :param success: the goal was reached within the time limit, without a collision.
    :param time_s: the episode's time, s.
    :param collided: the robot touched an obstacle.
    """

    world_index: int
    success: bool
    time_s: float
    collided: bool = False

    def __post_init__(self) -> None:
        check_barn_index(self.world_index)

    @property
    def path_length_m(self) -> float:
        """The world's A* path length, m."""
        return barn_path_length(self.world_index)

    @property
    def score(self) -> float:
        """The score on today's scale (k = 2, best 0.5)."""
        return barn_score(self.success, self.time_s, self.path_length_m, k=2.0)

    @property
    def score_k4(self) -> float:
        """The score on the older scale (k = 4, best 0.25)."""
        return barn_score(self.success, self.time_s, self.path_length_m, k=4.0)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON types: ``world_index``, ``success``, ``collided``, ``time_s``, ``path_length_m``,
        ``score``, ``score_k4``."""
        return {"world_index": int(self.world_index), "success": bool(self.success), "collided": bool(self.collided),
                "time_s": float(self.time_s), "path_length_m": self.path_length_m, "score": self.score,
                "score_k4": self.score_k4}


def is_barn_layout(obstacles: Sequence[Obstacle], atol: float = 1e-6) -> bool:
    """Whether ``obstacles`` are a BARN field: cylinders of radius 0.075 m only, on the BARN grid,
    with the full left, right and bottom walls every BARN world has.

    :param obstacles: the obstacles of a world (e.g. read from a Gazebo ``.world`` file).
    :param atol: tolerance on the radius and on the grid positions, m.
    """
    circles = [o for o in obstacles if isinstance(o, Circle)]
    if not circles or len(circles) != len(obstacles):
        return False
    radii = np.array([c.radius for c in circles])
    centres = np.array([c.center for c in circles], dtype=float)
    if np.any(np.abs(radii - BARN_CYLINDER_RADIUS_M) > atol):
        return False
    cells = np.rint((centres - (_GRID_X0, _GRID_Y0)) / _GRID_PITCH)
    if np.any(np.abs(centres - ((_GRID_X0, _GRID_Y0) + cells * _GRID_PITCH)) > atol):
        return False
    if np.any(cells < 0) or np.any(cells >= (_GRID_COLUMNS, _GRID_ROWS)):
        return False
    occupied = {(int(i), int(j)) for i, j in cells}
    walls = ({(0, j) for j in range(_GRID_ROWS)} | {(_GRID_COLUMNS - 1, j) for j in range(_GRID_ROWS)}
             | {(i, 0) for i in range(_GRID_COLUMNS)})
    return walls <= occupied


_RANGE = re.compile(r"(\d+)(?:-(\d+)(?::(\d+))?)?")


def parse_barn_indices(text: str) -> list[int]:
    """BARN world indices from text: ``"all"`` (0–299), ``"5"``, ``"0,30,60"``, a range ``"0-299"``
    (both ends included) or a strided range ``"0-299:6"`` (0, 6, …, 294: the challenge's every-6th
    local test set), or a comma-separated mix; ``"test"`` is that test set (:data:`BARN_TEST_INDICES`)
    and ``"train"`` the other 250 worlds (:data:`BARN_TRAIN_INDICES`). Returns them sorted, each once.

    :param text: the indices.
    :raises ValueError: malformed text or an index outside 0–299 (one line, naming the bad part).
    :raises TypeError: ``text`` is not a string.
    """
    if not isinstance(text, str):
        raise TypeError(f"BARN indices must be a string such as 'all', '5', '0,30,60' or '0-299:6', got {text!r}")
    named = {"all": range(BARN_WORLD_COUNT), "test": BARN_TEST_INDICES, "train": BARN_TRAIN_INDICES}
    if text.strip().lower() in named:
        return list(named[text.strip().lower()])
    last = BARN_WORLD_COUNT - 1
    out: set[int] = set()
    for part in text.split(","):
        m = _RANGE.fullmatch(part.strip())
        if m is None:
            raise ValueError(f"BARN indices {text!r}: cannot read {part.strip()!r}; write 'all', 'train', 'test', an index (5), a list "
                             f"(0,30,60), a range (0-{last}) or a strided range (0-{last}:6)")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        step = int(m.group(3)) if m.group(3) is not None else 1
        if hi > last:
            raise ValueError(f"BARN indices {text!r}: {hi} is outside 0–{last}")
        if lo > hi or step < 1:
            raise ValueError(f"BARN indices {text!r}: {part.strip()!r} is an empty range (write lo-hi:step with "
                             "lo <= hi and step >= 1)")
        out.update(range(lo, hi + 1, step))
    return sorted(out)
