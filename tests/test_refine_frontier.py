"""The refine frontier: h grows wherever the map grew, not only in the robot's window.

The reference is the maximal fixed point of eq. (18) for the grown map (a convergence from ℓ on
the whole grid): a scheduled refine warm-started from the old h must stay below it (it is a
valid CBVF at every substep), and with the frontier it must approach it beyond the window.
"""
import numpy as np
import pytest

from gpcbf_gym.barriers import RefinedBarrier
from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.reachability import RefineConfig

DYN = Jackal4D()
G2 = Grid2D.from_bounds((0.0, 0.0, 3.0, 12.0), 0.2)  # a 3 m corridor, 12 m long; windows of 4 m
ROBOT = (1.5, 1.5)
FAR = G2.ys > 6.0  # rows beyond the robot's window (it reaches y = 3.5)


def _corridor(known_to: float) -> np.ndarray:
    """The walls' clearance (x = 0 and x = 3, disk radius 0.33) where y < known_to, unknown beyond."""
    p = G2.points()
    clearance = np.minimum(p[..., 0], 3.0 - p[..., 0]) - 0.33
    return np.where(p[..., 1] < known_to, clearance, -1.0)


def _barrier(frontier_windows: int = 1) -> RefinedBarrier:
    b = RefinedBarrier(G2, DYN, RefineConfig(n_theta=12, n_v=5, window_m=4.0, frontier_windows=frontier_windows))
    b.set_constraint(_corridor(3.0))
    assert b.converge(eps=1e-4, max_iterations=3000)[1]
    b.set_constraint(_corridor(11.0))  # the scan saw the corridor's far end
    return b


def _far_certified(h: np.ndarray) -> int:
    return int(np.count_nonzero(h[:, FAR] >= 0.0))


@pytest.fixture(scope="module")
def reference():
    b = RefinedBarrier(G2, DYN, RefineConfig(n_theta=12, n_v=5, window_m=4.0))
    b.set_constraint(_corridor(11.0))
    assert b.converge(eps=1e-4, max_iterations=3000)[1]
    return b.values.copy()


def test_the_frontier_grows_h_beyond_the_window_and_stays_below_the_maximal_fixed_point(reference):
    old = _barrier().values.copy()
    with_frontier, window_only = _barrier(1), _barrier(0)
    assert with_frontier.frontier_stale_tiles > 0 and window_only.frontier_stale_tiles == 0
    for _ in range(300):
        with_frontier.refine(center=ROBOT, frontier=True)
        window_only.refine(center=ROBOT, frontier=True)  # frontier_windows=0: the window alone
    assert _far_certified(old) == 0 and _far_certified(reference) > 0
    # the robot's window alone freezes h beyond it: the far corridor stays uncertified
    assert _far_certified(window_only.values) == 0
    # with the frontier it is certified nearly as far as the maximal fixed point
    assert _far_certified(with_frontier.values) >= 0.9 * _far_certified(reference)
    # and never above it, nor below the old h (the map only grew): a valid CBVF throughout
    assert np.max(with_frontier.values - reference) < 1e-3
    # (the old h converged to a change of 1e-4 per substep, not exactly: its tail moves on)
    assert np.min(with_frontier.values - old) > -5e-3
    assert np.count_nonzero(with_frontier.values[:, ~FAR] >= 0) >= np.count_nonzero(old[:, ~FAR] >= 0)
    # once h has settled the frontier is empty, and an update costs the robot's window again
    assert with_frontier.frontier_stale_tiles == 0


def test_async_frontier_publishes_exactly_the_synchronous_update():
    sync, dispatched = _barrier(), _barrier()
    for _ in range(12):
        sync.refine(center=ROBOT, frontier=True)
        dispatched.refine_async(center=ROBOT, frontier=True)
        assert dispatched.pending
        dispatched.publish()
        np.testing.assert_array_equal(dispatched.values, sync.values)
    assert sync.frontier_stale_tiles == dispatched.frontier_stale_tiles


def test_without_the_flag_a_refine_is_the_window_alone():
    a, b = _barrier(1), _barrier(0)
    for _ in range(5):
        a.refine(center=ROBOT)  # frontier=False: a plain windowed refine, whatever the config
        b.refine(center=ROBOT, frontier=True)
    np.testing.assert_array_equal(a.values, b.values)


def test_a_full_convergence_settles_the_frontier_and_reset_forgets_it():
    b = _barrier()
    assert b.frontier_stale_tiles > 0
    assert b.converge(eps=1e-4, max_iterations=3000)[1]
    assert b.frontier_stale_tiles == 0
    b.set_constraint(_corridor(11.5))
    assert b.frontier_stale_tiles > 0
    b.reset()
    assert b.frontier_stale_tiles == 0


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_frontier_windows_must_be_a_count(bad):
    with pytest.raises(ValueError, match="frontier_windows"):
        RefineConfig(frontier_windows=bad)


def test_a_map_change_before_publication_keeps_its_tiles_stale():
    """refine_async measures a tile against the ℓ of its dispatch; a newer ℓ near the tile (the map
    ticks between refine ticks) must keep it stale however little that refine moved it."""
    b = _barrier()
    for _ in range(400):  # settle every tile on this map
        b.refine(center=ROBOT, frontier=True)
    assert b.frontier_stale_tiles == 0
    nudged = _corridor(11.0)
    nudged[8, -1] -= 1e-6  # a change no refine can see: the far tile is stale, and settles at once
    b.set_constraint(nudged)
    far = [t for t, flag in enumerate(b._frontier_stale) if flag]
    assert far
    b.refine_async(center=ROBOT, frontier=True)  # dispatches the far tile against this ℓ
    b.set_constraint(_corridor(11.6))  # the corridor grows there before that refine is published
    b.publish()
    assert all(b._frontier_stale[t] for t in far)
    # refines dispatched after the change settle the tiles again
    for _ in range(400):
        b.refine_async(center=ROBOT, frontier=True)
    b.publish()
    assert b.frontier_stale_tiles == 0
