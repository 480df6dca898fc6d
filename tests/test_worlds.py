"""Worlds: the built-ins as the paper describes them, goal reachability, file loaders and their errors."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import ndimage

from gpcbf_gym.envs.lidar import RayCaster
from gpcbf_gym.worlds import (
    JACKAL_RADIUS,
    Box,
    Circle,
    Polygon,
    World,
    WorldFileError,
    get_world,
    list_worlds,
    load_world,
    simple_nav,
    simple_nav_hw,
    warehouse,
    world_to_dict,
)
from gpcbf_gym.worlds.loaders import occupancy_to_boxes

DATA = Path(__file__).resolve().parents[1] / "gpcbf_gym" / "worlds" / "data"


def _reachable(world: World, res: float, margin: float = 0.05):
    """Flood fill of {clearance > margin} on a grid; returns which goals connect to the start."""
    xmin, ymin, xmax, ymax = world.bounds
    xs = np.arange(xmin + res / 2, xmax, res)
    ys = np.arange(ymin + res / 2, ymax, res)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = world.clearance(np.stack([X, Y], -1)) > margin
    labels, _ = ndimage.label(free)  # 4-connectivity: no diagonal squeezing between obstacles

    def cell(p):
        return labels[int((p[0] - xmin) / res), int((p[1] - ymin) / res)]

    start = cell(world.start)
    assert start != 0, f"{world.name}: start is not in free space"
    return [cell(g) == start for g in world.goals]


@pytest.mark.parametrize("name, res", [("simplenav", 0.05), ("simplenavhw", 0.05), ("warehouse", 0.1)])
def test_every_builtin_goal_is_reachable_by_the_footprint(name, res):
    world = get_world(name)
    ok = _reachable(world, res)
    assert all(ok), f"{world.name}: goals {[i for i, r in enumerate(ok) if not r]} unreachable"


@pytest.mark.parametrize("path", ["simple_room.yaml", "ros_map.yaml"])
def test_sample_file_goals_are_reachable(path):
    assert all(_reachable(load_world(DATA / path), 0.05))


def test_flood_fill_detects_a_blocked_goal():
    """The reachability check can fail: a wall across the room cuts off the goal."""
    world = World("cut", (0, 0, 10, 10), (1, 1, 0), ((8, 8),), (Box((5, 5), (0.2, 10.0)),))
    assert _reachable(world, 0.05) == [False]
    # a gap narrower than the robot's diameter also blocks it
    world = World("gap", (0, 0, 10, 10), (1, 1, 0), ((8, 8),), (Box((5, 2.4), (0.2, 4.8)), Box((5, 7.65), (0.2, 4.7))))
    assert _reachable(world, 0.05) == [False]


def test_builtins_match_the_paper():
    w = simple_nav()
    assert w.size == (10.0, 10.0) and len(w.goals) == 5
    assert len(w.obstacles) == 4 and all(isinstance(o, Circle) for o in w.obstacles)
    w = simple_nav_hw()
    assert len(w.goals) == 6 and len(w.obstacles) == 5 and all(isinstance(o, Box) for o in w.obstacles)
    w = warehouse()
    assert w.size == (30.0, 50.0) and len(w.goals) == 9
    assert any(isinstance(o, Circle) for o in w.obstacles)  # pillars
    assert sum(isinstance(o, Box) and max(o.size) >= 10 for o in w.obstacles) >= 10  # shelving rows


def _boundary_points(ob, n=400):
    if isinstance(ob, Circle):
        return ob.vertices(n)
    v = ob.vertices()
    t = np.linspace(0, 1, n // len(v), endpoint=False)[:, None]
    return np.concatenate([a + t * (b - a) for a, b in zip(v, np.roll(v, -1, 0))])


def test_warehouse_corridors_are_at_least_1p5_m():
    w = warehouse()
    for i, ob in enumerate(w.obstacles):
        others = World("o", w.bounds, w.start, w.goals, tuple(o for j, o in enumerate(w.obstacles) if j != i))
        gap = others.signed_distance(_boundary_points(ob)).min()
        assert gap >= 1.5 - 1e-9, f"obstacle {i} ({ob}) is {gap:.2f} m from its neighbour"


def test_warehouse_has_goals_hidden_behind_shelving():
    w = warehouse()
    caster = RayCaster(w)
    start = np.array(w.start[:2])
    hidden = 0
    for g in np.asarray(w.goals):
        d = np.linalg.norm(g - start)
        dist, _ = caster.cast(start, np.array([np.arctan2(*(g - start)[::-1])]), 100.0)
        hidden += dist[0] < d
    assert hidden >= 3


def test_goals_and_start_clear_of_obstacles():
    for name in list_worlds():
        w = get_world(name)
        pts = np.array([w.start[:2], *w.goals])
        assert np.all(w.clearance(pts) > 0.2), name


def test_get_world_names():
    assert get_world("SimpleNav") == get_world("simple_nav") == simple_nav()
    assert get_world("simple-nav-hw").name == "SimpleNavHW"
    with pytest.raises(KeyError, match="warehouse"):
        get_world("nope")


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_world_file_round_trip(tmp_path, suffix):
    for world in (simple_nav(), simple_nav_hw(), load_world(DATA / "simple_room.yaml")):
        d = world_to_dict(world)
        path = tmp_path / f"w{suffix}"
        path.write_text(json.dumps(d) if suffix == ".json" else yaml.safe_dump(d))
        assert load_world(path) == world


def _write(tmp_path, data, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if isinstance(data, dict) else data)
    return p


GOOD = {"name": "r", "bounds": [0, 0, 5, 5], "start": [1, 1, 0], "goals": [[4, 4]], "obstacles": [{"type": "circle", "center": [2, 2], "radius": 0.5}]}


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"bounds": None}, "bounds"),
        ({"bounds": [0, 0, 5]}, "bounds"),
        ({"bounds": [5, 0, 0, 5]}, "bounds"),
        ({"start": [1, 1]}, "start"),
        ({"goals": []}, "goals"),
        ({"goals": [[4, "x"]]}, "goals[0]"),
        ({"goals": [[40, 4]]}, "goals[0]"),
        ({"obstacles": [{"type": "hexagon"}]}, "obstacles[0].type"),
        ({"obstacles": [{"type": "circle", "center": [2, 2]}]}, "radius"),
        ({"obstacles": [{"type": "circle", "center": [2, 2], "radius": -1}]}, "obstacles[0].radius"),
        ({"obstacles": [{"type": "box", "center": [2, 2], "size": [1, 0]}]}, "obstacles[0].size"),
        ({"obstacles": [{"type": "polygon", "points": [[0, 0], [1, 1]]}]}, "obstacles[0].points"),
        ({"colour": "red"}, "colour"),
        ({"obstacles": [{"type": "box", "center": [2, 2], "size": [1, 1], "angel": 0.8}]}, "angel"),  # typo
        ({"obstacles": [{"type": "circle", "center": [2, 2], "radius": 0.5, "size": [1, 1]}]}, "size"),
        ({"obstacles": [{"type": "polygon", "points": [[1, 1], [3, 3], [3, 1], [1, 3]]}]}, "obstacles[0].points"),  # bowtie
        ({"start": [2, 2, 0]}, "start"),  # inside the circle
        ({"goals": [[4, 4], [2.2, 2]]}, "goals[1]"),  # inside the circle
    ],
)
def test_malformed_world_files_name_field_and_file(tmp_path, patch, field):
    data = {**GOOD, **patch}
    data = {k: v for k, v in data.items() if v is not None}
    path = _write(tmp_path, data)
    with pytest.raises(WorldFileError) as err:
        load_world(path)
    assert field in str(err.value) and str(path) in str(err.value)


def test_unparseable_files(tmp_path):
    for name, text in [("a.yaml", "bounds: [0, 0\n"), ("b.json", "{nope"), ("c.yaml", "- just\n- a list\n")]:
        p = _write(tmp_path, text, name)
        with pytest.raises(WorldFileError, match=str(p)):
            load_world(p)
    with pytest.raises(WorldFileError, match="missing.yaml"):
        load_world(tmp_path / "missing.yaml")


def test_map_server_map_matches_its_pixels():
    meta = yaml.safe_load((DATA / "ros_map.yaml").read_text())
    world = load_world(DATA / "ros_map.yaml")
    from PIL import Image

    img = np.asarray(Image.open(DATA / meta["image"]), dtype=float)
    occ = (255.0 - img) / 255.0 > meta["occupied_thresh"]
    h, w = occ.shape
    res, (x0, y0, _) = meta["resolution"], meta["origin"]
    assert world.bounds == pytest.approx((x0, y0, x0 + w * res, y0 + h * res))
    rows, cols = np.mgrid[0:h, 0:w]
    centres = np.stack([x0 + (cols + 0.5) * res, y0 + (h - rows - 0.5) * res], -1)
    inside = World("o", world.bounds, world.start, world.goals, world.obstacles).signed_distance(centres, include_walls=False) < 0
    np.testing.assert_array_equal(inside, occ)
    assert len(world.obstacles) < occ.sum() / 20  # runs merged into rectangles


def test_map_server_negate_and_missing_fields(tmp_path):
    from PIL import Image

    img = np.full((20, 30), 254, np.uint8)
    img[5:10, 10:20] = 0
    Image.fromarray(255 - img).save(tmp_path / "m.pgm")  # negated image: occupied is white
    base = {"image": "m.pgm", "resolution": 0.2, "origin": [1.0, 2.0, 0.0], "negate": 1, "occupied_thresh": 0.65, "start": [1.5, 2.5, 0], "goals": [[6.5, 5.5]]}
    world = load_world(_write(tmp_path, base, "m.yaml"))
    assert len(world.obstacles) == 1
    (ob,) = world.obstacles
    assert ob.center == pytest.approx((1.0 + 15 * 0.2, 2.0 + (20 - 7.5) * 0.2)) and ob.size == pytest.approx((2.0, 1.0))
    for drop, field in [("resolution", "resolution"), ("goals", "goals"), ("start", "start")]:
        p = _write(tmp_path, {k: v for k, v in base.items() if k != drop}, f"no_{drop}.yaml")
        with pytest.raises(WorldFileError, match=field):
            load_world(p)
    p = _write(tmp_path, {**base, "image": "nothere.pgm"}, "noimg.yaml")
    with pytest.raises(WorldFileError, match="image"):
        load_world(p)
    # start/goals may come from the caller instead
    p = _write(tmp_path, {k: v for k, v in base.items() if k not in ("start", "goals")}, "bare.yaml")
    assert load_world(p, start=[1.5, 2.5, 0.0], goals=[[6.5, 5.5]]).goals == ((6.5, 5.5),)


def test_occupancy_to_boxes_is_an_exact_cover():
    rng = np.random.default_rng(0)
    img = rng.random((40, 50)) < 0.3
    img[10:30, 5:25] = True
    cover = np.zeros(img.shape, int)
    rects = occupancy_to_boxes(img)
    for r0, c0, nr, nc in rects:
        cover[r0 : r0 + nr, c0 : c0 + nc] += 1
    np.testing.assert_array_equal(cover, img.astype(int))
    assert len(rects) < img.sum()


@pytest.mark.parametrize("make", [
    lambda: World("w", (0, 0, 5, 5), (float("nan"), 1, 0), ((4, 4),)),
    lambda: World("w", (0, 0, 5, 5), (1, 1, 0), ((float("nan"), 4),)),
    lambda: World("w", (0, 0, float("inf"), 5), (1, 1, 0), ((4, 4),)),
    lambda: World("w", (0, 0, 5, 5), (1, 1, 0), ((4, 4),), goal_radius=float("nan")),
    lambda: World("w", (0, 0, 5, 5), (1, 1, 0), ((4, 4),), goal_radius=-1.0),
    lambda: World("w", (0, 0, 5, 5), (6, 1, 0), ((4, 4),)),  # start outside the bounds
    lambda: World("w", (0, 0, 5, 5), (1, 1, 0), ((4, 9),)),  # goal outside the bounds
    lambda: World("w", (0, 0, 5, 5), (2, 2, 0), ((4, 4),), (Circle((2, 2), 0.5),)),  # start inside
    lambda: Circle((2, 2), -0.5),
    lambda: Circle((2, float("nan")), 0.5),
    lambda: Box((2, 2), (1, 0)),
    lambda: Box((2, 2), (1, 1), float("inf")),
    lambda: Polygon(((1, 1), (3, 3), (3, 1), (1, 3))),  # self-intersecting
    lambda: Polygon(((0, 0), (2, 0), (2, 2), (1, 0), (0, 2))),  # a vertex touching an edge
])
def test_worlds_built_in_code_are_validated_too(make):
    with pytest.raises(ValueError):
        make()


def test_simple_polygons_are_accepted():
    Polygon(((3.0, 3.0), (5.0, 3.0), (5.0, 5.0), (4.0, 4.0), (3.0, 5.0)))  # non-convex, simple
    Polygon(((0, 0), (1, 0), (0, 1)))
    ring = Polygon(((0, 0), (2, 0), (2, 2), (0, 2), (0, 0)))  # written closed, and a repeated vertex
    assert ring.points == ((0, 0), (2, 0), (2, 2), (0, 2))
    assert Polygon(((0, 0), (2, 0), (2, 0), (2, 2))).points == ((0, 0), (2, 0), (2, 2))
    with pytest.raises(ValueError, match="3 distinct"):
        Polygon(((0, 0), (1, 1), (0, 0)))


def test_map_server_modes(tmp_path):
    from PIL import Image

    img = np.zeros((20, 30), np.uint8)  # raw: 0 = free
    img[5:10, 10:20] = 100  # occupied
    img[0:3, 0:5] = 255  # unknown
    Image.fromarray(img).save(tmp_path / "raw.pgm")
    base = {"image": "raw.pgm", "resolution": 0.2, "origin": [0.0, 0.0, 0.0], "occupied_thresh": 0.65,
            "start": [0.5, 0.5, 0], "goals": [[5.5, 3.5]]}
    world = load_world(_write(tmp_path, {**base, "mode": "raw"}, "raw.yaml"))
    assert len(world.obstacles) == 1 and world.obstacles[0].size == pytest.approx((2.0, 1.0))
    with pytest.raises(WorldFileError, match="mode"):
        load_world(_write(tmp_path, {**base, "mode": "fancy"}, "fancy.yaml"))
    # trinary (the default) and scale read the same image the same way
    img = np.full((20, 30), 254, np.uint8)
    img[5:10, 10:20] = 0
    Image.fromarray(img).save(tmp_path / "t.pgm")
    a = load_world(_write(tmp_path, {**base, "image": "t.pgm"}, "t.yaml"))
    b = load_world(_write(tmp_path, {**base, "image": "t.pgm", "mode": "scale"}, "s.yaml"))
    assert a.obstacles == b.obstacles and len(a.obstacles) == 1


def test_grid2d_rejects_bad_resolution_and_non_finite_points():
    from gpcbf_gym.grid2d import Grid2D

    for res in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="resolution"):
            Grid2D.from_bounds((0, 0, 10, 10), res)
    grid = Grid2D.from_bounds((0, 0, 10, 10), 0.1)
    np.testing.assert_array_equal(grid.index_of(np.array([[-5.0, 5.0], [50.0, 5.04]])), [[0, 50], [100, 50]])  # clamped
    with pytest.raises(ValueError, match="finite"):
        grid.index_of(np.array([np.nan, 5.0]))  # was int64 min, used as a slice bound
