"""A recorded bag through a registered method offline: ``gpcbf-gym replay bag.mcap --method gpcbf``.

:func:`replay_method` builds the method's safety filter (its registry entry's ``build_filter``) in
a :class:`~gpcbf_gym.wrappers.SafetyFilterWrapper` around the bag as an env
(:class:`~gpcbf_gym.envs.ros2.bag_env.BagEnv`), and runs the one episode loop
(:func:`gpcbf_gym.episode.run_loop`) with the recorded commands as the nominal policy. The filter
maps the bag's scans on Algorithm 1's schedule in bag time, as behind the live backend; the record
is the episode record of the driven path (goals, distance, the true clearance in the bag's world),
with the filter's interventions on the recorded commands. The ``replay`` subcommand writes it and a
plot of the learned certified safe set.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .methods import METHODS, replay_methods
from .worlds.world import World

__all__ = ["replay_method", "add_subcommands"]


def replay_method(path: str | Path, method: str = "gpcbf", world: Optional[World] = None,
                  **config: Any) -> tuple[Any, dict, np.ndarray]:
    """Replay the bag at ``path`` through ``method``'s safety filter, in the episode loop.

    :param path: the bag (``run.mcap`` or its directory).
    :param method: a registered method with ``build_filter`` (:func:`gpcbf_gym.methods.replay_methods`).
    :param world: the world, where the bag stores none (its bounds size the map).
    :param config: the method's config keys (``map_resolution``, ...).
    :returns: (the filtered env, whose ``barrier`` holds the final value function, and
        ``env.unwrapped`` the bag's log; the episode record; the replayed states (T + 1, 4)). The
        episode ends as a live one does: at the last goal, or at the end of the bag.
    :raises ValueError: a method that cannot be replayed, or no world.
    """
    from .envs.ros2.bag_env import BagEnv
    from .episode import run_loop
    from .wrappers import SafetyFilterWrapper

    entry = METHODS.get(method)
    if entry is None or entry.build_filter is None:
        raise ValueError(f"unknown replay method {method!r}; available: {', '.join(sorted(replay_methods()))}")
    bag = BagEnv(path, world=world)
    keys = dict(config)
    wrapped = SafetyFilterWrapper(bag, make_filter=lambda base: entry.build_filter(base, dict(keys)))
    record, states = run_loop(wrapped, method=f"{method} (replay)", seed=None, max_time=bag.steps * bag.dt,
                              controller=bag.recorded_action, policy="recorded commands")
    log = bag.log
    record.update({
        "env": "bag",
        "termination": "end_of_bag" if record["termination"] == "truncated" else record["termination"],
        "scans": log.n_scans,
        "odometry": len(log.states),
        "commands": len(log.commands),
        "duration_s": float(log.times[-1]) if len(log.times) else 0.0,
        "safe_fraction": float(wrapped.barrier.safe_fraction()),
    })
    return wrapped, record, states


def _cmd_replay(args: argparse.Namespace) -> int:
    from .bench.plots import save_trajectory_plot
    from .envs.nav_env import resolve_world

    if not Path(args.bag).exists():
        raise FileNotFoundError(f"no bag at {args.bag} (give run.mcap or its rosbag2 directory)")
    world = resolve_world(args.world) if args.world else None
    config = {"map_resolution": args.map_resolution} if args.map_resolution else {}
    wrapped, record, states = replay_method(args.bag, method=args.method, world=world, **config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"replay_{Path(args.bag).stem}_{args.method}"
    png = save_trajectory_plot(wrapped.unwrapped.world, states, {**record, "seed": "bag"}, out / f"{stem}.png",
                               barrier=wrapped.barrier)
    (out / f"{stem}.json").write_text(json.dumps(record, indent=2))
    print(json.dumps({**record, "plot": str(png)}))
    return 0


_EPILOG = """\
examples:
  gpcbf-gym replay runs/run1 --method gpcbf --out runs
  gpcbf-gym replay bag.mcap --world simple_nav --map-resolution 0.2
"""


def add_subcommands(subparsers: Any) -> None:
    """Add ``replay`` to the ``gpcbf-gym`` parser's subcommands.

    :param subparsers: the parser's ``add_subparsers()`` object.
    """
    replay = subparsers.add_parser("replay", help="replay a recorded MCAP bag through a method offline and plot the learned safe set",
                                   description="Feed a recorded bag's scans through a method's mapper and value-function "
                                               "refinement offline (Algorithm 1 in bag time); write the record of the driven "
                                               "path and a plot of the learned certified safe set.",
                                   epilog=_EPILOG)
    replay.add_argument("bag", help="the bag: run.mcap (inside its rosbag2 directory) or the directory")
    names = replay_methods()
    replay.add_argument("--method", default="gpcbf", choices=names, metavar="METHOD",
                        help=f"method to replay through, one of: {', '.join(names)}")
    replay.add_argument("--world", default=None, help="world (name or file) if the bag has none stored")
    replay.add_argument("--map-resolution", type=float, default=None, help="map/value grid spacing, m (None: the paper preset, 0.1)")
    replay.add_argument("--out", default="runs", help="output directory for the plot and the JSON summary")
    replay.set_defaults(func=_cmd_replay)
