"""The planner policy: on hand-made worlds where the paper's PD stalls or crashes (a wall with a
doorway, a U-shaped trap, a goal behind a shelf row) PlannerPolicy alone reaches the goals
without a collision and the PD does not; it replans when an obstacle appears on its path; its
stall recovery gets it past a doorway that is held shut; same seed, same actions; all 5 goals of
SimpleNav, alone and behind the Oracle filter."""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym  # noqa: F401  (registers the envs)
from gpcbf_gym.policies import PDController, PlannerConfig, PlannerPolicy
from gpcbf_gym.worlds import World
from gpcbf_gym.worlds.world import Box


def doorway_world() -> World:
    """A wall across a 10 × 10 m room with a 1.2 m doorway far from the straight line."""
    return World(name="doorway", bounds=(0.0, 0.0, 10.0, 10.0), start=(2.0, 2.0, 0.0), goals=((8.0, 2.0),),
                 obstacles=(Box((5.0, 3.7), (0.3, 7.4)), Box((5.0, 9.45), (0.3, 1.1))))


def u_trap_world() -> World:
    """A cup open toward the start, the goal straight behind it."""
    return World(name="u_trap", bounds=(0.0, 0.0, 12.0, 10.0), start=(2.0, 5.0, 0.0), goals=((10.0, 5.0),),
                 obstacles=(Box((6.5, 5.0), (0.3, 4.0)), Box((5.25, 6.85), (2.8, 0.3)), Box((5.25, 3.15), (2.8, 0.3))))


def shelf_world() -> World:
    """A shelf row between the start and the goal (hidden behind it), gaps at both ends."""
    return World(name="shelf", bounds=(0.0, 0.0, 12.0, 10.0), start=(6.0, 2.5, math.pi / 2), goals=((6.0, 7.5), (2.0, 8.5)),
                 obstacles=(Box((6.0, 5.0), (8.6, 0.8)),))


def run(env, policy, seconds: float, seed: int = 0):
    """Roll out ``policy``; returns (goals reached, sim time, any collision, actions)."""
    obs, info = env.reset(seed=seed)
    actions, collided = [], False
    for _ in range(int(seconds / env.unwrapped.dt)):
        a = policy(obs, info)
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        collided |= bool(info["collision"])
        if term or trunc:
            break
    return info["goals_reached"], info["sim_time"], collided, np.asarray(actions)


@pytest.mark.parametrize("make_world", [doorway_world, u_trap_world, shelf_world], ids=lambda f: f.__name__)
def test_planner_reaches_goals_where_pd_does_not(make_world):
    w = make_world()
    env = gym.make("gpcbf_gym/Nav-v0", world=w)
    reached_pd, _, collided_pd, _ = run(env, PDController(env), 60.0)
    assert reached_pd < len(w.goals)  # the PD crashes into (or stalls at) the obstacle
    policy = PlannerPolicy(env)
    reached, t, collided, _ = run(env, policy, 60.0)
    assert reached == len(w.goals), (reached, t, policy.status)
    assert not collided
    assert t < 60.0


def test_replans_when_an_obstacle_appears_on_the_path():
    """Drive in an empty room, then swap in the same room with a box on the planned path (the
    scans change, nothing else): the policy replans at once, its path leaves the box, and it
    reaches the goal in the new room without a collision."""
    empty = World(name="empty", bounds=(0.0, 0.0, 10.0, 10.0), start=(1.0, 5.0, 0.0), goals=((9.0, 5.0),))
    blocked = World(name="box", bounds=empty.bounds, start=empty.start, goals=empty.goals,
                    obstacles=(Box((5.5, 5.0), (1.0, 3.0)),))
    env = gym.make("gpcbf_gym/Nav-v0", world=empty)
    policy = PlannerPolicy(env)
    obs, info = env.reset(seed=0)
    for _ in range(80):  # 2 s
        obs, _, _, _, info = env.step(policy(obs, info))
    box = blocked.obstacles[0]
    assert policy.path_xy and any(box.signed_distance(np.asarray(p)) < 0 for p in policy.path_xy)
    replans = policy.replans
    env2 = gym.make("gpcbf_gym/Nav-v0", world=blocked)
    offset = info["sim_time"]
    obs, info = env2.reset(seed=0, options={"state": info["state"]})
    replanned_after = None
    for k in range(int(40.0 / env2.unwrapped.dt)):
        info = dict(info, sim_time=info["sim_time"] + offset + env.unwrapped.dt)
        a = policy(obs, info)
        if replanned_after is None and policy.replans > replans:
            replanned_after = k
            clear = min(float(box.signed_distance(np.asarray(p))) for p in policy.path_xy)
            assert clear > 0.0  # the box's far side is not seen yet: only the seen part is cleared
        obs, _, term, _, info = env2.step(a)
        assert not info["collision"]
        if term:
            break
    assert replanned_after is not None and replanned_after <= 12  # within a map update (4 Hz) and a bit
    assert info["goals_reached"] == 1


class DoorGovernor(gym.ActionWrapper):
    """Brakes the robot whenever it is near ``door`` and heading into it: what a safety filter
    does at a doorway it cannot certify. Turning away releases it."""

    def __init__(self, env, door: tuple[float, float], radius: float) -> None:
        super().__init__(env)
        self.door, self.radius = np.asarray(door), radius

    def action(self, action):
        x = self.env.unwrapped.state
        d = self.door - x[:2]
        if np.hypot(*d) < self.radius and np.cos(np.arctan2(d[1], d[0]) - x[2]) > 0.0:
            return np.array([-1.0, action[1]], dtype=np.float32)
        return action


def test_stall_recovery_finds_the_other_door():
    """Two doorways; the near one is held shut. With stall recovery the policy marks it and goes
    through the far one; with recovery off it waits at the near door until the time runs out."""
    w = World(name="two_doors", bounds=(0.0, 0.0, 10.0, 10.0), start=(2.0, 3.0, 0.0), goals=((8.0, 3.0),),
              obstacles=(Box((5.0, 1.15), (0.3, 2.3)), Box((5.0, 5.9), (0.3, 4.8)), Box((5.0, 9.75), (0.3, 0.5))))
    near_door = (5.0, 2.9)

    def make():
        return DoorGovernor(gym.make("gpcbf_gym/Nav-v0", world=w), near_door, 1.0)

    env = make()
    stuck = PlannerPolicy(env, stall_time_s=math.inf)
    reached, _, collided, _ = run(env, stuck, 75.0)
    assert reached == 0 and not collided and stuck.stalls == 0
    env = make()
    policy = PlannerPolicy(env)
    reached, t, collided, _ = run(env, policy, 75.0)
    assert policy.stalls >= 2  # careful driving first, then the door is marked
    assert reached == 1 and not collided, (t, policy.status)


def test_same_seed_same_actions():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    a = run(env, PlannerPolicy(env), 12.0, seed=3)[3]
    b = run(env, PlannerPolicy(env), 12.0, seed=3)[3]
    assert a.shape == b.shape and np.array_equal(a, b)
    assert np.all(np.abs(a) <= 1.0)


def test_simple_nav_all_goals_and_new_episode_detection():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    policy = PlannerPolicy(env)
    reached, t, collided, actions = run(env, policy, 120.0)
    assert reached == 5 and not collided and t < 120.0
    stats = policy.call_time_stats()
    assert stats["calls"] == len(actions) and stats["median_us"] > 0
    # the next episode (same policy object): the map and plan start again from the reset info
    obs, info = env.reset(seed=1)
    policy(obs, info)
    assert policy.restarts == 1 and policy.map_updates == 1
    reached, _, collided, _ = run(env, policy, 20.0, seed=1)
    assert reached >= 1 and not collided


def test_behind_the_oracle_filter():
    """Through the doorway behind the ground-truth-map filter: no collision, the goal reached."""
    from gpcbf_gym.baselines import Oracle

    env = Oracle(gym.make("gpcbf_gym/Nav-v0", world=doorway_world()), map_resolution=0.2, n_theta=16)
    policy = PlannerPolicy(env)
    reached, t, collided, _ = run(env, policy, 60.0)
    assert reached == 1 and not collided, (reached, t, policy.stalls)


@pytest.mark.slow
def test_behind_gpcbf_on_a_small_world():
    """Behind GP-CBF through a 2.2 m doorway (its conservative bound turns the robot away from
    the 1.5 m doorway of ``doorway_world`` even on a straight, slow approach at this grid)."""
    from gpcbf_gym.wrappers import GPCBF

    w = World(name="wide_doorway", bounds=(0.0, 0.0, 10.0, 10.0), start=(2.0, 2.0, 0.0), goals=((8.0, 2.0),),
              obstacles=(Box((5.0, 3.5), (0.3, 7.0)), Box((5.0, 9.6), (0.3, 0.8))))
    env = GPCBF(gym.make("gpcbf_gym/Nav-v0", world=w), map_resolution=0.2, n_theta=16)
    reached, t, collided, _ = run(env, PlannerPolicy(env), 90.0)
    assert reached == 1 and not collided, (reached, t)


def test_bad_input():
    env = gym.make("gpcbf_gym/SimpleNav-v0")
    with pytest.raises(ValueError, match="resolution"):
        PlannerConfig(resolution=0.0)
    with pytest.raises(ValueError, match="hit_threshold"):
        PlannerConfig(hit_threshold=0)
    with pytest.raises(ValueError, match="v_floor"):
        PlannerConfig(v_floor=2.0)
    with pytest.raises(TypeError, match="unknown config keys"):
        PlannerPolicy(env, resolutoin=0.2)
    p = PlannerPolicy(env, config=PlannerConfig(resolution=0.2), lookahead=1.0)
    assert p.config.resolution == 0.2 and p.config.lookahead == 1.0


def test_the_planners_map_is_the_occupancy_mapper_and_reads_before_a_step():
    """The default map is the mapping package's OccupancyMapper with the navigation preset on the
    planning grid: before any scan only the bounds are occupied, and a reset brings that back."""
    from gpcbf_gym.mapping import OccupancyConfig, OccupancyMapper

    env = gym.make("gpcbf_gym/Nav-v0", world=doorway_world())
    policy = PlannerPolicy(env)
    assert isinstance(policy.mapper, OccupancyMapper) and policy.mapper.grid is policy.grid
    cfg = policy.mapper.config
    assert (cfg.walls, cfg.unobserved, cfg.observe, cfg.hit_threshold) == (True, "free", "ray", 2)
    assert cfg == OccupancyConfig.navigation(distance_cap=cfg.distance_cap)
    border = np.zeros(policy.grid.shape, bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    np.testing.assert_array_equal(policy.occupied, border)
    obs, info = env.reset(seed=0)
    for _ in range(40):
        obs, _, _, _, info = env.step(policy(obs, info))
    assert policy.occupied.sum() > border.sum()  # the wall ahead is on the map
    policy.reset()
    np.testing.assert_array_equal(policy.occupied, border)
