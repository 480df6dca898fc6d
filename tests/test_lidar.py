"""LiDAR: ray casting against analytic ray–circle / ray–segment formulas and pymunk, noise statistics."""
import numpy as np
import pymunk
import pytest

import gymnasium as gym

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.envs.lidar import LidarConfig, RayCaster, beam_angles
from gpcbf_gym.envs.nav_env import build_space
from gpcbf_gym.worlds import Box, Circle, Polygon, World, get_world, list_worlds


def _room(obstacles=(), size=10.0):
    return World(name="t", bounds=(0.0, 0.0, size, size), start=(0.5, 0.5, 0.0), goals=((5.0, 5.0),), obstacles=tuple(obstacles))


def test_empty_room_matches_wall_formula():
    """Ray from o at angle φ meets the walls x = 0, x = L, y = 0, y = L at min over positive (wall − o)/dir."""
    world = _room()
    o = np.array([2.5, 7.0])
    ang = np.linspace(-np.pi, np.pi, 721)
    dist, hit = RayCaster(world).cast(o, ang, 100.0)
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (10.0 - o[0]) / c, np.where(c < 0, -o[0] / c, np.inf))
        ty = np.where(s > 0, (10.0 - o[1]) / s, np.where(s < 0, -o[1] / s, np.inf))
    np.testing.assert_allclose(dist, np.minimum(tx, ty), rtol=1e-12)
    assert hit.all()


def test_circle_matches_perpendicular_distance_formula():
    """t = (c − o)·d − √(r² − p²), p the perpendicular distance from the centre to the ray."""
    c, r = np.array([6.0, 4.0]), 1.3
    world = _room([Circle(tuple(c), r)], size=50.0)
    o = np.array([2.0, 3.0])
    rng = np.random.default_rng(0)
    ang = np.arctan2(*(c - o)[::-1]) + rng.uniform(-0.35, 0.35, 500)  # mostly through the circle
    dist, hit = RayCaster(world).cast(o, ang, 30.0)
    d = np.stack([np.cos(ang), np.sin(ang)], -1)
    along = d @ (c - o)
    perp2 = np.sum((c - o) ** 2) - along**2
    through = perp2 <= r * r
    assert through.sum() > 100 and (~through).sum() > 10
    np.testing.assert_allclose(dist[through], along[through] - np.sqrt(r * r - perp2[through]), rtol=1e-12)
    assert np.all(dist[~through] > 20.0)  # those rays go on to the far walls


def test_segment_matches_line_intersection():
    """A thin tilted box: its near face is a segment; compare with the explicit line–line solve."""
    box = Box((5.0, 5.0), (3.0, 0.01), angle=0.4)
    world = _room([box], size=40.0)
    o = np.array([4.0, 1.0])
    v = box.vertices()
    a, b = v[0], v[1]  # the lower long edge, facing o
    ts = np.linspace(0.05, 0.95, 50)
    targets = a + ts[:, None] * (b - a)
    ang = np.arctan2(targets[:, 1] - o[1], targets[:, 0] - o[0])
    dist, hit = RayCaster(world).cast(o, ang, 30.0)
    np.testing.assert_allclose(dist, np.linalg.norm(targets - o, axis=1), rtol=1e-10)
    assert hit.all()


@pytest.mark.parametrize("name", list_worlds())
def test_agrees_with_pymunk_segment_query(name):
    world = get_world(name)
    space = build_space(world)
    caster = RayCaster(world)
    rng = np.random.default_rng(1)
    xmin, ymin, xmax, ymax = world.bounds
    poses = []
    while len(poses) < 6:
        p = rng.uniform([xmin, ymin], [xmax, ymax])
        if world.signed_distance(p) > 0.05:
            poses.append(p)
    ang = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    for p in poses:
        dist, hit = caster.cast(p, ang, 30.0)
        for k, phi in enumerate(ang):
            end = p + 30.0 * np.array([np.cos(phi), np.sin(phi)])
            q = space.segment_query_first(tuple(p), tuple(end), 0.0, pymunk.ShapeFilter())
            if q is None:
                assert not hit[k]
            else:
                assert hit[k]
                assert dist[k] == pytest.approx(q.alpha * 30.0, abs=1e-9)


def test_polygon_and_inside_circle():
    poly = Polygon(((3.0, 3.0), (5.0, 3.0), (5.0, 5.0), (4.0, 4.0), (3.0, 5.0)))  # non-convex
    world = _room([poly, Circle((8.0, 8.0), 1.0)])
    caster = RayCaster(world)
    dist, hit = caster.cast(np.array([4.0, 1.0]), np.array([np.pi / 2]), 30.0)
    assert hit[0] and dist[0] == pytest.approx(2.0)
    # through the notch: the ray at x = 4 from above meets the reflex vertex (4, 4)
    dist, _ = caster.cast(np.array([4.0, 9.5]), np.array([-np.pi / 2]), 30.0)
    assert dist[0] == pytest.approx(5.5)
    dist, hit = caster.cast(np.array([8.0, 8.2]), np.array([0.0, 1.0]), 30.0)
    np.testing.assert_array_equal(dist, 0.0)  # origin inside a circle: surface at distance 0
    # origin inside a polygon: back faces are kept, the ray reports where it leaves the solid
    dist, hit = caster.cast(np.array([3.5, 3.5]), np.array([0.0, -np.pi / 2]), 30.0)
    np.testing.assert_allclose(dist, [1.5, 0.5])
    # ... also along the line of one of its faces (d × e = 0 and w × d = 0 there: NaN in the
    # intersection formulas, which must not blank the beam)
    ell = Polygon(((1.0, 1.0), (5.0, 1.0), (5.0, 2.0), (3.0, 2.0), (3.0, 4.0), (1.0, 4.0)))
    dist, hit = RayCaster(_room([ell])).cast(np.array([2.0, 2.0]), np.array([0.0]), 30.0)
    assert hit[0] and dist[0] == pytest.approx(1.0)  # leaves the solid at the vertex (3, 2)


def test_no_return_beams_are_flagged_not_faked():
    env = gym.make("gpcbf_gym/Nav-v0", world=_room(size=100.0), lidar_range=5.0).unwrapped
    _, info = env.reset(seed=0, options={"state": [50.0, 50.0, 0.3, 0.0]})
    scan = info["scan"]
    assert not scan["hit"].any()
    np.testing.assert_array_equal(scan["ranges"], 5.0)
    end = np.linalg.norm(scan["points"] - scan["origin"][:2], axis=1)
    np.testing.assert_allclose(end, 5.0)
    # partial: near one wall only that side returns
    _, info = env.reset(seed=0, options={"state": [2.0, 50.0, 0.0, 0.0]})
    scan = info["scan"]
    assert 0 < scan["hit"].sum() < len(scan["hit"])
    assert np.all(scan["ranges"][~scan["hit"]] == 5.0) and np.all(scan["ranges"][scan["hit"]] <= 5.0)


def test_scan_layout_and_frames():
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_noise_std=0.0, lidar_beams=64, lidar_fov=np.pi).unwrapped
    _, info = env.reset(seed=0, options={"state": [5.0, 1.5, 1.0, 0.0]})
    scan = info["scan"]
    for k in ("ranges", "angles", "points", "hit", "origin"):
        assert scan[k].dtype in (np.float64, np.bool_) and np.all(np.isfinite(scan[k]))
    assert scan["ranges"].shape == (64,) and scan["points"].shape == (64, 2) and scan["origin"].shape == (3,)
    np.testing.assert_allclose(scan["angles"][[0, -1]], [-np.pi / 2, np.pi / 2])  # robot frame
    phi = scan["origin"][2] + scan["angles"]
    expect = scan["origin"][:2] + scan["ranges"][:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    np.testing.assert_allclose(scan["points"], expect, atol=1e-12)
    # noise-free hits lie on obstacle surfaces
    np.testing.assert_allclose(env.world.signed_distance(scan["points"][scan["hit"]]), 0.0, atol=1e-9)


def test_noise_statistics():
    sigma = 0.05
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_noise_std=sigma, lidar_beams=360).unwrapped
    state = [5.0, 1.5, 0.0, 0.0]
    _, info = env.reset(seed=123, options={"state": state})
    truth, _ = env._caster.cast(np.array(state[:2]), state[2] + info["scan"]["angles"], 30.0)
    errs = [info["scan"]["ranges"] - truth]
    for _ in range(199):  # standing still (full braking at v = 0): same pose, fresh noise
        _, _, _, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        errs.append(info["scan"]["ranges"] - truth)
    e = np.concatenate(errs)
    n = e.size
    assert abs(e.mean()) < 5 * sigma / np.sqrt(n)
    # std of the sample std ≈ σ/√(2n)
    assert abs(e.std() - sigma) < 5 * sigma / np.sqrt(2 * n)
    # successive scans are independent draws
    assert np.corrcoef(errs[0], errs[1])[0, 1] < 0.2


def test_config_validation_and_preset():
    assert LidarConfig.paper() == LidarConfig(range_max=30.0, noise_std=0.05, beams=360)
    a = beam_angles(LidarConfig(beams=4))
    np.testing.assert_allclose(a, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])
    for bad in ({"range_max": 0.0}, {"noise_std": -1.0}, {"beams": 0}, {"fov": 7.0}):
        with pytest.raises(ValueError):
            LidarConfig(**bad)


def _dense_circles(caster, origin, angles):
    """The all-beams × all-circles expression of RayCaster.cast (the reference of the culled path)."""
    q = np.asarray(origin, float) - caster._c
    k = (q * q).sum(1) - caster._r2
    b = np.multiply.outer(np.cos(angles), q[:, 0])
    b += np.multiply.outer(np.sin(angles), q[:, 1])
    disc = b * b - k
    with np.errstate(invalid="ignore"):
        tc = -(np.sqrt(disc) + b)
    tc[:, k <= 0.0] = 0.0
    tc[~(disc >= 0.0) | (tc < 0.0)] = np.inf
    return tc.min(axis=1)


@pytest.mark.parametrize("index", [0, 150, 299])
def test_culled_circles_are_the_dense_cast_to_the_bit(index):
    from gpcbf_gym.envs.lidar import _CULL_CIRCLES
    from gpcbf_gym.worlds.barn import barn_world

    world = barn_world(index)
    caster = RayCaster(world)
    assert caster._r2.size >= _CULL_CIRCLES  # BARN's cylinders take the culled path
    rng = np.random.default_rng(index)
    xmin, ymin, xmax, ymax = world.bounds
    centres = caster._c
    origins = [rng.uniform([xmin, ymin], [xmax, ymax]) for _ in range(20)]
    # inside a cylinder, on its surface, and just outside it (tangent beams)
    r = np.sqrt(caster._r2[0])
    origins += [centres[0], centres[1] + [0.5 * r, 0.0], centres[2] + [r, 0.0], centres[3] + [0.0, r + 1e-7]]
    # a hair outside a surface, with beams packed about the tangents, where arcsin's rounding is largest
    for c, eps in zip(centres[4:64], np.tile([1e-16, 3e-16, 1e-15, 1e-13, 1e-11, 1e-9], 10)):
        phi = rng.uniform(-np.pi, np.pi)
        o = c + r * (1.0 + eps) * np.array([np.cos(phi), np.sin(phi)])
        d = np.hypot(*(o - c))
        to_c = np.arctan2(*(c - o)[::-1])
        tangents = [to_c + s * np.arcsin(min(1.0, r / d)) for s in (-1.0, 1.0)]
        angles = np.concatenate([t + np.linspace(-3e-7, 3e-7, 61) for t in tangents])
        got = caster._circles_culled(float(o[0]), float(o[1]), np.cos(angles), np.sin(angles), angles)
        np.testing.assert_array_equal(got, _dense_circles(caster, o, angles))
    for o in origins:
        heading = rng.uniform(-np.pi, np.pi)
        for angles in (heading + np.linspace(-np.pi, np.pi, 360, endpoint=False),
                       heading + np.linspace(-1.2, 1.2, 271), np.array([heading]),
                       rng.uniform(-10.0, 10.0, 50)):
            got = caster._circles_culled(float(o[0]), float(o[1]), np.cos(angles), np.sin(angles), angles)
            np.testing.assert_array_equal(got, _dense_circles(caster, o, angles))
