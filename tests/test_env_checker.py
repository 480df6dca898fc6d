"""Every filtered env passes Gymnasium's and SB3's env checkers: every registered id × every method.

The checkers reset several times with the same seed and compare the infos exactly, so this is
also the test that ``info["safety_filter"]`` holds no wall-clock numbers. Each reset maps the
first scan and converges the value function from scratch, so the methods run on a coarse map
(0.5 m), few heading/speed nodes and a capped convergence: the checkers test the API contract,
not the filter's accuracy.
"""
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gpcbf_gym
from gpcbf_gym.baselines import GPSDF, ISDF, SDFCBF, DStarLite, Oracle
from gpcbf_gym.wrappers import GPCBF, TIMING_KEYS, filter_timing

#: cheap settings of the refined-barrier compositions (GP-CBF and the baselines built like it)
CHEAP_REFINED = dict(map_resolution=0.5, n_theta=8, n_v=3, max_iterations=20)
METHODS = {
    "none": (None, {}),
    "gpcbf": (GPCBF, CHEAP_REFINED),
    "oracle": (Oracle, CHEAP_REFINED),
    "gpsdf": (GPSDF, CHEAP_REFINED),
    "sdfcbf": (SDFCBF, CHEAP_REFINED),
    "isdf": (ISDF, CHEAP_REFINED),
    "dstar": (DStarLite, dict(map_resolution=0.5, plan_resolution=0.5)),
}
# the ids the package registers for simulation (JackalROS2-v0 needs a robot on the DDS graph)
ENV_IDS = [i for i in gym.registry if i.startswith("gpcbf_gym/") and i != "gpcbf_gym/JackalROS2-v0"]


def make(env_id: str, method: str, **env_kwargs) -> gym.Env:
    wrapper, config = METHODS[method]
    env = gym.make(env_id, **env_kwargs)
    return env if wrapper is None else wrapper(env, **config)


def run_checkers(env: gym.Env) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        # the only expected warning: the checker is handed a wrapped env, as a user would
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        check_env(env)
    sb3_check_env(env, warn=False)


def test_registered_ids_are_the_package_ids():
    assert sorted(ENV_IDS) == sorted(gpcbf_gym.ENV_IDS)


def test_filtered_env_passes_both_checkers_with_render():
    """The fast representative: GP-CBF on SimpleNav, with the rgb_array render check."""
    env = make("gpcbf_gym/SimpleNav-v0", "gpcbf", render_mode="rgb_array")
    run_checkers(env)
    # the checkers' steps left the timings where they belong, not in info
    assert set(env.last_timing) == set(TIMING_KEYS)
    assert filter_timing(env) == env.last_timing
    env.close()


def test_filtered_random_nav_passes_both_checkers():
    """A new world at every reset: the checkers' resets on different seeds change the world under
    the filter, which follows it (and their same-seed resets must still give equal infos)."""
    from gpcbf_gym.wrappers import UncertifiedStartWarning

    env = make("gpcbf_gym/RandomNav-v0", "gpcbf", kind=["forest", "rooms"])
    with warnings.catch_warnings():
        # the capped convergence of the cheap config may leave a start uncertified (it warns)
        warnings.simplefilter("ignore", UncertifiedStartWarning)
        run_checkers(env)
    assert env.world_changes >= 2
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_and_method_passes_both_checkers(env_id, method):
    env = make(env_id, method)
    run_checkers(env)
    env.close()


def test_checker_catches_wall_clock_info():
    """The opt-in timing info differs between same-seed runs: the checker must see it, which is
    why it is off by default (and the test above could fail)."""
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), timing=True, **CHEAP_REFINED)
    with pytest.raises(AssertionError, match="info"):
        run_checkers(env)
    env.close()


def test_timing_info_is_opt_in():
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), **CHEAP_REFINED)
    _, info = env.reset(seed=0)
    assert "safety_filter_timing" not in info
    assert not set(TIMING_KEYS) & set(info["safety_filter"])
    assert env.last_timing["init_time_s"] > 0.0
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert "safety_filter_timing" not in info and not set(TIMING_KEYS) & set(info["safety_filter"])
    assert set(env.last_timing) == set(TIMING_KEYS) and env.last_timing["filter_time_s"] > 0.0
    env.close()

    timed = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), timing=True, **CHEAP_REFINED)
    _, info = timed.reset(seed=0)
    assert info["safety_filter_timing"]["init_time_s"] == timed.last_timing["init_time_s"]
    _, _, _, _, info = timed.step(np.zeros(2, np.float32))
    assert info["safety_filter_timing"] == timed.last_timing
    assert info["safety_filter_timing"]["qp_time_s"] <= info["safety_filter_timing"]["filter_time_s"]
    # gym.make(env.spec) rebuilds it with the same option
    assert timed.spec.additional_wrappers[-1].kwargs["timing"] is True
    timed.close()
    with pytest.raises(TypeError, match="timing must be a bool"):
        GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), timing="yes", **CHEAP_REFINED)


def test_filter_timing_of_an_unfiltered_env_is_empty():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    assert filter_timing(env) == {}
