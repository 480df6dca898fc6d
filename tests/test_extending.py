"""Extending the package from outside it: a new mapper, a new barrier and a new nominal policy,
each one class and one registration call, reach ``gpcbf-gym run``, ``gpcbf-gym bench`` and the
bench table (the command line driven in-process, on a coarse grid for a few simulated seconds)."""
import json

import numpy as np
import pytest

from gpcbf_gym.barriers import Barrier
from gpcbf_gym.cli import main
from gpcbf_gym.mapping import Mapper, MapUpdate
from gpcbf_gym.mapping.base import bilinear, changed_box, parse_scan
from gpcbf_gym.methods import METHODS, register_barrier, register_mapper
from gpcbf_gym.policies import POLICIES, register_policy
from gpcbf_gym.worlds.world import JACKAL_RADIUS

FAST = ["--map-resolution", "0.5", "--max-time", "2", "--lidar-beams", "36"]
# the free-disk map of the first scan is too small to certify the start on a 0.5 m grid: the
# filter brakes there, and says so
pytestmark = pytest.mark.filterwarnings("ignore::gpcbf_gym.wrappers.UncertifiedStartWarning")


class FreeDiskMapper(Mapper):
    """ℓ_sdf from the latest scan alone: the disk up to its nearest return is free, so a node in
    it is at least that far from an obstacle, less the robot radius; −1 elsewhere."""

    def __init__(self, grid):
        self.grid = grid
        self.reset()

    def reset(self):
        self._sdf = np.full(self.grid.shape, -1.0)

    def update(self, scan, state):
        n, origin, _, ranges, _ = parse_scan(scan, state)
        r = float(ranges.min()) if len(ranges) else 0.0
        d = np.linalg.norm(self.grid.points() - origin[:2], axis=-1)
        new = np.where(d < r, r - d - JACKAL_RADIUS, -1.0)
        dirty = changed_box(self._sdf, new)
        self._sdf = new
        return MapUpdate(dirty, n, n - len(ranges), 0, 0.0)

    @property
    def sdf(self):
        return self._sdf

    def query(self, points):
        return bilinear(self.grid, self._sdf, points, -1.0)


class ClearanceBarrier(Barrier):
    """h(x) = ℓ_sdf(px, py): no refinement, ∇h by central differences; its values are the map."""

    has_value_grid = True

    def __init__(self, grid2d, dynamics, refine_config):
        self.grid2d = grid2d
        self._v_min = refine_config.v_min
        self._l = None

    @property
    def values(self):
        if self._l is None:
            raise RuntimeError("no map yet")
        return self._l

    @property
    def v_min(self):
        return self._v_min

    def reset(self):
        self._l = None

    def set_constraint(self, l_sdf, dirty=None):
        self._l = np.array(l_sdf, dtype=float)

    def refine(self, center=None):
        return 0.0

    def converge(self):
        return 0, True

    def _h(self, p):
        return float(bilinear(self.grid2d, self.values, np.asarray(p, dtype=float), -1.0))

    def value_and_grad(self, state):
        p, e = np.asarray(state[:2], dtype=float), 1e-3
        grad = np.zeros(len(state))
        grad[0] = (self._h(p + [e, 0]) - self._h(p - [e, 0])) / (2 * e)
        grad[1] = (self._h(p + [0, e]) - self._h(p - [0, e])) / (2 * e)
        return self._h(p), grad

    def safe_fraction(self):
        return float(np.mean(self.values >= 0.0))


class Creep:
    """A nominal policy: creep forward at ``throttle``, never steer."""

    def __init__(self, env, throttle=0.2):
        self.throttle = float(throttle)

    def __call__(self, obs, info):
        return np.array([self.throttle, 0.0], dtype=np.float32)


@pytest.fixture(scope="module", autouse=True)
def registered():
    register_mapper("ext_map", FreeDiskMapper, label="Free-disk map")
    register_barrier("ext_h", ClearanceBarrier, label="Clearance h")
    register_policy("ext_creep", Creep, label="creep")
    yield
    for name in ("ext_map", "ext_h"):
        METHODS.pop(name, None)
    POLICIES.pop("ext_creep", None)


@pytest.mark.parametrize("method", ["ext_map", "ext_h"])
def test_run_takes_the_new_parts(method, tmp_path):
    assert main(["run", "--method", method, "--policy", "ext_creep", "--policy-config", "throttle=0.5",
                 "--no-progress", "--out", str(tmp_path), *FAST]) == 0
    (path,) = tmp_path.glob(f"SimpleNav_{method}_seed0_ext_creep*.json")
    record = json.loads(path.read_text())
    assert record["method"] == method and record["policy"] == "ext_creep" and record["policy_config"] == {"throttle": 0.5}
    assert record["map_updates"] > 0 and record["collisions"] == 0


def test_bench_and_its_table_list_the_new_parts(tmp_path):
    assert main(["bench", "--methods", "ext_map", "ext_h", "--envs", "SimpleNav", "--seeds", "0", "--workers", "1",
                 "--no-reference", "--no-plots", "--preset", "none", "--policy", "ext_creep", "--no-progress",
                 "--out", str(tmp_path), *FAST]) == 0
    records = json.loads((tmp_path / "results.json").read_text())["records"]
    assert sorted(r["method"] for r in records) == ["ext_h", "ext_map"]
    table = (tmp_path / "table.md").read_text()
    assert "Free-disk map" in table and "Clearance h" in table and "creep" in table


def test_registration_refuses_what_is_not_a_part():
    with pytest.raises(TypeError, match="Mapper subclass"):
        register_mapper("ext_bad", object)
    with pytest.raises(TypeError, match="Barrier subclass"):
        register_barrier("ext_bad", FreeDiskMapper)
    assert "ext_bad" not in METHODS


def test_the_registered_methods_are_built_from_the_new_classes():
    import gymnasium as gym

    with METHODS["ext_map"](gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=36), map_resolution=0.5) as env:
        assert isinstance(env.safety_filter.mapper, FreeDiskMapper)
    with METHODS["ext_h"](gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=36), map_resolution=0.5) as env:
        assert isinstance(env.barrier, ClearanceBarrier)
