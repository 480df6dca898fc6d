"""JAX's persistent compilation cache, on by default, so a process compiles each kernel of a grid
shape once per machine rather than once per process.

The refine kernel, the GP-SDF fit and the QP's batched lookups are jitted per grid shape. Without
a persistent cache every new process (a ``gpcbf-gym run``, each ``bench`` worker, each sub-env of
``make_vec``, each test process) pays those compiles again: seconds before its first step. The
cache lives in ``jax/`` under the package's cache directory, ``$GPCBF_GYM_CACHE`` (default
``~/.cache/gpcbf_gym``, where the Oracle references of ``bench`` live too; ``GPCBF_GYM_CACHE=off``
turns both off). An executable is looked up by its program, the compile options, the JAX version
and the device, so a hit runs the same code a compile would build.

A cache the user configured for JAX itself (``JAX_COMPILATION_CACHE_DIR``) is left as it is. Only
environment variables are set (child processes inherit them), and only before JAX is imported, so
importing the package does not import JAX; a program that imports JAX first runs without it.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

__all__ = ["CACHE_ENV", "cache_root", "cache_dir", "configure"]

#: the variable that moves the package's disk caches, or turns them off (``off``, ``0``, ``none``, ``false``,
#: ``no``, empty)
CACHE_ENV = "GPCBF_GYM_CACHE"


def cache_root(environ: Optional[dict] = None) -> Optional[Path]:
    """The package's cache directory (None: disk caches off).

    :param environ: the environment to read (default ``os.environ``).
    """
    env = os.environ if environ is None else environ
    root = env.get(CACHE_ENV)
    if root is None:
        return Path.home() / ".cache" / "gpcbf_gym"
    if root.strip().lower() in ("", "off", "0", "none", "false", "no"):
        return None
    return Path(root).expanduser()


def cache_dir(environ: Optional[dict] = None) -> Optional[Path]:
    """JAX's compilation cache directory for this process (None: no cache).

    :param environ: the environment to read (default ``os.environ``).
    """
    root = cache_root(environ)
    return None if root is None else root / "jax"


def configure(environ: Optional[dict] = None, modules: Optional[dict] = None) -> Optional[Path]:
    """Point JAX's persistent cache at :func:`cache_dir` unless JAX is imported already or the user
    set ``JAX_COMPILATION_CACHE_DIR``; returns the directory set (None: none).

    :param environ: the environment to read and set (default ``os.environ``).
    :param modules: the imported modules (default ``sys.modules``).
    """
    env = os.environ if environ is None else environ
    if "jax" in (sys.modules if modules is None else modules) or "JAX_COMPILATION_CACHE_DIR" in env:
        return None
    path = cache_dir(env)
    if path is None:
        return None
    env["JAX_COMPILATION_CACHE_DIR"] = str(path)
    # the kernels worth keeping compile in tenths of a second and more; smaller jits stay in memory
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    return path
