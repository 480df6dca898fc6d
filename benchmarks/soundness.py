"""Soundness of ℓ_sdf (Lemma 2 / Theorem 2) over generated worlds, measured along episodes.

For every (world kind, seed, LiDAR noise σ, nominal policy) the robot drives a ``RandomNav-v0``
env for ``--seconds`` of simulated time. The GP-SDF mapper is fed the env's scans as the GP-CBF
filter feeds it (``fuse`` at ``map_hz``, ``refresh`` at ``refine_hz``), and every ``--period``
seconds its map as last built is compared with the world's exact clearance at every node:

* ``over``: share of certified nodes (ℓ ≥ 0) where ℓ > the exact clearance (over-estimate);
* ``coll``: share of certified nodes whose exact clearance is < 0 (truly in collision);
* ``max_over``: the largest ℓ − clearance over certified nodes, m;
* ``free_share``: certified nodes / truly free nodes (clearance > 0): what a fix costs;
* the bound's *tightness*: the exact clearance − ℓ over certified nodes within ``NEAR_M`` of an
  obstacle (clearance ≤ 1 m), where a loose bound closes passages; kept as a histogram of
  ``GAP_BIN_M`` bins per snapshot, and reported as its median and 90th percentile.

The trajectory: the map depends on the poses the scans are taken from, not on how they were
chosen, so instead of the full filter (an HJ refine per world, minutes of compile per grid
shape) the nominal policy drives behind a braking shield on the EXACT clearance: an action is
taken if braking after it (at the same turn rate) stops the robot with > 0.05 m of clearance,
else the last verified brake-and-turn. The trajectories are collision-free like the filtered
ones, and come as close to obstacles as the filter lets the robot come. ``--filtered`` drives a real ``GPCBF``-wrapped env instead (slow).

Each over-estimating node is recorded with its *range*: the distance from the nearest pose a
scan was taken from, i.e. the closest range of the evidence on it, and with ``--plot`` the
over-estimates are plotted against it (``docs/soundness_range.png``).

Usage::

    python benchmarks/soundness.py --quick
    python benchmarks/soundness.py --seeds 0-4 --cycle --gp sound --footprint jackal   # ℓ(x, y, θ) too
    python benchmarks/soundness.py --seeds 0-4 --cycle --gp sound --mapper freespace   # the free-space bound
    python benchmarks/soundness.py --seeds 0-49 --cycle --gp sound --workers 2   # 50 worlds per kind
    python benchmarks/soundness.py --kinds forest rooms maze warehouse --seeds 0-4 \\
        --sigmas 0.01 0.05 0.1 --policies random pd planner --seconds 30 --period 5 --workers 2

The last line printed is one JSON object: per (kind, σ) the worst snapshot's over / coll /
max_over and the mean free_share, the overall worst, and whether the issue's target (over ≤ 1 %,
coll ≤ 0.1 % at every snapshot) holds.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

KINDS = ("forest", "rooms", "maze", "warehouse")
#: certified nodes whose exact clearance is at most this count toward the tightness, m
NEAR_M = 1.0
#: the tightness histogram's bin width and its last edge, m (gaps beyond it go in the last bin)
GAP_BIN_M, GAP_MAX_M = 0.005, 3.0
_GAP_EDGES = np.arange(0.0, GAP_MAX_M + GAP_BIN_M / 2, GAP_BIN_M)


def gap_quantiles(hist: np.ndarray, qs=(0.5, 0.9)) -> list[float]:
    """Quantiles of the gaps a tightness histogram counts (each bin at its upper edge, m; nan: empty)."""
    hist = np.asarray(hist, dtype=float)
    n = hist.sum()
    if n == 0:
        return [float("nan")] * len(qs)
    cum = np.cumsum(hist) / n
    return [float(_GAP_EDGES[1:][min(int(np.searchsorted(cum, q)), len(hist) - 1)]) for q in qs]


def _policy(name: str, env, seed: int):
    from gpcbf_gym.policies import PDController, PlannerPolicy

    if name == "pd":
        return PDController(env)
    if name == "planner":
        return PlannerPolicy(env)
    if name == "random":
        rng = np.random.default_rng(seed)
        return lambda obs, info: rng.uniform(-1.0, 1.0, 2).astype(np.float32)
    raise ValueError(f"unknown policy {name!r}; use random, pd or planner")


def _shield(base, world, state: np.ndarray, action: np.ndarray, last: list) -> np.ndarray:
    """The action if, after one step of it, braking (a = a_min) with the same turn rate stops the
    robot with > 0.05 m of exact clearance all along; else the last verified brake-and-turn,
    which is safe by the previous check (``last`` holds its ω)."""
    dyn, dt = base.dynamics, base.dt
    u = np.asarray(base.action_to_control(action), dtype=float)
    x = dyn.exact_step(np.asarray(state, float), u, dt)
    pts = [x[:2]]
    brake = np.array([float(dyn.u_lo[0]), u[1]])
    for _ in range(int(np.ceil(float(dyn.state_hi[3]) / (-float(dyn.u_lo[0]) * dt))) + 1):
        if x[3] <= 0:
            break
        x = dyn.exact_step(x, brake, dt)
        pts.append(x[:2])
    if float(np.min(world.clearance(np.asarray(pts)))) > 0.05:
        last[0] = u[1]
        return action
    return np.asarray(base.control_to_action(np.array([float(dyn.u_lo[0]), last[0]])), dtype=np.float32)


def _stamp(grid, hit_nodes: np.ndarray, scan: dict) -> None:
    """Mark the grid nodes the scan's hits snap to."""
    o = np.asarray(scan["origin"], float)
    h = np.asarray(scan["hit"], bool)
    a = np.asarray(scan["angles"], float)[h] + o[2]
    pts = o[:2] + np.asarray(scan["ranges"], float)[h, None] * np.stack([np.cos(a), np.sin(a)], -1)
    lo, hi = np.asarray(grid.lo), np.asarray(grid.hi)
    pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if len(pts):
        ij = grid.index_of(pts)
        hit_nodes[ij[:, 0], ij[:, 1]] = True


def _classify(world, grid, P: np.ndarray, err: np.ndarray, near: np.ndarray, hit_nodes: np.ndarray,
              poses: list) -> list:
    """Per over-estimating node: [node range, ℓ − clearance, range of its nearest obstacle point p*
    from the nearest pose, incidence there (deg, 90 = grazing), distance from p* to the nearest hit]."""
    if not len(P):
        return []
    from scipy.ndimage import distance_transform_edt

    e = 1e-3
    sd = world.signed_distance(P)
    g = np.stack([world.signed_distance(P + [e, 0]) - world.signed_distance(P - [e, 0]),
                  world.signed_distance(P + [0, e]) - world.signed_distance(P - [0, e])], -1) / (2 * e)
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    pstar = P - g * sd[:, None]
    ps = np.asarray(poses)
    D = np.linalg.norm(pstar[:, None] - ps[None], axis=-1)
    k = D.argmin(1)
    view = pstar - ps[k]
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-9)
    inc = np.degrees(np.arccos(np.clip(np.abs(np.sum(view * g, 1)), 0, 1)))
    dist = distance_transform_edt(~hit_nodes, sampling=grid.spacing) if hit_nodes.any() else np.full(grid.shape, np.inf)
    lo, hi = np.asarray(grid.lo), np.asarray(grid.hi)
    ij = grid.index_of(np.clip(pstar, lo, hi))
    dh = dist[ij[:, 0], ij[:, 1]]
    return np.round(np.stack([near, err, D.min(1), inc, dh], -1), 3).tolist()


#: ``--mapper``: the bound checked (the GP-SDF mapper's; the free-space bound; the larger of both)
MAPPERS = ("gp", "freespace", "union")


def _mapper(kind: str, grid, cfg):
    """The mapper ``--mapper`` names on ``grid``, with the GP config ``cfg`` (its distance cap and
    monotone rule for the free-space bound too); ``union`` is the method ``gpcbf``'s map."""
    from gpcbf_gym.mapping.union import gp_free_space_mapper
    from gpcbf_gym.mapping import GPSDFMapper
    from gpcbf_gym.mapping.free_space import FreeSpaceConfig, FreeSpaceMapper

    if kind == "gp":
        return GPSDFMapper(grid, cfg)
    if kind == "freespace":
        return FreeSpaceMapper(grid, FreeSpaceConfig.alongside(cfg))
    if kind == "union":
        return gp_free_space_mapper(None, grid, cfg)
    raise ValueError(f"--mapper must be one of {MAPPERS}, got {kind!r}")


def run_episode(job: dict) -> dict:
    """One (kind, seed, σ, policy) episode; returns its snapshots and over-estimate samples."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import gymnasium as gym

    import gpcbf_gym  # noqa: F401  (registers the envs)
    from gpcbf_gym.grid2d import Grid2D
    from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper
    from gpcbf_gym.worlds import generate_world

    kind, seed, sigma, pol = job["kind"], job["seed"], job["sigma"], job["policy"]
    world = generate_world(kind, seed, job["difficulty"])
    env = gym.make("gpcbf_gym/RandomNav-v0", kind=kind, lidar_noise_std=sigma, lidar_beams=job.get("beams", 360),
                   max_size=(world.bounds[2], world.bounds[3]))
    cfg = GPSDFConfig.paper(**job.get("gp", {}))
    if job.get("footprint") and not job["filtered"]:
        # the map a filter for this footprint builds: its monotone rule starts at what the cover reads
        from dataclasses import replace

        from gpcbf_gym.footprint import Footprint, map_floor
        from gpcbf_gym.worlds.world import JACKAL_RADIUS

        res = job.get("resolution", 0.1)
        floor = map_floor(Footprint.parse(job["footprint"]), (res, res), job["n_theta"], JACKAL_RADIUS)
        cfg = replace(cfg, monotone_floor=min(cfg.monotone_floor, floor))
    if job["filtered"]:
        from gpcbf_gym.wrappers import GPCBF

        env = GPCBF(env, **{"map_resolution": job.get("resolution", 0.1), **job.get("gp", {})})
    obs, info = env.reset(seed=seed, options={"world": world})
    base = env.unwrapped
    if job["filtered"]:
        mapper = env.safety_filter.mapper
    else:
        grid = Grid2D.from_bounds(world.bounds, job.get("resolution", 0.1))
        mapper = _mapper(job.get("mapper", "gp"), grid, cfg)
    grid = mapper.grid
    nodes = grid.points()
    true = world.clearance(nodes)
    truly_free = int(np.sum(true > 0))
    near = np.full(grid.shape, np.inf)  # closest distance of a scan pose to each node
    hit_nodes = np.zeros(grid.shape, bool)  # nodes a beam's hit was snapped to
    poses = []
    policy = _policy(pol, env, seed)
    dt = base.dt
    n_steps = int(round(job["seconds"] / dt))
    map_every = max(1, int(round(1.0 / (job["map_hz"] * dt))))
    refine_every = max(1, int(round(1.0 / (job["refine_hz"] * dt))))
    snap_every = max(1, int(round(job["period"] / dt)))
    snaps, samples, collisions = [], [], 0
    last_turn = [float(base.dynamics.u_hi[1])]  # the shield's verified brake-and-turn rate
    t0 = time.perf_counter()
    for k in range(n_steps + 1):
        if not job["filtered"]:
            if k % map_every == 0:
                pose = np.asarray(info["scan"]["origin"], float)
                near = np.minimum(near, np.hypot(nodes[..., 0] - pose[0], nodes[..., 1] - pose[1]))
                _stamp(grid, hit_nodes, info["scan"])
                poses.append(pose[:2])
                if mapper.supports_lazy:
                    mapper.fuse(info["scan"], np.asarray(info["state"]))
                else:
                    mapper.update(info["scan"], np.asarray(info["state"]))
            if k % refine_every == 0 and mapper.supports_lazy:
                mapper.refresh()
        else:
            pose = np.asarray(info["state"], float)
            near = np.minimum(near, np.hypot(nodes[..., 0] - pose[0], nodes[..., 1] - pose[1]))
        if k > 0 and k % snap_every == 0:
            sdf = mapper.sdf
            cert = sdf >= 0
            nc = int(cert.sum())
            err = sdf - true
            over = cert & (err > 0)
            gaps = np.clip(-err[cert & (true <= NEAR_M)], 0.0, GAP_MAX_M)  # over-estimates count in the first bin
            snaps.append({"t": round(k * dt, 3), "certified": nc,
                          "over": float(over.sum() / max(nc, 1)),
                          "coll": float(np.sum(cert & (true < 0)) / max(nc, 1)),
                          "max_over": float(err[cert].max()) if nc else 0.0,
                          "free_share": float(nc / max(truly_free, 1)),
                          "gap_hist": np.histogram(gaps, bins=_GAP_EDGES)[0].tolist()})
            samples.extend(_classify(world, grid, nodes[over], err[over], near[over], hit_nodes, poses))
            if job.get("footprint"):
                from gpcbf_gym.footprint import Footprint

                snaps[-1]["footprint"] = footprint_snapshot(world, grid, sdf, Footprint.parse(job["footprint"]),
                                                            job["n_theta"], mapper.robot_radius,
                                                            np.random.default_rng([seed, k]))
        if k == n_steps:
            break
        action = np.asarray(policy(obs, info), dtype=np.float32)
        if not job["filtered"]:
            action = _shield(base, world, np.asarray(info["state"]), action, last_turn)
        obs, _, term, trunc, info = env.step(action)
        collisions += bool(info.get("collision", False))
        if term or trunc:
            obs, info = env.reset(seed=seed, options={"world": world, "state": np.asarray(info["state"])})
    env.close()
    return {"kind": kind, "seed": seed, "sigma": sigma, "policy": pol, "world": world.name,
            "snapshots": snaps, "samples": samples, "collisions": collisions,
            "wall_s": round(time.perf_counter() - t0, 2)}


def footprint_snapshot(world, grid, sdf: np.ndarray, footprint, n_theta: int, robot_radius: float,
                       rng: np.random.Generator, tight_samples: int = 400) -> dict:
    """ℓ(x, y, θ_k) of ``footprint`` built from the map's ℓ_sdf as the filter builds it (before its
    margin) against the footprint's exact clearance at every certified (node, heading).

    The exact check is exhaustive: a pair whose ℓ is at most the exact clearance of the cover's
    disks (``world.signed_distance`` at their centres, less the radius; at most the
    footprint's, since the disks hold it) cannot over-estimate; every other certified pair gets
    the polygon's exact clearance (``Footprint.clearance``). The tightness is sampled.
    """
    from gpcbf_gym.footprint import filter_cover, filter_covers, footprint_constraint, heading_drop

    covers = filter_covers(footprint, grid.spacing, n_theta)
    drop = heading_drop(filter_cover(footprint, grid.spacing, n_theta), n_theta)
    ell = footprint_constraint(np.asarray(sdf, float) + robot_radius, grid.spacing, covers, drop)
    nodes = grid.points()
    thetas = -np.pi + 2.0 * np.pi * np.arange(n_theta) / n_theta
    certified = over = coll = 0
    worst = -np.inf
    near_pairs = []
    for k in range(n_theta):
        cert = ell[..., k] >= 0.0
        certified += int(cert.sum())
        if not cert.any():
            continue
        # the exact clearance of the cover's disks at its radius: at most the footprint's, so a
        # pair whose ℓ stays below it cannot over-estimate
        cov = covers[k]
        exact_cover = np.min([world.signed_distance(nodes + off) for off in cov.centres], axis=0) - cov.radius
        check = np.argwhere(cert & (ell[..., k] > exact_cover))
        for i, j in check:
            c = footprint.clearance(world, (nodes[i, j, 0], nodes[i, j, 1], thetas[k]))
            over += int(ell[i, j, k] > c)
            coll += int(c < 0.0)
            worst = max(worst, float(ell[i, j, k] - c))
        near = np.argwhere(cert & (exact_cover <= NEAR_M))
        near_pairs.extend((int(i), int(j), k) for i, j in near)
    gaps = []
    if near_pairs:
        pick = rng.choice(len(near_pairs), min(tight_samples, len(near_pairs)), replace=False)
        for q in pick:
            i, j, k = near_pairs[q]
            gaps.append(footprint.clearance(world, (nodes[i, j, 0], nodes[i, j, 1], thetas[k])) - float(ell[i, j, k]))
    return {"certified": certified, "over": over, "coll": coll, "max_over": worst if over else 0.0,
            "gap_samples": [round(g, 4) for g in gaps]}


def _seeds(spec: list[str]) -> list[int]:
    out = []
    for s in spec:
        if "-" in s:
            a, b = s.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(s))
    return out


def summarize(records: list[dict]) -> dict:
    """Worst snapshot per (kind, σ) and overall, and whether the target holds."""
    table, worst = {}, {"over": 0.0, "coll": 0.0, "max_over": 0.0}
    all_gaps = np.zeros(len(_GAP_EDGES) - 1)
    hists: dict[str, np.ndarray] = {}
    for r in records:
        key = f"{r['kind']}/{r['sigma']}"
        t = table.setdefault(key, {"episodes": 0, "snapshots": 0, "over": 0.0, "coll": 0.0, "max_over": 0.0,
                                   "free_share_sum": 0.0, "episodes_over_1pct": 0})
        t["episodes"] += 1
        bad = False
        for s in r["snapshots"]:
            t["snapshots"] += 1
            t["free_share_sum"] += s["free_share"]
            if "gap_hist" in s:
                h = np.asarray(s["gap_hist"], dtype=float)
                hists[key] = hists.get(key, 0.0) + h
                all_gaps += h
            for m in ("over", "coll", "max_over"):
                t[m] = max(t[m], s[m])
                worst[m] = max(worst[m], s[m])
            bad |= s["over"] > 0.01 or s["coll"] > 0.001
        t["episodes_over_1pct"] += bad
    for key, t in table.items():
        t["free_share"] = round(t.pop("free_share_sum") / max(t["snapshots"], 1), 4)
        for m in ("over", "coll", "max_over"):
            t[m] = round(t[m], 5)
        t["gap_median_m"], t["gap_p90_m"] = gap_quantiles(hists.get(key, np.zeros(1)))
    ok = worst["over"] <= 0.01 and worst["coll"] <= 0.001
    median, p90 = gap_quantiles(all_gaps)
    out = {"table": table, "worst": {m: round(v, 5) for m, v in worst.items()}, "target_met": ok,
           "tightness": {"near_m": NEAR_M, "nodes": int(all_gaps.sum()), "gap_median_m": median, "gap_p90_m": p90}}
    fps = [s["footprint"] for r in records for s in r["snapshots"] if "footprint" in s]
    if fps:
        gaps = np.array([g for f in fps for g in f["gap_samples"]], float)
        out["footprint"] = {"snapshots": len(fps), "certified_pairs": sum(f["certified"] for f in fps),
                            "over": sum(f["over"] for f in fps), "coll": sum(f["coll"] for f in fps),
                            "max_over_m": round(max(f["max_over"] for f in fps), 4),
                            "gap_samples": int(gaps.size),
                            "gap_median_m": round(float(np.median(gaps)), 4) if gaps.size else None,
                            "gap_p90_m": round(float(np.percentile(gaps, 90)), 4) if gaps.size else None}
    return out


def markdown(summary: dict) -> str:
    """The per (kind, σ) table of :func:`summarize` as Markdown: worst snapshot and mean
    certified-free share."""
    rows = ["| kind | σ (m) | episodes | snapshots | worst over | worst in collision | largest over-estimate (m) | "
            "episodes over target | certified-free share | gap median (m) | gap p90 (m) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, t in summary["table"].items():
        kind, sigma = key.split("/")
        rows.append(f"| {kind} | {sigma} | {t['episodes']} | {t['snapshots']} | {100 * t['over']:.2f} % | "
                    f"{100 * t['coll']:.3f} % | {t['max_over']:.2f} | {t['episodes_over_1pct']} | {t['free_share']:.3f} | "
                    f"{t['gap_median_m']:.3f} | {t['gap_p90_m']:.3f} |")
    w = summary["worst"]
    rows.append(f"\nWorst snapshot overall: {100 * w['over']:.2f} % over-estimating, {100 * w['coll']:.3f} % in collision "
                f"(target ≤ 1 % / ≤ 0.1 %: {'met' if summary['target_met'] else 'not met'}).")
    g = summary.get("tightness")
    if g:
        rows.append(f"Tightness: exact clearance − ℓ over the {g['nodes']:,} certified node-snapshots within {g['near_m']:g} m "
                    f"of an obstacle: median {g['gap_median_m']:.3f} m, 90th percentile {g['gap_p90_m']:.3f} m "
                    f"({GAP_BIN_M * 1000:g} mm bins; an over-estimate counts as 0).")
    f = summary.get("footprint")
    if f:
        tight = (f"; tightness (exact − ℓ, {f['gap_samples']:,} sampled pairs within {NEAR_M:g} m of an obstacle): "
                 f"median {f['gap_median_m']:.3f} m, 90th percentile {f['gap_p90_m']:.3f} m") if f["gap_samples"] else ""
        rows.append(f"Footprint ℓ(x, y, θ) over {f['snapshots']} snapshots: {f['certified_pairs']:,} certified "
                    f"(node, heading) pairs, {f['over']} over-estimating the footprint's exact clearance, {f['coll']} "
                    f"in collision (largest over-estimate {f['max_over_m']:.3f} m){tight}.")
    return "\n".join(rows) + "\n"


def plot(records: list[dict], path: str) -> None:
    """Over-estimate against range of the evidence, all over-estimating nodes of all snapshots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.array([x[:2] for r in records for x in r["samples"]], float).reshape(-1, 2)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    if len(s):
        ax[0].scatter(s[:, 0], s[:, 1], s=2, alpha=0.3)
        edges = np.arange(0.0, max(9.0, s[:, 0].max() + 0.5), 0.5)
        h, _ = np.histogram(s[:, 0], edges)
        ax[1].bar(edges[:-1], h, width=0.5, align="edge")
    ax[0].set_xlabel("range of the closest evidence (m)")
    ax[0].set_ylabel("ℓ − exact clearance (m)")
    ax[0].set_title("over-estimating certified nodes")
    ax[1].set_xlabel("range of the closest evidence (m)")
    ax[1].set_ylabel("over-estimating node-snapshots")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS))
    ap.add_argument("--seeds", nargs="+", default=["0-4"], help="ints or ranges a-b")
    ap.add_argument("--sigmas", nargs="+", type=float, default=[0.01, 0.05, 0.1])
    ap.add_argument("--policies", nargs="+", default=["random", "pd", "planner"])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--period", type=float, default=5.0, help="snapshot period, s of sim time")
    ap.add_argument("--difficulty", type=float, default=0.5)
    ap.add_argument("--map-hz", type=float, default=10.0)
    ap.add_argument("--refine-hz", type=float, default=3.0)
    ap.add_argument("--gp", type=str, default="{}",
                    help="GPSDFConfig overrides as JSON, or 'sound' for GPSDFConfig.sound()")
    ap.add_argument("--cycle", action="store_true",
                    help="one episode per (kind, seed): seed i gets σ = sigmas[i mod n_σ] and policy "
                         "policies[(i div n_σ) mod n_policies], instead of every σ × policy (more worlds "
                         "for the same time)")
    ap.add_argument("--filtered", action="store_true", help="drive a GPCBF-wrapped env (slow)")
    ap.add_argument("--mapper", choices=MAPPERS, default="gp",
                    help="the bound checked: the GP-SDF mapper's (default), the free-space bound, or the larger of both")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="smoke run: 1 seed, forest and rooms, σ=0.05, 10 s")
    ap.add_argument("--plot", type=str, nargs="?", const="docs/soundness_range.png", default=None)
    ap.add_argument("--records", type=str, default=None, help="write every episode's record here (JSON)")
    ap.add_argument("--markdown", type=str, default=None, help="write the per (kind, σ) table here (Markdown)")
    ap.add_argument("--footprint", type=str, default=None,
                    help="also check ℓ(x, y, θ) of this footprint (e.g. jackal) against its exact clearance")
    ap.add_argument("--n-theta", type=int, default=24, help="heading nodes of --footprint's ℓ")
    ap.add_argument("--beams", type=int, default=360, help="LiDAR beams per scan (training's preset: 90)")
    ap.add_argument("--resolution", type=float, default=0.1, help="map grid spacing, m (training's preset: 0.2)")
    ap.add_argument("--from-records", type=str, default=None,
                    help="summarize a --records file instead of running (with --markdown / --plot)")
    a = ap.parse_args(argv)
    if a.quick:
        a.kinds, a.seeds, a.sigmas, a.policies, a.seconds = ["forest", "rooms"], ["0"], [0.05], ["random", "pd"], 10.0
    from gpcbf_gym.mapping.gp_sdf_config import SOUND_OVERRIDES

    gp = dict(SOUND_OVERRIDES) if a.gp == "sound" else json.loads(a.gp)
    seeds = _seeds(a.seeds)
    if a.cycle:
        combos = [(k, s, a.sigmas[i % len(a.sigmas)], a.policies[(i // len(a.sigmas)) % len(a.policies)])
                  for k in a.kinds for i, s in enumerate(seeds)]
    else:
        combos = [(k, s, sg, p) for k in a.kinds for s in seeds for sg in a.sigmas for p in a.policies]
    jobs = [{"kind": k, "seed": s, "sigma": sg, "policy": p, "seconds": a.seconds, "period": a.period,
             "difficulty": a.difficulty, "map_hz": a.map_hz, "refine_hz": a.refine_hz, "gp": gp,
             "filtered": a.filtered, "footprint": a.footprint, "n_theta": a.n_theta, "mapper": a.mapper,
             "beams": a.beams, "resolution": a.resolution}
            for k, s, sg, p in combos]
    t0 = time.perf_counter()
    if a.from_records:
        with open(a.from_records) as f:
            records = json.load(f)
    elif a.workers > 1:
        import multiprocessing as mp

        from gpcbf_gym.bench.parallel import WORKER_ENV

        os.environ.update(WORKER_ENV)
        with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as pool:
            records = list(pool.map(run_episode, jobs))
    else:
        records = [run_episode(j) for j in jobs]
    for r in records:
        w = max(r["snapshots"], key=lambda s: s["over"], default=None)
        print(f"{r['world']:>22} σ={r['sigma']:<5} {r['policy']:>8}: worst over {w and w['over']:.4f} "
              f"coll {max((s['coll'] for s in r['snapshots']), default=0):.4f} "
              f"max_over {max((s['max_over'] for s in r['snapshots']), default=0):.3f} "
              f"free {w and w['free_share']:.3f} collisions {r['collisions']}", file=sys.stderr)
    if a.records:
        with open(a.records, "w") as f:
            json.dump(records, f)
    if a.plot:
        plot(records, a.plot)
    out = summarize(records)
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(markdown(out))
    s = np.array([x for r in records for x in r["samples"]], float).reshape(-1, 5)
    if len(s):  # where the over-estimates are: the nearest obstacle point p* measured or not
        unseen = s[:, 4] > 0.2
        out["over_nodes"] = {"n": len(s), "p_star_unobserved": round(float(unseen.mean()), 3),
                             "node_range_median": round(float(np.median(s[:, 0])), 2),
                             "p_star_range_quartiles": np.percentile(s[:, 2], [25, 50, 75]).round(2).tolist(),
                             "incidence_deg_quartiles": np.percentile(s[:, 3], [25, 50, 75]).round(1).tolist()}
    out.update({"gp_overrides": gp, "episodes": len(records), "worlds_per_kind": max((len({r["seed"] for r in records if r["kind"] == k}) for k in a.kinds), default=0),
                "cycle": a.cycle, "seconds": a.seconds, "period": a.period,
                "wall_s": round(time.perf_counter() - t0, 1),
                "collisions": sum(r["collisions"] for r in records)})
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
