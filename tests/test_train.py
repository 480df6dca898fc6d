"""Safe RL training: tiny PPO runs with and without the GP-CBF filter write their logs and a
loadable model; learned and scripted policies behind the filter never lose true clearance."""
import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import gpcbf_gym
from gpcbf_gym.bench import cli
from gpcbf_gym.training import (
    FAST_FILTER_CONFIG,
    FilteredPolicy,
    InterventionPenalty,
    SafetyStatsCallback,
    TrainConfig,
    detect_algorithm,
    load_policy,
    train,
)
from gpcbf_gym.worlds import World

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
    record = json.loads((tmp_path / "SimpleNav_gpcbf_seed0.json").read_text())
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
    from gpcbf_gym.training.cli import config_from_args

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
