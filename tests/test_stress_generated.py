"""Random and adversarial policies behind GP-CBF on generated worlds of every kind: no collision,
the true clearance checked at every step (the worlds are ``RandomNav-v0``'s, so the filter follows
a world change at each reset)."""
import warnings

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.policies import AdversarialPolicy, RandomPolicy
from gpcbf_gym.wrappers import GPCBF, UncertifiedStartWarning

FAST = dict(map_resolution=0.2, n_theta=16)
KINDS = ["forest", "rooms", "maze", "warehouse"]
#: RandomNav seeds whose worlds are one of each kind
SEEDS = [0, 1, 4, 11]
EPISODE_S = 12.0


@pytest.mark.slow
def test_stress_policies_never_collide_on_generated_worlds_of_every_kind():
    env = GPCBF(gym.make("gpcbf_gym/RandomNav-v0", kind=KINDS, lidar_noise_std=0.05), **FAST)
    kinds, interventions, moved = set(), {"random": 0, "adversarial": 0}, 0
    for seed in SEEDS:
        for name, policy in (("random", RandomPolicy(env, seed=seed)), ("adversarial", AdversarialPolicy(env))):
            with warnings.catch_warnings():
                # at this coarse grid a start can sit on h = 0 (then the robot only brakes: safe, and
                # reported in info); the episodes that move are counted below
                warnings.simplefilter("ignore", UncertifiedStartWarning)
                obs, info = env.reset(seed=seed)
            kinds.add(env.unwrapped.world.name.split("-")[0])
            start = np.asarray(info["state"][:2])
            for _ in range(int(EPISODE_S / env.unwrapped.dt)):
                obs, _, term, trunc, info = env.step(policy(obs, info))
                sf = info["safety_filter"]
                assert info["clearance"] > 0.0 and not info["collision"], (seed, name, info["clearance"])
                assert np.all(np.isfinite(sf["action_safe"]))
                interventions[name] += int(sf["intervened"])
                if term or trunc:
                    break
            moved += int(np.linalg.norm(np.asarray(info["state"][:2]) - start) > 0.5)
    env.close()
    assert kinds == set(KINDS)
    assert interventions["adversarial"] > 0  # the filter had to act
    assert moved >= len(SEEDS)  # at least half the episodes drove somewhere
