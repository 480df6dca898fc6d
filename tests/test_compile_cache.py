"""JAX's persistent compilation cache: where the package puts it, how a user moves it or turns it
off, and that a second process runs what the first compiled instead of compiling it again."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from gpcbf_gym._compile_cache import CACHE_ENV, cache_dir, configure

PROBE = """
import json, sys
import gpcbf_gym
assert "jax" not in sys.modules  # the package configures the cache without importing JAX
import jax, jax.numpy as jnp
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 1.0)(jnp.ones((7, 5))).block_until_ready()
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir, "hit": "/jax/compilation_cache/cache_hits" in events}))
"""


def test_cache_dir_follows_the_environment():
    assert CACHE_ENV == "GPCBF_GYM_CACHE"  # the one variable of the package's disk caches (the Oracle's too)
    assert cache_dir({}) == Path.home() / ".cache" / "gpcbf_gym" / "jax"
    assert cache_dir({CACHE_ENV: "/y/c"}) == Path("/y/c/jax")
    for off in ("0", "off", "OFF", "none", "false", "no", ""):
        assert cache_dir({CACHE_ENV: off}) is None


def test_configure_sets_jax_variables_only_when_jax_is_not_imported_or_configured():
    env = {CACHE_ENV: "/x/gpcbf_gym"}
    assert configure(env, modules={}) == Path("/x/gpcbf_gym/jax")
    assert env["JAX_COMPILATION_CACHE_DIR"] == "/x/gpcbf_gym/jax" and env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "0.1"
    mine = {"JAX_COMPILATION_CACHE_DIR": "/mine"}
    assert configure(mine, modules={}) is None and mine == {"JAX_COMPILATION_CACHE_DIR": "/mine"}
    late = {}
    assert configure(late, modules={"jax": object()}) is None and late == {}
    off = {CACHE_ENV: "off"}
    assert configure(off, modules={}) is None and off == {CACHE_ENV: "off"}


def _probe(env: dict) -> dict:
    res = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_a_second_process_runs_what_the_first_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env.update({CACHE_ENV: str(tmp_path / "cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"})
    first = _probe(env)
    assert first == {"dir": str(tmp_path / "cache" / "jax"), "hit": False} and any((tmp_path / "cache" / "jax").iterdir())
    assert _probe(env)["hit"]
