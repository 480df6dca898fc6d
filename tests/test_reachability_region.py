"""Initial convergence on the certified region only equals full-grid convergence."""
import numpy as np
import pytest

from gpcbf_gym.barriers import RefinedBarrier
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.reachability import RefineConfig
from gpcbf_gym.worlds import Box, Circle, World


@pytest.mark.slow
def test_converge_region_matches_full_grid():
    world = World("strip", (0.0, 0.0, 24.0, 8.0), (2.0, 4.0, 0.0), ((20.0, 4.0),),
                  obstacles=(Circle((5.0, 4.0), 0.6), Box((3.0, 6.5), (2.0, 0.5))))
    grid = Grid2D.from_bounds(world.bounds, 0.25)
    pts = grid.points()
    # a map that certified only the part seen from the start: within 5 m of it
    seen = np.linalg.norm(pts - np.array([2.0, 4.0]), axis=-1) < 5.0
    l_sdf = np.where(seen, world.clearance(pts), -1.0)
    cfg = RefineConfig(n_theta=12, n_v=6)
    full, region = RefinedBarrier(grid, config=cfg), RefinedBarrier(grid, config=cfg)
    full.set_constraint(l_sdf)
    region.set_constraint(l_sdf)
    assert full.converge()[1]
    steps, ok = region.converge_region((-1.0, -1.0, 8.0, 9.0))
    assert ok
    a, b = full.values >= 0, region.values >= 0
    assert a.sum() > 0
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(region.values, full.values, atol=2e-3)
