"""The typed method config (gpcbf_gym/filters/config.py): built once from flat keys with every
derived default, spelled back as flat keys, and accepted by the method factories as config=."""
import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.baselines import Oracle
from gpcbf_gym.baselines.dstar_lite import DStarConfig, DStarLite
from gpcbf_gym.filters.config import (GPCBFConfig, GridConfig, map_resolution, refine_keys,
                                      sound_gp_sdf_keys)
from gpcbf_gym.mapping import GPSDFConfig
from gpcbf_gym.methods import METHODS
from gpcbf_gym.reachability import RefineConfig
from gpcbf_gym.wrappers import GPCBF

COARSE = {"map_resolution": 0.4, "n_theta": 8, "n_v": 5}


@pytest.fixture
def env():
    e = gym.make("gpcbf_gym/SimpleNav-v0")
    yield e
    e.close()


def _sections(f):
    return (f.config, f.schedule, f.barrier.config, f.mapper.grid.shape, getattr(f.mapper, "config", None))


def test_from_flat_derives_every_default(env):
    base = env.unwrapped
    cfg = GPCBFConfig.from_flat(base, COARSE, mapper_keys=sound_gp_sdf_keys)
    assert cfg.qp.sample_dt == base.dt  # the env's step
    assert cfg.refine.clearance_margin > 0.0  # what the grid and the period cannot resolve
    assert cfg.mapper == GPSDFConfig.sound()
    assert cfg.grid == GridConfig(bounds=tuple(float(b) for b in base.map_bounds), resolution=0.4)
    given = GPCBFConfig.from_flat(base, {**COARSE, "sample_dt": None, "clearance_margin": 0.0})
    assert given.qp.sample_dt is None and given.refine.clearance_margin == 0.0
    assert given.mapper == GPSDFConfig.paper()
    with pytest.raises(TypeError, match=r"GPCBF got unknown config keys: \['bogus'\]"):
        GPCBFConfig.from_flat(base, {"bogus": 1})


def test_flat_round_trips(env):
    base = env.unwrapped
    cfg = GPCBFConfig.from_flat(base, {**COARSE, "gamma": 0.3, "beta": 1.5})
    assert GPCBFConfig.from_flat(base, cfg.flat()) == cfg
    d = DStarConfig.from_flat(base, {"plan_resolution": 0.4, "margin": 0.1})
    assert DStarConfig.from_flat(base, d.flat()) == d
    assert dataclasses.is_dataclass(cfg) and dataclasses.fields(cfg)  # frozen sections
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.qp = None


def test_the_map_resolution_default_lives_in_one_place(env):
    base = env.unwrapped
    default = RefineConfig.paper().xy_resolution
    assert map_resolution({}) == default
    assert GPCBFConfig.from_flat(base).grid.resolution == default
    assert DStarConfig.from_flat(base).grid.resolution == default
    assert refine_keys({})[1] == default
    assert GPCBFConfig.from_flat(base, {"xy_resolution": 0.25}).grid.resolution == 0.25
    assert refine_keys({"xy_resolution": 0.25, "beta": 1.0}) == (RefineConfig(xy_resolution=0.25), 0.25)


def test_factories_take_a_typed_config(env):
    base = env.unwrapped
    flat = GPCBF(env, **COARSE).safety_filter
    typed = GPCBF(env, config=GPCBFConfig.from_flat(base, COARSE, mapper_keys=sound_gp_sdf_keys)).safety_filter
    assert _sections(typed) == _sections(flat)
    by_registry = METHODS["gpcbf"](env, config=GPCBFConfig.from_flat(base, COARSE, mapper_keys=sound_gp_sdf_keys))
    assert _sections(by_registry.safety_filter) == _sections(flat)
    oracle = Oracle(env, config=GPCBFConfig.from_flat(base, COARSE, mapper_keys=None)).safety_filter
    assert _sections(oracle) == _sections(Oracle(env, **COARSE).safety_filter)
    d = DStarLite(env, config=DStarConfig.from_flat(base, {"plan_resolution": 0.4})).navigator
    assert d.config == DStarLite(env, plan_resolution=0.4).navigator.config and d.grid.shape == (26, 26)


def test_a_typed_config_is_checked(env):
    cfg = GPCBFConfig.from_flat(env.unwrapped, COARSE)
    with pytest.raises(TypeError, match="config= or flat config keys, not both"):
        GPCBF(env, config=cfg, gamma=0.2)
    other = dataclasses.replace(cfg, grid=dataclasses.replace(cfg.grid, bounds=(0.0, 0.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="map bounds"):
        GPCBF(env, config=other)


def test_a_filtered_policy_builds_the_filter_gpcbf_builds(env):
    """FilteredPolicy's default filter is the composition ``GPCBF(env, **keys)`` builds, the
    sound map bound included (a key of the caller's still sets another)."""
    from gpcbf_gym.policies import FilteredPolicy

    fp = FilteredPolicy(lambda obs, info: np.zeros(2, np.float32), env, **COARSE)
    assert _sections(fp.safety_filter) == _sections(GPCBF(env, **COARSE).safety_filter)
    assert fp.safety_filter.mapper.config == GPSDFConfig.sound()
    far = FilteredPolicy(lambda obs, info: np.zeros(2, np.float32), env, **COARSE, hit_cap="far")
    assert far.safety_filter.mapper.config.hit_cap == "far" != GPSDFConfig.sound().hit_cap
