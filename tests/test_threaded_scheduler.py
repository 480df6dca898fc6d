"""The wall-clock (real-robot) scheduler: map and refine run in background threads while the
control loop filters at 40 Hz; lookups never see a torn value function."""
from __future__ import annotations

import threading
import time

import gymnasium as gym
import numpy as np

import gpcbf_gym  # noqa: F401
from gpcbf_gym.baselines import PDController
from gpcbf_gym.wrappers import GPCBF


def test_threaded_mode_updates_in_background_and_stays_safe():
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), threaded=True, map_resolution=0.2, n_theta=16, map_hz=10.0, refine_hz=3.0)
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    try:
        min_clear = np.inf
        # run until the background loops have done a few updates (bounded: a loaded CI machine
        # is slower, an unloaded one takes ~1 s)
        t_end = time.monotonic() + 30.0
        steps = 0
        sf = {"map_updates": 0, "refine_updates": 0}
        while time.monotonic() < t_end and not (sf["map_updates"] > 3 and sf["refine_updates"] > 2):
            obs, _, term, trunc, info = env.step(pd(obs, info))
            steps += 1
            min_clear = min(min_clear, info["clearance"])
            sf = info["safety_filter"]
            assert np.all(np.isfinite(sf["u_safe"]))
            assert sf["fallback"] or sf["residual"] >= -1e-6
            time.sleep(env.unwrapped.dt)  # pace the loop like the robot would
            assert not term
        assert steps > 10
        assert min_clear > 0.0
        # the background loops ran (the reset did one map update and the convergence)
        assert sf["map_updates"] > 3 and sf["refine_updates"] > 2
        names = {t.name for t in threading.enumerate()}
        assert {"gpcbf-map", "gpcbf-refine"} <= names
    finally:
        env.close()
    time.sleep(0.1)
    assert not ({"gpcbf-map", "gpcbf-refine"} & {t.name for t in threading.enumerate()})


def test_lookup_is_consistent_during_concurrent_refine():
    """Every lookup taken while another thread refines equals h at one of the published
    versions' values in that block: with the publish lock, no value outside [old, new] appears."""
    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.mapping import GroundTruthMapper
    from gpcbf_gym.reachability import RefineConfig, RefinedBarrier
    from gpcbf_gym.worlds import simple_nav

    world = simple_nav()
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    mapper = GroundTruthMapper(world, grid)
    mapper.update({}, np.zeros(4))
    barrier = RefinedBarrier(grid, config=RefineConfig(n_theta=16))
    barrier.set_constraint(mapper.sdf)
    state = np.array([2.0, 2.0, 0.3, 0.5])
    stop = threading.Event()

    def refine_loop():
        while not stop.is_set():
            barrier.refine(n_steps=5, center=state)

    values = []
    th = threading.Thread(target=refine_loop)
    th.start()
    try:
        for _ in range(300):
            values.append(barrier.value_and_grad(state)[0])
    finally:
        stop.set()
        th.join()
    values = np.array(values)
    assert np.all(np.isfinite(values))
    # refinement only lowers h (h ← min(ℓ, ·) from h⁰ = ℓ): the lookups are non-increasing in time
    assert np.all(np.diff(values) <= 1e-6)


def test_dstar_lite_runs_threaded():
    """The threaded scheduler drives the D* Lite controller's map loop (replanning) and its
    refine hook like the filters' (a signature mismatch there once stopped its loop)."""
    from gpcbf_gym.baselines import DStarLite

    env = DStarLite(gym.make("gpcbf_gym/SimpleNav-v0"), threaded=True, map_resolution=0.2, map_hz=10.0, refine_hz=3.0)
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    try:
        replans0 = env.safety_filter.replans
        # 1.5 s of wall clock: a handful of 3 Hz refine ticks (the loop's first tick is at start)
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            obs, _, _, _, info = env.step(pd(obs, info))  # raises if a background loop failed
            time.sleep(env.unwrapped.dt)
        assert not env._scheduler.errors
        assert info["safety_filter"]["map_updates"] > 3
        assert env.safety_filter.replans > replans0  # the background map updates replanned
    finally:
        env.close()
