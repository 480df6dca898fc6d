"""The wall-clock (real-robot) scheduler: map and refine run in background threads while the
control loop filters at 40 Hz; lookups never see a torn value function."""
from __future__ import annotations

import threading
import time

import gymnasium as gym
import numpy as np
import pytest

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
            assert sf["fallback"] or sf["residual"] >= -1e-6 or sf["h_next"] >= -env.safety_filter.config.sample_slack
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
    from gpcbf_gym.barriers import RefinedBarrier
    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.mapping import GroundTruthMapper
    from gpcbf_gym.reachability import RefineConfig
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


def test_stop_waits_for_an_update_in_flight():
    """reset() stops the loops before it resets the map: an update still running then must not
    land in the next episode (stop() once gave up after 5 s and let it)."""
    env = GPCBF(gym.make("gpcbf_gym/SimpleNav-v0"), threaded=True, map_resolution=0.2, n_theta=16, map_hz=10.0)
    f = env.safety_filter
    real = f.update_map
    log = []

    def slow_update(state, scan, **kw):
        log.append(("start", threading.current_thread().name))
        if threading.current_thread().name == "gpcbf-map":
            time.sleep(1.5)
        real(state, scan, **kw)
        log.append(("end", threading.current_thread().name))

    f.update_map = slow_update
    try:
        env.reset(seed=0)
        time.sleep(0.3)  # the map loop is inside its slow update now
        env._scheduler.stop(timeout=10.0)
        n_after_stop = len(log)
        assert log[-1] == ("end", "gpcbf-map")  # stop returned after the update finished
        time.sleep(0.5)
        assert len(log) == n_after_stop  # and nothing ran after it
        with pytest.raises(RuntimeError, match="did not stop"):  # a stuck loop is reported
            env._scheduler.submit(env._state, env._scan)  # stop() dropped the newest data
            env._scheduler.start()
            time.sleep(0.3)
            env._scheduler.stop(timeout=0.1)
    finally:
        f.update_map = real
        env._scheduler._threads = [t for t in env._scheduler._threads if t.is_alive()]
        for t in env._scheduler._threads:
            t.join(10)
        env._scheduler._threads = []
        env.close()
