"""What every ``gpcbf-gym`` subcommand shares: the help formatter (every option shows its
default; an epilog keeps its line breaks) and the one-line report of bad input."""
from __future__ import annotations

import argparse
import os
import sys
import textwrap
from pathlib import Path
from typing import Callable

__all__ = ["HelpFormatter", "run_command"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows each option's default; in descriptions and epilogs, a paragraph whose
    lines are indented (a list of examples) keeps its lines, any other paragraph is wrapped."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for paragraph in text.strip("\n").split("\n\n"):
            lines = paragraph.splitlines()
            if any(line.startswith(" ") for line in lines):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(textwrap.fill(" ".join(paragraph.split()), width, initial_indent=indent, subsequent_indent=indent))
        return "\n\n".join(out)


def run_command(prog: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``func(args)``, with bad input (a malformed world file, an unknown config key, a bad value:
    ``ValueError``/``TypeError``) reported in one line and exit status 2 instead of a traceback.
    ``GPCBF_DEBUG=1`` re-raises, for a bug rather than bad input.

    :param prog: the command's name in the message (``gpcbf-gym run``).
    :param func: the command. :param args: its parsed arguments.
    :returns: the command's exit status, or 2 on bad input.
    """
    try:
        return func(args)
    except (ValueError, TypeError) as exc:
        if os.environ.get("GPCBF_DEBUG"):
            raise
        import traceback

        frame = traceback.extract_tb(exc.__traceback__)[-1]  # where it was raised, for a bug report
        print(f"{prog}: error: {type(exc).__name__}: {exc}\n(raised at {Path(frame.filename).name}:{frame.lineno}; "
              "set GPCBF_DEBUG=1 for the traceback)", file=sys.stderr)
        return 2
