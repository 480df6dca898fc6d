"""The Mapper and Barrier contracts: what every part declares, the defaults a part inherits, and a
mapper and barrier written only against the contracts, outside the package, in the filter."""

import numpy as np
import pytest

from gpcbf_gym.barriers import Barrier, RefinedBarrier, SDFBarrier
from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.filters import SafetyFilter, SchedulerConfig
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFMapper, GroundTruthMapper, ISDFMapper, Mapper, MapUpdate, OccupancyMapper
from gpcbf_gym.mapping.base import bilinear, changed_box, parse_scan

GRID = Grid2D.from_bounds((0.0, 0.0, 6.0, 6.0), 0.2)
RADIUS = 0.25


class NearestHitMapper(Mapper):
    """A third-party mapper: ℓ_sdf = distance to the nearest hit seen so far, minus the robot
    radius, on the nodes some beam has swept; −1 elsewhere. No optional capability."""

    def __init__(self, grid: Grid2D) -> None:
        self.grid = grid
        self.n_updates = 0
        self.reset()

    def reset(self) -> None:
        self._hits = np.zeros((0, 2))
        self._seen = np.zeros(self.grid.shape, bool)
        self._sdf = np.full(self.grid.shape, -1.0)

    def update(self, scan: dict, state: np.ndarray) -> MapUpdate:
        n, origin, ang, r, hit = parse_scan(scan, state)
        pts = origin[:2] + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        self._hits = np.concatenate([self._hits, pts[hit]])
        nodes = self.grid.points()
        self._seen |= np.linalg.norm(nodes - origin[:2], axis=-1) < r.min()
        d = np.min(np.linalg.norm(nodes[..., None, :] - self._hits, axis=-1), axis=-1)
        new = np.where(self._seen, d - RADIUS, -1.0)
        dirty = changed_box(self._sdf, new)
        self._sdf = new
        self.n_updates += 1
        return MapUpdate(dirty, n, n - len(r), len(self._hits), 0.0)

    @property
    def sdf(self) -> np.ndarray:
        return self._sdf

    def query(self, points: np.ndarray) -> np.ndarray:
        return bilinear(self.grid, self._sdf, points, -1.0)


class ClearanceBarrier(Barrier):
    """A third-party barrier: h(x) = ℓ_sdf(px, py), ∇h by central differences. Only the
    required methods; it logs what the filter calls."""

    def __init__(self, grid: Grid2D) -> None:
        self.grid = grid
        self.l_sdf = None
        self.calls = []

    def set_constraint(self, l_sdf, dirty=None):
        self.l_sdf = np.array(l_sdf, dtype=float)
        self.calls.append("set_constraint")

    def refine(self, center=None):
        self.calls.append("refine")
        return 0.0

    def converge(self):
        self.calls.append("converge")
        return 0, True

    def value_and_grad(self, state):
        p, e = np.asarray(state[:2], dtype=float), 1e-4
        f = lambda q: float(bilinear(self.grid, self.l_sdf, np.asarray(q), -1.0))  # noqa: E731
        grad = np.zeros(len(state))
        grad[0] = (f(p + [e, 0]) - f(p - [e, 0])) / (2 * e)
        grad[1] = (f(p + [0, e]) - f(p - [0, e])) / (2 * e)
        return f(p), grad

    def safe_fraction(self):
        return float(np.mean(self.l_sdf >= 0.0))


def ring_scan(x: float, y: float, r: float = 2.0, n: int = 72) -> dict:
    """A scan from (x, y) that sees a circular wall of radius r around it."""
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return {"ranges": np.full(n, r), "angles": ang, "origin": np.array([x, y, 0.0]), "range_max": 8.0}


def test_capabilities_default_to_none():
    assert not Mapper.supports_pipelining and not Mapper.supports_lazy
    assert not (Barrier.reads_map_at_refine or Barrier.supports_async_refine or Barrier.supports_region_convergence)
    m, b = NearestHitMapper(GRID), ClearanceBarrier(GRID)
    assert not m.supports_pipelining and not m.supports_lazy and not b.reads_map_at_refine
    assert m.flush() is None and m.refresh() is None and not m.pending and not m.stale
    with pytest.raises(NotImplementedError, match="supports_pipelining"):
        m.begin_update(ring_scan(3, 3), np.zeros(4))
    with pytest.raises(NotImplementedError, match="supports_lazy"):
        m.fuse(ring_scan(3, 3), np.zeros(4))
    b.set_constraint(np.zeros(GRID.shape))
    b.reset()
    b.warm_up(lean=True)
    b.refine_async(center=np.zeros(4))  # the eager thing: a refine, published at once
    assert b.converge_region((0.0, 0.0, 1.0, 1.0)) == (0, True)  # converges everywhere
    assert b.calls == ["set_constraint", "refine", "converge"] and not b.pending and not b.publish()


def test_every_part_of_the_package_declares_its_capabilities():
    assert GPSDFMapper.supports_pipelining and GPSDFMapper.supports_lazy
    for eager in (OccupancyMapper, ISDFMapper, GroundTruthMapper):
        assert issubclass(eager, Mapper) and not eager.supports_pipelining and not eager.supports_lazy
    assert RefinedBarrier.reads_map_at_refine and RefinedBarrier.supports_async_refine
    assert RefinedBarrier.supports_region_convergence and RefinedBarrier.supports_frontier
    assert not (Barrier.supports_frontier or SDFBarrier.supports_frontier)
    assert issubclass(SDFBarrier, Barrier)
    assert not (SDFBarrier.reads_map_at_refine or SDFBarrier.supports_async_refine or SDFBarrier.supports_region_convergence)


def test_a_declared_capability_must_be_implemented():
    with pytest.raises(TypeError, match="supports_lazy but does not override fuse, refresh, stale"):
        type("HalfLazy", (NearestHitMapper,), {"supports_lazy": True})
    with pytest.raises(TypeError, match="supports_async_refine but does not override refine_async, publish"):
        type("HalfAsync", (ClearanceBarrier,), {"supports_async_refine": True, "pending": property(lambda s: False)})
    with pytest.raises(TypeError, match="abstract"):
        type("NoQuery", (Mapper,), {"reset": lambda s: None, "update": lambda s, a, b: None,
                                    "sdf": property(lambda s: None)})()


def test_the_filter_refuses_parts_that_do_not_implement_the_contracts():
    class DuckMapper:  # every method, but no declared capabilities
        grid = GRID
        reset = update = query = lambda *a: None
        sdf = np.zeros(GRID.shape)

    with pytest.raises(TypeError, match="mapper must subclass gpcbf_gym.mapping.Mapper"):
        SafetyFilter(Jackal4D(), DuckMapper(), ClearanceBarrier(GRID))
    with pytest.raises(TypeError, match="barrier must subclass gpcbf_gym.barriers.Barrier"):
        SafetyFilter(Jackal4D(), NearestHitMapper(GRID), object())


def test_third_party_parts_run_in_the_filter_and_are_mapped_eagerly():
    """Under the default schedule (async_map, lazy_map, async_refine all on), a mapper that
    declares no pipelining is mapped with update() at every map tick and its map reaches the
    barrier in the same call; a barrier without async refine is refined with refine()."""
    mapper, barrier = NearestHitMapper(GRID), ClearanceBarrier(GRID)
    sf = SafetyFilter(Jackal4D(), mapper, barrier, scheduler_config=SchedulerConfig())
    state = np.array([3.0, 3.0, 0.0, 0.3])
    sf.reset(state, ring_scan(3.0, 3.0), t=0.0)
    assert barrier.calls[:2] == ["set_constraint", "converge"]
    assert mapper.n_updates == 1 and sf.refine_updates == 1
    np.testing.assert_array_equal(barrier.l_sdf, mapper.sdf)
    for k in range(1, 41):
        state = state + np.array([0.3 * 0.025, 0.0, 0.0, 0.0])
        n_before = mapper.n_updates
        sf.observe(k * 0.025, state, ring_scan(*state[:2]))
        if mapper.n_updates != n_before:  # this scan's map is in the barrier now, not a tick later
            np.testing.assert_array_equal(barrier.l_sdf, mapper.sdf)
        u, info = sf(state, np.array([0.5, 0.0]))
        assert np.all(np.isfinite(u)) and info.h == pytest.approx(barrier.value_and_grad(state)[0])
    assert mapper.n_updates == 1 + 10 and sf.map_updates == 11
    assert barrier.calls.count("refine") == 3 and sf.refine_updates == 4  # 0.35, 0.675, 1.0 s
    assert 0.0 < sf.safe_fraction < 1.0


def test_the_planner_navigates_on_a_mapper_from_outside_the_package():
    """PlannerPolicy plans on any Mapper: a third-party one on a finer grid than the planner's is
    read at the planning grid's nodes, its blocked cells are ℓ < block_margin there, and the
    robot drives around the box it maps without touching it."""
    import gymnasium as gym

    import gpcbf_gym  # noqa: F401  (registers the envs)
    from gpcbf_gym.policies import PlannerPolicy
    from gpcbf_gym.worlds import World
    from gpcbf_gym.worlds.world import Box

    world = World(name="box", bounds=(0.0, 0.0, 6.0, 6.0), start=(1.0, 3.0, 0.0), goals=((5.0, 3.0),),
                  obstacles=(Box((3.0, 3.0), (0.6, 1.2)),))
    env = gym.make("gpcbf_gym/Nav-v0", world=world)
    mapper = NearestHitMapper(GRID)
    nav = PlannerPolicy(env, mapper=mapper, resolution=0.4, unknown_cost=0.0)
    assert nav.mapper is mapper and nav.grid.shape == (16, 16)
    obs, info = env.reset(seed=0)
    for _ in range(120):  # 3 s
        obs, _, term, _, info = env.step(nav(obs, info))
        assert not info["collision"]
    assert mapper.n_updates == nav.map_updates >= 12  # 4 Hz
    np.testing.assert_array_equal(nav.blocked, mapper.query(nav.grid.points()) < nav.config.block_margin)
    cells = nav.grid.index_of(np.asarray(nav.path_xy[1:-1]))
    assert len(cells) and not nav.blocked[cells[:, 0], cells[:, 1]].any()
    assert info["state"][0] > 1.5  # on its way
    with pytest.raises(TypeError, match="Mapper"):
        PlannerPolicy(env, mapper=object())


def test_the_envs_are_robot_envs_and_the_wrapper_names_what_is_missing():
    import gymnasium as gym

    from gpcbf_gym.envs.base import RobotEnv
    from gpcbf_gym.wrappers import SafetyFilterWrapper

    for env_id in ("gpcbf_gym/SimpleNav-v0", "gpcbf_gym/RandomNav-v0"):
        env = gym.make(env_id, lidar_beams=8)
        assert isinstance(env.unwrapped, RobotEnv)
        env.close()

    class NoWorld(gym.Env):  # the action box of a NavEnv, nothing else
        action_space = gym.spaces.Box(-1.0, 1.0, (2,))
        observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
        dynamics = Jackal4D()

    with pytest.raises(TypeError, match="RobotEnv.*`dt`, `world`, `map_bounds`, `world_varies`, `action_to_control`"):
        SafetyFilterWrapper(NoWorld(), make_filter=lambda base: None)
