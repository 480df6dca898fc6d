"""The old home of the ``gpcbf-gym`` command line, kept so that imports from it keep working.

The command line is :mod:`gpcbf_gym.cli`, the method registry :mod:`gpcbf_gym.methods`, the
episode loop :mod:`gpcbf_gym.episode`, ``make_env`` :mod:`gpcbf_gym.envs.make`, the trajectory
plot :mod:`gpcbf_gym.bench.plots` and the certified set :mod:`gpcbf_gym.certified`.
"""
from __future__ import annotations

from ..certified import certified_xy
from ..cli import EXTRA_COMMAND_MODULES, build_parser, main
from ..command_line import run_command
from ..envs.make import make_env
from ..episode import run_episode
from ..methods import METHODS, no_filter, register_method
from .plots import save_trajectory_plot

__all__ = ["METHODS", "register_method", "make_env", "run_episode", "save_trajectory_plot", "main",
           "build_parser", "run_command", "certified_xy", "no_filter", "EXTRA_COMMAND_MODULES"]

if __name__ == "__main__":
    raise SystemExit(main())
