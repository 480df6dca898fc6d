"""``gpcbf-gym sim-bridge``: run the pymunk simulation as a Jackal-like ROS 2 node (rehearse the
hardware run; the tests drive the backend through it). Replaying a bag through a method is
``gpcbf-gym replay`` (:mod:`gpcbf_gym.replay`)."""
from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_subcommands"]

_EPILOG = """\
examples:
  gpcbf-gym sim-bridge --world simple_nav_hw
  gpcbf-gym sim-bridge --world my_world.yaml --namespace j100_0000 --twist --duration 60
"""


def _cmd_sim_bridge(args: argparse.Namespace) -> int:
    from ..envs.ros2.sim_bridge import run_bridge

    return run_bridge(args)


def add_subcommands(subparsers: Any) -> None:
    """Add ``sim-bridge`` to the ``gpcbf-gym`` parser's subcommands.

    :param subparsers: the parser's ``add_subparsers()`` object.
    """
    from ..envs.ros2.sim_bridge import add_bridge_arguments

    bridge = subparsers.add_parser("sim-bridge", help="run the simulation as a Jackal-like ROS 2 node (scan + odometry out, cmd_vel in)",
                                   description="Run the pymunk simulation as a Jackal-like ROS 2 node: LaserScan and "
                                               "Odometry out, velocity commands in, until --duration, Ctrl-C or SIGTERM.",
                                   epilog=_EPILOG)
    add_bridge_arguments(bridge)
    bridge.set_defaults(func=_cmd_sim_bridge)
