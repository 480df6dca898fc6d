"""The iSDF baseline's online neural SDF: its error on observed free space falls below a stated
bound as scans accumulate (against the world's exact SDF), unobserved space stays unsafe, the
same seed gives the same network, and it compiles its training step once."""
from __future__ import annotations

import numpy as np
import pytest

from _scans import make_scan
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import Mapper
from gpcbf_gym.mapping.isdf import ISDFConfig, ISDFMapper
from gpcbf_gym.worlds.builtin import simple_nav
from gpcbf_gym.worlds.world import JACKAL_RADIUS

#: mean |f − d| over observed nodes with 0 < d < distance_cap, after 15 scans (measured ~0.15–0.25 m)
ERROR_BOUND_M = 0.3

# a loop around the room's centre, clear of the four cylinders (clearance checked in the test)
POSES = [(5.0 + 0.8 * np.cos(a), 5.0 + 0.8 * np.sin(a), a + np.pi / 2) for a in np.linspace(0.0, 2 * np.pi, 15, endpoint=False)]


def error(m, world, grid):
    true = world.signed_distance(grid.points())
    sel = m.observed & (true > 0) & (true < m.config.distance_cap)
    return float(np.mean(np.abs(m.distance(grid.points())[sel] - true[sel])))


@pytest.fixture(scope="module")
def run():
    world = simple_nav()
    assert min(world.clearance(np.array(p[:2])) for p in POSES) > 0.2
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    m = ISDFMapper(grid)
    rng = np.random.default_rng(0)
    errors = []
    for pose in POSES:
        m.update(make_scan(world, pose, rng=rng), np.r_[pose, 0.0])
        errors.append(error(m, world, grid))
    print("iSDF mean |error| per scan (m):", np.round(errors, 3))
    return world, grid, m, errors


@pytest.mark.slow
def test_error_falls_below_bound(run):
    world, grid, m, errors = run
    assert isinstance(m, Mapper)
    assert errors[-1] < ERROR_BOUND_M, errors
    assert np.mean(errors[-3:]) < errors[0], errors  # it improves as scans accumulate


@pytest.mark.slow
def test_unobserved_is_unsafe_and_sdf_rule(run):
    world, grid, m, _ = run
    cap = m.config.distance_cap
    assert np.all(m.sdf[~m.observed] == -cap - JACKAL_RADIUS)
    f = m.distance(grid.points())
    np.testing.assert_allclose(m.sdf[m.observed], np.clip(f[m.observed], -cap, cap) - JACKAL_RADIUS, atol=1e-6)
    inside = world.signed_distance(grid.points()) < -0.2
    assert not np.any(m.observed & inside)


@pytest.mark.slow
def test_same_seed_same_network_and_one_compile():
    world = simple_nav()
    grid = Grid2D.from_bounds(world.bounds, 0.25)
    cfg = ISDFConfig.paper(iterations_per_update=2, keyframes=3)
    outs = []
    m = ISDFMapper(grid, cfg)
    for _ in range(2):
        m.reset()
        for k, pose in enumerate(POSES[:4]):
            m.update(make_scan(world, pose, rng=np.random.default_rng(k)), np.r_[pose, 0.0])
        outs.append(m.sdf.copy())
    np.testing.assert_array_equal(outs[0], outs[1])
    assert m._train._cache_size() == 1  # fixed shapes: one compilation for every scan


def test_bad_config():
    with pytest.raises(ValueError):
        ISDFConfig(hidden=0)
    with pytest.raises(ValueError):
        ISDFConfig(learning_rate=-1.0)
