"""Reset time and JAX compiles of the filters on consecutive new worlds (``RandomNav-v0``).

Each method wraps one ``RandomNav-v0`` env (world kinds mixed) and is reset on ``--worlds``
consecutive seeds, each a new generated world; after each reset it runs ``--steps`` PD steps
(the scheduled map and refine updates run in them). Per world it records the reset's wall
time, the XLA compiles during the reset and during its steps (counted with
``jax.monitoring``'s backend-compile event), the world, whether the start is certified
(``info["safety_filter"]["start_certified"]``) and the substeps of the reset's convergence
(``start_substeps``, ``start_converged``: most of a reset's time). The first world pays the compiles; the filters
size their grids by the env's fixed ``map_bounds``, so later worlds should compile nothing and
reset in a flat time. Prints one JSON object as its last line.

    python benchmarks/world_change_reset.py [--methods gpcbf oracle] [--worlds 20] [--steps 20]
        [--kinds forest rooms maze warehouse] [--beams 360] [--coarse | --training]

``--coarse`` uses the test config (``map_resolution=0.5, n_theta=8, n_v=3``) instead of the
paper preset; ``--training`` the training preset (``FAST_FILTER_CONFIG``) on the training
task's worlds (forest and rooms, difficulty 0) with its 90 beams.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
import warnings

import gymnasium as gym
import jax
import jax.monitoring
import numpy as np

import gpcbf_gym  # noqa: F401
from gpcbf_gym.baselines import GPSDF, ISDF, SDFCBF, Oracle, PDController
from gpcbf_gym.wrappers import GPCBF, UncertifiedStartWarning

METHODS = {"gpcbf": GPCBF, "oracle": Oracle, "gpsdf": GPSDF, "sdfcbf": SDFCBF, "isdf": ISDF}  # the filters: a reset per world
COARSE = {"map_resolution": 0.5, "n_theta": 8, "n_v": 3}
_COMPILES = [0]


def _count(event: str, duration: float, **_: object) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES[0] += 1


def run_method(name: str, kinds: list[str], worlds: int, steps: int, config: dict, beams: int,
               env_kwargs: dict | None = None) -> dict:
    env = METHODS[name](gym.make("gpcbf_gym/RandomNav-v0", kind=kinds, lidar_beams=beams, **(env_kwargs or {})), **config)
    policy = PDController(env)
    rows = []
    for seed in range(worlds):
        c0 = _COMPILES[0]
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UncertifiedStartWarning)  # reported in the row instead
            obs, info = env.reset(seed=seed)
        reset_s = time.perf_counter() - t0
        c1 = _COMPILES[0]
        rec = info["safety_filter"]
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            if terminated or truncated:
                break
        w = env.unwrapped.world
        rows.append({"seed": seed, "world": w.name, "size_m": list(w.bounds[2:]), "reset_s": round(reset_s, 4),
                     "compiles_reset": c1 - c0, "compiles_steps": _COMPILES[0] - c1,
                     "start_certified": bool(rec["start_certified"]), "start_h_max": round(rec["start_h_max"], 4),
                     "substeps": rec["start_substeps"], "converged": bool(rec["start_converged"]),
                     "world_changes": env.world_changes})
        print(json.dumps({"method": name, **rows[-1]}), flush=True)
    env.close()
    later = np.array([r["reset_s"] for r in rows[1:]]) if len(rows) > 1 else np.array([np.nan])
    half = len(later) // 2
    counted = [r["substeps"] for r in rows if r["substeps"] is not None]  # resets that converged at all
    return {
        "worlds": rows,
        "first_reset_s": rows[0]["reset_s"],
        "later_reset_s_median": float(np.median(later)),
        "later_reset_s_max": float(np.max(later)),
        # flat: the second half of the later resets is not slower than the first half
        "later_first_half_median_s": float(np.median(later[:half])) if half else None,
        "later_second_half_median_s": float(np.median(later[half:])) if half else None,
        "compiles_first_world": rows[0]["compiles_reset"] + rows[0]["compiles_steps"],
        "compiles_later_worlds": int(sum(r["compiles_reset"] + r["compiles_steps"] for r in rows[1:])),
        "uncertified_starts": [r["seed"] for r in rows if not r["start_certified"]],
        # the convergence's substeps (what a reset's time is made of) and the worlds where it stopped at the cap
        "substeps_median": float(np.median(counted)) if counted else None,
        "substeps_max": max(counted, default=None),
        "unconverged_starts": [r["seed"] for r in rows if r["substeps"] is not None and not r["converged"]],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["gpcbf", "oracle"], choices=sorted(METHODS))
    ap.add_argument("--worlds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=20, help="PD steps after each reset")
    ap.add_argument("--kinds", nargs="+", default=None,
                    help="world kinds (default: forest rooms maze warehouse; with --training, forest rooms)")
    ap.add_argument("--beams", type=int, default=None, help="LiDAR beams (default 360; with --training, 90)")
    preset = ap.add_mutually_exclusive_group()
    preset.add_argument("--coarse", action="store_true", help=f"the test config {COARSE} instead of the paper preset")
    preset.add_argument("--training", action="store_true",
                        help="the training preset (FAST_FILTER_CONFIG, forest and rooms at difficulty 0, 90 beams)")
    args = ap.parse_args()
    jax.monitoring.register_event_duration_secs_listener(_count)
    config, env_kwargs, kinds, beams, name = {}, {}, ["forest", "rooms", "maze", "warehouse"], 360, "paper"
    if args.coarse:
        config, name = dict(COARSE), "coarse"
    elif args.training:
        from gpcbf_gym.training import FAST_FILTER_CONFIG

        config, env_kwargs, kinds, beams, name = dict(FAST_FILTER_CONFIG), {"difficulty": 0.0}, ["forest", "rooms"], 90, "training"
    kinds = args.kinds if args.kinds is not None else kinds  # given flags win over the preset's
    beams = args.beams if args.beams is not None else beams
    out = {"benchmark": "world_change_reset", "kinds": kinds, "worlds": args.worlds, "steps": args.steps,
           "preset": name, "config": config or "paper", "beams": beams, "machine": platform.machine(),
           "jax_backend": jax.default_backend(), "methods": {}}
    for m in args.methods:
        out["methods"][m] = run_method(m, kinds, args.worlds, args.steps, config, beams, env_kwargs)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
