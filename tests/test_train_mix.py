"""Training on several env families at once (``TrainConfig.mix``), the task-defined horizon, the
held-out BARN split and the per-policy summary the generalization benchmark prints."""
import json

import gymnasium as gym
import numpy as np
import pytest

from gpcbf_gym.bench.tables import policy_summary, policy_table_markdown
from gpcbf_gym.training import FAST_FILTER_CONFIG, TrainConfig
from gpcbf_gym.training.envs import make_training_env
from gpcbf_gym.worlds.barn import BARN_TEST_INDICES, BARN_TRAIN_INDICES, BARN_WORLD_COUNT, parse_barn_indices

MIX = [{"env": "RandomNav", "env_kwargs": {"kind": ["forest", "maze"], "difficulty": [0.0, 1.0]}},
       {"env": "BARN", "env_kwargs": {"world_indices": "train"}, "filter_config": {"map_resolution": 0.1}}]


def test_barn_train_and_test_split_the_300_worlds_and_test_is_every_sixth():
    train, test = parse_barn_indices("train"), parse_barn_indices("TEST ")
    assert test == list(BARN_TEST_INDICES) == parse_barn_indices("0-299:6") and len(test) == 50
    assert train == list(BARN_TRAIN_INDICES) and len(train) == 250
    assert not set(train) & set(test) and sorted(train + test) == list(range(BARN_WORLD_COUNT))


def test_mix_entries_map_onto_sub_envs_round_robin_with_merged_kwargs_and_filter_keys():
    cfg = TrainConfig(mix=MIX, task={}, n_envs=4, env_kwargs={"lidar_noise_std": 0.02})
    fams = [cfg.family(i) for i in range(4)]
    assert [f["env"] for f in fams] == ["gpcbf_gym/RandomNav-v0", "gpcbf_gym/BARN-v0"] * 2
    assert fams[0]["kwargs"] == {"lidar_beams": 90, "lidar_noise_std": 0.02, "kind": ["forest", "maze"], "difficulty": [0.0, 1.0]}
    assert fams[1]["kwargs"] == {"lidar_beams": 90, "lidar_noise_std": 0.02, "world_indices": "train"}
    assert fams[0]["filter_config"] == FAST_FILTER_CONFIG
    assert fams[1]["filter_config"] == {**FAST_FILTER_CONFIG, "map_resolution": 0.1}
    assert cfg.env_id(3) == "gpcbf_gym/BARN-v0" and cfg.make_kwargs(2) == fams[0]["kwargs"]
    # a world entry runs Nav-v0 on that world
    w = TrainConfig(mix=[{"world": "simplenav"}], task={}, n_envs=1).family(0)
    assert w["env"] == "gpcbf_gym/Nav-v0" and w["kwargs"]["world"] == "simplenav"
    # without a mix every sub-env is the run's env
    plain = TrainConfig(env="SimpleNav", world=None)
    assert plain.family(5)["env"] == "gpcbf_gym/SimpleNav-v0" and plain.max_episode_steps is None


@pytest.mark.parametrize("kwargs, error, match", [
    ({"mix": MIX}, ValueError, "needs a task"),
    ({"mix": MIX, "task": {}, "n_envs": 1}, ValueError, "every entry needs a sub-env"),
    ({"mix": [], "task": {}}, ValueError, "non-empty list"),
    ({"mix": [{"env": "BARN", "kwargs": {}}], "task": {}}, ValueError, "unknown key"),
    ({"mix": [{"env_kwargs": {}}], "task": {}}, ValueError, "names no env"),
    ({"mix": [{"env": "BARN", "env_kwargs": [1]}], "task": {}}, TypeError, "env_kwargs"),
    ({"mix": ["BARN"], "task": {}}, TypeError, "must be a dict"),
    ({"max_episode_steps": 0}, ValueError, "max_episode_steps"),
    ({"task": {"guide": True, "residual": True}, "buffer_action": "executed"}, ValueError, "only the correction"),
])
def test_bad_mixes_and_caps_are_one_line_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        TrainConfig(**kwargs)


def test_each_sub_env_is_its_family_and_the_task_sets_the_horizon():
    pytest.importorskip("stable_baselines3")
    cfg = TrainConfig(mix=MIX, task={"max_episode_s": 1.0, "goal_timeout_s": 0.0}, n_envs=2, filtered=False, lidar_beams=16)
    envs = [make_training_env(cfg, rank) for rank in range(2)]
    try:
        assert type(envs[0].unwrapped).__name__ == "RandomNavEnv" and envs[0].unwrapped.kinds == ("forest", "maze")
        barn = envs[1].unwrapped
        assert type(barn).__name__ == "BarnEnv" and barn.world_varies
        for env in envs:
            env.reset(seed=3)
            # no 25 s step cap: the task's 1 s (10 decisions of 4 env steps) ends the episode
            n, trunc, term = 0, False, False
            while not (trunc or term):
                _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
                n += 1
            assert trunc and not term and n == 10
        assert barn.world_index in BARN_TRAIN_INDICES
    finally:
        for env in envs:
            env.close()


def test_a_filtered_mix_sub_env_gets_its_entrys_filter_keys():
    pytest.importorskip("stable_baselines3")
    from gpcbf_gym.wrappers.filter_wrapper import active_filter

    cfg = TrainConfig(mix=MIX, task={}, n_envs=2, lidar_beams=16)
    env = make_training_env(cfg, 1)
    try:
        env.reset(seed=0)
        sf = active_filter(env)
        assert sf is not None and np.allclose(sf.mapper.grid.spacing, 0.1, atol=1e-3)
    finally:
        env.close()


@pytest.mark.slow
def test_a_tiny_mix_run_trains_on_both_families_and_records_them(tmp_path):
    pytest.importorskip("stable_baselines3")
    from gpcbf_gym.training import train

    cfg = TrainConfig(mix=MIX, task={"max_episode_s": 2.0, "guide": True, "progress": "path", "residual": True}, n_envs=2,
                      filtered=False,
                      lidar_beams=16, total_timesteps=128,
                      checkpoint_freq=0, eval_episodes=0, tensorboard=False, out=str(tmp_path),
                      algo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1})
    summary = train(cfg)
    meta = json.loads((tmp_path / "model.json").read_text())
    assert [m["env"] for m in meta["mix"]] == ["gpcbf_gym/RandomNav-v0", "gpcbf_gym/BARN-v0"]
    assert meta["max_episode_steps"] is None and meta["observation"] == "task"
    # 2 s episodes of 20 decisions: both sub-envs finished episodes
    assert summary["training"]["episodes"] >= 4
    monitors = sorted(p.name for p in (tmp_path / "monitor").glob("*.monitor.csv"))
    assert monitors == ["0.monitor.csv", "1.monitor.csv"]
    # the policy observes a guide: it drives once it knows the env, and says so before
    from gpcbf_gym.policies import load_policy

    env = gym.make("gpcbf_gym/Nav-v0", world=_walled_world(), lidar_beams=40)
    obs, info = env.reset(seed=0)
    loose = load_policy(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="bind"):
        loose(obs, info)
    from gpcbf_gym.policies.nav_task import NavTaskConfig, NavTaskObserver, PathGuide

    point, _, planned = PathGuide(env)(info)
    task = NavTaskConfig.from_dict(meta["task"])
    pred, _ = loose.model.predict(NavTaskObserver(task)(info, np.zeros(2), None, point, planned), deterministic=True)
    want = np.clip(np.clip(pred, -1, 1) + planned, -1, 1)  # residual: the planner's action, corrected
    for controller in (loose.bind(env), load_policy(tmp_path / "model.zip", env=env)):
        np.testing.assert_allclose(controller(obs, info), want, atol=1e-6)
    env.close()


def test_policy_summary_counts_goals_collisions_and_per_thousand_rates():
    recs = [
        {"suite": "barn", "policy": "a", "goals_reached": 1, "goals_total": 1, "collisions": 0, "fallbacks": 2,
         "interventions": 100, "filter_steps": 1000},
        {"suite": "barn", "policy": "a", "goals_reached": 0, "goals_total": 1, "collisions": 1, "fallbacks": 0,
         "interventions": 300, "filter_steps": 3000},
        {"suite": "barn", "policy": "b", "goals_reached": 0, "goals_total": 1, "collisions": 0, "fallbacks": 0,
         "interventions": 0, "filter_steps": 0},
        {"suite": "kind", "policy": "a", "goals_reached": 3, "goals_total": 4, "collisions": 0, "fallbacks": 1,
         "interventions": 5, "filter_steps": 500},
        {"suite": "kind", "policy": "a", "error": "boom"},
    ]
    rows = policy_summary(recs)
    assert [(r["suite"], r["policy"]) for r in rows] == [("barn", "a"), ("barn", "b"), ("kind", "a")]
    a = rows[0]
    assert (a["episodes"], a["goals_reached"], a["goals_total"], a["all_goals"], a["collision_episodes"]) == (2, 1, 2, 1, 1)
    assert a["fallbacks_per_1000"] == pytest.approx(0.5) and a["interventions_per_1000"] == pytest.approx(100.0)
    assert rows[1]["fallbacks_per_1000"] is None and rows[2]["goal_share"] == pytest.approx(0.75)
    table = policy_table_markdown(rows)
    assert "| barn | a | 2 | 50.0 % (1/2) | 1/2 | 1 | 0.5 (2) | 100.0 |" in table
    assert "| barn | b | 1 | 0.0 % (0/1) | 0/1 | 0 | – (0) | – |" in table


# --- the path guide ------------------------------------------------------------------------------
def _walled_world():
    from gpcbf_gym.worlds import Box, World

    # a wall across x = 3 from y = 0 to y = 4.5 in a 6 × 6 m room: the way to the goal is round its top end
    return World(name="walled", bounds=(0.0, 0.0, 6.0, 6.0), start=(1.0, 1.5, 0.0), goals=((5.0, 1.5),),
                 obstacles=(Box((3.0, 2.25), (0.2, 4.5)),))


def test_the_guide_leads_round_a_wall_the_goal_bearing_points_into():
    from gpcbf_gym.policies.nav_task import NavTask, NavTaskConfig

    env = gym.make("gpcbf_gym/Nav-v0", world=_walled_world(), lidar_beams=90, lidar_noise_std=0.0)
    task = NavTask(env, NavTaskConfig(guide=True, progress="path"))
    task.reset(seed=0)
    for _ in range(5):  # standing still: the planner's map takes a cell as occupied after a few scans
        obs, *_ = task.step(np.array([-1.0, 0.0], np.float32))
    (wx, wy), remaining = task._waypoint, task._remaining
    # the goal is straight ahead (bearing 0, through the wall); the path crosses the wall's line
    # only beyond its end, and is at least as long as the two legs round that end
    assert obs[32 + 1] == pytest.approx(1.0, abs=1e-6)  # cos of the goal's bearing
    path = np.asarray(task.guide.planner.path_xy)
    crossing = path[np.abs(path[:, 0] - 3.0) < 0.2]
    assert len(crossing) and crossing[:, 1].min() > 4.5, crossing
    assert remaining >= 2 * np.hypot(2.0, 3.0) > 4.0 + 2.0
    bearing = np.arctan2(wy - 1.5, wx - 1.0)
    assert obs.shape == (41,) and obs[-3:] == pytest.approx(
        [min(np.hypot(wx - 1.0, wy - 1.5), 8.0) / 8.0, np.cos(bearing), np.sin(bearing)], abs=1e-5)
    env.close()


def test_path_progress_rewards_the_way_round_where_the_straight_line_punishes_it():
    from gpcbf_gym.policies.nav_task import PATH_PROGRESS_CAP_M, NavTask, NavTaskConfig

    returns = {}
    for progress in ("goal", "path"):
        env = gym.make("gpcbf_gym/Nav-v0", world=_walled_world(), lidar_beams=90, lidar_noise_std=0.0)
        task = NavTask(env, NavTaskConfig(guide=True, progress=progress, time_penalty=0.0))
        _, info = task.reset(seed=0)
        for _ in range(5):  # the planner's map takes the wall in
            _, _, _, _, info = task.step(np.array([-1.0, 0.0], np.float32))
        before, total = task._remaining, 0.0
        # turn in place to face +y, then drive up along the wall toward its open end: away from the goal
        for k in range(30):
            err = np.pi / 2 - float(info["state"][2])
            a = np.array([-1.0, np.sign(err)], np.float32) if abs(err) > 0.1 else np.array([0.5, 2.0 * err], np.float32)
            _, r, term, trunc, info = task.step(a)
            total += r
            assert -PATH_PROGRESS_CAP_M - 1e-9 <= r <= PATH_PROGRESS_CAP_M + 1e-9
        assert info["state"][1] > 1.8  # it went up
        returns[progress] = (total, before, task._remaining)
        env.close()
    goal_total = returns["goal"][0]
    path_total, before, after = returns["path"]
    assert goal_total < 0.0 < path_total
    # with no goal reached and no cap hit, the path rewards telescope to the remaining path's decrease
    assert path_total == pytest.approx(before - after, abs=1e-6)


def test_guide_settings_are_checked():
    from gpcbf_gym.policies.nav_task import NavTaskConfig

    assert NavTaskConfig(guide=True).obs_dim == NavTaskConfig().obs_dim + 3
    with pytest.raises(ValueError, match="set guide=True"):
        NavTaskConfig(progress="path")
    with pytest.raises(ValueError, match="progress must be one of"):
        NavTaskConfig(guide=True, progress="geodesic")
    with pytest.raises(TypeError, match="guide must be a bool"):
        NavTaskConfig(guide=1)


def test_a_residual_policy_adds_its_action_to_the_planners():
    from gpcbf_gym.policies.nav_task import NavTask, NavTaskConfig

    env = gym.make("gpcbf_gym/Nav-v0", world=_walled_world(), lidar_beams=90, lidar_noise_std=0.0)
    task = NavTask(env, NavTaskConfig(guide=True, progress="path", residual=True))
    obs, _ = task.reset(seed=0)
    assert obs.shape == (43,)
    for correction in (np.zeros(2, np.float32), np.array([0.3, -2.0], np.float32)):
        planned = task._guide_action.copy()
        np.testing.assert_allclose(obs[-2:], planned, atol=1e-6)  # the observation carries the planner's action
        obs, _, _, _, info = task.step(correction)
        # no filter: what ran is the planner's action plus the correction, clipped
        np.testing.assert_allclose(info["task"]["action_executed"], np.clip(planned + np.clip(correction, -1, 1), -1, 1),
                                   atol=1e-6)
    with pytest.raises(ValueError, match="set guide=True"):
        NavTaskConfig(residual=True)
    env.close()


def test_the_train_command_reads_a_mix_and_refuses_one_that_is_not_a_list(capsys):
    from gpcbf_gym.cli.train import add_train_arguments, config_from_args
    import argparse

    parser = add_train_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--mix", json.dumps(MIX), "--task", "{}", "--n-envs", "4"])
    cfg = config_from_args(args)
    assert cfg.mix == MIX and cfg.env_id(1) == "gpcbf_gym/BARN-v0" and cfg.max_episode_steps is None
    with pytest.raises(SystemExit):
        parser.parse_args(["--mix", '{"env": "BARN"}'])
    assert "expected a JSON list" in capsys.readouterr().err


def test_the_residual_penalty_costs_the_square_of_the_correction():
    from gpcbf_gym.policies.nav_task import NavTask, NavTaskConfig

    correction = np.array([0.3, -2.0], np.float32)  # clipped to (0.3, -1): ‖a‖² = 1.09
    rewards = []
    for w in (0.0, 0.25):
        env = gym.make("gpcbf_gym/Nav-v0", world=_walled_world(), lidar_beams=90, lidar_noise_std=0.0)
        task = NavTask(env, NavTaskConfig(guide=True, progress="path", residual=True, residual_penalty=w))
        task.reset(seed=0)
        rewards.append([task.step(correction)[1], task.step(np.zeros(2, np.float32))[1]])
        env.close()
    (r0, z0), (r1, z1) = rewards
    assert r0 - r1 == pytest.approx(0.25 * (0.3 ** 2 + 1.0), abs=1e-6)  # the same episode, less the penalty
    assert z0 == pytest.approx(z1, abs=1e-9)  # no correction, no cost
    with pytest.raises(ValueError, match="set residual=True"):
        NavTaskConfig(guide=True, residual_penalty=0.1)
    for bad in (-1.0, float("nan")):
        for residual in (True, False):
            with pytest.raises(ValueError, match="residual_penalty must be finite"):
                NavTaskConfig(guide=True, residual=residual, residual_penalty=bad)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"policy_kwargs": {"net_arch": [8]}}, ValueError, "may not set"),
    ({"policy_kwargs": {"log_std_init": float("nan")}}, ValueError, "finite number"),
    ({"policy_kwargs": {"log_std_init": -1.0}, "init_model": "m.zip"}, ValueError, "give one of them"),
    ({"policy_kwargs": [("log_std_init", -1.0)]}, TypeError, "must be a dict"),
    ({"algo": "td3", "policy_kwargs": {"log_std_init": -1.0}}, ValueError, "td3 has none to set"),
    ({"algo": "sac", "policy_kwargs": {"log_std_init": -1.0}}, ValueError, "sac with use_sde"),
    ({"algo_kwargs": {"policy_kwargs": {"log_std_init": -1.0}}}, ValueError, "not in algo_kwargs"),
])
def test_bad_policy_kwargs_are_one_line_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        TrainConfig(**kwargs)


def test_policy_kwargs_set_the_initial_action_std_of_the_trained_network(tmp_path):
    pytest.importorskip("stable_baselines3")
    from gpcbf_gym.cli.train import add_train_arguments, config_from_args
    from gpcbf_gym.training import train
    import argparse

    args = add_train_arguments(argparse.ArgumentParser()).parse_args(
        ["--policy-kwargs", '{"log_std_init": -1.6}', "--no-filter", "--total-timesteps", "64", "--n-envs", "1",
         "--max-episode-steps", "32", "--lidar-beams", "8", "--checkpoint-freq", "0", "--eval-episodes", "0",
         "--no-tensorboard", "--out", str(tmp_path), "--algo-kwargs", '{"n_steps": 64, "batch_size": 32, "learning_rate": 0.0}'])
    train(config_from_args(args))
    from stable_baselines3 import PPO

    model = PPO.load(tmp_path / "model.zip", device="cpu")
    np.testing.assert_allclose(model.policy.log_std.detach().numpy(), [-1.6, -1.6], atol=1e-6)  # learning rate 0: as built
    assert json.loads((tmp_path / "model.json").read_text())["policy_kwargs"] == {"log_std_init": -1.6}


def test_the_generalization_summary_counts_an_episode_in_two_journals_once(tmp_path, capsys, monkeypatch):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "generalization.py"
    spec = importlib.util.spec_from_file_location("gpcbf_generalization", path)
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)

    def rec(world, goals):
        return {"record": {"method": "gpcbf", "policy": "planner", "world": world, "seed": 0, "goals_reached": goals,
                           "goals_total": 4, "collisions": 0, "filter_steps": 1000, "fallbacks": 0, "interventions": 10}}

    for d, worlds in (("three", ["w0", "w1", "w2"]), ("ten", [f"w{k}" for k in range(10)])):
        (tmp_path / d / "held_out_kind").mkdir(parents=True)
        (tmp_path / d / "held_out_kind" / "journal.jsonl").write_text(
            "".join(json.dumps(rec(w, 4 if w != "w9" else 1)) + "\n" for w in worlds))
    monkeypatch.setattr(sys, "argv", ["generalization.py", "--policies", "planner", "--summarize", str(tmp_path / "three"),
                                      str(tmp_path / "ten"), "--out", str(tmp_path / "sum")])
    gen.main()
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert (row["episodes"], row["goals_reached"], row["goals_total"]) == (10, 37, 40)  # not 13 episodes
