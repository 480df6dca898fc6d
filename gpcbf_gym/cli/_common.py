"""What every ``gpcbf-gym`` subcommand shares: the help formatter (every option shows its
default; an epilog keeps its line breaks), the parser whose usage errors are one line, the
one-line report of bad input (exit status 2; ``GPCBF_DEBUG=1`` gives the traceback instead), and
the parsing of ``--config`` / ``--policy-config`` ``KEY=VALUE`` items."""
from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
from typing import Any, Callable, NoReturn, Sequence

from gymnasium.error import DependencyNotInstalled

__all__ = ["HelpFormatter", "CommandParser", "USER_ERRORS", "one_line", "run_command", "parse_config"]

#: The exceptions that bad input raises (a malformed or missing file, an unknown name or config
#: key, a bad value, a missing optional extra): :func:`run_command` reports them in one line.
USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError, TypeError, KeyError, FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError,
    DependencyNotInstalled,
)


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


class CommandParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors (an unknown option or choice, a missing or
    malformed value) are one line on stderr, exit status 2, with a pointer to ``--help``
    instead of the usage block. Subparsers made by ``add_subparsers()`` are of the same class."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (see PROG --help)`` on stderr and exit with status 2.

        :param message: argparse's description of the error.
        """
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(text: str) -> str:
    """``text`` with its line breaks and runs of blanks folded into single spaces.

    :param text: a message, possibly over several lines (a YAML error, an exception's str).
    """
    return " ".join(str(text).split())


def _message(exc: BaseException) -> str:
    # a KeyError's str() is the repr of its key: show the message itself
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        text = exc.args[0]
    else:
        text = str(exc)
    return one_line(text) or type(exc).__name__


def run_command(prog: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``func(args)``, with bad input (:data:`USER_ERRORS`: a missing or malformed file, an unknown
    name or config key, a bad value, a missing extra) and ``SystemExit("message")`` reported as
    one line, ``PROG: error: MESSAGE``, on stderr with exit status 2 instead of a traceback.
    ``GPCBF_DEBUG=1`` re-raises, so the traceback shows where it was raised (for a bug report).

    :param prog: the command's name in the message (``gpcbf-gym run``).
    :param func: the command. :param args: its parsed arguments.
    :returns: the command's exit status, or 2 on bad input.
    """
    debug = bool(os.environ.get("GPCBF_DEBUG"))
    try:
        return func(args)
    except SystemExit as exc:
        if debug or not isinstance(exc.code, str):
            raise
        print(f"{prog}: error: {one_line(exc.code)}", file=sys.stderr)
        return 2
    except USER_ERRORS as exc:
        if debug:
            raise
        hint = "" if isinstance(exc, DependencyNotInstalled) else " (GPCBF_DEBUG=1 for the traceback)"
        print(f"{prog}: error: {_message(exc)}{hint}", file=sys.stderr)
        return 2


def add_footprint_argument(parser: argparse.ArgumentParser, where: str) -> None:
    """``--footprint`` (any spelling :meth:`~gpcbf_gym.footprint.Footprint.parse` reads), the
    robot's shape ``where`` (e.g. "in the env and the filter")."""
    parser.add_argument("--footprint", default=None, metavar="disk|jackal|RADIUS",
                        help=f"the robot's shape {where} (None: the 0.3328 m disk; jackal: the 0.508 x 0.430 m body)")


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_config(items: Sequence[str], methods: Sequence[str], flag: str = "--config") -> dict[str, dict[str, Any]]:
    """``["k=v", "gpcbf.k=v"]`` → method → {k: v}. A ``method.`` prefix must name a method in ``methods``.

    :param flag: the option's name, for the error messages.
    :raises ValueError: an item without ``=`` or with an unknown method prefix.
    """
    out: dict[str, dict[str, Any]] = {m: {} for m in methods}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{flag} expects key=value" + (" or method.key=value" if flag == "--config" else "")
                             + f", got {item!r}")
        key, text = item.split("=", 1)
        if "." in key:
            method, key = key.split(".", 1)
            if method not in out:
                raise ValueError(f"{flag} {item!r}: method {method!r} is not among {', '.join(methods)}")
            out[method][key] = _value(text)
        else:
            for m in methods:
                out[m][key] = _value(text)
    return out
