"""Safe RL training: tiny PPO runs with and without the GP-CBF filter write their logs and a
loadable model; learned and scripted policies behind the filter never lose true clearance."""
import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym
from gpcbf_gym import cli
from gpcbf_gym.policies import FilteredPolicy, detect_algorithm, load_policy
from gpcbf_gym.training import (
    FAST_FILTER_CONFIG,
    InterventionPenalty,
    SafetyStatsCallback,
    TrainConfig,
    train,
)
from gpcbf_gym.worlds import World
from gpcbf_gym.mapping.gp_sdf_config import SOUND_OVERRIDES

pytestmark = pytest.mark.slow  # SB3 training runs

# 90 beams (obs of 97) and short episodes keep each filtered run to a few seconds.
TINY = dict(
    total_timesteps=256, n_envs=2, max_episode_steps=64, lidar_beams=90, checkpoint_freq=128,
    eval_episodes=1, eval_max_time=2.0, algo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for filtered in (True, False):
        d = tmp_path_factory.mktemp("filtered" if filtered else "unfiltered")
        summary = train(TrainConfig(filtered=filtered, out=str(d), **TINY))
        out[filtered] = (d, summary)
    return out


@pytest.mark.parametrize("filtered", [True, False])
def test_tiny_run_writes_logs_checkpoints_eval_and_a_loadable_model(runs, filtered):
    d, summary = runs[filtered]
    for name in ("model.zip", "model.json", "progress.csv", "episodes.csv", "eval.json", "summary.json", "monitor/0.monitor.csv", "monitor/1.monitor.csv"):
        assert (d / name).is_file(), name
    assert list(d.glob("events.out.tfevents.*")), "no TensorBoard event file"
    assert sorted(p.name for p in (d / "checkpoints").glob("*.zip")) == ["ppo_128_steps.zip", "ppo_256_steps.zip"]
    with open(d / "progress.csv", newline="") as fh:
        progress = list(csv.DictReader(fh))
    assert progress and {"safety/collisions", "safety/interventions", "time/total_timesteps"} <= set(progress[0])
    with open(d / "episodes.csv", newline="") as fh:
        episodes = list(csv.DictReader(fh))
    # 2 sub-envs x 128 steps with 64-step episodes: 4 finished episodes, each truncated at 64
    # unless it ended earlier in a collision (unfiltered only).
    tr = summary["training"]
    assert tr["steps"] == 256 and tr["episodes"] == len(episodes) >= 4
    assert sum(int(r["collisions"]) for r in episodes) <= tr["collisions"]
    if filtered:
        assert tr["collisions"] == 0
        assert all(int(r["length"]) == 64 for r in episodes)
        assert tr["interventions"] > 0  # from v = 0 the filter must act (ℓ = v − v_min < 0)
    else:
        assert tr["interventions"] == 0 and tr["fallbacks"] == 0
    ev = json.loads((d / "eval.json").read_text())
    assert ev["filtered"][0]["method"] == "policy+gpcbf" and ev["unfiltered"][0]["method"] == "policy"
    assert ev["filtered"][0]["collisions"] == 0 and ev["filtered"][0]["min_clearance_m"] >= 0.0
    # the saved model loads, with the algorithm detected from the sidecar and from the zip alone
    policy = load_policy(d / "model.zip")
    assert policy.algo == "ppo" and policy.lidar_beams == 90
    (d / "model.json").rename(d / "model.json.bak")
    try:
        assert detect_algorithm(d / "model.zip") == "ppo"
        assert detect_algorithm(d / "checkpoints" / "ppo_128_steps.zip") == "ppo"
    finally:
        (d / "model.json.bak").rename(d / "model.json")
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    obs, info = env.reset(seed=0)
    a = policy(obs, info)
    assert a.shape == (2,) and a.dtype == np.float32 and np.all(np.isfinite(a))


def test_loaded_model_behind_the_filter_via_cli_run_policy(runs, tmp_path):
    d, _ = runs[True]
    # --lidar-beams defaults to 360; the policy's observation (7 + 90) must override it
    assert cli.main(["run", "--policy", str(d / "model.zip"), "--max-time", "4", "--map-resolution", "0.2",
                     "--out", str(tmp_path), "--no-progress"]) == 0
    record = json.loads((tmp_path / "SimpleNav_gpcbf_seed0_model.json").read_text())  # not the PD run's file
    assert record["collisions"] == 0 and record["min_clearance_m"] >= 0.0 and record["sim_time_s"] == pytest.approx(4.0)


def _straight_ahead(obs):
    """Full throttle, no steering: from SimpleNav's start it drives into the east wall."""
    return np.array([1.0, 0.0], dtype=np.float32)


def test_filtered_policy_keeps_true_clearance_every_step_where_the_bare_policy_crashes():
    world = gpcbf_gym.get_world("simple_nav")
    # Unfiltered: the same policy hits the wall (terminated with a collision), so the filter
    # below has something to prevent.
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    obs, info = env.reset(seed=3)
    policy = load_policy(_straight_ahead)
    crashed = False
    for _ in range(800):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if info["collision"]:
            crashed = True
            break
    assert crashed
    # Filtered, driven without a gym wrapper (the real-robot loop): true clearance, from the
    # world's exact signed distance (not the simulator's), stays ≥ 0 on every step.
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    fp = FilteredPolicy(policy, env, map_resolution=0.2, n_theta=16)
    obs, info = env.reset(seed=3)
    fp.reset(obs, info)
    clearances = []
    for _ in range(800):
        obs, _, term, trunc, info = env.step(fp(obs, info))
        clearances.append(float(world.clearance(info["state"][:2])))
        assert not info["collision"]
        if term or trunc:
            break
    assert len(clearances) == 800 and min(clearances) >= 0.0
    assert fp.interventions > 0 and fp.safety_filter.map_updates >= 70  # 10 Hz over 20 s


def test_collisions_are_counted_on_every_step_not_only_at_episode_ends(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    # Facing the west wall 0.27 m away and not terminated on collision: full throttle keeps the
    # robot in collision for many steps of one episode.
    world = World(name="wall", bounds=(0.0, 0.0, 6.0, 6.0), start=(0.6, 3.0, math.pi), goals=((5.0, 3.0),), obstacles=())
    venv = DummyVecEnv([lambda: gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=8, terminate_on_collision=False, max_episode_steps=80)])
    model = PPO("MlpPolicy", venv, n_steps=64, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cb = SafetyStatsCallback(tmp_path / "episodes.csv")
    cb.init_callback(model)
    cb.on_training_start({}, {})
    venv.reset()
    expected = 0
    for _ in range(160):
        obs, rewards, dones, infos = venv.step(np.array([[1.0, 0.0]], dtype=np.float32))
        # independent reference: the world's exact clearance of the step's end state
        expected += int(world.clearance(np.asarray(infos[0]["state"][:2])) < 0.0)
        cb.update_locals({"infos": infos, "dones": dones, "rewards": rewards})
        cb.on_step()
    cb.on_training_end()
    assert cb.episodes == 2 and expected > 2
    assert cb.collisions == expected
    with open(tmp_path / "episodes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sum(int(r["collisions"]) for r in rows) == expected and all(float(r["min_clearance_m"]) < 0 for r in rows)


def test_intervention_penalty_is_the_correction_norm():
    from gpcbf_gym.wrappers import GPCBF

    env = InterventionPenalty(GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90), map_resolution=0.2, n_theta=16), coef=2.0)
    bare = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    env.reset(seed=0)
    bare.reset(seed=0)
    a = np.array([-1.0, 0.0], dtype=np.float32)  # braking at v = 0: the filter must speed up (v ≥ v_min)
    _, r, _, _, info = env.step(a)
    sf = info["safety_filter"]
    _, r_bare, _, _, _ = bare.step(sf["action_safe"])  # same executed action, no penalty
    expected = 2.0 * float(np.linalg.norm(sf["action_nom"] - sf["action_safe"]))
    assert sf["intervened"] and expected > 0
    assert info["intervention_penalty"] == pytest.approx(expected)
    assert r == pytest.approx(r_bare - expected)
    with pytest.raises(KeyError, match="safety_filter"):
        p = InterventionPenalty(gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=8), coef=1.0)
        p.reset(seed=0)
        p.step(a)
    with pytest.raises(ValueError):
        InterventionPenalty(bare, coef=-1.0)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="dqn9")
    with pytest.raises(ValueError):
        TrainConfig(total_timesteps=0)
    with pytest.raises(FileNotFoundError):
        load_policy("/nonexistent/model.zip")
    with pytest.raises(ValueError, match="2-vector"):
        load_policy(lambda obs: np.zeros(3))(np.zeros(4))


def test_train_subcommand_is_registered():
    parser = cli.build_parser()
    args = parser.parse_args(["train", "--no-filter", "--total-timesteps", "10", "--filter-config", '{"map_hz": 5}'])
    from gpcbf_gym.cli.train import config_from_args

    cfg = config_from_args(args)
    assert not cfg.filtered and cfg.total_timesteps == 10 and cfg.filter_config == {**FAST_FILTER_CONFIG, "map_hz": 5}  # added to the preset


def test_sac_tiny_run_saves_a_model_detected_as_sac(tmp_path):
    cfg = TrainConfig(algo="sac", filtered=False, total_timesteps=120, n_envs=1, max_episode_steps=50, lidar_beams=8,
                      checkpoint_freq=0, eval_episodes=0, tensorboard=False, out=str(tmp_path),
                      algo_kwargs={"learning_starts": 50, "batch_size": 32, "buffer_size": 1000})
    summary = train(cfg)
    assert summary["training"]["steps"] == 120 and not (tmp_path / "eval.json").exists()
    (tmp_path / "model.json").unlink()  # detection from the zip alone
    assert detect_algorithm(tmp_path / "model.zip") == "sac"
    assert load_policy(tmp_path / "model.zip").algo == "sac"


def test_load_policy_accepts_obs_only_callables_and_obs_info_controllers():
    from gpcbf_gym.baselines import PDController

    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=8)
    obs, info = env.reset(seed=0)
    pd = PDController(env)
    np.testing.assert_array_equal(load_policy(pd)(obs, info), pd(obs, info))
    np.testing.assert_array_equal(load_policy(lambda o: (0.5, -0.5))(obs), np.array([0.5, -0.5], np.float32))


# --- the learning task, safe-RL pieces, policies from files ------------------------------------

from gpcbf_gym.training.safe_rl import (  # noqa: E402
    CollisionCounter,
    ExecutedActionPPO,
    ExecutedActionSAC,
    LagrangeMultiplier,
    LagrangeUpdateCallback,
    LagrangianReward,
)
from gpcbf_gym.policies.nav_task import NavTask, NavTaskConfig, NavTaskObserver, step_collisions  # noqa: E402
from gpcbf_gym.training import DifficultyCurriculum  # noqa: E402


def _open_room(goal=(3.0, 5.0)):
    """6 × 6 m and empty; the robot faces east, the goal is 2 m to its left (north)."""
    return World(name="open", bounds=(0.0, 0.0, 6.0, 6.0), start=(3.0, 3.0, 0.0), goals=(goal,), obstacles=(), goal_radius=0.4)


def test_task_observation_sectors_goal_and_bounds():
    cfg = NavTaskConfig(sectors=4, range_clip=2.0, goal_clip=4.0)
    obs_fn = NavTaskObserver(cfg)
    # beams at 0, 90, 180, 270 degrees (robot frame) and one at 10 degrees: sector 0 takes the min of 0 and 10 degrees
    scan = {"ranges": np.array([3.0, 1.0, 0.5, 1.5, 0.8]), "angles": np.deg2rad([0.0, 90.0, 180.0, -90.0, 10.0])}
    info = {"state": np.array([1.0, 1.0, np.pi / 2, 0.5]), "scan": scan, "goal": np.array([1.0, 3.0])}
    o = obs_fn(info, np.array([0.2, -0.3]))
    assert o.shape == (cfg.obs_dim,) == (10,) and o.dtype == np.float32
    np.testing.assert_allclose(o[:4], [0.4, 0.5, 0.25, 0.75])  # min(r, 2) / 2 per sector
    np.testing.assert_allclose(o[4:7], [0.5, 1.0, 0.0], atol=1e-6)  # 2 m straight ahead
    np.testing.assert_allclose(o[7:], [0.5, 0.2, -0.3], atol=1e-6)
    # the same observation from a scan of another beam count: it does not depend on the beams
    env = gym.make("gpcbf_gym/Nav-v0", world=_open_room(), lidar_beams=90)
    env2 = gym.make("gpcbf_gym/Nav-v0", world=_open_room(), lidar_beams=360, lidar_noise_std=0.0)
    t1, t2 = NavTask(env), NavTask(env2)
    o1, _ = t1.reset(seed=0)
    o2, _ = t2.reset(seed=0)
    assert o1.shape == o2.shape == (NavTaskConfig().obs_dim,) and np.all(np.abs(o1) <= 1.0)
    np.testing.assert_allclose(o1[32:], o2[32:], atol=1e-6)
    with pytest.raises(ValueError, match="sectors"):
        NavTaskConfig(sectors=0)
    with pytest.raises(ValueError, match="unknown NavTaskConfig"):
        NavTaskConfig.from_dict({"beams": 3})
    with pytest.raises(KeyError, match="safety_filter"):
        NavTaskObserver(NavTaskConfig(filter_features=True))(info, np.zeros(2))


def test_task_reward_is_progress_bonus_and_penalties_with_action_repeat():
    cfg = NavTaskConfig(action_repeat=4, progress_weight=2.0, time_penalty=0.01, collision_penalty=3.0)
    env = NavTask(gym.make("gpcbf_gym/Nav-v0", world=_open_room(goal=(5.0, 3.0)), lidar_beams=16), cfg)
    _, info = env.reset(seed=0)
    d0 = float(np.linalg.norm(info["goal"] - info["state"][:2]))
    _, r, term, trunc, info = env.step(np.array([1.0, 0.0]))
    d1 = float(np.linalg.norm(info["goal"] - info["state"][:2]))
    assert info["task"]["substeps"] == 4 and info["sim_time"] == pytest.approx(4 * 0.025)
    assert r == pytest.approx(2.0 * (d0 - d1) - 0.01) and d1 < d0
    assert info["cost"] == 0.0 and info["task"]["collisions"] == 0
    np.testing.assert_allclose(info["task"]["action_executed"], [1.0, 0.0])
    # truncation after the horizon
    short = NavTask(gym.make("gpcbf_gym/Nav-v0", world=_open_room(), lidar_beams=16), NavTaskConfig(max_episode_s=0.5))
    short.reset(seed=0)
    ends = [short.step(np.zeros(2))[3] for _ in range(5)]
    assert ends == [False, False, False, False, True]  # 5 × 4 × 0.025 s = 0.5 s


def test_task_counts_every_colliding_substep_and_the_counter_sums_them(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    world = World(name="wall", bounds=(0.0, 0.0, 6.0, 6.0), start=(0.6, 3.0, math.pi), goals=((5.0, 3.0),), obstacles=())
    seen = []

    class Record(gym.Wrapper):  # the substeps' collisions, from the world's exact clearance
        def step(self, a):
            out = self.env.step(a)
            seen.append(int(world.clearance(np.asarray(out[4]["state"][:2])) < 0.0))
            return out

    def make():
        return NavTask(Record(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=8, terminate_on_collision=False, max_episode_steps=400)),
                       NavTaskConfig(action_repeat=3, max_episode_s=2.0))

    venv = DummyVecEnv([make])
    model = PPO("MlpPolicy", venv, n_steps=64, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    counter, stats = CollisionCounter(), SafetyStatsCallback(tmp_path / "episodes.csv")
    for cb in (counter, stats):
        cb.init_callback(model)
        cb.on_training_start({}, {})
    venv.reset()
    flagged = 0  # policy steps with info["collision"]: what counting once per step would give
    for _ in range(40):
        obs, rewards, dones, infos = venv.step(np.array([[1.0, 0.0]], dtype=np.float32))
        assert step_collisions(infos[0]) == infos[0]["task"]["collisions"] == int(infos[0]["cost"])
        flagged += int(infos[0]["collision"])
        for cb in (counter, stats):
            cb.update_locals({"infos": infos, "dones": dones, "rewards": rewards})
            cb.on_step()
    stats.on_training_end()
    assert sum(seen) > flagged > 5 and counter.total == sum(seen) == stats.collisions


def test_lagrange_multiplier_moves_with_the_cost_and_stays_nonnegative():
    lag = LagrangeMultiplier(cost_limit=1.0, init=0.5, lr=0.1)
    ups = [lag.update(5.0) for _ in range(5)]
    assert all(b > a for a, b in zip([0.5] + ups, ups))  # cost above the limit: λ rises
    downs = [lag.update(0.0) for _ in range(60)]
    # below the limit λ falls (after Adam's momentum is spent) and is projected at 0, never below
    peak = int(np.argmax(downs))
    assert peak < 10 and downs[-1] == 0.0 and min(downs) >= 0.0
    assert all(b <= a for a, b in zip(downs[peak:], downs[peak + 1:]))
    capped = LagrangeMultiplier(cost_limit=0.0, init=0.0, lr=1.0, upper_bound=0.5)
    assert max(capped.update(10.0) for _ in range(5)) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        LagrangeMultiplier(cost_limit=-1.0)


def test_lagrangian_reward_and_update_on_a_colliding_training_run(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    # 0.03 m from the west wall, facing it: any forward motion collides, episodes of 3 s
    world = World(name="wall", bounds=(0.0, 0.0, 6.0, 6.0), start=(0.36, 3.0, math.pi), goals=((5.0, 3.0),), obstacles=())
    venv = DummyVecEnv([lambda: NavTask(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=8, terminate_on_collision=False),
                                        NavTaskConfig(max_episode_s=3.0))] * 2)
    lag = LagrangeMultiplier(cost_limit=5.0, init=1.0, lr=0.05)
    wrapped = LagrangianReward(venv, lag)
    # the reward combination on one synthetic step: (r − λ c) / (1 + λ)
    wrapped.reset()
    wrapped.step_async(np.array([[1.0, 0.0], [1.0, 0.0]], dtype=np.float32))
    _, rewards, _, infos = wrapped.step_wait()
    for r, info in zip(rewards, infos):
        assert r == pytest.approx((info["reward_unpenalised"] - 1.0 * info["cost"]) / 2.0, rel=1e-5)
    cb = LagrangeUpdateCallback(wrapped)
    model = PPO("MlpPolicy", wrapped, n_steps=40, batch_size=40, n_epochs=1, device="cpu", seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(240, callback=cb)
    assert len(cb.history) >= 2 and all(jc > 5.0 for _, jc, _ in cb.history)
    lams = [lam for _, _, lam in cb.history]
    assert lams[0] > 1.0 and lams == sorted(lams)


def _filtered_task_env():
    from gpcbf_gym.wrappers import GPCBF

    return NavTask(GPCBF(gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90), map_resolution=0.2, n_theta=16), NavTaskConfig(action_repeat=2))


def test_buffer_action_executed_stores_the_filtered_action_ppo(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    class Keep(BaseCallback):
        def __init__(self):
            super().__init__()
            self.executed, self.proposed = [], []

        def _on_step(self):
            self.executed.append(np.stack([i["task"]["action_executed"] for i in self.locals["infos"]]))
            self.proposed.append(self.locals["clipped_actions"].copy())
            return True

    for cls, executed in ((ExecutedActionPPO, True), (PPO, False)):
        model = cls("MlpPolicy", DummyVecEnv([_filtered_task_env]), n_steps=16, batch_size=16, n_epochs=1, device="cpu", seed=0)
        keep = Keep()
        model.learn(16, callback=keep)
        buf = model.rollout_buffer
        stored = buf.actions.reshape(16, 2)
        ex, prop = np.concatenate(keep.executed), np.concatenate(keep.proposed)
        assert np.abs(ex - prop).max() > 0.05  # the filter changed actions (v = 0 at the start)
        if executed:
            np.testing.assert_allclose(stored, ex, atol=1e-6)
            import torch

            # the log-probs are those of the stored actions under the policy that collected them
            # (one update ran since, so recompute with the stored obs: equal up to the update)
            _, lp, _ = model.policy.evaluate_actions(torch.as_tensor(buf.observations.reshape(16, -1)), torch.as_tensor(stored))
            assert np.all(np.isfinite(buf.log_probs)) and lp.shape == (16,)
        else:
            assert np.abs(stored - ex).max() > 0.05  # SB3's default: the policy's (unclipped) sample


def test_buffer_action_executed_recomputes_the_log_prob():
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = ExecutedActionPPO("MlpPolicy", DummyVecEnv([_filtered_task_env]), n_steps=8, batch_size=8, n_epochs=1, device="cpu", seed=1)
    from stable_baselines3.common.callbacks import CallbackList

    model._setup_learn(8, callback=None)
    cb = model._init_callback(None)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=8)
    assert all(torch.equal(before[k], v) for k, v in model.policy.state_dict().items())  # no update yet
    buf = model.rollout_buffer
    _, lp, _ = model.policy.evaluate_actions(torch.as_tensor(buf.observations.reshape(8, -1)), torch.as_tensor(buf.actions.reshape(8, 2)))
    np.testing.assert_allclose(buf.log_probs.reshape(8), lp.detach().numpy(), rtol=1e-5, atol=1e-5)
    assert isinstance(cb, CallbackList)


def test_buffer_action_executed_stores_the_filtered_action_sac():
    from stable_baselines3.common.vec_env import DummyVecEnv

    model = ExecutedActionSAC("MlpPolicy", DummyVecEnv([_filtered_task_env]), learning_starts=100, buffer_size=100, device="cpu", seed=0)
    from stable_baselines3.common.callbacks import BaseCallback

    class Keep(BaseCallback):
        def __init__(self):
            super().__init__()
            self.executed = []

        def _on_step(self):
            self.executed.append(self.locals["infos"][0]["task"]["action_executed"].copy())
            return True

    keep = Keep()
    model.learn(12, callback=keep)
    stored = model.replay_buffer.actions[:12, 0]
    np.testing.assert_allclose(stored, np.stack(keep.executed), atol=1e-6)


def test_training_config_rejects_bad_safe_rl_settings():
    with pytest.raises(ValueError, match="buffer_action"):
        TrainConfig(buffer_action="both")
    with pytest.raises(ValueError, match="ppo and sac"):
        TrainConfig(algo="a2c", buffer_action="executed")
    with pytest.raises(ValueError, match="unknown NavTaskConfig"):
        TrainConfig(task={"nope": 1})
    with pytest.raises(ValueError, match="cost_limit"):
        TrainConfig(lagrangian={"cost_limit": -1})
    with pytest.raises(ValueError, match="curriculum"):
        TrainConfig(curriculum={"start": 2.0})


def test_curriculum_raises_the_difficulty_of_every_sub_env(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: NavTask(gym.make("gpcbf_gym/RandomNav-v0", kind="forest", difficulty=0.0, lidar_beams=8))] * 2)
    model = PPO("MlpPolicy", venv, n_steps=16, device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cur = DifficultyCurriculum(start=0.2, step=0.3, threshold=0.5, window=2)
    cur.init_callback(model)
    cur.on_training_start({}, {})
    assert [e.unwrapped.difficulty_range for e in venv.envs] == [(0.2, 0.2)] * 2
    for goals in (0, 3, 3):  # the last two episodes reached every goal
        cur.update_locals({"dones": np.array([True, False]), "infos": [{"goals_reached": goals, "goals_total": 3}, {}]})
        cur.on_step()
    assert cur.difficulty == pytest.approx(0.5)
    assert [e.unwrapped.difficulty_range for e in venv.envs] == [(0.5, 0.5)] * 2


@pytest.fixture(scope="module")
def task_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("task")
    cfg = TrainConfig(env="RandomNav", env_kwargs={"kind": "forest", "difficulty": 0.0}, filtered=False, task={"max_episode_s": 10.0},
                      total_timesteps=256, n_envs=2, lidar_beams=36, checkpoint_freq=0, eval_episodes=1, eval_max_time=3.0,
                      eval_conditions=("unfiltered",), tensorboard=False, out=str(d),
                      algo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1})
    return d, train(cfg)


def test_task_run_saves_the_task_and_the_policy_rebuilds_it_for_any_beam_count(task_run):
    d, summary = task_run
    meta = json.loads((d / "model.json").read_text())
    assert meta["observation"] == "task" and meta["task"] == NavTaskConfig(max_episode_s=10.0).to_dict()
    assert meta["observation_shape"] == [NavTaskConfig().obs_dim] and meta["buffer_action"] == "policy"
    policy = load_policy(d / "model.zip")
    assert policy.lidar_beams == 36
    for beams in (36, 360):  # trained with 36 beams; the observation is rebuilt from the info
        env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=beams)
        obs, info = env.reset(seed=0)
        actions = []
        for _ in range(8):
            a = policy(obs, info)
            actions.append(a)
            obs, _, _, _, info = env.step(a)
        assert all(a.shape == (2,) and np.all(np.abs(a) <= 1.0) for a in actions)
        assert all(np.array_equal(actions[k], actions[k - k % 4]) for k in range(8))  # held for action_repeat steps
    ev = summary["evaluation"]
    assert set(ev) == {"unfiltered"} and 0.0 <= ev["unfiltered"]["goal_fraction"] <= 1.0


def test_ship_run_packages_the_model_with_its_command_training_and_evaluation(task_run, tmp_path):
    from gpcbf_gym.policies.pretrained import evaluation_summary, ship_run

    d, summary = task_run
    out = ship_run(d, "mine", command="python train.py ...", dest=tmp_path)
    assert out == tmp_path / "mine.zip" and out.read_bytes() == (d / "model.zip").read_bytes()
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["command"] == "python train.py ..." and meta["observation"] == "task"
    assert meta["training"]["steps"] == summary["training"]["steps"]
    recs = json.loads((d / "eval.json").read_text())["unfiltered"]
    ev = meta["evaluation"]["unfiltered"]
    assert ev["episodes"] == 1 and ev["goals_reached"] == recs[0]["goals_reached"] == sum(summary["evaluation"]["unfiltered"]["goals_reached"])
    assert ev["episodes_with_collision"] == int(recs[0]["collisions"] > 0)
    assert evaluation_summary(recs * 4)["seeds"] == [recs[0]["seed"], "...", recs[0]["seed"]]
    assert load_policy(out).lidar_beams == 36  # the shipped file drives like the run's
    assert ev["max_time_s"] == 3.0 and ev["goal_fraction"] == ev["goals_reached"] / ev["goals_total"]
    assert meta["filtered"] is False and ev["min_clearance_m"] == pytest.approx(recs[0]["min_clearance_m"])
    with pytest.raises(FileNotFoundError, match="missing"):
        ship_run(tmp_path / "nope", "x", dest=tmp_path)
    # a run without an evaluation ships with none
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in ("model.zip", "model.json", "summary.json"):
        (bare / f).write_bytes((d / f).read_bytes())
    assert json.loads(ship_run(bare, "bare", dest=tmp_path).with_suffix(".json").read_text())["evaluation"] == {}


def test_policy_file_errors_are_one_clear_line(task_run, runs, tmp_path):
    d, _ = task_run
    # a sidecar that does not belong to the model
    (tmp_path / "m.zip").write_bytes((d / "model.zip").read_bytes())
    meta = json.loads((d / "model.json").read_text())
    meta["task"]["sectors"] = 16
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"^\S+m\.json describes a task observation of 22 entries but the model takes shape \(38,\)"):
        load_policy(tmp_path / "m.zip")
    # a raw-observation model on an env with another beam count
    raw = load_policy(runs[True][0] / "model.zip")
    obs, info = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=360).reset(seed=0)
    with pytest.raises(ValueError, match=r"takes observations of shape \(97,\) \(7 \+ 90 LiDAR beams: make the env with lidar_beams=90\); the env gives \(367,\)"):
        raw(obs, info)
    # a corrupt zip
    (tmp_path / "bad.zip").write_bytes(b"PK\x03\x04 not really a zip")
    (tmp_path / "bad.json").write_text(json.dumps({"algo": "ppo"}))
    with pytest.raises(ValueError, match="cannot load .*bad.zip as a PPO model") as e:
        load_policy(tmp_path / "bad.zip")
    assert "\n" not in str(e.value)
    # an unknown algorithm
    (tmp_path / "bad.json").write_text(json.dumps({"algo": "dqn9"}))
    with pytest.raises(ValueError, match="unknown algorithm 'dqn9'") as e:
        load_policy(tmp_path / "bad.zip")
    assert "\n" not in str(e.value)


def test_the_pretrained_policy_loads_and_drives_behind_the_filter():
    from gpcbf_gym.policies.pretrained import PRETRAINED_POLICIES, load_pretrained, pretrained_metadata, pretrained_policy

    meta = pretrained_metadata()
    assert meta["observation"] == "task" and "evaluation" in meta and "command" in meta
    # the default is the policy trained behind the filter, with 0 collisions in its training
    assert PRETRAINED_POLICIES[0] == "nav_ppo_gpcbf" and meta["filtered"] and meta["training"]["collisions"] == 0
    assert not pretrained_metadata("nav_ppo")["filtered"] and load_pretrained("nav_ppo").algo == "ppo"
    policy = load_pretrained()
    assert policy.algo == meta["algo"]
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    assert pretrained_policy(env).metadata == meta
    # trained behind the training preset, the map bound of GPSDFConfig.sound() included
    assert meta["filter_config"] == FAST_FILTER_CONFIG and SOUND_OVERRIDES.items() <= FAST_FILTER_CONFIG.items()
    fp = FilteredPolicy(policy, env, **meta["filter_config"])
    obs, info = env.reset(seed=0)
    fp.reset(obs, info)
    for _ in range(120):
        obs, _, term, _, info = env.step(fp(obs, info))
        assert not info["collision"] and not term
    with pytest.raises(ValueError, match="unknown pretrained"):
        load_pretrained("nope")


@pytest.mark.slow
def test_ppo_learns_the_open_room_task_beyond_a_random_policy():
    """An empty 6 × 6 m room, the goal 1.2 m away at 59° to the robot's left: 3000 steps of PPO
    on the task reach it far more often than uniform random actions."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = NavTaskConfig(max_episode_s=6.0, goal_timeout_s=0.0)
    world = _open_room(goal=(3.6, 4.0))

    def make():
        return NavTask(gym.make("gpcbf_gym/Nav-v0", world=world, lidar_beams=16), cfg)

    def success(act, episodes=10, seed=100):
        env, wins = make(), 0
        for k in range(episodes):
            obs, info = env.reset(seed=seed + k)
            rng = np.random.default_rng(seed + k)
            while True:
                obs, _, term, trunc, info = env.step(act(obs, rng))
                if term or trunc:
                    wins += int(info["goals_reached"] == 1)
                    break
        return wins / episodes

    random_rate = success(lambda obs, rng: rng.uniform(-1.0, 1.0, 2))
    model = PPO("MlpPolicy", DummyVecEnv([make] * 4), n_steps=64, batch_size=128, n_epochs=4, learning_rate=1e-3, seed=0, device="cpu")
    model.learn(3000)
    learned_rate = success(lambda obs, rng: model.predict(obs, deterministic=True)[0])
    assert random_rate <= 0.3 and learned_rate >= random_rate + 0.5, (random_rate, learned_rate)


def test_train_plot_draws_the_four_panels(runs, task_run, tmp_path):
    out = cli.main(["train-plot", f"filtered={runs[True][0]}", f"task={task_run[0]}", "--out", str(tmp_path / "c.png"), "--window", "2"])
    assert out == 0 and (tmp_path / "c.png").stat().st_size > 10_000


def test_filtered_task_training_with_executed_actions_and_the_lagrangian(tmp_path):
    cfg = TrainConfig(task={"action_repeat": 2, "filter_features": True}, buffer_action="executed",
                      lagrangian={"cost_limit": 0.0}, total_timesteps=64, n_envs=1, max_episode_steps=64,
                      checkpoint_freq=0, eval_episodes=1, eval_max_time=1.0, eval_conditions=("filtered",), tensorboard=False,
                      out=str(tmp_path), algo_kwargs={"n_steps": 32, "batch_size": 32, "n_epochs": 1})
    summary = train(cfg)
    tr = summary["training"]
    assert tr["collisions"] == 0 and tr["interventions"] > 0 and tr["lagrange"] is not None
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["buffer_action"] == "executed" and meta["task"]["filter_features"] and meta["observation_shape"] == [40]
    assert summary["evaluation"]["filtered"]["collisions"] == [0]
    env = gym.make("gpcbf_gym/SimpleNav-v0", lidar_beams=90)
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="behind the GP-CBF filter"):
        load_policy(tmp_path / "model.zip")(obs, info)


def test_a_model_saved_before_the_policies_moved_still_loads(tmp_path):
    """A zip whose pickled policy_kwargs name gpcbf_gym.training.policies.BoxScaledExtractor (every
    model saved before the learned policies moved to gpcbf_gym.policies) loads, with the same weights."""
    import base64
    import pickle
    import shutil
    import subprocess
    import sys
    import types
    import zipfile

    from gpcbf_gym.policies.learned import BoxScaledExtractor
    from gpcbf_gym.policies.pretrained import pretrained_path

    src = pretrained_path("nav_ppo")
    old = types.ModuleType("gpcbf_gym.training.policies")

    class Stale:  # pickled by reference under the old module's name
        pass

    Stale.__module__, Stale.__qualname__, Stale.__name__ = old.__name__, "BoxScaledExtractor", "BoxScaledExtractor"
    old.BoxScaledExtractor = Stale
    sys.modules[old.__name__] = old
    try:
        blob = base64.b64encode(pickle.dumps({"features_extractor_class": Stale, "net_arch": [64, 64]})).decode()
    finally:
        del sys.modules[old.__name__]
    dst = tmp_path / "old.zip"
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for info in z.infolist():
            data = z.read(info.filename)
            if info.filename == "data":
                d = json.loads(data)
                d["policy_kwargs"][":serialized:"] = blob
                d["policy_kwargs"]["features_extractor_class"] = "<class 'gpcbf_gym.training.policies.BoxScaledExtractor'>"
                data = json.dumps(d).encode()
            out.writestr(info, data)
    shutil.copyfile(src.with_suffix(".json"), dst.with_suffix(".json"))
    loaded, shipped = load_policy(dst), load_policy(src)
    assert type(loaded.model.policy.features_extractor) is BoxScaledExtractor
    for a, b in zip(loaded.model.policy.parameters(), shipped.model.policy.parameters()):
        assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes()
    # ... also in a fresh process, where nothing has defined the extractor class yet
    code = ("import sys; from gpcbf_gym.policies.learned import load_policy; "
            "m = load_policy(sys.argv[1]).model.policy.features_extractor; print(type(m).__module__, type(m).__name__)")
    res = subprocess.run([sys.executable, "-c", code, str(dst)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[-2:] == ["gpcbf_gym.policies.learned", "BoxScaledExtractor"]
