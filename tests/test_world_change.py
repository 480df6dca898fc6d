"""The filters follow a world change at reset (``RandomNav-v0``) without compiling anything new,
and an uncertified start is reported, never a silent freeze.

Coarse configs (0.5 m map, few heading/speed nodes): these test that each wrapper rebuilds what
the new world determines, keeps its shapes, and says when the start cannot be certified.
"""
import warnings

import gymnasium as gym
import jax.monitoring
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401
from gpcbf_gym.barriers import Barrier, RefinedBarrier
from gpcbf_gym.baselines import DStarLite, Oracle, PDController
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.reachability import RefineConfig
from gpcbf_gym.filters.compose import env_map_bounds
from gpcbf_gym.worlds.world import JACKAL_RADIUS, Box, Circle, World
from gpcbf_gym.wrappers import GPCBF, UncertifiedStartWarning, start_certificate

# no clearance margin: at 0.5 m its interpolation part alone is 0.19 m, which leaves the small
# generated worlds little to certify, and what these tests check is which world the map is of
COARSE = dict(map_resolution=0.5, n_theta=8, n_v=3, clearance_margin=0.0)
KINDS = ["forest", "rooms", "maze", "warehouse"]
#: seeds whose RandomNav worlds (these kinds, default difficulty) differ in kind and size
SEEDS = [0, 1, 4, 6]

_compiles = [0]


def _count(event: str, duration: float, **_: object) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _compiles[0] += 1


jax.monitoring.register_event_duration_secs_listener(_count)


def random_nav(kind=KINDS, **kw) -> gym.Env:
    return gym.make("gpcbf_gym/RandomNav-v0", kind=kind, **kw)


def episode(env, seed: int, steps: int = 8):
    """Reset on ``seed``'s world (its uncertified-start warning silenced) and take PD steps."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UncertifiedStartWarning)
        obs, info = env.reset(seed=seed)
    policy = PDController(env)
    first = info
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            break
    return first


def test_the_seeds_draw_different_worlds():
    env = random_nav()
    sizes = set()
    for s in SEEDS:
        env.reset(seed=s)
        sizes.add(env.unwrapped.world.bounds)
    assert len(sizes) >= 2  # at least two sizes: the grids must not follow the world's own bounds
    assert env.unwrapped.map_bounds == (0.0, 0.0, 30.0, 30.0)


@pytest.mark.parametrize("wrapper", [GPCBF, Oracle])
def test_no_compiles_after_the_first_world(wrapper):
    env = wrapper(random_nav(), **COARSE)
    shapes = (env.safety_filter.mapper.grid.shape, env.safety_filter.barrier.grid.shape)
    episode(env, SEEDS[0])
    before = _compiles[0]
    worlds = [env.unwrapped.world]
    for s in SEEDS[1:]:
        episode(env, s)
        worlds.append(env.unwrapped.world)
    assert _compiles[0] == before, f"{wrapper.__name__} compiled {_compiles[0] - before} kernels on later worlds"
    assert len({id(w) for w in worlds}) == len(SEEDS) and env.world_changes == len(SEEDS)  # the first reset leaves the pre-reset world too
    # the filter was followed, not rebuilt: same grids
    assert (env.safety_filter.mapper.grid.shape, env.safety_filter.barrier.grid.shape) == shapes
    env.close()


def test_gpcbf_map_is_the_new_worlds():
    """After a world change the filter's ℓ and h equal those of a filter built for the new world:
    nothing of the old world's map remains."""
    # forests: their open space is what the coarse GP-SDF certifies (it certifies little in the
    # thin-walled kinds at 0.5 m), so h has a certified region to compare
    followed = GPCBF(random_nav("forest"), **COARSE)
    episode(followed, 0, steps=30)
    info = episode(followed, 1, steps=0)
    fresh = GPCBF(random_nav("forest"), **COARSE)
    fresh_info = episode(fresh, 1, steps=0)
    assert followed.unwrapped.world.name == fresh.unwrapped.world.name
    a, b = followed.safety_filter, fresh.safety_filter
    np.testing.assert_array_equal(a.mapper.sdf, b.mapper.sdf)
    np.testing.assert_allclose(a.barrier.values, b.barrier.values, atol=1e-6)
    assert info["safety_filter"]["h"] == pytest.approx(fresh_info["safety_filter"]["h"], abs=1e-6)
    assert a.barrier.safe_fraction() > 0.0 and info["safety_filter"]["start_certified"]
    # certified-free map nodes are free in the new world (the old world's obstacles are gone)
    grid = a.mapper.grid
    free = a.mapper.sdf >= 0.0
    true = followed.unwrapped.world.signed_distance(grid.points()) - JACKAL_RADIUS
    assert free.any() and np.all(true[free] > -0.05)
    followed.close()
    fresh.close()


def test_oracle_h_follows_the_new_world():
    env = Oracle(random_nav(), **COARSE)
    episode(env, SEEDS[0])
    episode(env, SEEDS[1], steps=0)
    world = env.unwrapped.world
    mapper = env.safety_filter.mapper
    assert mapper.world is world
    np.testing.assert_allclose(mapper.sdf, world.signed_distance(mapper.grid.points()) - JACKAL_RADIUS)
    # the refined h never exceeds ℓ = min(clearance, v − v_min): sampled states of the new world
    rng = np.random.default_rng(0)
    xmin, ymin, xmax, ymax = world.bounds
    for _ in range(50):
        x = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax), rng.uniform(-np.pi, np.pi), rng.uniform(0, 1)])
        h, _ = env.safety_filter.barrier.value_and_grad(x)
        bound = float(mapper.query(x[:2])) + 0.5 * 0.5 * np.sqrt(2)  # + the map's interpolation slack
        assert h <= bound, (x, h, bound)
    env.close()


def test_dstar_lite_plans_in_the_new_world():
    env = DStarLite(random_nav(), map_resolution=0.5, plan_resolution=0.5)
    shape = env.navigator.grid.shape
    episode(env, SEEDS[0])
    episode(env, SEEDS[1], steps=1)
    c = env.navigator
    world = env.unwrapped.world
    assert c.grid.shape == shape and c.path_xy
    pts = np.asarray(c.path_xy[1:-1])  # the planning nodes: the first point is the robot, the last the goal
    # the path runs through the new world's free space from the robot
    assert np.all(world.signed_distance(pts) > 0.0)
    assert np.linalg.norm(pts[0] - env.unwrapped.state[:2]) < 1.0
    xmin, ymin, xmax, ymax = world.bounds
    assert np.all((pts >= [xmin, ymin]) & (pts <= [xmax, ymax]))
    env.close()


def _wall_world() -> World:
    # the start 0.4 m from a box face: the disk's clearance is ~0.07 m, too little to stop at any speed
    return World("wall_start", (0.0, 0.0, 10.0, 10.0), (2.0, 5.0, 0.0), ((8.0, 5.0),),
                 (Box((2.0 + 0.4 + 0.5, 5.0), (1.0, 4.0)),))


def test_uncertified_start_is_reported_and_warned():
    env = GPCBF(gym.make("gpcbf_gym/Nav-v0", world=_wall_world(), lidar_beams=60), **COARSE)
    with pytest.warns(UncertifiedStartWarning, match="not certified"):
        _, info = env.reset(seed=0)
    rec = info["safety_filter"]
    assert rec["start_certified"] is False and rec["start_h_max"] < 0.0
    env.close()


def test_certified_start_does_not_warn():
    world = World("open", (0.0, 0.0, 10.0, 10.0), (2.0, 5.0, 0.0), ((8.0, 5.0),), ())
    env = Oracle(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=60), **COARSE)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UncertifiedStartWarning)
        _, info = env.reset(seed=0)
    rec = info["safety_filter"]
    assert rec["start_certified"] is True and rec["start_h_max"] >= 0.0
    certified, h_max = start_certificate(env.safety_filter.barrier, env.unwrapped.dynamics, info["state"])
    assert (certified, h_max) == (True, rec["start_h_max"])
    env.close()


def test_the_reset_reports_its_convergence():
    """info["safety_filter"] says how many substeps the reset's convergence took and whether it
    met convergence_eps: against the barrier's own converge on the same ℓ, and at a cap too low."""
    world = World("open", (0.0, 0.0, 10.0, 10.0), (2.0, 5.0, 0.0), ((8.0, 5.0),), (Box((6.0, 5.0), (1.0, 2.0)),))
    env = Oracle(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=60), **COARSE)
    _, info = env.reset(seed=0)
    rec = info["safety_filter"]
    n = rec["start_substeps"]
    assert rec["start_converged"] is True and n >= 20
    env.close()
    # the same convergence capped where it stopped, and one check (10 substeps) before it
    for cap, converged in ((n, True), (n - 10, False)):
        capped = Oracle(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=60), **COARSE, max_iterations=cap)
        _, info = capped.reset(seed=0)
        assert (info["safety_filter"]["start_substeps"], info["safety_filter"]["start_converged"]) == (cap, converged)
        capped.close()


def test_map_bounds():
    nav = gym.make("gpcbf_gym/SimpleNav-v0").unwrapped
    assert nav.map_bounds == tuple(float(b) for b in nav.world.bounds) and not nav.world_varies
    rnd = gym.make("gpcbf_gym/RandomNav-v0", kind="forest").unwrapped
    assert rnd.map_bounds == (0.0, 0.0, *rnd.max_size) and rnd.world_varies
    assert env_map_bounds(rnd) == rnd.map_bounds


def test_tiled_region_convergence_matches_the_region_kernel():
    """``fixed_shapes``: the initial convergence tiled with the window kernel reaches the fixed
    point the box-shaped kernel reaches (the box spans two windows here)."""
    world = World("strip", (0.0, 0.0, 24.0, 8.0), (2.0, 4.0, 0.0), ((20.0, 4.0),),
                  obstacles=(Circle((5.0, 4.0), 0.6), Box((3.0, 6.5), (2.0, 0.5))))
    grid = Grid2D.from_bounds(world.bounds, 0.25)
    pts = grid.points()
    seen = np.linalg.norm(pts - np.array([2.0, 4.0]), axis=-1) < 5.0
    l_sdf = np.where(seen, world.clearance(pts), -1.0)
    cfg = RefineConfig(n_theta=8, n_v=4)
    region, tiled = RefinedBarrier(grid, config=cfg), RefinedBarrier(grid, config=cfg, fixed_shapes=True)
    for b in (region, tiled):
        b.set_constraint(l_sdf)
    box = (-1.0, -1.0, 13.0, 9.0)
    assert region.converge_region(box)[1]
    assert tiled.converge_region(box)[1]
    assert (region.values >= 0).sum() > 0
    np.testing.assert_allclose(tiled.values, region.values, atol=2e-3)
    assert np.mean((tiled.values >= 0) != (region.values >= 0)) < 1e-3


class _SpeedBarrier(Barrier):
    """h(x) = 1 − v: a fixed constraint that no map feeds (the filter has no mapper)."""

    def set_constraint(self, l_sdf, dirty=None):
        pass

    def refine(self, center=None):
        pass

    def converge(self):
        pass

    def value_and_grad(self, state):
        return 1.0 - float(state[3]), np.array([0.0, 0.0, 0.0, -1.0])

    def safe_fraction(self):
        return 1.0


def test_a_filter_without_a_mapper_is_rebuilt_for_a_new_world():
    from gpcbf_gym.filters import SafetyFilter
    from gpcbf_gym.wrappers import SafetyFilterWrapper

    made = []

    def make_filter(base):
        made.append(SafetyFilter(base.dynamics, None, _SpeedBarrier()))
        return made[-1]

    env = SafetyFilterWrapper(gym.make("gpcbf_gym/RandomNav-v0", kind="forest"), make_filter)
    worlds = []
    for seed in SEEDS[:2]:
        env.reset(seed=seed)
        worlds.append(env.unwrapped.world)
        env.step(np.zeros(2, dtype=np.float32))
    assert worlds[0] is not worlds[1] and env.world_changes >= 1
    assert len(made) == 1 + env.world_changes and env.safety_filter is made[-1]
    env.close()
