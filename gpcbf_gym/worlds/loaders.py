"""Load a ``World`` from a file: our YAML/JSON world schema, a ROS ``map_server`` map, or a
Gazebo SDF world.

World file schema (YAML or JSON; see docs/design.md, "The environments")::

    name: my-room
    bounds: [xmin, ymin, xmax, ymax]        # walls are added on the boundary
    start: [x, y, theta]
    goals: [[x, y], [x, y]]
    goal_radius: 0.3                        # optional
    obstacles:
      - {type: circle,  center: [x, y], radius: r}
      - {type: box,     center: [x, y], size: [w, h], angle: 0.0}
      - {type: polygon, points: [[x, y], [x, y], [x, y]]}

A ROS ``map_server`` YAML (keys ``image``, ``resolution``, ``origin``, ``negate``,
``occupied_thresh``) is recognised by its ``image`` key. Occupied pixels become axis-aligned
boxes (runs of pixels merged into rectangles to keep the obstacle count down); the map extent
becomes the bounds. map_server files carry no start or goals, so the YAML must add ``start`` and
``goals`` keys (ignored by ROS), or ``load_world`` must be given them.

A Gazebo SDF world (``.world`` or ``.sdf``) is read by :mod:`gpcbf_gym.worlds.gazebo`: its models'
cylinders and boxes become the obstacles (see there for what is read and what is refused). SDF
carries no start or goals, so ``load_world`` must be given them, except for a BARN world
(:func:`gpcbf_gym.worlds.barn.is_barn_layout`), which gets the BARN rules: start, goal, 1 m
tolerance and bounds. Otherwise the bounds are the obstacles' extent with the start and goals,
plus :data:`SDF_MARGIN` on every side.

Every malformed input raises ``WorldFileError`` naming the file and the offending field.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .barn import BARN_BOUNDS, BARN_GOAL, BARN_GOAL_TOLERANCE_M, BARN_START, is_barn_layout
from .errors import WorldFileError
from .gazebo import read_sdf_obstacles
from .world import Box, Circle, Obstacle, Polygon, World

__all__ = ["WorldFileError", "load_world", "world_from_dict", "world_to_dict", "load_map_server", "load_sdf_world",
           "occupancy_to_boxes", "SDF_MARGIN"]

#: Free margin around an SDF world's obstacles, start and goals, m: room for the robot disk
#: (0.33 m) to drive round the outermost obstacle.
SDF_MARGIN: float = 1.0


def _yaml_problem(exc: Exception) -> str:
    """A YAML error in one line: what went wrong and where (line, column; 1-based)."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem is None:
        return " ".join(str(exc).split())
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}"


def _read_mapping(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldFileError(f"{path}: cannot read world file ({exc})") from exc
    except UnicodeDecodeError as exc:  # an image or other binary file given where a world file goes
        raise WorldFileError(f"{path}: not a text world file (byte {exc.object[exc.start]:#04x} at offset {exc.start} "
                             "is not UTF-8); a world file is YAML, JSON or a map_server YAML") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise WorldFileError(f"{path}: invalid JSON ({exc})") from exc
    else:
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise WorldFileError(f"{path}: invalid YAML ({_yaml_problem(exc)})") from exc
    if not isinstance(data, dict):
        raise WorldFileError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


def load_world(path: str | Path, *, start: Sequence[float] | None = None, goals: Sequence[Sequence[float]] | None = None) -> World:
    """Load a world file (``.yaml``/``.yml``/``.json``), a ROS map_server YAML or a Gazebo SDF world
    (``.world``/``.sdf``).

    :param path: the file.
    :param start: override (or, for map_server maps and SDF worlds, supply) the start pose ``(x, y, θ)``.
    :param goals: override (or supply) the goal sequence.
    """
    path = Path(path)
    if path.suffix.lower() in (".world", ".sdf"):
        return load_sdf_world(path, start=start, goals=goals)
    data = _read_mapping(path)
    if start is not None:
        data["start"] = list(start)
    if goals is not None:
        data["goals"] = [list(g) for g in goals]
    if "image" in data:
        return load_map_server(path, data)
    return world_from_dict(data, source=str(path))


# --- field parsing -----------------------------------------------------------------------------
def _numbers(value: Any, n: int | None, field: str, source: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
        want = f"a list of {n} numbers" if n is not None else "a list of numbers"
        raise WorldFileError(f"{source}: field '{field}' must be {want}, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise WorldFileError(f"{source}: field '{field}' must contain numbers only, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise WorldFileError(f"{source}: field '{field}' must be finite, got {value!r}")
    return out


def _number(value: Any, field: str, source: str, positive: bool = False) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise WorldFileError(f"{source}: field '{field}' must be a number, got {value!r}") from None
    if not math.isfinite(out) or (positive and out <= 0):
        raise WorldFileError(f"{source}: field '{field}' must be a {'positive ' if positive else ''}finite number, got {value!r}")
    return out


def _require(data: dict, key: str, source: str) -> Any:
    if key not in data:
        raise WorldFileError(f"{source}: missing required field '{key}'")
    return data[key]


def _obstacle(spec: Any, i: int, source: str):
    where = f"obstacles[{i}]"
    if not isinstance(spec, dict):
        raise WorldFileError(f"{source}: field '{where}' must be a mapping, got {spec!r}")
    kind = spec.get("type")
    allowed = {"circle": {"center", "radius"}, "box": {"center", "size", "angle"}, "polygon": {"points"}}.get(kind)
    if allowed is not None and set(spec) - allowed - {"type"}:
        raise WorldFileError(f"{source}: unknown field(s) {sorted(set(spec) - allowed - {'type'})} in '{where}' "
                             f"(a {kind} takes {sorted(allowed)})")
    if kind == "circle":
        center = _numbers(_require(spec, "center", f"{source}: {where}"), 2, f"{where}.center", source)
        radius = _number(_require(spec, "radius", f"{source}: {where}"), f"{where}.radius", source, positive=True)
        return Circle(center, radius)
    if kind == "box":
        center = _numbers(_require(spec, "center", f"{source}: {where}"), 2, f"{where}.center", source)
        size = _numbers(_require(spec, "size", f"{source}: {where}"), 2, f"{where}.size", source)
        if min(size) <= 0:
            raise WorldFileError(f"{source}: field '{where}.size' must be positive, got {list(size)}")
        angle = _number(spec.get("angle", 0.0), f"{where}.angle", source)
        return Box(center, size, angle)
    if kind == "polygon":
        pts = _require(spec, "points", f"{source}: {where}")
        if not isinstance(pts, (list, tuple)) or len(pts) < 3:
            raise WorldFileError(f"{source}: field '{where}.points' must list at least 3 points, got {pts!r}")
        points = tuple(_numbers(p, 2, f"{where}.points[{j}]", source) for j, p in enumerate(pts))
        try:  # Polygon checks the rest (distinct points, area, simple)
            return Polygon(points)
        except ValueError as exc:
            raise WorldFileError(f"{source}: field '{where}.points': {exc}") from None
    raise WorldFileError(f"{source}: field '{where}.type' must be one of circle, box, polygon; got {kind!r}")


def world_from_dict(data: dict, source: str = "<dict>") -> World:
    """Build a ``World`` from a parsed world-file mapping (schema in the module docstring)."""
    known = {"name", "bounds", "start", "goals", "obstacles", "goal_radius"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise WorldFileError(f"{source}: unknown field(s) {unknown}; expected a subset of {sorted(known)}")
    name = str(data.get("name", Path(source).stem))
    bounds = _numbers(_require(data, "bounds", source), 4, "bounds", source)
    if not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
        raise WorldFileError(f"{source}: field 'bounds' must satisfy xmax > xmin and ymax > ymin, got {list(bounds)}")
    start = _numbers(_require(data, "start", source), 3, "start", source)
    goals_raw = _require(data, "goals", source)
    if not isinstance(goals_raw, (list, tuple)) or len(goals_raw) == 0:
        raise WorldFileError(f"{source}: field 'goals' must be a non-empty list of [x, y], got {goals_raw!r}")
    goals = tuple(_numbers(g, 2, f"goals[{i}]", source) for i, g in enumerate(goals_raw))
    obs_raw = data.get("obstacles", []) or []
    if not isinstance(obs_raw, (list, tuple)):
        raise WorldFileError(f"{source}: field 'obstacles' must be a list, got {obs_raw!r}")
    obstacles = tuple(_obstacle(o, i, source) for i, o in enumerate(obs_raw))
    goal_radius = _number(data.get("goal_radius", 0.3), "goal_radius", source, positive=True)
    try:
        world = World(name=name, bounds=bounds, start=start, goals=goals, obstacles=obstacles, goal_radius=goal_radius)
    except ValueError as exc:  # World checks the start and goals (inside the bounds, start clear)
        raise WorldFileError(f"{source}: {exc}") from None
    _check_goals_clear(world, source)
    return world


def _check_goals_clear(world: World, source: str) -> None:
    if world.obstacles:
        d = world.signed_distance(np.asarray(world.goals, float), include_walls=False)
        for i in np.flatnonzero(d <= 0.0):
            raise WorldFileError(f"{source}: field 'goals[{i}]' = {list(world.goals[i])} lies inside an obstacle")


def world_to_dict(world: World) -> dict:
    """The inverse of ``world_from_dict`` (for saving a world as YAML/JSON)."""
    obs = [ob.to_dict() for ob in world.obstacles]
    return {
        "name": world.name,
        "bounds": list(world.bounds),
        "start": list(world.start),
        "goals": [list(g) for g in world.goals],
        "goal_radius": world.goal_radius,
        "obstacles": obs,
    }


# --- ROS map_server ------------------------------------------------------------------------------
def occupancy_to_boxes(occupied: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a boolean image with axis-aligned rectangles ``(row0, col0, rows, cols)``.

    Each row is split into runs of occupied pixels; a run continues the rectangle above it when
    it spans exactly the same columns. Exact cover, no overlaps.
    """
    occupied = np.asarray(occupied, dtype=bool)
    open_rects: dict[tuple[int, int], list[int]] = {}  # (col0, col1) -> [row0, rows]
    done: list[tuple[int, int, int, int]] = []
    for r in range(occupied.shape[0]):
        row = np.concatenate([[False], occupied[r], [False]])
        edges = np.flatnonzero(row[1:] != row[:-1])
        runs = set(zip(edges[0::2].tolist(), edges[1::2].tolist()))
        for key in list(open_rects):
            if key not in runs:
                r0, n = open_rects.pop(key)
                done.append((r0, key[0], n, key[1] - key[0]))
        for key in runs:
            if key in open_rects:
                open_rects[key][1] += 1
            else:
                open_rects[key] = [r, 1]
    for key, (r0, n) in open_rects.items():
        done.append((r0, key[0], n, key[1] - key[0]))
    return sorted(done)


def _read_image(path: Path, source: str) -> np.ndarray:
    try:
        from PIL import Image
    except ImportError as exc:  # pillow is a runtime dependency; keep the message useful anyway
        raise WorldFileError(f"{source}: reading map images needs pillow (pip install pillow)") from exc
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"), dtype=float)
    except (OSError, ValueError) as exc:
        raise WorldFileError(f"{source}: field 'image' = {str(path)!r} cannot be read as an image ({exc})") from exc


def load_map_server(path: str | Path, data: dict | None = None) -> World:
    """Load a ROS map_server map (YAML + PGM/PNG) as a ``World`` of box obstacles.

    Occupancy follows map_server's ``mode``: in "trinary" (the default) and "scale",
    p = (255 − pixel)/255 (or pixel/255 with ``negate: 1``) and a pixel is an obstacle when
    p > ``occupied_thresh``; in "raw" the pixel value is the occupancy (0–100) and a pixel is an
    obstacle when it exceeds 100·``occupied_thresh``. Unknown space counts as
    free (the robot's LiDAR, not the map, decides what is there).
    """
    path = Path(path)
    source = str(path)
    data = _read_mapping(path) if data is None else data
    image = _require(data, "image", source)
    if not isinstance(image, str):
        raise WorldFileError(f"{source}: field 'image' must be a file name, got {image!r}")
    resolution = _number(_require(data, "resolution", source), "resolution", source, positive=True)
    origin = _numbers(_require(data, "origin", source), 3, "origin", source)
    if abs(origin[2]) > 1e-9:
        raise WorldFileError(f"{source}: field 'origin' has yaw {origin[2]}; only yaw = 0 maps are supported")
    negate = data.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise WorldFileError(f"{source}: field 'negate' must be 0 or 1, got {negate!r}")
    mode = data.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise WorldFileError(f"{source}: field 'mode' must be trinary, scale or raw, got {mode!r}")
    occ_thresh = _number(data.get("occupied_thresh", 0.65), "occupied_thresh", source)
    if not 0.0 <= occ_thresh <= 1.0:
        raise WorldFileError(f"{source}: field 'occupied_thresh' must be in [0, 1], got {occ_thresh}")
    img_path = Path(image) if Path(image).is_absolute() else path.parent / image
    pixels = _read_image(img_path, source)
    if mode == "raw":  # the pixel is the occupancy value itself (0–100; others, e.g. 255, unknown)
        occupied = (pixels > 100.0 * occ_thresh) & (pixels <= 100.0)
    else:  # trinary and scale threshold the same p for "occupied"
        p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
        occupied = p > occ_thresh
    h, w = occupied.shape
    x0, y0 = origin[0], origin[1]
    boxes = []
    for r0, c0, nr, nc in occupancy_to_boxes(occupied):
        # image row 0 is the top of the map (largest y)
        cx = x0 + (c0 + 0.5 * nc) * resolution
        cy = y0 + (h - r0 - 0.5 * nr) * resolution
        boxes.append(Box((cx, cy), (nc * resolution, nr * resolution)))
    spec = {
        "name": data.get("name", path.stem),
        "bounds": [x0, y0, x0 + w * resolution, y0 + h * resolution],
        "start": _require(data, "start", source) if "start" in data else _missing_pose(source),
        "goals": _require(data, "goals", source) if "goals" in data else _missing_goals(source),
        "goal_radius": data.get("goal_radius", 0.3),
    }
    return _with_obstacles(world_from_dict(spec, source=source), boxes, source)


def _with_obstacles(world: World, obstacles: Sequence[Obstacle], source: str) -> World:
    """``world`` with ``obstacles``, checked as a world file's are (start and goals clear of them)."""
    from dataclasses import replace

    try:
        world = replace(world, obstacles=tuple(obstacles))
    except ValueError as exc:  # a start inside an obstacle
        raise WorldFileError(f"{source}: {exc}") from None
    _check_goals_clear(world, source)
    return world


# --- Gazebo SDF ----------------------------------------------------------------------------------
def load_sdf_world(path: str | Path, *, start: Sequence[float] | None = None,
                   goals: Sequence[Sequence[float]] | None = None) -> World:
    """Load a Gazebo SDF world (``.world``/``.sdf``) of cylinders and boxes as a ``World``.

    :param path: the file (read by :func:`gpcbf_gym.worlds.gazebo.read_sdf_obstacles`).
    :param start: the start pose ``(x, y, θ)``; needed unless the world is a BARN world.
    :param goals: the goal sequence; needed unless the world is a BARN world.
    :raises WorldFileError: the file is malformed or holds what the reader refuses, or the start
        or goals are missing (not a BARN world) or lie inside an obstacle.
    """
    path = Path(path)
    source = str(path)
    obstacles = read_sdf_obstacles(path)
    barn = is_barn_layout(obstacles)
    if not barn and (start is None or goals is None):
        missing = " and ".join(k for k, v in (("start", start), ("goals", goals)) if v is None)
        raise WorldFileError(f"{source}: an SDF world carries no start or goals; give load_world(path, start=[x, y, "
                             f"theta], goals=[[x, y], ...]) (missing: {missing})")
    spec: dict[str, Any] = {
        "name": path.stem,
        "start": list(BARN_START if start is None else start),
        "goals": [list(BARN_GOAL)] if goals is None else [list(g) for g in goals],
        "goal_radius": BARN_GOAL_TOLERANCE_M if barn else 0.3,
    }
    if not spec["goals"]:
        raise WorldFileError(f"{source}: field 'goals' must be a non-empty list of [x, y], got {goals!r}")
    spec["bounds"] = _sdf_bounds(obstacles, spec, source, BARN_BOUNDS if barn else None)
    return _with_obstacles(world_from_dict(spec, source=source), obstacles, source)


def _sdf_bounds(obstacles: Sequence[Obstacle], spec: dict, source: str,
                preset: tuple[float, float, float, float] | None) -> list[float]:
    """``preset`` when it holds the start and goals, else the extent of the obstacles, start and
    goals plus ``SDF_MARGIN``."""
    start = _numbers(spec["start"], 3, "start", source)
    goals = [_numbers(g, 2, f"goals[{i}]", source) for i, g in enumerate(spec["goals"])]
    points = np.array([start[:2], *goals], dtype=float)
    if preset is not None:
        xmin, ymin, xmax, ymax = preset
        if np.all((points[:, 0] > xmin) & (points[:, 0] < xmax) & (points[:, 1] > ymin) & (points[:, 1] < ymax)):
            return list(preset)
    corners = [points] + [ob.bounding_box() for ob in obstacles]
    every = np.concatenate(corners)
    lo, hi = every.min(axis=0) - SDF_MARGIN, every.max(axis=0) + SDF_MARGIN
    return [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]


def _missing_pose(source: str):
    raise WorldFileError(f"{source}: missing required field 'start' (map_server maps need an added 'start: [x, y, theta]' key, or load_world(path, start=...))")


def _missing_goals(source: str):
    raise WorldFileError(f"{source}: missing required field 'goals' (map_server maps need an added 'goals: [[x, y], ...]' key, or load_world(path, goals=...))")
