"""``gpcbf-gym run``: one episode of one method on one env — a progress bar, a printed summary (the
episode record) and a saved trajectory plot. The methods are those of the registry
(``gpcbf_gym.methods``); the nominal policy of ``--policy`` (``gpcbf_gym.policies``: ``pd``, the
default, ``planner``, or a model file) drives every method."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from ..methods import METHODS, resolve_method
from ..policies import POLICIES
from ..registration import ENV_IDS
from ._common import add_footprint_argument, parse_config

__all__ = ["add_subcommands"]

_RUN_EPILOG = """\
examples:
  gpcbf-gym run --out runs
  gpcbf-gym run --env Warehouse --map-resolution 0.2 --video runs/warehouse.gif
  gpcbf-gym run --world my_world.yaml --method oracle
  gpcbf-gym run --policy planner --env Warehouse --map-resolution 0.2
  gpcbf-gym run --policy runs/train/model.zip --method gpcbf
  gpcbf-gym run --config n_theta=16 --config refine_hz=3
  gpcbf-gym run --method mine=my_pkg.methods:make_mine --config gain=2
"""


def _format_record(record: dict[str, Any]) -> str:
    lines = []
    for k, v in record.items():
        if isinstance(v, float):
            v = f"{v:.3f}"
        lines.append(f"  {k:<18} {v}")
    return "\n".join(lines)


def _cmd_run(args: argparse.Namespace) -> int:
    from ..bench.plots import save_trajectory_plot
    from ..envs.make import make_env
    from ..episode import run_episode
    from ..policies import resolve_policy
    from ..wrappers.filter_wrapper import filter_barrier

    if not args.max_time > 0:
        raise ValueError(f"--max-time must be > 0 s, got {args.max_time}")
    if args.seed < 0:  # Gymnasium's own check comes later, as a traceback
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed}")

    try:
        args.method = resolve_method(args.method)
    except KeyError:
        raise ValueError(f"--method {args.method!r} is not a registered method; available: {', '.join(METHODS)}, "
                         "or NAME=module:attr for a factory of your own") from None
    method_config = parse_config(args.config, [args.method], "--config")[args.method]
    entry, policy_config = resolve_policy(args.policy)
    extra = parse_config(args.policy_config, ["policy"], "--policy-config")["policy"]
    policy_config.update(extra)
    controller = None
    if not entry.needs_env:
        # a loaded model is made before the env: its observation fixes the LiDAR beam count
        # (obs = 7 + beams)
        controller = entry(None, **policy_config)
        beams = getattr(controller, "lidar_beams", None)
        if beams is not None:
            args.lidar_beams = beams
    env_kwargs: dict[str, Any] = {"lidar_beams": args.lidar_beams}
    if args.footprint is not None:
        env_kwargs["footprint"] = args.footprint
    env = make_env(args.env, args.world, **env_kwargs)
    if controller is not None and hasattr(controller, "bind"):
        controller.bind(env)  # a policy that follows a planner's path plans on this env's bounds
    video = None
    if getattr(args, "video", None):
        from ..bench.plots import VideoRecorder

        video = VideoRecorder(Path(args.video), every=args.video_every)  # fails fast on .mp4 without ffmpeg
    kwargs: dict[str, Any] = {}
    metadata = getattr(controller, "metadata", None) or {}
    observes_filter = bool((metadata.get("task") or {}).get("filter_features"))
    if observes_filter and metadata.get("filtered") and args.method in {"gpcbf", "gpcbf_sound", metadata.get("filter_method")}:
        # a policy that observes the filter's h runs behind the map and grid settings it was trained
        # behind, whose h it learned to read; any other runs behind the method's own settings (the
        # training preset is a coarser grid for speed, not part of what the policy sees)
        kwargs.update(metadata.get("filter_config") or {})
    if args.method != "none" and args.map_resolution:
        kwargs["map_resolution"] = args.map_resolution
    kwargs.update(method_config)
    if args.method == "gpcbf" and not args.no_progress:
        print("GP-CBF: mapping the first scan and refining the value function to convergence ...", flush=True)
    record, traj = run_episode(
        env, method=args.method, seed=args.seed, max_time=args.max_time, progress=not args.no_progress,
        method_kwargs=kwargs, keep_env=True, controller=controller, on_step=video,
        policy=args.policy or "pd", policy_config=policy_config,
    )
    wrapped = record.pop("_env")
    barrier = filter_barrier(wrapped)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{record['world']}_{record['method']}_seed{record['seed']}"
    if entry.name != "pd":  # another policy's run does not overwrite the PD's, nor one of another config
        stem += f"_{entry.name}" + "".join(f"_{k}-{v}" for k, v in sorted(extra.items()))
    if extra:
        record["policy_config"] = extra
    if method_config:
        record["method_config"] = method_config
    png = save_trajectory_plot(env.unwrapped.world, traj, record, out / f"{stem}.png", barrier=barrier)
    (out / f"{stem}.json").write_text(json.dumps(record, indent=2))
    import numpy as np

    np.save(out / f"{stem}_states.npy", traj)
    if video is not None:
        record["video"] = str(video.save())
    env.close()
    print("episode summary")
    print(_format_record(record))
    print(f"  {'trajectory_plot':<18} {png}")
    return 0


def add_subcommands(sub: Any) -> None:
    """Add ``run`` to the ``gpcbf-gym`` parser.

    :param sub: the parser's ``add_subparsers()`` object.
    """
    run = sub.add_parser("run", help="run one episode: progress bar, printed summary, saved trajectory plot",
                         description="Run one episode of one method on one env; print its record and save the "
                                     "record (JSON), the states (.npy) and a trajectory plot (PNG) in --out.",
                         epilog=_RUN_EPILOG)
    short = ", ".join(i.split("/", 1)[1].rsplit("-v", 1)[0] for i in ENV_IDS)
    run.add_argument("--env", default="gpcbf_gym/SimpleNav-v0", help=f"registered env id or short name ({short})")
    run.add_argument("--world", default=None,
                     help="a built-in world name or a world file (YAML/JSON, a map_server YAML, a Gazebo .world/.sdf); uses Nav-v0")
    run.add_argument("--seed", type=int, default=0, help="reset seed (drives the LiDAR noise)")
    run.add_argument("--max-time", type=float, default=200.0, help="simulated seconds before stopping")
    run.add_argument("--method", default="gpcbf", metavar="METHOD|NAME=module:attr",
                     help=f"safety method, one of: {', '.join(METHODS)} ('none' = the nominal policy alone), or a"
                          " factory(env, **config) of your own registered under NAME")
    run.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                     help="a setting of the method's factory, e.g. n_theta=16 or refine_hz=3 (repeatable; values"
                          " are JSON, else strings); an unknown key is an error")
    run.add_argument("--map-resolution", type=float, default=None, help="map/value grid spacing in m (None: the paper preset, 0.1)")
    run.add_argument("--out", default="runs", help="output directory for the plot, JSON record and states")
    run.add_argument("--lidar-beams", type=int, default=360, help="LiDAR beams per scan (a --policy sets its own)")
    add_footprint_argument(run, "in the env and the filter")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    run.add_argument("--video", default=None, metavar="OUT.gif|OUT.mp4",
                     help="also save a video of the episode with the certified safe set drawn (.mp4 needs imageio-ffmpeg)")
    run.add_argument("--video-every", type=int, default=8, help="control steps per video frame (8: 5 frames per sim second)")
    run.add_argument("--policy", default="pd", metavar="NAME|MODEL.zip",
                     help="the nominal policy behind --method's filter: a registered one ("
                          + ", ".join(n for n in POLICIES if n != "model")
                          + "; 'pd' = the paper's PD controller) or a saved SB3 policy file")
    run.add_argument("--policy-config", action="append", default=[], metavar="KEY=VALUE",
                     help="a setting of the policy's factory, e.g. resolution=0.2 for the planner or name=nav_ppo for"
                          " pretrained (repeatable)")
    run.set_defaults(func=_cmd_run)
