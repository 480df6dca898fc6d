"""The ``gpcbf-gym`` command line: :func:`main` (the console script) and :func:`build_parser`.

Each command lives in its own module: ``run`` (:mod:`.run`: one episode), ``bench`` and
``ablation`` (:mod:`.bench`: Tables I and II, figures), ``train`` and ``train-plot``
(:mod:`.train`), ``sim-bridge`` (:mod:`.ros2`) and ``replay`` (:mod:`gpcbf_gym.replay`). Every
module in ``EXTRA_COMMAND_MODULES`` has ``add_subcommands(subparsers)``; :mod:`._common` holds
what they share (the help formatter, the one-line errors, ``KEY=VALUE`` parsing).
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Optional, Sequence

from . import run
from ._common import CommandParser, HelpFormatter, run_command

__all__ = ["EXTRA_COMMAND_MODULES", "build_parser", "main"]

#: Modules that contribute subcommands through ``add_subcommands(subparsers)``.
EXTRA_COMMAND_MODULES: tuple[str, ...] = (
    "gpcbf_gym.cli.bench",  # bench, ablation (Table I / II, figures)
    "gpcbf_gym.cli.train",  # train, train-plot
    "gpcbf_gym.cli.ros2",  # sim-bridge
    "gpcbf_gym.replay",  # replay
)

_DESCRIPTION = "GP-CBF safety filter benchmarks on Jackal navigation envs."

_EPILOG = """\
examples:
  gpcbf-gym run                                 # GP-CBF on SimpleNav, seed 0
  gpcbf-gym run --method none --max-time 30     # the PD controller alone
  gpcbf-gym bench --envs SimpleNav --seeds 0 1 2
  gpcbf-gym train --algo sac --total-timesteps 20000
  gpcbf-gym <command> --help                    # a command's options and their defaults
"""


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def build_parser() -> argparse.ArgumentParser:
    """The ``gpcbf-gym`` parser: ``run`` and every subcommand of ``EXTRA_COMMAND_MODULES``; every
    subcommand's help shows its options' defaults."""
    from .. import __version__

    parser = CommandParser(prog="gpcbf-gym", description=_DESCRIPTION, epilog=_EPILOG, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"gpcbf-gym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    run.add_subcommands(sub)
    for module in EXTRA_COMMAND_MODULES:
        # Each feature area adds its own subcommands (``add_subcommands(sub)``) so the CLI
        # grows without every feature editing this file. Modules not written yet are skipped;
        # a module that exists but fails to import raises as usual.
        if _module_exists(module):
            importlib.import_module(module).add_subcommands(sub)
    for command in sub.choices.values():
        command.formatter_class = HelpFormatter
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``gpcbf-gym [COMMAND] [OPTIONS]``; without a command it prints the help.

    :param argv: the arguments (default ``sys.argv[1:]``).
    :returns: the exit status.
    """
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 0
    return run_command(f"gpcbf-gym {args.command}", args.func, args)

