"""The clearance margin (``gpcbf_gym.filters.margin``) against the exact geometry, and where the
env builders put it."""
import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import Oracle
from gpcbf_gym.filters.margin import clearance_margin, interpolation_margin, period_margin
from gpcbf_gym.worlds import barn_world
from gpcbf_gym.worlds.world import JACKAL_RADIUS, Box, World
from gpcbf_gym.wrappers import GPCBF


def _bilinear_excess(world, lo, d, n_cells, sub=9):
    """max over n_cells² map cells at spacing d of (bilinear interpolant of the nodes' exact
    clearance − the exact clearance), sampled sub × sub inside each cell."""
    xs = lo[0] + d * np.arange(n_cells + 1)
    ys = lo[1] + d * np.arange(n_cells + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    nodes = world.clearance(np.stack([X.ravel(), Y.ravel()], 1)).reshape(X.shape)
    t = np.linspace(0.0, 1.0, sub)
    a, b = np.meshgrid(t, t, indexing="ij")
    worst = -np.inf
    for i in range(n_cells):
        for j in range(n_cells):
            c00, c10, c01, c11 = nodes[i, j], nodes[i + 1, j], nodes[i, j + 1], nodes[i + 1, j + 1]
            interp = (1 - a) * (1 - b) * c00 + a * (1 - b) * c10 + (1 - a) * b * c01 + a * b * c11
            p = np.stack([(xs[i] + a * d).ravel(), (ys[j] + b * d).ravel()], 1)
            exact = world.clearance(p).reshape(a.shape)
            keep = exact > -0.05  # cells the filter can certify lie near or outside the boundary
            if keep.any():
                worst = max(worst, float(np.max((interp - exact)[keep])))
    return worst


@pytest.mark.parametrize("d", [0.1, 0.05])
def test_interpolation_margin_bounds_the_bilinear_excess_around_barn_cylinders(d):
    """BARN world 30's clumps of 0.15 m cylinders: the interpolant of the exact clearance never
    exceeds the truth by more than the margin, and the margin is not loose by an order."""
    world = barn_world(30)
    excess = _bilinear_excess(world, (-3.6, 4.0), d, int(round(1.6 / d)))
    margin = interpolation_margin(d, d, JACKAL_RADIUS)
    assert excess <= margin + 1e-9
    assert excess > 0.2 * margin  # the bound is what the geometry needs, not a guess


@pytest.mark.parametrize("d", [0.1, 0.05])
def test_interpolation_margin_bounds_the_excess_at_box_corners(d):
    """Convex corners are the sharpest obstacles a world holds (the distance to them is a point's):
    a rotated box's four corners, cells at an offset that puts no node on a corner."""
    world = World(name="corners", bounds=(-3.0, -3.0, 3.0, 3.0), start=(-2.5, -2.5, 0.0), goals=((2.5, 2.5),),
                  obstacles=(Box(center=(0.013, -0.021), size=(0.9, 0.5), angle=0.37),))
    excess = _bilinear_excess(world, (-0.96, -0.83), d, int(round(1.9 / d)))
    assert 0.0 < excess <= interpolation_margin(d, d, JACKAL_RADIUS)


def test_margins_on_hand_computed_cases():
    assert interpolation_margin(0.1, 0.1, 0.3328) == pytest.approx(0.02 / (8 * 0.3328))
    assert period_margin(1.0, 0.025) == pytest.approx(0.0125)
    assert period_margin(None, 0.025) == 0.0 and period_margin(1.0, None) == 0.0
    assert clearance_margin(0.1, 0.1, 0.3328, 1.0, 0.025) == pytest.approx(0.02 / (8 * 0.3328) + 0.0125)
    with pytest.raises(ValueError, match="dx"):
        interpolation_margin(0.0, 0.1, 0.3)


def test_the_env_builders_derive_the_margin_and_a_given_one_wins():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    f = GPCBF(env, map_resolution=0.2).safety_filter
    dx, dy = f.mapper.grid.spacing
    expected = clearance_margin(dx, dy, JACKAL_RADIUS, 1.0, env.unwrapped.dt) + f.config.sample_slack
    assert f.barrier.config.clearance_margin == pytest.approx(expected)
    assert GPCBF(env, map_resolution=0.2, clearance_margin=0.0).safety_filter.barrier.config.clearance_margin == 0.0
    # without the sampled-data condition there is no period to cover and no slack
    f = GPCBF(env, map_resolution=0.2, sample_dt=None).safety_filter
    assert f.barrier.config.clearance_margin == pytest.approx(interpolation_margin(dx, dy, JACKAL_RADIUS))
    env.close()


def test_the_barrier_constraint_is_the_map_less_the_margin():
    env = Oracle(gym.make("gpcbf_gym/SimpleNav-v0"), map_resolution=0.25, n_theta=8, n_v=3, max_iterations=5)
    env.reset(seed=0)
    f = env.safety_filter
    m = f.barrier.config.clearance_margin
    assert m > 0
    v_max, v_min = 1.0, f.barrier.config.v_min  # ℓ = min(ℓ_sdf − margin, v − v_min) at the top speed node
    top = np.asarray(f.barrier.constraint_values())[:, :, 0, -1]
    np.testing.assert_allclose(top, np.minimum(np.asarray(f.mapper.sdf) - m, v_max - v_min), atol=1e-5)
    env.close()


def test_a_whole_config_object_keeps_the_derived_period_margin_and_its_own_bound():
    """Passing filter_config=, refine_config= or gp_config= changes what the object says, and
    nothing else: the sampled-data condition and the margin stay derived, and a gp_config is not
    overridden by the default's sound bound."""
    from gpcbf_gym.filters import FilterConfig
    from gpcbf_gym.mapping import GPSDFConfig
    from gpcbf_gym.reachability import RefineConfig

    env = gym.make("gpcbf_gym/SimpleNav-v0")
    coarse = dict(map_resolution=0.5, n_theta=8, n_v=3)
    derived = GPCBF(env, **coarse).safety_filter.barrier.config.clearance_margin
    f = GPCBF(env, map_resolution=0.5, filter_config=FilterConfig(gamma=0.3),
              refine_config=RefineConfig(n_theta=8, n_v=3)).safety_filter
    assert f.config.gamma == 0.3 and f.config.sample_dt == env.unwrapped.dt
    assert derived > 0 and f.barrier.config.clearance_margin == pytest.approx(derived)
    f = GPCBF(env, gp_config=GPSDFConfig.paper(), **coarse).safety_filter
    assert (f.mapper.config.hit_cap, f.mapper.config.occlusion_margin) == ("far", 0.0)
    assert GPCBF(env, **coarse).safety_filter.mapper.config.hit_cap == "near"  # the default's sound bound
    env.close()
