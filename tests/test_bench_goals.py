"""The nominal-policy registry, the goal-completion benchmark on generated worlds, the statistics
over seeds and the start jitter (issues 18 and 20), on tiny configs."""
import json

import numpy as np
import pytest

from gpcbf_gym import cli
from gpcbf_gym.cli import bench as cli_bench
from gpcbf_gym.bench.plots import coverage_band
from gpcbf_gym.bench.recorders import GoalRecorder, jittered_start
from gpcbf_gym.bench.spec import EpisodeSpec
from gpcbf_gym.bench.runner import make_spec_env, run_spec
from gpcbf_gym.bench.tables import aggregate, goal_table_markdown, oracle_ratios, stats, table1_markdown
from gpcbf_gym.policies import POLICIES, make_policy, policy_label, register_policy, resolve_policy
from gpcbf_gym.policies import PDController, PlannerPolicy
from gpcbf_gym.worlds import generate_world, shortest_path_lengths, simple_nav


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("GPCBF_GYM_CACHE", str(tmp_path_factory.getbasetemp() / "gpcbf_cache"))


# --- the policy registry -------------------------------------------------------------------------
def test_policy_registry_resolves_names_and_model_paths():
    assert list(POLICIES)[:4] == ["pd", "planner", "model", "pretrained"]
    assert resolve_policy(None)[0].name == "pd" and resolve_policy("planner") == (POLICIES["planner"], {})
    entry, cfg = resolve_policy("runs/x/model.zip")  # a model file, by its suffix
    assert entry.name == "model" and not entry.needs_env and cfg == {"path": "runs/x/model.zip"}
    with pytest.raises(ValueError, match="neither a registered policy"):
        resolve_policy("no-such-policy")
    env = make_spec_env(EpisodeSpec(method="none", env="SimpleNav"))
    assert isinstance(make_policy("pd", env), PDController)
    planner = make_policy("planner", env, resolution=0.4)
    assert isinstance(planner, PlannerPolicy) and planner.config.resolution == 0.4
    # the rollout planner is the planner with its local planner; both are handed the method's filter
    rollout = make_policy("rollout", env, safety_filter=lambda: None)
    assert isinstance(rollout, PlannerPolicy) and rollout.config.local_planner and not planner.config.local_planner
    assert POLICIES["rollout"].reads_filter and POLICIES["planner"].reads_filter and not POLICIES["pd"].reads_filter
    with pytest.raises(ValueError, match="policy name"):
        register_policy("a/b", lambda env: None)
    assert policy_label("pd") == "PD" and policy_label("runs/x/model.zip") == "model.zip"
    env.close()


def test_run_policy_planner_drives_and_is_recorded(tmp_path):
    argv = ["run", "--method", "none", "--policy", "planner", "--max-time", "3", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    record = json.loads((tmp_path / "SimpleNav_none_seed0_planner.json").read_text())
    assert record["policy"] == "planner" and record["distance_m"] > 0.3 and record["sim_time_s"] == pytest.approx(3.0)
    assert cli.main(["run", "--policy", "no-such-policy", "--method", "none", "--out", str(tmp_path), "--no-progress"]) != 0



def test_run_policy_pretrained_drives_a_world_file_with_the_shipped_model(tmp_path):
    world = tmp_path / "room.yaml"
    world.write_text("name: room\nbounds: [0, 0, 6, 5]\nstart: [1, 1, 0]\ngoals: [[5, 4]]\n"
                     "obstacles:\n  - {type: circle, center: [3, 2.5], radius: 0.5}\n")
    argv = ["run", "--method", "none", "--policy", "pretrained", "--world", str(world), "--max-time", "3",
            "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    record = json.loads((tmp_path / "room_none_seed0_pretrained.json").read_text())
    assert record["policy"] == "pretrained" and record["distance_m"] > 0.3 and record["collisions"] == 0
    # --policy-config picks the other shipped policy, into a file of its own; an unknown name is a one-line error
    assert cli.main(argv + ["--policy-config", "name=nav_ppo"]) == 0
    other = json.loads((tmp_path / "room_none_seed0_pretrained_name-nav_ppo.json").read_text())
    assert other["policy_config"] == {"name": "nav_ppo"} and other["distance_m"] != record["distance_m"]
    assert cli.main(argv + ["--policy-config", "name=nope"]) == 2
    # a policy made with the env takes its settings too: the planner on a 0.25 m grid
    assert cli.main(["run", "--method", "none", "--policy", "planner", "--policy-config", "resolution=0.25", "--world",
                     str(world), "--max-time", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    assert (tmp_path / "room_none_seed0_planner_resolution-0.25.json").is_file()
    assert cli.main(["run", "--policy", "planner", "--policy-config", "bogus=1", "--method", "none", "--world", str(world),
                     "--max-time", "1", "--out", str(tmp_path), "--no-progress"]) == 2


class _Still:
    """Full brake, no turn: a policy that never moves the robot."""

    def __init__(self, env):
        base = env.unwrapped
        self._action = np.asarray(base.control_to_action(np.array([base.dynamics.u_lo[0], 0.0])), np.float32)

    def __call__(self, obs, info):
        return self._action


def test_a_registered_policy_drives_a_spec_and_stalls_are_counted():
    register_policy("still", _Still)
    try:
        spec = EpisodeSpec(method="none", env="SimpleNav", seed=0, max_time=7.0, stall_time=None, reference=False,
                           policy="still", stall_window_s=2.0)
        rec = run_spec(spec)
    finally:
        POLICIES.pop("still")
    assert rec["policy"] == "still" and rec["distance_m"] == 0.0
    assert rec["stalls"] == 3  # at 2, 4 and 6 s
    assert rec["cost"] == 0.0 and rec["cost_rate"] == 0.0 and rec["certified_unsafe_steps"] is None


def test_certified_but_unsafe_steps_count_h_nonnegative_with_negative_clearance():
    spec = EpisodeSpec(method="none", env="SimpleNav", reference=False)
    env = make_spec_env(spec)
    _, info = env.reset(seed=0)
    rec = GoalRecorder(spec)
    rec.reset(env, info)
    for h, clearance, cost in [(0.2, -0.01, 1.0), (-0.1, -0.01, 1.0), (0.2, 0.1, 0.0), (0.0, -0.2, 1.0)]:
        rec.step(env, {**info, "clearance": clearance, "cost": cost, "safety_filter": {"h": h}, "sim_time": 1.0}, 1, False)
    out = rec.fields(env, {**info, "sim_time": 2.0}, 4)
    assert out["certified_unsafe_steps"] == 2 and out["cost"] == 3.0 and out["cost_rate"] == 1.5
    env.close()


# --- generated worlds ----------------------------------------------------------------------------
def test_parse_generated_and_jitter_flags():
    assert cli_bench.parse_generated(["forest:50", "rooms:3@0.7"]) == [("forest", 50, 0.5), ("rooms", 3, 0.7)]
    for bad in ("forest", "forest:0", "forest:x", "volcano:3", "maze:2@1.5", ":3"):
        with pytest.raises(ValueError, match="--generated"):
            cli_bench.parse_generated([bad])
    assert cli_bench.parse_start_jitter("0.3") == (0.3, 0.0) and cli_bench.parse_start_jitter("0.3,0.5") == (0.3, 0.5)
    assert cli_bench.parse_start_jitter(None) is None
    for bad in ("-1", "a", "1,2,3", "nan"):
        with pytest.raises(ValueError, match="--start-jitter"):
            cli_bench.parse_start_jitter(bad)


def test_generated_specs_seeds_and_budget():
    args = cli.build_parser().parse_args(["bench", "--generated", "forest:2@0.0", "maze:1", "--methods", "oracle", "none",
                                          "--seeds", "0", "1", "--policy", "planner", "--map-resolution", "0.2"])
    specs = cli_bench.bench_specs(args)
    assert len(specs) == (2 + 1) * 2 * 2
    worlds = {(s.generated[0], s.generated[1]) for s in specs}
    assert worlds == {("forest", 100000), ("forest", 100001), ("maze", 100000)}
    assert all(s.policy == "planner" and not s.reference and s.env == "gpcbf_gym/Nav-v0" for s in specs)
    world = generate_world("forest", 100000, 0.0)
    budget = max(60.0, 3.0 * sum(shortest_path_lengths(world)) / 0.5)
    assert specs[0].max_time == pytest.approx(budget) == cli_bench.generated_time_budget(world)
    assert make_spec_env(specs[0]).unwrapped.world == world
    with pytest.raises(SystemExit, match="unknown world kind"):
        cli_bench.bench_specs(cli.build_parser().parse_args(["bench", "--generated", "volcano:1"]))


def test_bench_generated_tiny_run_writes_records_and_table(tmp_path):
    argv = ["bench", "--generated", "forest:1@0.0", "--methods", "none", "--policy", "planner", "--max-time", "4",
            "--workers", "1", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    (r,) = data["records"]
    assert r["world_kind"] == "forest" and r["world_seed"] == 100000 and r["difficulty"] == 0.0
    assert r["policy"] == "planner" and r["sim_time_s"] == pytest.approx(4.0) and len(r["shortest_path_m"]) == r["goals_total"]
    assert r["oracle_reference"] is None and r["certified_unsafe_steps"] is None
    assert data["summary"][0]["world_kind"] == "forest" and data["summary"][0]["episodes"] == 1
    table = (tmp_path / "table.md").read_text()
    assert "**forest** (1 worlds" in table and "| planner only (no filter) | 1 |" in table


@pytest.mark.slow
def test_bench_generated_oracle_and_none_behind_the_planner(tmp_path):
    argv = ["bench", "--generated", "forest:1@0.0", "--methods", "oracle", "none", "--policy", "planner", "--max-time", "6",
            "--map-resolution", "0.2", "--config", "n_theta=16", "--workers", "1", "--out", str(tmp_path), "--no-progress"]
    assert cli.main(argv) == 0
    recs = json.loads((tmp_path / "results.json").read_text())["records"]
    oracle = next(r for r in recs if r["method"] == "oracle")
    assert oracle["collisions"] == 0 and oracle["certified_unsafe_steps"] == 0 and oracle["cost"] == 0.0
    assert "| Oracle + planner | 1 |" in (tmp_path / "table.md").read_text()


# --- statistics over seeds -----------------------------------------------------------------------
def _rec(method, seed, t, goals=5, coll=0, interventions=10, policy="pd", world="SimpleNav"):
    done = goals == 5 and coll == 0
    return {"method": method, "policy": policy, "world": world, "env": "gpcbf_gym/SimpleNav-v0", "seed": seed,
            "goals_reached": goals, "goals_total": 5, "sim_time_s": t, "completion_time_s": t if goals == 5 else None,
            "distance_m": t / 3.0, "collisions": coll, "min_clearance_m": 0.1 * (seed + 1), "interventions": interventions,
            "termination": "all_goals" if done else "collision", "label": None}


def test_aggregate_matches_hand_computed_mean_std_success_and_oracle_ratio():
    recs = [_rec("gpcbf_paper", 0, 160.0, interventions=100), _rec("gpcbf_paper", 1, 170.0, interventions=120),
            _rec("gpcbf_paper", 2, 180.0, goals=3, coll=1, interventions=140),
            _rec("oracle", 0, 100.0), _rec("oracle", 1, 85.0), _rec("oracle", 2, 90.0),
            _rec("gpcbf_paper", 0, 120.0, policy="planner"), _rec("oracle", 0, 100.0, policy="planner")]
    rows = {(r["method"], r["policy"]): r for r in aggregate(recs)}
    g = rows[("gpcbf_paper", "pd")]
    assert g["episodes"] == 3 and g["success"] == 2 and g["seeds"] == [0, 1, 2]
    assert g["sim_time_s"]["mean"] == pytest.approx(170.0) and g["sim_time_s"]["std"] == pytest.approx(10.0)
    assert g["completion_time_s"] == {"mean": pytest.approx(165.0), "std": pytest.approx(np.sqrt(50.0)), "n": 2}
    assert g["interventions"]["mean"] == pytest.approx(120.0) and g["interventions"]["std"] == pytest.approx(20.0)
    assert g["goals_reached"]["mean"] == pytest.approx(13 / 3)
    ratios = [160.0 / 100.0, 170.0 / 85.0]  # seed 2: GP-CBF did not finish
    assert g["time_ratio_to_oracle"]["mean"] == pytest.approx(np.mean(ratios))
    assert g["time_ratio_to_oracle"]["std"] == pytest.approx(np.std(ratios, ddof=1))
    assert g["paper"] == [5, 5, 165, 63]
    # the planner row is paired with the Oracle behind the planner, not behind the PD
    assert rows[("gpcbf_paper", "planner")]["time_ratio_to_oracle"]["mean"] == pytest.approx(1.2)
    assert rows[("oracle", "pd")]["time_ratio_to_oracle"]["mean"] == pytest.approx(1.0)
    assert len(oracle_ratios(recs)) == 7
    assert stats([]) == {"mean": None, "std": None, "n": 0} and stats([None, 2.0]) == {"mean": 2.0, "std": None, "n": 1}
    md = table1_markdown(recs)
    row = next(line for line in md.splitlines() if line.startswith("| GP-CBF (paper's bound) |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2] == "2/3" and cells[7] == "120 ± 20" and cells[8] == f"{np.mean(ratios):.2f} ± {np.std(ratios, ddof=1):.2f} (2)"
    assert "| GP-CBF (paper's bound) + planner | 5/5 | 1/1 |" in md


def test_goal_table_pairs_each_world_with_its_oracle():
    recs = []
    for ws, (t_g, t_o) in enumerate([(120.0, 100.0), (130.0, 100.0), (200.0, 100.0)]):
        for m, t in (("gpcbf", t_g), ("oracle", t_o)):
            r = _rec(m, 0, t, policy="planner", world=f"forest-s{ws}")
            r.update(world_kind="forest", world_seed=ws, difficulty=0.5, cost=0.0, cost_rate=0.0, stalls=1,
                     certified_unsafe_steps=0)
            recs.append(r)
    recs[4]["goals_reached"], recs[4]["completion_time_s"], recs[4]["collisions"], recs[4]["cost"] = 3, None, 1, 1.0
    md = goal_table_markdown(recs)
    row = next(line for line in md.splitlines() if line.startswith("| GP-CBF (ours) + planner |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[1:8] == ["3", "86.7 % (13/15)", "2/3", "1", "0", "3", "125"]
    assert cells[8] == "1.25 (2)"  # median of 1.2 and 1.3 (world 2 did not finish)


def test_coverage_band_mean_and_sample_std_over_running_seeds():
    a = {"certified": {"t": [0.0, 2.0, 4.0], "coverage": [0.2, 0.4, 0.6]}}
    b = {"certified": {"t": [0.0, 2.0], "coverage": [0.4, 0.8]}}
    t, mean, std, n = coverage_band([a, b])
    assert list(t) == [0.0, 2.0, 4.0] and list(n) == [2, 2, 1]
    assert mean == pytest.approx([0.3, 0.6, 0.6]) and std == pytest.approx([np.std([0.2, 0.4], ddof=1), np.std([0.4, 0.8], ddof=1), 0.0])


# --- the start jitter ----------------------------------------------------------------------------
def test_start_jitter_is_deterministic_bounded_and_keeps_clearance():
    world = simple_nav()
    x0, y0, th0 = world.start
    starts = [jittered_start(world, s, 0.5, 0.3) for s in range(20)]
    assert np.array_equal(starts[3], jittered_start(world, 3, 0.5, 0.3))
    assert len({tuple(s) for s in starts}) == 20
    for s in starts:
        assert np.hypot(s[0] - x0, s[1] - y0) <= 0.5 + 1e-12 and abs(s[2] - th0) <= 0.3 + 1e-12 and s[3] == 0.0
        assert float(world.clearance(s[:2])) >= min(0.3, float(world.clearance(np.array([x0, y0]))))
    assert np.array_equal(jittered_start(world, 5, 0.0, 0.0), np.array([x0, y0, th0, 0.0]))
    with pytest.raises(ValueError, match="keeps"):
        _impossible_jitter()
    with pytest.raises(ValueError, match=">= 0"):
        jittered_start(world, 0, -0.1)


def _impossible_jitter():
    # a 1.2 m room: nearly every draw within 30 m of its centre lies outside it or too near its walls
    from gpcbf_gym.worlds import World

    world = World(name="closet", bounds=(0.0, 0.0, 1.2, 1.2), start=(0.6, 0.6, 0.0), goals=((0.9, 0.9),))
    jittered_start(world, 0, 30.0, min_clearance=0.3)


def test_jittered_spec_starts_elsewhere():
    spec = EpisodeSpec(method="none", env="SimpleNav", seed=4, max_time=0.5, reference=False, start_jitter=(0.4, 0.2))
    rec = run_spec(spec, keep=True)
    traj = rec.pop("_traj")
    rec.pop("_env").close()
    assert np.allclose(traj[0], jittered_start(simple_nav(), 4, 0.4, 0.2))
    with pytest.raises(ValueError, match="start_jitter"):
        EpisodeSpec(method="none", start_jitter=(-1.0, 0.0))


def test_bench_and_ablation_specs_carry_the_policy_per_method():
    args = cli.build_parser().parse_args(["bench", "--methods", "gpcbf", "gpcbf@planner", "none@planner", "--envs", "SimpleNav",
                                          "--seeds", "0", "1", "--start-jitter", "0.2,0.1"])
    specs = cli_bench.bench_specs(args)
    assert [(s.method, s.policy, s.seed) for s in specs] == [
        ("gpcbf", "pd", 0), ("gpcbf", "pd", 1), ("gpcbf", "planner", 0), ("gpcbf", "planner", 1),
        ("none", "planner", 0), ("none", "planner", 1)]
    assert all(s.start_jitter == (0.2, 0.1) for s in specs)
    args = cli.build_parser().parse_args(["ablation", "--env", "SimpleNav", "--policy", "planner", "--ranges", "8",
                                          "--noises", "0.01"])
    assert [s.policy for s in cli_bench.ablation_specs(args)] == ["planner"]
    for bad in (["--methods", "gpcbf@"], ["--methods", "gpcbf@nope"], ["--policy", "nope"], ["--start-jitter", "-1"]):
        with pytest.raises(SystemExit):
            cli_bench.bench_specs(cli.build_parser().parse_args(["bench", "--envs", "SimpleNav", *bad]))


def test_run_puts_a_policy_behind_its_training_settings_only_when_it_observes_the_filter(tmp_path, monkeypatch):
    import shutil

    import gpcbf_gym.episode
    from gpcbf_gym.policies.pretrained import pretrained_metadata, pretrained_path

    seen = []

    class Stop(BaseException):  # past run_command's handlers: the settings are what this test reads
        pass

    def stop(env, **kw):
        seen.append(kw["method_kwargs"])
        raise Stop  # no episode runs

    monkeypatch.setattr(gpcbf_gym.episode, "run_episode", stop)  # run imports it when it runs
    argv = ["run", "--max-time", "1", "--out", str(tmp_path), "--no-progress", "--policy"]
    # the shipped policy observes no filter quantity: behind the default filter's own settings
    with pytest.raises(Stop):
        cli.main(argv + ["pretrained"])
    assert seen[-1] == {}
    # the same network read as one that observes h (filter_features in place of the residual's 2 entries)
    meta = pretrained_metadata()
    meta["task"] = {**meta["task"], "filter_features": True, "residual": False}
    shutil.copyfile(pretrained_path(), tmp_path / "h.zip")
    (tmp_path / "h.json").write_text(json.dumps(meta))
    with pytest.raises(Stop):
        cli.main(argv + [str(tmp_path / "h.zip")])
    assert seen[-1] == meta["filter_config"] and seen[-1]["map_resolution"] == 0.2
    with pytest.raises(Stop):  # --map-resolution still wins
        cli.main(argv + [str(tmp_path / "h.zip"), "--map-resolution", "0.1"])
    assert seen[-1]["map_resolution"] == 0.1
