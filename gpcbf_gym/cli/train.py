"""``gpcbf-gym train`` and ``gpcbf-gym train-plot`` (and the top-level ``train.py``).

``train`` exposes every :class:`~gpcbf_gym.training.TrainConfig` field as an option;
``train-plot`` draws the training curves (goals per episode, return, cumulative collisions and
interventions) of one or more run directories into one PNG.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from ..policies.learned import ALGORITHMS
from ..training.config import FAST_FILTER_CONFIG, TrainConfig
from ._common import CommandParser, HelpFormatter, run_command

__all__ = ["add_train_arguments", "add_subcommands", "config_from_args", "main"]


def _json_of(kind: type, text: str) -> Any:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON: {e}") from e
    if not isinstance(value, kind):
        raise argparse.ArgumentTypeError(f"expected a JSON {'object' if kind is dict else 'list'}, got {text!r}")
    return value


def _json_dict(text: str) -> dict[str, Any]:
    return _json_of(dict, text)


def _json_list(text: str) -> list[Any]:
    return _json_of(list, text)


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the training options (one per ``TrainConfig`` field) to ``p``."""
    d = TrainConfig()
    p.add_argument("--env", default=d.env, help="registered env id or short name (SimpleNav, SimpleNavHW, Warehouse)")
    p.add_argument("--world", default=None, help="a built-in world name or a world file; uses Nav-v0")
    p.add_argument("--algo", default=d.algo, choices=list(ALGORITHMS), help="stable-baselines3 algorithm")
    p.add_argument("--total-timesteps", type=int, default=d.total_timesteps, help="env steps to train for, over all sub-envs")
    p.add_argument("--n-envs", type=int, default=d.n_envs, help="vectorized sub-envs, each with its own filter")
    p.add_argument("--vec-env", default=d.vec_env, choices=["dummy", "subproc"], help="SB3 vector env: in-process or one process per sub-env")
    p.add_argument("--no-filter", action="store_true", help="train without the GP-CBF safety filter (the unsafe reference)")
    p.add_argument("--filter-method", default=d.filter_method,
                   help="the registered filter method to train behind (gpcbf: the default GP-CBF; gpcbf_sound, oracle, ...)")
    p.add_argument("--filter-config", type=_json_dict, default=None,
                   help=f"GPCBF config keys as JSON, added to (and overriding) the training preset {json.dumps(FAST_FILTER_CONFIG)}; "
                        "e.g. '{\"map_resolution\": 0.1}'")
    p.add_argument("--intervention-penalty", type=float, default=d.intervention_penalty,
                   help="reward -= this x ||a_nom - a_safe|| on every filtered step")
    p.add_argument("--max-episode-steps", type=int, default=d.max_episode_steps,
                   help="cap on a training episode, env steps at 40 Hz (default: the horizon the task and env define)")
    p.add_argument("--lidar-beams", type=int, default=d.lidar_beams, help="LiDAR beams per scan (the policy's observation has 7 + beams entries)")
    p.add_argument("--env-kwargs", type=_json_dict, default={}, help="further gym.make kwargs as JSON")
    p.add_argument("--mix", type=_json_list, default=None,
                   help='train on several env families, sub-env i on entry i mod N, as JSON: '
                        '\'[{"env": "RandomNav", "env_kwargs": {"kind": ["forest", "rooms"]}}, {"env": "BARN", '
                        '"env_kwargs": {"world_indices": "train"}}]\' (needs --task)')
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the algorithm and of the sub-envs' resets")
    p.add_argument("--out", default=d.out, help="run directory: model.zip, logs, checkpoints, eval.json")
    p.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq, help="env steps between checkpoints (0: none)")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes, help="final evaluation episodes with and without the filter (0: skip)")
    p.add_argument("--eval-max-time", type=float, default=d.eval_max_time, help="evaluation horizon, simulated s")
    p.add_argument("--algo-kwargs", type=_json_dict, default={}, help='SB3 algorithm kwargs as JSON, e.g. \'{"n_steps": 512}\'')
    p.add_argument("--net-arch", type=int, nargs="+", default=list(d.net_arch), help="hidden layer widths of the policy and value networks")
    p.add_argument("--policy-kwargs", type=_json_dict, default={},
                   help='further SB3 policy_kwargs of a fresh network as JSON, e.g. \'{"log_std_init": -1.6}\'')
    p.add_argument("--torch-threads", type=int, default=d.torch_threads, help="torch CPU threads")
    p.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard events")
    p.add_argument("--verbose", type=int, default=d.verbose, help="SB3 verbosity (0, 1 or 2)")
    p.add_argument("--task", type=_json_dict, default=None,
                   help="train on the NavTask observation/reward (gpcbf_gym.policies.nav_task) with these NavTaskConfig "
                        "fields as JSON ('{}': its defaults); omitted: the env's raw observation and reward")
    p.add_argument("--buffer-action", default=d.buffer_action, choices=["policy", "executed"],
                   help="what the buffer stores behind the filter: the policy's action or the executed (filtered) one (ppo, sac)")
    p.add_argument("--lagrangian", type=_json_dict, default=None,
                   help='PPO-Lagrangian on info["cost"]: LagrangeMultiplier kwargs as JSON, e.g. \'{"cost_limit": 0.1, "lr": 0.035}\'')
    p.add_argument("--curriculum", type=_json_dict, default=None,
                   help='raise RandomNav difficulty with the goal fraction: DifficultyCurriculum kwargs as JSON, '
                        'e.g. \'{"start": 0.0, "step": 0.1, "threshold": 0.7}\'')
    p.add_argument("--eval-conditions", nargs="+", default=list(d.eval_conditions), choices=["filtered", "unfiltered"],
                   help="final evaluation with and/or without the filter")
    p.add_argument("--init-model", default=None, help="continue training from this saved model (.zip) instead of a fresh network")
    p.add_argument("--eval-seed", type=int, default=d.eval_seed, help="first evaluation seed (held out from training)")
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The ``TrainConfig`` the parsed options describe."""
    return TrainConfig(
        env=args.env, world=args.world, algo=args.algo, total_timesteps=args.total_timesteps, n_envs=args.n_envs,
        vec_env=args.vec_env, filtered=not args.no_filter, filter_method=args.filter_method,
        filter_config={**FAST_FILTER_CONFIG, **(args.filter_config or {})},
        intervention_penalty=args.intervention_penalty, max_episode_steps=args.max_episode_steps,
        lidar_beams=args.lidar_beams, env_kwargs=args.env_kwargs, mix=args.mix, seed=args.seed, out=args.out,
        checkpoint_freq=args.checkpoint_freq, eval_episodes=args.eval_episodes, eval_max_time=args.eval_max_time,
        algo_kwargs=args.algo_kwargs, net_arch=tuple(args.net_arch), policy_kwargs=args.policy_kwargs,
        torch_threads=args.torch_threads,
        tensorboard=not args.no_tensorboard, verbose=args.verbose, task=args.task, buffer_action=args.buffer_action,
        lagrangian=args.lagrangian, curriculum=args.curriculum, eval_conditions=tuple(args.eval_conditions),
        eval_seed=args.eval_seed, init_model=args.init_model,
    )


def _cmd_train(args: argparse.Namespace) -> int:
    from .._extras import require
    from ..training.train import train

    require("gpcbf-gym train", "train", "torch", "stable_baselines3")  # before any work: one line, exit 2
    config = config_from_args(args)  # bad values: ValueError/TypeError, one line via run_command
    envs = config.env_id() if config.mix is None else " + ".join(dict.fromkeys(config.env_id(i) for i in range(len(config.mix))))
    print(f"training {config.algo.upper()} on {envs} for {config.total_timesteps} steps "
          f"({'with' if config.filtered else 'WITHOUT'} the GP-CBF filter) -> {config.out}", flush=True)
    summary = train(config)
    tr = summary["training"]
    print(f"done in {tr['wall_time_s']:.0f} s ({tr['steps_per_s']:.0f} steps/s): {tr['episodes']} episodes, "
          f"{tr['collisions']} collisions, {tr['interventions']} interventions, {tr['goals_reached_total']} goals")
    for cond, ev in summary["evaluation"].items():
        print(f"  eval {cond:<10} goal fraction {ev['goal_fraction']:.2f} goals {sum(ev['goals_reached'])}/{sum(ev['goals_total'])} "
              f"collisions {sum(ev['collisions'])}")
    print(f"  model {summary['model']}")
    return 0


def _cmd_train_plot(args: argparse.Namespace) -> int:
    from ..training.plots import plot_training_curves

    if args.window < 1:
        raise ValueError(f"--window must be >= 1 episode, got {args.window}")
    runs = {}
    for item in args.runs:
        label, _, path = item.rpartition("=")
        log = Path(path) / "episodes.csv"
        if not log.is_file():
            raise FileNotFoundError(f"no training log at {log} ({path!r} is not a run directory written by gpcbf-gym train)")
        runs[label or path] = path
    # the plot sits beside the log it shows unless --out says otherwise
    out = Path(args.out) if args.out else Path(next(iter(runs.values()))) / "train_curve.png"
    print(plot_training_curves(runs, out, window=args.window))
    return 0


_TRAIN_EPILOG = """\
examples:
  gpcbf-gym train --total-timesteps 50000 --out runs/ppo
  gpcbf-gym train --algo sac --no-filter --out runs/sac_unfiltered
  gpcbf-gym train --filter-config '{"map_resolution": 0.1}' --intervention-penalty 0.1
  gpcbf-gym train --env RandomNav --env-kwargs '{"kind": ["forest", "rooms"], "difficulty": 0.0}' --task '{}' \
      --no-filter --n-envs 4 --total-timesteps 100000 --eval-conditions unfiltered --eval-episodes 20 --out runs/ppo_task
"""


def add_subcommands(subparsers) -> None:
    """Add ``train`` and ``train-plot`` to the ``gpcbf-gym`` CLI."""
    algos = ", ".join(ALGORITHMS.values())
    p = subparsers.add_parser("train", help=f"train a policy with stable-baselines3 ({algos}) behind the GP-CBF filter",
                              description=f"Train a navigation policy with stable-baselines3 ({algos}), every sub-env "
                                          "behind its own GP-CBF filter (or none: --no-filter); write model.zip, logs, "
                                          "checkpoints and eval.json to --out.",
                              epilog=_TRAIN_EPILOG)
    add_train_arguments(p)
    p.set_defaults(func=_cmd_train)
    q = subparsers.add_parser("train-plot", help="plot training curves (goals, return, collisions, interventions) of run directories",
                              description="Plot the training curves (goals per episode, episode return, cumulative "
                                          "collisions, cumulative interventions) of one or more run directories (each "
                                          "with the episodes.csv that gpcbf-gym train writes) into one PNG, by default "
                                          "beside the first run's log.")
    q.add_argument("runs", nargs="+", help="run directories, optionally labelled: 'with filter=runs/a'")
    q.add_argument("--out", default=None, help="output PNG (None: train_curve.png in the first run directory)")
    q.add_argument("--window", type=int, default=5, help="moving-average window, episodes")
    q.set_defaults(func=_cmd_train_plot)


def main(argv: Sequence[str] | None = None) -> int:
    """``train.py``: the ``gpcbf-gym train`` options as a standalone script."""
    parser = add_train_arguments(CommandParser(prog="train.py", description="Train a navigation policy with SB3 behind the GP-CBF safety filter.",
                                                epilog=_TRAIN_EPILOG, formatter_class=HelpFormatter))
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))

    return run_command("train.py", _cmd_train, args)


if __name__ == "__main__":
    raise SystemExit(main())
