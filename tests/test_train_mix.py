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
    # without a mix every sub-env is the run's env, as before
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

    cfg = TrainConfig(mix=MIX, task={"max_episode_s": 2.0}, n_envs=2, filtered=False, lidar_beams=16, total_timesteps=128,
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
