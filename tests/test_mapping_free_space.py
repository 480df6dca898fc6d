"""The free-space bound (``FreeSpaceMapper``) and the union of two bounds (``BoundUnion``): the bound
checked against the exact clearance (``world.clearance``) on every node at every scan of drives
through generated worlds and a BARN world, the closed-form answer of a single round room, what a
scan does not show (no return within a short range, the blind side of a partial field of view,
dropped beams), the monotone rule, bad settings, and the union's maximum, eager and lazy."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper
from gpcbf_gym.mapping.free_space import FreeSpaceConfig, FreeSpaceMapper
from gpcbf_gym.mapping.union import BoundUnion
from gpcbf_gym.policies import PlannerPolicy
from gpcbf_gym.worlds import World
from gpcbf_gym.worlds.world import Circle


def drive_and_check(env, seconds: float, seed: int = 0) -> tuple[int, float, FreeSpaceMapper]:
    """Drive the rollout planner, map at 10 Hz; returns (certified node-snapshots, largest
    over-estimate of the exact clearance, the mapper)."""
    obs, info = env.reset(seed=seed)
    world = env.unwrapped.world
    grid = Grid2D.from_bounds(env.unwrapped.map_bounds, 0.1)
    mapper = FreeSpaceMapper(grid)
    true = world.clearance(grid.points()).reshape(grid.shape)
    policy = PlannerPolicy(env, local_planner=True)
    certified, worst = 0, -math.inf
    for k in range(int(seconds / env.unwrapped.dt)):
        if k % 4 == 0:
            mapper.update(info["scan"], info["state"])
            c = mapper.sdf >= 0
            certified += int(c.sum())
            if c.any():
                worst = max(worst, float(np.max((mapper.sdf - true)[c])))
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            break
    return certified, worst, mapper


@pytest.mark.parametrize("kind", ["forest", "rooms", "maze"])
def test_never_above_the_exact_clearance_on_generated_worlds(kind):
    env = gym.make("gpcbf_gym/RandomNav-v0", kind=kind)
    certified, worst, _ = drive_and_check(env, 12.0, seed=3)
    assert certified > 10_000
    assert worst <= 0.0, worst


def test_never_above_the_exact_clearance_in_barn_clutter():
    certified, worst, mapper = drive_and_check(gym.make("gpcbf_gym/BARN-v0", world_index=150), 12.0)
    assert certified > 10_000 and worst <= 0.0, worst
    # and it is tighter than the GP bound there: it certifies nodes within 0.2 m of the poles
    grid = mapper.grid
    env = gym.make("gpcbf_gym/BARN-v0", world_index=150)
    true = env.unwrapped.world.clearance(grid.points()).reshape(grid.shape)
    assert np.count_nonzero((mapper.sdf >= 0) & (true < 0.2)) > 20


def test_a_round_room_seen_from_its_centre_is_its_closed_form():
    """A ring of poles round the sensor, no noise: ℓ at the centre is the distance to the ring
    less the beam's corner share, half a carving cell, and the radius (no more, not much less)."""
    ring = tuple(Circle((5.0 + 1.2 * math.cos(a), 5.0 + 1.2 * math.sin(a)), 0.12)
                 for a in np.linspace(0, 2 * math.pi, 60, endpoint=False))
    w = World(name="ring", bounds=(0.0, 0.0, 10.0, 10.0), start=(5.0, 5.0, 0.0), goals=((5.5, 5.0),), obstacles=ring)
    env = gym.make("gpcbf_gym/Nav-v0", world=w, lidar_noise_std=0.0)
    obs, info = env.reset(seed=0)
    grid = Grid2D.from_bounds(env.unwrapped.map_bounds, 0.1)
    mapper = FreeSpaceMapper(grid)
    mapper.update(info["scan"], info["state"])
    centre = float(mapper.query(np.array([5.0, 5.0])))
    exact = float(w.clearance(np.array([[5.0, 5.0]]))[0])
    assert centre <= exact
    assert centre >= exact - 0.12, (centre, exact)


def synthetic_scan(ranges, angles, range_max=30.0, origin=(5.0, 5.0, 0.0), noise=0.0):
    ranges = np.asarray(ranges, float)
    hit = ranges < range_max
    return {"ranges": ranges, "angles": np.asarray(angles, float), "hit": hit, "origin": np.asarray(origin, float),
            "range_max": range_max, "noise_std": noise}


def test_what_a_scan_does_not_show_is_not_free():
    grid = Grid2D.from_bounds((0.0, 0.0, 10.0, 10.0), 0.1)
    n = 360
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)

    def certified_at(m, x, y):
        return float(m.query(np.array([x, y]))) >= 0.0

    # no return within a 3 m range: free up to 3 m, not to the 8 m carve range
    m = FreeSpaceMapper(grid)
    m.update(synthetic_scan(np.full(n, 3.0), ang, range_max=3.0), None)
    assert certified_at(m, 6.5, 5.0) and not certified_at(m, 5.0 + 3.5, 5.0)
    assert float(m.query(np.array([5.0, 5.0]))) <= 3.0 - m.robot_radius
    # no return within range: free up to range_max less the noise margin (a return clipped to
    # range_max reads as none); radius 0, so a node is certified exactly when it is carved
    edge = np.array([7.9, 5.0])  # 2.9 m out, along a beam
    quiet, noisy = FreeSpaceMapper(grid, robot_radius=0.0), FreeSpaceMapper(grid, robot_radius=0.0)
    quiet.update(synthetic_scan(np.full(n, 3.0), ang, range_max=3.0), None)
    noisy.update(synthetic_scan(np.full(n, 3.0), ang, range_max=3.0, noise=0.05), None)
    assert certified_at(quiet, *edge) and not certified_at(noisy, *edge)
    # a 240° field of view: the blind 120° behind the sensor is not free, the rest is
    fov = np.linspace(-2 * np.pi / 3, 2 * np.pi / 3, 241)
    m = FreeSpaceMapper(grid)
    m.update(synthetic_scan(np.full(fov.size, 4.0), fov), None)
    assert certified_at(m, 7.0, 5.0) and not certified_at(m, 3.0, 5.0)
    # 20 neighbouring beams dropped (NaN): the sector they leave is not free beyond the robot
    r = np.full(n, 4.0)
    r[170:190] = np.nan  # the beams within 10° of θ = 0 (ang[180] = 0)
    m = FreeSpaceMapper(grid)
    m.update(synthetic_scan(r, ang), None)
    assert not certified_at(m, 7.5, 5.0) and certified_at(m, 5.0, 7.5)
    # a repeated last beam (a near-duplicate angle) does not shrink the carving
    m2 = FreeSpaceMapper(grid)
    m2.update(synthetic_scan(np.append(np.full(n, 4.0), 4.0), np.append(ang, np.pi - 1e-7)), None)
    m1 = FreeSpaceMapper(grid)
    m1.update(synthetic_scan(np.full(n, 4.0), ang), None)
    assert np.count_nonzero(m2.sdf >= 0) >= 0.95 * np.count_nonzero(m1.sdf >= 0)
    # a beam marked without a return short of range_max (e.g. under a sensor's range_min) is not free
    r = np.full(n, 4.0)
    scan = synthetic_scan(r, ang)
    scan["hit"] = scan["hit"].copy()
    scan["hit"][175:185] = False
    m = FreeSpaceMapper(grid)
    m.update(scan, None)
    assert not certified_at(m, 6.5, 5.0) and certified_at(m, 5.0, 6.5)


def test_monotone_dropped_beams_and_bad_input():
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0)
    obs, info = env.reset(seed=0)
    grid = Grid2D.from_bounds(env.unwrapped.map_bounds, 0.1)
    m = FreeSpaceMapper(grid)
    m.update(info["scan"], info["state"])
    before = m.sdf.copy()
    # a scan of NaNs folds in nothing and keeps the map (and never certifies more)
    bad = dict(info["scan"], ranges=np.full_like(info["scan"]["ranges"], np.nan))
    upd = m.update(bad, info["state"])
    assert upd.dirty is None and np.array_equal(m.sdf, before)
    # every other beam dropped: the gaps double, so each sector reaches half as far
    half = dict(info["scan"], ranges=np.where(np.arange(info["scan"]["ranges"].size) % 2 == 0,
                                              info["scan"]["ranges"], np.nan))
    alone = FreeSpaceMapper(grid)
    alone.update(half, info["state"])
    full = FreeSpaceMapper(grid)
    full.update(info["scan"], info["state"])
    assert np.count_nonzero(alone.sdf >= 0) < np.count_nonzero(full.sdf >= 0)
    m.reset()
    assert np.all(m.sdf < 0)
    with pytest.raises(ValueError, match="min_obstacle_width"):
        FreeSpaceConfig(min_obstacle_width=0.0)
    with pytest.raises(ValueError, match="monotone_floor"):
        FreeSpaceConfig(monotone_floor=0.1)
    assert FreeSpaceConfig(monotone_floor=-0.11).monotone_floor == -0.11  # a polygon footprint's floor
    with pytest.raises(TypeError, match="monotone"):
        FreeSpaceConfig(monotone="yes")


def test_the_union_is_the_larger_bound_and_reports_where_it_changed():
    env = gym.make("gpcbf_gym/BARN-v0", world_index=0)
    obs, info = env.reset(seed=0)
    grid = Grid2D.from_bounds(env.unwrapped.map_bounds, 0.1)
    gp, fs = GPSDFMapper(grid, GPSDFConfig.sound()), FreeSpaceMapper(grid)
    union = BoundUnion(GPSDFMapper(grid, GPSDFConfig.sound()), FreeSpaceMapper(grid))
    for _ in range(3):
        a, b = gp.update(info["scan"], info["state"]), fs.update(info["scan"], info["state"])
        upd = union.update(info["scan"], info["state"])
        np.testing.assert_array_equal(union.sdf, np.maximum(gp.sdf, fs.sdf))
        for _ in range(8):
            obs, _, _, _, info = env.step(np.array([0.6, 0.1], dtype=np.float32))
    assert upd.n_beams == a.n_beams
    p = grid.points()[10:20, 30]
    np.testing.assert_allclose(union.query(p), np.maximum(gp.query(p), fs.query(p)))
    # lazy: a fused scan is not in the union's map until the refresh, then the maximum is rebuilt
    assert union.supports_lazy and not union.supports_pipelining and not union.stale
    for _ in range(8):
        obs, _, _, _, info = env.step(np.array([0.6, -0.1], dtype=np.float32))
    held = union.sdf.copy()
    union.fuse(info["scan"], info["state"])
    assert union.stale and np.array_equal(union.sdf, held)
    upd = union.refresh()
    assert not union.stale and upd is not None
    gp.update(info["scan"], info["state"]), fs.update(info["scan"], info["state"])
    np.testing.assert_array_equal(union.sdf, np.maximum(gp.sdf, fs.sdf))
    # a primary without lazy maps: the union has none either
    plain = BoundUnion(FreeSpaceMapper(grid), FreeSpaceMapper(grid))
    assert not plain.supports_lazy
    with pytest.raises(NotImplementedError):
        plain.fuse(info["scan"], info["state"])
    with pytest.raises(ValueError, match="grids differ"):
        BoundUnion(gp, FreeSpaceMapper(Grid2D.from_bounds((0, 0, 5, 5), 0.1)))


@pytest.mark.parametrize("method,footprint", [("freespace", "disk"), ("gpcbf", "disk"), ("freespace", "jackal")])
def test_the_methods_certify_the_start_and_stop_short_of_a_wall(method, footprint):
    """Full throttle at a pole row behind each method (and the Jackal's box behind the free-space
    bound, whose map the box reads below the disk's zero): certified start, no contact."""
    from gpcbf_gym.methods import get_method

    env = get_method(method)(gym.make("gpcbf_gym/BARN-v0", world_index=60, footprint=footprint), map_resolution=0.2,
                             n_theta=16)
    obs, info = env.reset(seed=0)
    assert info["safety_filter"]["start_certified"]
    for _ in range(int(12.0 / env.unwrapped.dt)):
        obs, _, term, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        assert info["clearance"] > 0.0 and not info["collision"]
        if term:
            break


def test_the_windowed_update_equals_a_whole_grid_recomputation():
    """Each update recomputes the bound only where its new carving and returns reach; without the
    monotone rule that must equal the distance transform of the whole carving grid."""
    from scipy import ndimage

    env = gym.make("gpcbf_gym/BARN-v0", world_index=100)
    obs, info = env.reset(seed=0)
    grid = Grid2D.from_bounds(env.unwrapped.map_bounds, 0.1)
    m = FreeSpaceMapper(grid, FreeSpaceConfig(monotone=False, hit_sigmas=1.0))
    policy = PlannerPolicy(env, local_planner=True)
    c = m.config
    for k in range(200):
        if k % 10 == 0:
            m.update(info["scan"], info["state"])
            free = np.pad(m._carved & ~m._near_hit, 1)
            si, sj = m._step
            edt = ndimage.distance_transform_edt(free, sampling=m.fine.spacing)[1:-1:si, 1:-1:sj]
            ref = np.where(free[1:-1:si, 1:-1:sj], np.minimum(edt - m._half_diag, c.distance_cap), -c.distance_cap)
            nohit = np.pad(~m._near_hit, 1, constant_values=True)
            cap = np.minimum(ndimage.distance_transform_edt(nohit, sampling=m.fine.spacing)[1:-1:si, 1:-1:sj]
                             - m._half_diag, c.distance_cap)
            cap = np.where(nohit[1:-1:si, 1:-1:sj], cap, -c.distance_cap)
            np.testing.assert_allclose(m.sdf, np.minimum(ref, cap) - m.robot_radius, atol=1e-9)
        obs, _, _, _, info = env.step(policy(obs, info))
