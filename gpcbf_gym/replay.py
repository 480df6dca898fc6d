"""A recorded bag through a registered method offline: ``gpcbf-gym replay bag.mcap --method gpcbf``.

:func:`replay_method` builds the method's safety filter (its registry entry's ``build_filter``)
for the bag's world and feeds it the bag's scans in bag time (Algorithm 1's deterministic
schedule) through :func:`gpcbf_gym.envs.ros2.bags.replay_bag`; the ``replay`` subcommand then
writes the episode record of the driven path (the same :class:`~gpcbf_gym.episode.EpisodeRecorder`
as ``run``, fed the bag's odometry) and a plot of the learned certified safe set.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .methods import METHODS, replay_methods
from .worlds.world import World

__all__ = ["replay_method", "replay_record", "add_subcommands"]


def replay_method(path: str | Path, method: str = "gpcbf", world: Optional[World] = None, **config: Any) -> tuple[Any, Any]:
    """Build ``method``'s safety filter for the bag's world and replay the bag through it.

    :param path: the bag (``run.mcap`` or its directory).
    :param method: a registered method with ``build_filter`` (:func:`gpcbf_gym.methods.replay_methods`).
    :param world: the world, where the bag stores none (its bounds size the map).
    :param config: the method's config keys (``map_resolution``, ...).
    :returns: (the filter, with its final map and value function; the ``ReplayResult``).
    :raises ValueError: a method that cannot be replayed, or no world.
    """
    from .dynamics import Jackal4D
    from .envs.ros2.bags import replay_bag, world_from_bag

    entry = METHODS.get(method)
    if entry is None or entry.build_filter is None:
        raise ValueError(f"unknown replay method {method!r}; available: {', '.join(sorted(replay_methods()))}")
    if world is None:
        world = world_from_bag(path)
    if world is None:
        raise ValueError(f"{path} stores no world; pass world=... (replay --world)")
    base = _FilterHost(world, Jackal4D())
    safety_filter = entry.build_filter(base, dict(config))
    result = replay_bag(path, safety_filter=safety_filter, world=world)
    return safety_filter, result


class _FilterHost:
    """What a method's ``build_filter`` reads from an env (the members of
    :class:`~gpcbf_gym.envs.base.RobotEnv` but the action mapping, which a replay does not use):
    its world (the bag's, fixed), robot model and control period (the robot's: ``JackalROS2Env``
    and the simulator both command at 40 Hz)."""

    world_varies = False

    def __init__(self, world: World, dynamics: Any, dt: float = 0.025) -> None:
        self.world = world
        self.dynamics = dynamics
        self.dt = float(dt)

    @property
    def map_bounds(self) -> tuple[float, float, float, float]:
        """The world's bounds, m."""
        return tuple(float(b) for b in self.world.bounds)


def replay_record(result: Any, method: str) -> dict[str, Any]:
    """The episode record of a replayed bag's odometry: goals (the envs' goal bookkeeping),
    distance, the true clearance in the bag's world, how it ended.

    :param result: a ``ReplayResult`` with a world.
    :param method: the method's name, for the record.
    :raises ValueError: a bag without odometry.
    """
    from .envs import GoalSequence
    from .episode import EpisodeRecorder

    world, states, times = result.world, result.states, result.times
    if len(states) == 0:
        raise ValueError("the bag holds no odometry")
    goals = GoalSequence(world, progress_weight=0.0, goal_bonus=0.0)  # the envs' goal bookkeeping; no reward here
    goals.reset(states[0])
    recorder = EpisodeRecorder(method, None)

    def info(k: int) -> dict[str, Any]:
        clearance = float(world.clearance(states[k][:2]))
        return {"state": states[k], "clearance": clearance, "collision": clearance < 0.0, "sim_time": float(times[k]),
                **goals.info()}

    recorder.start(info(0), env="bag", world=world.name)
    last = info(0)
    for k in range(1, len(states)):
        goals.advance(states[k][:2])
        last = info(k)
        recorder.observe(last)
    recorder.termination = "all_goals" if goals.reached == len(world.goals) else "end_of_bag"
    return recorder.summary(last)


def _cmd_replay(args: argparse.Namespace) -> int:
    from .bench.plots import save_trajectory_plot
    from .envs.nav_env import resolve_world

    if not Path(args.bag).exists():
        raise FileNotFoundError(f"no bag at {args.bag} (give run.mcap or its rosbag2 directory)")
    world = resolve_world(args.world) if args.world else None
    config = {"map_resolution": args.map_resolution} if args.map_resolution else {}
    safety_filter, result = replay_method(args.bag, method=args.method, world=world, **config)
    if len(result.states) == 0:
        raise ValueError(f"{args.bag}: no odometry in the bag")
    record = replay_record(result, f"{args.method} (replay)")
    record.update({
        "scans": result.n_scans,
        "odometry": len(result.states),
        "commands": len(result.commands),
        "duration_s": float(result.times[-1]) if len(result.times) else 0.0,
        "map_updates": safety_filter.map_updates,
        "refine_updates": safety_filter.refine_updates,
        "safe_fraction": float(safety_filter.barrier.safe_fraction()),
    })
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"replay_{Path(args.bag).stem}_{args.method}"
    png = save_trajectory_plot(result.world, np.asarray(result.states), {**record, "seed": "bag"}, out / f"{stem}.png",
                               barrier=safety_filter.barrier)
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
