"""The SDF-CBF baseline's occupancy + EDT mapper: the distance transform against the exact
brute-force distance to the occupied nodes, the ℓ_sdf rule (observed/unobserved/occupied), the
dirty box, and bad input."""
from __future__ import annotations

import numpy as np
import pytest

from _scans import make_scan
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import Mapper
from gpcbf_gym.mapping.occupancy import OccupancyConfig, OccupancyMapper, observed_nodes
from gpcbf_gym.worlds.builtin import simple_nav
from gpcbf_gym.worlds.world import JACKAL_RADIUS


@pytest.fixture(scope="module")
def mapped():
    world = simple_nav()
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    m = OccupancyMapper(grid)
    rng = np.random.default_rng(0)
    for pose in [(1.5, 1.5, 0.3), (5.0, 5.0, 1.0), (8.5, 2.0, 2.0)]:
        m.update(make_scan(world, pose, rng=rng), np.r_[pose, 0.0])
    return world, grid, m


def test_is_a_mapper(mapped):
    assert isinstance(mapped[2], Mapper)


def test_distance_transform_matches_brute_force(mapped):
    world, grid, m = mapped
    occ = grid.points()[m.occupied]
    assert len(occ) > 50
    pts = grid.points().reshape(-1, 2)
    brute = np.sqrt(((pts[:, None, :] - occ[None, :, :]) ** 2).sum(-1)).min(1).reshape(grid.shape)
    np.testing.assert_allclose(m.distance, brute, atol=1e-9)
    cap = m.config.distance_cap
    free = m.observed & ~m.occupied
    np.testing.assert_allclose(m.sdf[free], np.minimum(brute[free], cap) - JACKAL_RADIUS, atol=1e-9)
    assert np.all(m.sdf[~free] == -cap - JACKAL_RADIUS)


def test_hits_are_occupied_and_rays_observed(mapped):
    world, grid, m = mapped
    # every occupied node is within a cell diagonal + 4σ of a true surface (raw hits, no filtering)
    d = np.abs(world.signed_distance(grid.points()[m.occupied]))
    assert d.max() < 0.5 * np.hypot(*grid.spacing) + 4 * 0.05
    # nodes deep inside the cylinders are never observed
    inside = world.signed_distance(grid.points()) < -0.2
    assert not np.any(m.observed & inside)
    assert m.observed.mean() > 0.5


def test_observed_nodes_of_one_beam():
    grid = Grid2D((0.0, 0.0), (2.0, 2.0), (11, 11))
    idx = observed_nodes(grid, np.array([0.0, 1.0]), np.array([[1.0, 0.0]]), np.array([1.01]))
    ij = np.stack(np.unravel_index(idx, grid.shape), -1)
    assert set(map(tuple, ij)) == {(i, 5) for i in range(6)}


def test_dirty_box_and_no_change():
    world = simple_nav()
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    m = OccupancyMapper(grid)
    scan = make_scan(world, (1.5, 1.5, 0.0), noise_std=0.0)
    u = m.update(scan, np.array([1.5, 1.5, 0.0, 0.0]))
    before = m.sdf.copy()
    assert u.dirty is not None
    u2 = m.update(scan, np.array([1.5, 1.5, 0.0, 0.0]))
    assert u2.dirty is None and np.array_equal(before, m.sdf)
    m.reset()
    assert np.all(m.sdf < 0) and not m.observed.any()


def test_bad_input():
    grid = Grid2D((0.0, 0.0), (2.0, 2.0), (11, 11))
    m = OccupancyMapper(grid)
    with pytest.raises(ValueError):
        m.update([1, 2, 3], np.zeros(4))
    with pytest.raises(ValueError):
        m.update({"angles": np.zeros(3)}, np.zeros(4))
    u = m.update({"ranges": np.array([np.nan, -1.0, 1.0]), "angles": np.zeros(3), "origin": [1.0, 1.0, 0.0]}, np.zeros(4))
    assert u.n_dropped == 2
    with pytest.raises(ValueError):
        OccupancyConfig(distance_cap=0.0)


# --- the navigation map (OccupancyConfig.navigation): what the planning policy plans on ----------

def _beam_scan(origin, angles, ranges, hit):
    angles, ranges = np.asarray(angles, float), np.asarray(ranges, float)
    return {"ranges": ranges, "angles": angles, "hit": np.asarray(hit, bool), "origin": np.asarray(origin, float)}


def test_navigation_map_counts_scans_walls_its_bounds_and_treats_unseen_as_free():
    world = simple_nav()
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    m = OccupancyMapper(grid, OccupancyConfig.navigation())
    border = np.zeros(grid.shape, bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    np.testing.assert_array_equal(m.occupied, border)  # the bounds are walls before any scan
    pose = np.array([1.5, 1.5, 0.3, 0.0])
    scan = make_scan(world, tuple(pose[:3]), noise_std=0.0)
    m.update(scan, pose)
    np.testing.assert_array_equal(m.occupied, border)  # one scan with a return is not a wall yet
    m.update(scan, pose)
    assert (m.occupied & ~border).sum() > 10 and m.hits.max() == 2  # once per scan, however many beams
    occ = grid.points()[m.occupied]
    pts = grid.points().reshape(-1, 2)
    brute = np.sqrt(((pts[:, None, :] - occ[None, :, :]) ** 2).sum(-1)).min(1).reshape(grid.shape)
    cap = m.config.distance_cap
    free = ~m.occupied  # observed or not: unseen space is traversable
    assert (free & ~m.observed).any()
    np.testing.assert_allclose(m.sdf[free], np.minimum(brute[free], cap) - JACKAL_RADIUS, atol=1e-9)
    assert np.all(m.sdf[m.occupied] == -cap - JACKAL_RADIUS)


def test_ray_observation_marks_each_cell_up_to_one_short_of_the_hit():
    grid = Grid2D((0.0, 0.0), (4.0, 2.0), (21, 11))  # 0.2 m
    m = OccupancyMapper(grid, OccupancyConfig.navigation(observe_beam_stride=1, max_range_used=8.0))
    # along y = 1 from x = 0.4: a hit 2.0 m on (x = 2.4, node 12) observes x = 0.4 … 2.2, one cell short
    m.update(_beam_scan((0.4, 1.0, 0.0), [0.0], [2.0], [True]), np.zeros(4))
    seen = {tuple(ij) for ij in np.argwhere(m.observed)}
    assert seen == {(i, 5) for i in range(2, 12)}
    assert m.hits[12, 5] == 1 and m.hits.sum() == 1
    # a beam with no return observes up to max_range_used, and a strided scan marks every n-th beam only
    m2 = OccupancyMapper(grid, OccupancyConfig.navigation(observe_beam_stride=2, max_range_used=1.0))
    m2.update(_beam_scan((0.4, 1.0, 0.0), [0.0, np.pi / 2, np.pi / 4], [9.0, 9.0, 9.0], [False] * 3), np.zeros(4))
    seen = {tuple(ij) for ij in np.argwhere(m2.observed)}
    assert {(i, 5) for i in range(2, 7)} <= seen and (2, 6) not in seen  # beam 1 (up the y axis) skipped
    assert max(i for i, j in seen if j == 5) == 6 and m2.hits.sum() == 0  # samples at 0, 0.2, … < 1.0 m


def test_navigation_config_is_checked():
    for bad in (dict(hit_threshold=0), dict(observe_beam_stride=1.5), dict(unobserved="maybe"), dict(observe="cone"),
                dict(distance_cap=np.inf)):
        with pytest.raises(ValueError):
            OccupancyConfig(**bad)
