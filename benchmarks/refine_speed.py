"""Refine-update speed: our fused kernel vs hj_reachability ("low", "high") on the same grids.

Reports seconds per substep / per update and M grid points per second (a 20-substep call /20;
also the marginal in-loop substep cost and the fixed per-call cost), the memory-bandwidth floor
(12 B/point/substep at the measured copy bandwidth), and the windowed update cost on the
Warehouse vs SimpleNav map. Timings are the best of several repeats (the CPUs are shared).
Prints ONE JSON object as its last line.

    python benchmarks/refine_speed.py [--quick]
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from gpcbf_gym.dynamics import Jackal4D
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.barriers import RefinedBarrier
from gpcbf_gym.reachability import RefineConfig, constraint, get_kernel
from gpcbf_gym.worlds.world import Box, Circle, World


def simple_nav_world() -> World:
    from gpcbf_gym.worlds.builtin import simple_nav

    return simple_nav()


def warehouse_world() -> World:
    try:
        from gpcbf_gym.worlds.builtin import warehouse

        return warehouse()
    except ImportError:  # the built-in may not exist yet: shelves and pillars of the same size
        shelves = tuple(Box((x, y), (1.0, 8.0)) for x in (6.0, 10.0, 14.0, 18.0, 22.0) for y in (12.0, 26.0, 40.0))
        pillars = tuple(Circle((x, y), 0.3) for x in (4.0, 26.0) for y in (10.0, 20.0, 30.0, 40.0))
        return World("Warehouse", (0.0, 0.0, 30.0, 50.0), (2.0, 2.0, 0.0), ((28.0, 48.0),), shelves + pillars)


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def copy_bandwidth(n_floats: int) -> float:
    """Bytes moved (read + write) per second by a large numpy copy."""
    a = np.ones(n_floats, np.float32)
    b = np.empty_like(a)
    np.copyto(b, a)
    dt = best_of(lambda: np.copyto(b, a), 10)
    return 2 * a.nbytes / dt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarser grids, for a smoke run")
    args = parser.parse_args()
    config = RefineConfig.paper()
    res = 0.2 if args.quick else config.xy_resolution
    dyn = Jackal4D()
    out: dict = {"config": {"xy_resolution": res, "n_theta": config.n_theta, "n_v": config.n_v,
                            "substeps_per_update": config.substeps_per_update, "window_m": config.window_m},
                 "devices": [str(d) for d in jax.devices()]}

    # --- full grid, SimpleNav: ours vs hj on the same grid, dynamics and horizon ---------------
    world = simple_nav_world()
    g2 = Grid2D.from_bounds(world.bounds, res)
    barrier = RefinedBarrier(g2, dyn, config)
    sdf = world.clearance(g2.points())
    barrier.set_constraint(sdf)
    grid = barrier.grid
    l = constraint(sdf, grid, config.v_min)
    kernel = get_kernel(dyn, grid, tuple(grid.shape[:2]))
    n_sub = 20
    h = jnp.array(l)
    h, _, d = kernel(h, l, 0, 0, barrier.dt, n_sub)  # compile
    d.block_until_ready()

    def ours_full():
        nonlocal h
        h, _, dd = kernel(h, l, 0, 0, barrier.dt, n_sub)
        dd.block_until_ready()

    t_call = best_of(ours_full, 5)
    t_ours = t_call / n_sub
    n_long = 4 * n_sub

    def ours_long():
        nonlocal h
        h, _, dd = kernel(h, l, 0, 0, barrier.dt, n_long)
        dd.block_until_ready()

    ours_long()  # same executable (n_steps is traced); warms the buffers
    t_long = best_of(ours_long, 3)
    # Marginal substep cost inside the loop (a difference of two calls: noise can move it).
    t_loop = (t_long - t_call) / (n_long - n_sub)
    n_short = 2  # one iteration of the ping-pong loop

    def ours_short():
        nonlocal h
        h, _, dd = kernel(h, l, 0, 0, barrier.dt, n_short)
        dd.block_until_ready()

    # The fixed cost per call (entry/exit re-layout) is timed directly, as a call of two substeps:
    # an upper bound that cannot come out negative, as a difference of two timings could.
    t_short = best_of(ours_short, 10)
    points = grid.size
    bw = copy_bandwidth(3 * points)
    floor = 12.0 * points / bw
    out["simplenav_grid"] = {"shape": list(grid.shape), "points": points}
    out["ours_full"] = {"s_per_substep": t_ours, "Mpts_per_s": points / t_ours / 1e6, "substeps_per_call": n_sub,
                        "in_loop_s_per_substep": t_loop, "per_call_overhead_s": t_short,
                        "per_call_overhead_substeps": n_short}
    out["bandwidth"] = {"copy_GBps": bw / 1e9, "floor_s_per_substep": floor, "floor_Mpts_per_s": points / floor / 1e6,
                        "ours_over_floor": t_ours / floor}

    try:
        import hj_reachability as hj

        hj_grid = grid.to_hj()
        from gpcbf_gym.reachability.hj_backend import hj_dynamics

        hj_dyn = hj_dynamics(dyn)
        for accuracy in ("low", "high"):
            settings = hj.SolverSettings.with_accuracy(accuracy, value_postprocessor=lambda t, v: jnp.minimum(v, l))
            n_hj = 3
            horizon = -n_hj * barrier.dt * (1 - 1e-6)  # n_hj CFL steps exactly
            hj.step(settings, hj_dyn, hj_grid, 0.0, l, horizon, progress_bar=False).block_until_ready()
            t = best_of(lambda: hj.step(settings, hj_dyn, hj_grid, 0.0, l, horizon,
                                        progress_bar=False).block_until_ready(), 2) / n_hj
            out[f"hj_{accuracy}"] = {"s_per_substep": t, "Mpts_per_s": points / t / 1e6}
        out["speedup_vs_hj_low"] = out["hj_low"]["s_per_substep"] / t_ours
    except ImportError:
        out["hj"] = 'hj_reachability not installed (pip install -e ".[test]")'

    # --- windowed update: SimpleNav vs Warehouse --------------------------------------------------
    def update_cost(world: World) -> tuple[float, list[int], list[int]]:
        g = Grid2D.from_bounds(world.bounds, res)
        b = RefinedBarrier(g, dyn, config)
        b.set_constraint(world.clearance(g.points()))
        center = (world.start[0] + 3.0, world.start[1] + 3.0)
        b.refine(center=center)  # compile
        t = best_of(lambda: b.refine(center=center), 5)
        return t, list(b.grid.shape), list(b._kernel_window.window)

    t_simple, shape_s, win_s = update_cost(world)
    t_wh, shape_w, win_w = update_cost(warehouse_world())
    out["update_simplenav"] = {"s_per_update": t_simple, "grid": shape_s, "window_nodes": win_s}
    out["update_warehouse"] = {"s_per_update": t_wh, "grid": shape_w, "window_nodes": win_w}
    out["warehouse_over_simplenav"] = t_wh / t_simple

    # --- lookup -------------------------------------------------------------------------------------
    x = np.array([world.start[0] + 2.0, world.start[1] + 1.0, 0.3, 0.6])
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        barrier.value_and_grad(x)
    out["lookup_us"] = (time.perf_counter() - t0) / n * 1e6

    out["targets"] = {
        "speedup_vs_hj_low>=20": out.get("speedup_vs_hj_low", 0) >= 20,
        "within_3x_floor": out["bandwidth"]["ours_over_floor"] <= 3.0,
        "warehouse_update<=1.2x_simplenav": out["warehouse_over_simplenav"] <= 1.2,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
