"""JAX's persistent compilation cache, on by default, so a process compiles each kernel of a grid
shape once per machine rather than once per process.

The refine kernel, the GP-SDF fit and the QP's batched lookups are jitted per grid shape. Without
a persistent cache every new process (a ``gpcbf-gym run``, each ``bench`` worker, each sub-env of
``make_vec``, each test process) pays those compiles again: seconds before its first step. The
cache lives in ``$XDG_CACHE_HOME/gpcbf_gym/jax`` (``~/.cache/gpcbf_gym/jax``); an executable is
looked up by its program, the compile options, the JAX version and the device, so a hit runs the
same code a compile would build.

``GPCBF_GYM_JAX_CACHE`` overrides it: a directory, or ``0`` / ``off`` for no cache. A cache the
user configured for JAX itself (``JAX_COMPILATION_CACHE_DIR``) is left as it is. Only environment
variables are set, and only before JAX is imported, so importing the package does not import JAX.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

__all__ = ["CACHE_ENV", "cache_dir", "configure"]

#: the variable that moves the cache, or turns it off with ``0`` / ``off``
CACHE_ENV = "GPCBF_GYM_JAX_CACHE"


def cache_dir(environ: Optional[dict] = None) -> Optional[Path]:
    """The cache directory this process would use (None: no cache).

    :param environ: the environment to read (default ``os.environ``).
    """
    env = os.environ if environ is None else environ
    given = env.get(CACHE_ENV)
    if given is not None:
        return None if given.strip().lower() in ("", "0", "off", "false", "no") else Path(given).expanduser()
    base = env.get("XDG_CACHE_HOME") or str(Path("~/.cache").expanduser())
    return Path(base) / "gpcbf_gym" / "jax"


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
