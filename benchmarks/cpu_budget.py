"""CPU work of one simulated second of a GP-CBF episode at the paper's rates, part by part, and
the real-time factor it allows on this machine's cores at best.

The episode of ``closed_loop.py`` (same presets, PD controller, 60 simulated seconds), with the
map synchronous (``async_map=False``) and every GP kernel and refine update waited for as it is
dispatched (the same lean refine variant the default loop runs), so each part's time is its own
and nothing overlaps:

- ``mapper_host_ms``: the mapper's Python/numpy work (BHM update, contours, combination), with
  the BHM's share split out (``bhm_update_ms``, ``bhm_features_ms``);
- ``gp_kernels_ms``: its JAX GP fit + field kernels (XLA);
- ``refine_ms``: the scheduled refine updates (the XLA kernel, mostly one thread, plus the copy
  into the lookup's host mirror);
- ``filter_ms`` and ``env_ms``: the 40 Hz filter calls, and the env steps with the rest of the loop.

``*_per_update`` divide by the map ticks (scans). With ``lazy_map`` (the default) every scan is
fused into the BHM but only ``full_map_updates`` of the ``map_ticks`` scans are mapped fully (those
whose ℓ a refine reads); ``--eager-map`` maps every scan, as before ``lazy_map``.

Per simulated second. With the pipelined default the parts overlap, but the work stays: the
loop's wall time per simulated second is at least ``total / cores`` and at least the host
thread's share (mapper host work + filter + env: one Python thread), so
``max_realtime_factor = 1000 / max(total / cores, host)``. Measured on an otherwise idle machine
(a kernel waited for alone gets both cores), so the bound is optimistic.

    python benchmarks/cpu_budget.py [--seconds 60] [--resolution 0.1] [--eager-map] [--config KEY=VALUE ...]

``--config`` sets any ``GPCBF`` config key for every env (as ``gpcbf-gym bench --config``), e.g.
``window_m=5 substeps_per_update=5`` to see what a cheaper method setting would allow.

Prints one JSON object as its last line.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import gymnasium as gym

import gpcbf_gym  # noqa: F401
from gpcbf_gym.baselines import PDController
from gpcbf_gym.mapping import bhm
from gpcbf_gym.cli.bench import ENV_PRESETS, parse_config
from gpcbf_gym.wrappers import GPCBF


def _timed(fn, acc: list):
    def wrapped(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        acc[0] += time.perf_counter() - t0
        return out
    return wrapped


def run(env_id: str, seconds: float, resolution: float, seed: int, lazy_map: bool = True,
        overrides: dict | None = None) -> dict:
    base = gym.make(env_id)
    config = {**ENV_PRESETS.get(base.unwrapped.world.name, {}), "lazy_map": lazy_map, **(overrides or {})}
    config["async_map"] = False  # each part's own time (see the module docstring)
    env = GPCBF(base, map_resolution=resolution, **config)
    sf = env.safety_filter
    mapper = getattr(sf.mapper, "primary", sf.mapper)  # the GP-SDF mapper (GP-CBF joins it with the free-space bound)
    dispatch = mapper._dispatch
    gp = [0.0, 0]

    def waited(*args):  # the kernel, waited for at once: its own time
        t0 = time.perf_counter()
        out = dispatch(*args)
        out.block_until_ready()
        gp[0] += time.perf_counter() - t0
        gp[1] += 1
        return out

    barrier = sf.barrier
    refine_async = barrier.refine_async

    def refine_waited(*args, **kwargs):  # refine_time_s then holds the kernel's own time too
        refine_async(*args, **kwargs)
        barrier._h.block_until_ready()

    pd = PDController(env)
    obs, info = env.reset(seed=seed)
    mapper._dispatch = waited  # after the reset (compiles, initial convergence)
    barrier.refine_async = refine_waited
    bhm_s, feat_s = [0.0], [0.0]  # the mapper calls these through the module
    saved = bhm.bhm_update, bhm.sparse_features
    bhm.bhm_update, bhm.sparse_features = _timed(saved[0], bhm_s), _timed(saved[1], feat_s)
    builds0 = mapper.n_builds  # maps built (lazy_map builds only those a refine reads)
    map0, refine0 = sf.map_time_s, sf.refine_time_s
    filt, steps = 0.0, 0
    t0 = time.perf_counter()
    for _ in range(int(seconds / env.unwrapped.dt)):
        obs, _, term, trunc, info = env.step(pd(obs, info))
        steps += 1
        filt += env.last_timing["filter_time_s"]
        if term or trunc or info["goals_reached"] == info["goals_total"]:
            break
    wall = time.perf_counter() - t0
    bhm.bhm_update, bhm.sparse_features = saved
    env.close()
    sim = steps * env.unwrapped.dt
    per = lambda s: 1e3 * s / sim  # noqa: E731  (ms per simulated second)
    map_s, refine_s = sf.map_time_s - map0, sf.refine_time_s - refine0
    parts = {
        "mapper_host_ms": per(map_s - gp[0]),
        "gp_kernels_ms": per(gp[0]),
        "refine_ms": per(refine_s),
        "filter_ms": per(filt),
        "env_ms": per(wall - map_s - refine_s - filt),
    }
    total = sum(parts.values())
    n_map = sf.map_updates - 1  # the reset's update is not in the loop
    host = parts["mapper_host_ms"] + parts["filter_ms"] + parts["env_ms"]
    cores = os.cpu_count() or 1
    return {
        "env": env_id,
        "map_hz": sf.schedule.map_hz,
        "refine_hz": sf.schedule.refine_hz,
        "lazy_map": sf.schedule.lazy_map,
        "config": dict(overrides or {}),
        "sim_s": sim,
        "map_ticks": n_map,
        "full_map_updates": mapper.n_builds - builds0,
        **parts,
        "total_ms": total,
        "host_thread_ms": host,
        "cores": cores,
        "gp_kernel_calls": gp[1],
        "bhm_update_ms": per(bhm_s[0]),
        "bhm_features_ms": per(feat_s[0]),
        "mapper_host_ms_per_update": 1e3 * (map_s - gp[0]) / max(n_map, 1),
        "bhm_update_ms_per_update": 1e3 * bhm_s[0] / max(n_map, 1),
        "bhm_features_ms_per_update": 1e3 * feat_s[0] / max(n_map, 1),
        "max_realtime_factor": 1e3 / max(total / cores, host),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--resolution", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--envs", nargs="+", default=["gpcbf_gym/SimpleNav-v0", "gpcbf_gym/Warehouse-v0"])
    ap.add_argument("--eager-map", action="store_true",
                    help="build every scan's map (lazy_map=False), not only those a refine reads")
    ap.add_argument("--config", nargs="+", default=[], metavar="KEY=VALUE",
                    help="GPCBF config keys for every env (JSON values), e.g. window_m=5")
    args = ap.parse_args()
    overrides = parse_config(args.config, ("gpcbf",))["gpcbf"]
    results = [run(e, args.seconds, args.resolution, args.seed, not args.eager_map, overrides) for e in args.envs]
    for r in results:
        print(f"{r['env']}: per simulated second, mapper host {r['mapper_host_ms']:.0f} ms + GP kernels "
              f"{r['gp_kernels_ms']:.0f} + refine {r['refine_ms']:.0f} + filter {r['filter_ms']:.0f} + env "
              f"{r['env_ms']:.0f} = {r['total_ms']:.0f} ms of CPU ({r['host_thread_ms']:.0f} on the host thread): "
              f"at most {r['max_realtime_factor']:.1f}x real time on {r['cores']} cores; {r['full_map_updates']} of "
              f"{r['map_ticks']} scans mapped fully; per scan the mapper's host work is {r['mapper_host_ms_per_update']:.1f} ms, of which BHM update "
              f"{r['bhm_update_ms_per_update']:.1f} ms and its features {r['bhm_features_ms_per_update']:.1f} ms")
    print(json.dumps({"benchmark": "cpu_budget", "resolution_m": args.resolution, "runs": results}))


if __name__ == "__main__":
    main()
