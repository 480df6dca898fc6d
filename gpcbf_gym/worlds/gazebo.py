"""Read a Gazebo SDF world (``.world`` / ``.sdf``) as 2-D obstacles: what ``load_world`` builds a
``World`` from.

Every ``<model>`` is read as a static obstacle, whether or not it says ``<static>``: a model that
Gazebo would move (by physics or by a plugin) stands where the file puts it. Each ``<collision>``
of each of its ``<link>`` elements becomes, for ``<cylinder>`` geometry, a ``Circle`` (its
radius) and, for ``<box>`` geometry, a ``Box`` (its x and y size, turned by its yaw). Heights are dropped: every obstacle
stands on the ground. Nested models are read too.

Poses compose as SDF says: model ``<pose>`` ∘ link ``<pose>`` ∘ collision ``<pose>`` (each
"x y z roll pitch yaw", radians unless ``degrees="true"``, or "x y z qx qy qz qw" with
``rotation_format="quat_xyzw"``), each relative to its parent. A world's ``<state>`` section
(which Gazebo applies when it loads the world, and writes when it saves one) gives a model's
pose where it has one: that pose is the authoritative one, the ``<model>``'s own is the fallback.
(In the BARN worlds both agree.) The state's link poses are world poses that follow the model
for a static model, so they are not read. A composed pose whose roll or pitch tips a cylinder or
box over (its axis more than 1 mrad off vertical; upside down is upright) has no 2-D footprint
of its kind and is an error, as is a pose relative to a named frame (``relative_to``).

Ignored: ``<plane>`` geometry (the ground; a plane that is not horizontal is an error), empty
geometry, visuals, lights, physics, scene, GUI, plugins, and the ``<include>`` of Gazebo's stock
``model://sun`` and ``model://ground_plane``. Any other collision geometry (mesh, sphere, capsule,
ellipsoid, polyline, heightmap, …), any other ``<include>`` (its model is not in the file),
``<actor>`` and ``<population>`` raise ``WorldFileError`` naming the file, the model and what
was found, as do malformed XML and a file with no obstacle.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Optional

import numpy as np

from .errors import WorldFileError
from .world import Box, Circle, Obstacle

__all__ = ["read_sdf_obstacles"]

#: A cylinder or box whose axis is tipped more than this off vertical has no 2-D footprint, rad.
_MAX_TILT = 1e-3
#: ``<include>`` URIs of Gazebo's stock models that are no obstacles.
_HARMLESS_INCLUDES = ("model://sun", "model://ground_plane")
_IGNORED_GEOMETRY = ("plane", "empty")


def read_sdf_obstacles(path: str | Path) -> tuple[Obstacle, ...]:
    """The cylinders and boxes of an SDF world file as 2-D obstacles (``Circle``, ``Box``), in file order.

    :param path: a ``.world`` or ``.sdf`` file.
    :raises WorldFileError: the file cannot be read, is not SDF, holds geometry or elements this
        reader cannot turn into obstacles (see the module docstring), or holds no obstacle.
    """
    path = Path(path)
    source = str(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise WorldFileError(f"{source}: cannot read world file ({exc})") from exc
    except ET.ParseError as exc:
        raise WorldFileError(f"{source}: invalid XML ({exc})") from None
    if root.tag != "sdf":
        raise WorldFileError(f"{source}: not an SDF file (root element <{root.tag}>, expected <sdf>)")
    worlds = root.findall("world")
    if len(worlds) > 1:
        raise WorldFileError(f"{source}: holds {len(worlds)} <world> elements; a world file holds one")
    container = worlds[0] if worlds else root  # a model file: <sdf><model>…
    states = {m.get("name"): m for s in container.findall("state") for m in s.findall("model")}
    obstacles: list[Obstacle] = []
    for child in container:
        if child.tag == "model":
            _read_model(child, np.eye(4), states.get(child.get("name")), "", source, obstacles)
        elif child.tag == "include":
            _check_include(child, "", source)
        elif child.tag in ("actor", "population"):
            raise WorldFileError(f"{source}: has an <{child.tag}> ({child.get('name') or 'unnamed'}), which the loader "
                                 "cannot read; only static <model>s of cylinders and boxes")
    if not obstacles:
        raise WorldFileError(f"{source}: no obstacles (no model with cylinder or box collision geometry)")
    return tuple(obstacles)


def _check_include(include: ET.Element, scope: str, source: str) -> None:
    uri = (include.findtext("uri") or "").strip()
    if uri.rstrip("/") not in _HARMLESS_INCLUDES:
        where = f" in model '{scope}'" if scope else ""
        raise WorldFileError(f"{source}: includes {uri or 'a model without <uri>'}{where}, whose geometry is not in the "
                             "file; paste the model's <model> element in place of the <include>")


def _read_model(model: ET.Element, parent: np.ndarray, state: Optional[ET.Element], scope: str, source: str,
                out: list[Obstacle]) -> None:
    name = f"{scope}::{model.get('name', '')}" if scope else model.get("name", "unnamed")
    state_pose = state.find("pose") if state is not None else None
    pose_elem = state_pose if state_pose is not None else model.find("pose")
    if state is not None:
        scale = _numbers(state.findtext("scale") or "1 1 1", 3, f"model '{name}' state scale", source)
        if any(abs(s - 1.0) > 1e-9 for s in scale):
            raise WorldFileError(f"{source}: model '{name}' is scaled by {list(scale)} in <state>; scaled models are "
                                 "not supported")
    frame = parent @ _pose(pose_elem, f"model '{name}' pose", source)
    for link in model.findall("link"):
        link_frame = frame @ _pose(link.find("pose"), f"model '{name}' link '{link.get('name')}' pose", source)
        for collision in link.findall("collision"):
            what = f"model '{name}' link '{link.get('name')}' collision '{collision.get('name')}'"
            ob = _obstacle(collision, link_frame @ _pose(collision.find("pose"), f"{what} pose", source), what, source)
            if ob is not None:
                out.append(ob)
    nested_states = {m.get("name"): m for m in state.findall("model")} if state is not None else {}
    for sub in model.findall("model"):
        _read_model(sub, frame, nested_states.get(sub.get("name")), name, source, out)
    for include in model.findall("include"):
        _check_include(include, name, source)


def _obstacle(collision: ET.Element, frame: np.ndarray, what: str, source: str) -> Optional[Obstacle]:
    geometry = collision.find("geometry")
    shapes = [] if geometry is None else list(geometry)
    if not shapes:
        return None
    shape = shapes[0]
    if shape.tag in _IGNORED_GEOMETRY:
        if shape.tag == "plane":
            normal = np.asarray(_numbers(shape.findtext("normal") or "0 0 1", 3, f"{what} plane normal", source))
            world_normal = frame[:3, :3] @ normal
            if abs(world_normal[2]) < math.cos(_MAX_TILT) * np.linalg.norm(world_normal):
                raise WorldFileError(f"{source}: {what} is a plane that is not horizontal (normal "
                                     f"{np.round(world_normal, 6).tolist()}); only a ground plane is supported")
        return None
    if shape.tag not in ("cylinder", "box"):
        raise WorldFileError(f"{source}: {what} has {shape.tag} geometry, which the loader cannot read "
                             "(supported: cylinder, box; plane is taken as the ground)")
    rot = frame[:3, :3]
    tilt = math.acos(min(1.0, abs(float(rot[2, 2]))))
    if tilt > _MAX_TILT:
        raise WorldFileError(f"{source}: {what}: its {shape.tag} is tipped {math.degrees(tilt):.3g}° off vertical by "
                             "roll/pitch, and has no 2-D footprint; only upright cylinders and boxes are supported")
    center = (float(frame[0, 3]), float(frame[1, 3]))
    if shape.tag == "cylinder":
        radius = _numbers(shape.findtext("radius") or "", 1, f"{what} cylinder radius", source)[0]
        if radius <= 0.0:
            raise WorldFileError(f"{source}: {what} cylinder radius must be positive, got {radius}")
        return Circle(center, radius)
    size = _numbers(shape.findtext("size") or "", 3, f"{what} box size", source)
    if min(size) <= 0.0:
        raise WorldFileError(f"{source}: {what} box size must be positive, got {list(size)}")
    yaw = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
    return Box(center, (size[0], size[1]), yaw)


def _numbers(text: str, n: int, what: str, source: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise WorldFileError(f"{source}: {what} must be {n} numbers, got {text.strip()!r}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise WorldFileError(f"{source}: {what} must be {n} finite numbers, got {text.strip()!r}")
    return values


def _pose(elem: Optional[ET.Element], what: str, source: str) -> np.ndarray:
    """The 4 × 4 transform of a ``<pose>`` (identity when absent or empty), relative to its parent."""
    if elem is None or not (elem.text or "").strip():
        return np.eye(4)
    frame = elem.get("relative_to") or elem.get("frame")
    if frame:
        raise WorldFileError(f"{source}: {what} is relative to frame {frame!r}; only poses relative to their parent "
                             "are supported")
    quaternion = elem.get("rotation_format", "euler_rpy") == "quat_xyzw"
    values = _numbers(elem.text or "", 7 if quaternion else 6, what, source)
    out = np.eye(4)
    out[:3, 3] = values[:3]
    if quaternion:
        norm = float(np.linalg.norm(values[3:]))
        if norm == 0.0:
            raise WorldFileError(f"{source}: {what} has a zero quaternion, {(elem.text or '').strip()!r}")
        qx, qy, qz, qw = np.asarray(values[3:]) / norm
        out[:3, :3] = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                       [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                       [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
        return out
    roll, pitch, yaw = (math.radians(v) for v in values[3:]) if elem.get("degrees") == "true" else values[3:]
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    # SDF's roll-pitch-yaw: about the fixed x, then y, then z axes, R = Rz(yaw) Ry(pitch) Rx(roll)
    out[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                   [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                   [-sp, cp * sr, cp * cr]]
    return out
