"""The optional extras and the one install line for each, so every "this needs an extra" message
names the same command (the package is installed from a clone: ``pip install -e ".[EXTRA]"``).

Heavy optional packages (torch, stable-baselines3, rclpy, rosbags, ray, moviepy, hj_reachability)
are imported only in the code path that needs them; :func:`require` turns their absence into
``gymnasium.error.DependencyNotInstalled``, which the command line reports in one line (exit 2).
"""
from __future__ import annotations

import importlib
from types import ModuleType

from gymnasium.error import DependencyNotInstalled

__all__ = ["INSTALL", "install_hint", "require"]

#: extra → the command that installs it. torch is pinned and installed first: stable-baselines3
#: with an unpinned torch pulls a multi-GB CUDA build.
INSTALL: dict[str, str] = {
    "train": 'pip install torch==2.13.0 && pip install -e ".[train]"',
    "ros": 'pip install -e ".[ros]"',
    "cluster": 'pip install -e ".[cluster]"',
    "video": 'pip install -e ".[video]"',
    "hj": 'pip install -e ".[hj]"',
    "docs": 'pip install -e ".[docs]"',
}


def install_hint(extra: str) -> str:
    """The install line of ``extra`` (a key of :data:`INSTALL`).

    :raises KeyError: an extra the package does not define.
    """
    if extra not in INSTALL:
        raise KeyError(f"no extra {extra!r}; the extras are {', '.join(INSTALL)}")
    return INSTALL[extra]


def require(what: str, extra: str, *modules: str) -> tuple[ModuleType, ...]:
    """Import ``modules`` and return them; when one is missing, raise ``DependencyNotInstalled``
    that says what needs it and how to install the extra.

    :param what: what needs the modules, for the message ("gpcbf-gym train", "the ROS 2 backend").
    :param extra: the extra that provides them (a key of :data:`INSTALL`).
    :param modules: importable names, e.g. ``"torch", "stable_baselines3"``.
    """
    hint = install_hint(extra)
    out = []
    for name in modules:
        try:
            out.append(importlib.import_module(name))
        except ImportError as exc:
            raise DependencyNotInstalled(f"{what} needs the [{extra}] extra ({exc}); install it with: {hint}") from exc
    return tuple(out)
