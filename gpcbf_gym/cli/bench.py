"""``gpcbf-gym bench`` (the paper's Table I, Figs. 2–3) and ``gpcbf-gym ablation`` (Table II).

``bench``: methods × envs × seeds episodes (``spec.EpisodeSpec``) on a local process pool or a
Ray cluster (``--ray``), written to ``OUT/results.json`` (every record), ``OUT/table.md`` (Table I
with the paper's numbers side by side), ``OUT/fig2_<world>.png`` and ``OUT/fig3_<world>.png``.

``ablation``: one method on one env over a LiDAR range × noise σ grid (default: the paper's five
Table II cells, Warehouse with its first 7 goals) → ``OUT/results.json``, ``OUT/table2.md``.

Per-env presets follow the paper's experiment: the GP-SDF map updates at 10 Hz in SimpleNav and at
2 Hz in the Warehouse (section V-A), so ``map_hz=2`` is passed to every mapping method on
Warehouse unless ``--preset none`` or a ``--config map_hz=...`` says otherwise.

``--config key=value`` goes to every method's factory; ``--config gpcbf.key=value`` to one method
(values are parsed as JSON where possible: ``0.2``, ``16``, ``true``).

``--policy`` names the nominal policy behind every method (``gpcbf_gym.policies``: ``pd``, the
paper's PD controller and the default; ``planner``; a model file); ``--policy-config key=value``
goes to its factory. Every record says which policy drove (``policy``).

Seeds: a seed changes only the LiDAR noise, unless ``--start-jitter METRES[,RADIANS]`` also moves
the start by a draw from the seed (``recorders.jittered_start``: uniform in the disk of that radius,
heading turned uniformly within ±RADIANS, redrawn until the start keeps 0.3 m of clearance). The
tables give mean ± sample standard deviation over seeds, success = episodes with every goal and no
collision (count/total), and the paper's row beside ours; ``results.json`` keeps every record and
the aggregates (``summary``).

The goal-completion benchmark (``--generated forest:50 rooms:50@0.7 ...``, ``kind:count[@difficulty]``,
difficulty 0.5 by default) runs every method on generated worlds instead of ``--envs``: world i of
a kind is ``generate_world(kind, --world-seed0 + i, difficulty)`` in ``Nav-v0`` (its seed is in the
record, ``world_seed``), each with every ``--seeds`` reset seed. Its time budget is
``max(60 s, 3 × (sum of the legs' shortest-path lengths) / 0.5 m/s)`` (``generated_time_budget``)
unless ``--max-time`` is given. ``table.md`` then holds, per world kind and method: the share of
goals reached, success, collisions, certified-but-unsafe steps (h ≥ 0 at the robot while its true
clearance < 0), stalls (``--stall-window`` s without 0.5 m of progress along the shortest path to
the current goal; counted, the episode goes on), the median completion time and its median ratio
to the Oracle behind the same policy on the same world and seed, the mean episode cost and cost
rate (``info["cost"]`` per episode and per simulated second). The Oracle reference (Table I's
safe-set share, expensive) is off there unless ``--reference``.

The BARN suite (``--barn SPEC``: ``all``, ``0-299:6`` — the challenge's every-6th local test —
``0,30,60`` or ``5-9``; ``worlds.barn.parse_barn_indices``) runs every method on BARN worlds
instead of ``--envs``: one episode per (world, method, seed) in ``gpcbf_gym/BARN-v0`` with
``world_index=i`` (in the spec's ``env_kwargs``, label ``barn``, so the journal matches each
world's run), under the challenge's rules — start, goal within 1 m, a collision ends the episode,
and the env's own 100 s limit, which is ``--max-time``'s default there (a longer one is refused).
``--stall-time`` ends a BARN episode only when it is shorter than the time limit (its default,
120 s, never does); an episode it ends is a timeout. The records carry the BARN fields
(``recorders.BarnRecorder``: ``barn_index``, ``barn_success``, ``barn_outcome``, ``barn_score`` (k = 2),
``barn_score_k4``, ``path_length_m``, ``barn_widest_radius_m``, ``filter_steps``); ``OUT/barn.md``
holds the table (``tables.barn_table_markdown``: success, collision, timeout, mean score on both
scales, fallbacks per 1,000 filter steps, smallest clearance, and the same per bin of the
clearance each world's narrowest passage leaves) and ``OUT/barn_solved.png`` which worlds each
method solved (``plots.barn_solved``). The Oracle reference is off unless ``--reference``.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..envs.make import make_env
from ..methods import METHODS, paper_methods
from ._common import add_footprint_argument, parse_config

__all__ = ["add_subcommands", "PAPER_METHODS", "ENV_PRESETS", "DEFAULT_MAX_TIME", "parse_config",
           "parse_generated", "parse_start_jitter", "generated_time_budget", "GENERATED_WORLD_SEED0",
           "bench_specs", "barn_specs", "ablation_specs", "run_bench", "run_ablation", "DEFAULT_ENVS"]



def __getattr__(name: str) -> Any:
    # which methods are the paper's and which map scans is the registry's (gpcbf_gym.methods)
    if name == "PAPER_METHODS":
        return tuple(paper_methods())
    if name == "MAPPING_METHODS":
        return frozenset(m.name for m in METHODS.values() if m.maps)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: World name → method config for the mapping methods (the paper's measured map rates).
ENV_PRESETS: dict[str, dict[str, Any]] = {"Warehouse": {"map_hz": 2.0}}
#: World name → default time budget in simulated seconds (the paper's slowest complete run,
#: GP-CBF, took 165 s / 1780 s; the budget leaves ~1.5-2.5× that).
DEFAULT_MAX_TIME: dict[str, float] = {"SimpleNav": 400.0, "SimpleNavHW": 400.0, "Warehouse": 3000.0}
#: Table II of the paper: (LiDAR range m, noise σ m).
PAPER_ABLATION_CELLS: tuple[tuple[float, float], ...] = ((30.0, 0.01), (30.0, 0.05), (15.0, 0.03), (8.0, 0.01), (8.0, 0.05))
#: ``bench``'s envs when neither ``--envs`` nor ``--generated`` / ``--barn`` is given.
DEFAULT_ENVS: tuple[str, ...] = ("SimpleNav", "Warehouse")
#: The first world seed of ``--generated`` (far from the small seeds training and examples use).
GENERATED_WORLD_SEED0 = 100_000
#: The generated worlds' time budget: max(floor, factor × shortest path / nominal speed).
BUDGET_FLOOR_S, BUDGET_FACTOR, BUDGET_SPEED = 60.0, 3.0, 0.5


def parse_generated(items: Sequence[str]) -> list[tuple[str, int, float]]:
    """``["forest:50", "rooms:3@0.7"]`` → ``[("forest", 50, 0.5), ("rooms", 3, 0.7)]``
    (kind, count, difficulty; 0.5 when not given).

    :raises ValueError: a bad item, an unknown kind, a count < 1 or a difficulty outside [0, 1].
    """
    from ..worlds import WORLD_KINDS

    out = []
    for item in items:
        head, _, diff = str(item).partition("@")
        kind, sep, count = head.partition(":")
        if not sep or not kind:
            raise ValueError(f"--generated expects KIND:COUNT[@DIFFICULTY], got {item!r}")
        if kind not in WORLD_KINDS:
            raise ValueError(f"--generated {item!r}: unknown world kind {kind!r}; kinds: {', '.join(WORLD_KINDS)}")
        try:
            n = int(count)
            d = float(diff) if diff else 0.5
        except ValueError:
            raise ValueError(f"--generated {item!r}: COUNT must be an integer and DIFFICULTY a number") from None
        if n < 1 or not 0.0 <= d <= 1.0:
            raise ValueError(f"--generated {item!r}: COUNT must be >= 1 and DIFFICULTY in [0, 1]")
        out.append((kind, n, d))
    return out


def parse_start_jitter(text: Optional[str]) -> Optional[tuple[float, float]]:
    """``"0.3"`` → (0.3, 0.0); ``"0.3,0.5"`` → (0.3, 0.5) (metres, radians); None → None.

    :raises ValueError: not one or two numbers >= 0.
    """
    if text is None:
        return None
    parts = str(text).split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or not all(np.isfinite(v) and v >= 0 for v in vals):
        raise ValueError(f"--start-jitter expects METRES[,RADIANS] (numbers >= 0), got {text!r}")
    return (vals[0], vals[1] if len(vals) == 2 else 0.0)


def generated_time_budget(world) -> float:
    """A generated world's time budget, simulated s: ``max(60, 3 × L / 0.5)`` with L the sum of
    the legs' shortest-path lengths (start → goal 0 → …, ``worlds.shortest_path_lengths``), i.e.
    three times as long as driving the shortest path at 0.5 m/s, and at least a minute.

    :param world: the world.
    :raises ValueError: a leg without a path.
    """
    from ..worlds import shortest_path_lengths

    total = float(sum(shortest_path_lengths(world)))
    if not np.isfinite(total):
        raise ValueError(f"world {world.name!r} has a goal without a path; no time budget")
    return max(BUDGET_FLOOR_S, BUDGET_FACTOR * total / BUDGET_SPEED)


def _world(env: str, world: Optional[str]):
    """The World an env id (or ``--world``) runs in."""
    e = make_env(env, world)
    out = e.unwrapped.world
    e.close()
    return out


def _method_config(method: str, world: str, config: dict[str, dict[str, Any]], preset: bool,
                   map_resolution: Optional[float]) -> dict[str, Any]:
    cfg: dict[str, Any] = {}
    if preset and method in METHODS and METHODS[method].maps:
        cfg.update(ENV_PRESETS.get(world, {}))
    if map_resolution is not None:  # "none" too: it sets its Oracle reference's grid
        cfg["map_resolution"] = map_resolution
    cfg.update(config.get(method, {}))
    return cfg


def bench_specs(args: argparse.Namespace) -> list:
    """The EpisodeSpecs of a ``bench`` invocation (methods × envs × seeds, or methods × generated
    worlds × seeds with ``--generated``, or BARN worlds × methods × seeds with ``--barn``:
    :func:`barn_specs`).

    :param args: the parsed ``bench`` arguments.
    :raises SystemExit: an unknown method or policy, a bad ``--generated`` / ``--barn`` / flag mix.
    """
    from ..bench.spec import EpisodeSpec

    rows, factories = _split_factories(args.methods or paper_methods() or ["gpcbf"])
    methods = list(dict.fromkeys(m for m, _ in rows))
    unknown = [m for m in methods if m not in METHODS and m not in factories]
    if unknown:
        raise SystemExit(f"unknown --methods {', '.join(unknown)}; available: {', '.join(sorted(METHODS))}")
    config = parse_config(args.config, methods)
    base = _policy_fields(args)
    # METHOD@POLICY runs that method behind another policy than --policy's
    pairs = [(m, base if p is None else {**base, **_policy_fields(args, p)}) for m, p in rows]
    specs = []
    if getattr(args, "barn", None) is not None:
        return barn_specs(args, pairs, config, factories)
    if getattr(args, "generated", None):
        if args.world is not None:
            raise SystemExit("--generated and --world exclude each other")
        from ..worlds import generate_world

        try:
            sets = parse_generated(args.generated)
        except ValueError as exc:
            raise SystemExit(str(exc)) from None
        for kind, count, difficulty in sets:
            for i in range(count):
                world_seed = int(args.world_seed0) + i
                world = generate_world(kind, world_seed, difficulty)
                max_time = args.max_time if args.max_time is not None else generated_time_budget(world)
                for method, common in pairs:
                    for seed in args.seeds:
                        specs.append(EpisodeSpec(
                            method=method, env="gpcbf_gym/Nav-v0", seed=seed, max_time=max_time,
                            method_config=_method_config(method, world.name, config, args.preset == "paper", args.map_resolution),
                            env_kwargs=_env_kwargs(args), n_goals=args.goals, snapshot_goals=tuple(args.snapshot_goals),
                            stall_time=args.stall_time or None, fraction_dt=args.fraction_dt,
                            reference=bool(args.reference), factory=factories.get(method),
                            generated=(kind, world_seed, float(difficulty)), label=kind, **common))
        return specs
    # --world replaces the envs' worlds: every env would run the same episode, so run it once
    envs = list(args.envs) if getattr(args, "envs", None) is not None else list(DEFAULT_ENVS)
    envs = envs[:1] if args.world is not None else envs
    for env in envs:
        world = _world(env, args.world).name
        max_time = args.max_time if args.max_time is not None else DEFAULT_MAX_TIME.get(world, 600.0)
        for method, common in pairs:
            for seed in args.seeds:
                specs.append(EpisodeSpec(
                    method=method, env=env, seed=seed, world=args.world, max_time=max_time,
                    method_config=_method_config(method, world, config, args.preset == "paper", args.map_resolution),
                    env_kwargs=_env_kwargs(args), n_goals=args.goals,
                    snapshot_goals=tuple(args.snapshot_goals), stall_time=args.stall_time or None,
                    fraction_dt=args.fraction_dt, reference=not args.no_reference, factory=factories.get(method),
                    **common))
    return specs


def barn_specs(args: argparse.Namespace, pairs: Sequence[tuple[str, dict[str, Any]]],
               config: dict[str, dict[str, Any]], factories: dict[str, str]) -> list:
    """The EpisodeSpecs of ``bench --barn SPEC``: one per (BARN world, method, seed), in that
    order, in ``gpcbf_gym/BARN-v0`` with ``world_index`` in ``env_kwargs`` and the label ``barn``.

    :param args: the parsed ``bench`` arguments (``--barn``, ``--max-time``, ``--stall-time``, ...).
    :param pairs: (method, its policy's EpisodeSpec fields) per ``--methods`` entry.
    :param config: method → its ``--config`` settings.
    :param factories: method → ``module:attr`` of an unregistered factory.
    :raises SystemExit: a bad SPEC, ``--barn`` with ``--generated``, ``--world``, ``--envs`` or
        ``--goals``, or a ``--max-time`` beyond the challenge's 100 s.
    """
    from ..worlds.barn import BARN_TIME_LIMIT_S, parse_barn_indices
    from ..bench.spec import EpisodeSpec

    for flag, given in (("--generated", getattr(args, "generated", None)), ("--world", args.world),
                        ("--envs", getattr(args, "envs", None)), ("--goals", args.goals)):
        if given is not None:
            raise SystemExit(f"--barn and {flag} exclude each other (--barn runs the BARN worlds, one goal each)")
    try:
        indices = parse_barn_indices(args.barn)
    except ValueError as exc:
        raise SystemExit(f"--barn: {exc}") from None
    max_time = BARN_TIME_LIMIT_S if args.max_time is None else float(args.max_time)
    if not 0.0 < max_time <= BARN_TIME_LIMIT_S:
        raise SystemExit(f"--max-time with --barn must be in (0, {BARN_TIME_LIMIT_S:g}] s (BARN-v0 ends every"
                         f" episode at the challenge's {BARN_TIME_LIMIT_S:g} s), got {args.max_time:g}")
    # a stall time the episode cannot reach (the default 120 s) is no stall time: none is in the spec
    stall = args.stall_time if args.stall_time and args.stall_time < max_time else None
    specs = []
    for index in indices:
        for method, common in pairs:
            for seed in args.seeds:
                specs.append(EpisodeSpec(
                    method=method, env="gpcbf_gym/BARN-v0", seed=seed, max_time=max_time,
                    method_config=_method_config(method, f"barn-{index}", config, args.preset == "paper", args.map_resolution),
                    env_kwargs={**_env_kwargs(args), "world_index": index}, snapshot_goals=tuple(args.snapshot_goals),
                    stall_time=stall, fraction_dt=args.fraction_dt, reference=bool(args.reference),
                    factory=factories.get(method), label="barn", **common))
    return specs


def _policy_fields(args: argparse.Namespace, policy: Optional[str] = None) -> dict[str, Any]:
    """The EpisodeSpec fields of ``--policy`` (or ``policy``), ``--policy-config``,
    ``--start-jitter`` and ``--stall-window`` (the policy is checked here, so a bad name fails
    before any run)."""
    from ..policies import resolve_policy

    policy = policy or getattr(args, "policy", None) or "pd"
    try:
        resolve_policy(policy)
        jitter = parse_start_jitter(getattr(args, "start_jitter", None))
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    cfg = parse_config(getattr(args, "policy_config", []) or [], ["policy"], "--policy-config")["policy"]
    return {"policy": policy, "policy_config": cfg, "start_jitter": jitter,
            "stall_window_s": float(getattr(args, "stall_window", 10.0))}


def _split_factories(items: Sequence[str]) -> tuple[list[tuple[str, Optional[str]]], dict[str, str]]:
    """``["gpcbf", "gpcbf@planner", "mine=pkg.mod:Factory"]`` → [(name, policy or None)],
    {name: "pkg.mod:Factory"}."""
    rows, factories = [], {}
    for item in items:
        name, sep, path = item.partition("=")
        if sep and ":" not in path:
            raise SystemExit(f"--methods {item!r}: a factory is given as NAME=module:attr")
        name, at, policy = name.partition("@")
        if at and not policy:
            raise SystemExit(f"--methods {item!r}: METHOD@POLICY needs a policy after '@'")
        rows.append((name, policy or None))
        if sep:
            factories[name] = path
    return rows, factories


def ablation_specs(args: argparse.Namespace) -> list:
    """The EpisodeSpecs of an ``ablation`` invocation (range × noise cells × seeds)."""
    from ..bench.spec import EpisodeSpec

    if args.method not in METHODS:
        raise SystemExit(f"unknown --method {args.method!r}; available: {', '.join(sorted(METHODS))}")
    if args.ranges or args.noises:
        if not (args.ranges and args.noises):
            raise SystemExit("--ranges and --noises go together (their product is the grid)")
        cells = [(float(r), float(s)) for r in args.ranges for s in args.noises]
    else:
        cells = list(PAPER_ABLATION_CELLS)
    the_world = _world(args.env, args.world)
    world = the_world.name
    n_goals = args.goals
    if n_goals is None:  # Table II's first 7 goals, where the world has that many
        n_goals = 7 if len(the_world.goals) >= 7 else None
    config = parse_config(args.config, [args.method])
    max_time = args.max_time if args.max_time is not None else DEFAULT_MAX_TIME.get(world, 600.0)
    common = _policy_fields(args)
    specs = []
    for rng, sigma in cells:
        if not (rng > 0 and sigma >= 0):
            raise SystemExit(f"ablation cell needs range > 0 and σ >= 0, got ({rng}, {sigma})")
        for seed in args.seeds:
            kw = _env_kwargs(args)
            kw.update(lidar_range=rng, lidar_noise_std=sigma)
            specs.append(EpisodeSpec(
                method=args.method, env=args.env, seed=seed, world=args.world, max_time=max_time,
                method_config=_method_config(args.method, world, config, args.preset == "paper", args.map_resolution),
                env_kwargs=kw, n_goals=n_goals, snapshot_goals=tuple(args.snapshot_goals),
                stall_time=args.stall_time or None, fraction_dt=args.fraction_dt,
                reference=not args.no_reference, label=f"{rng:g} m, σ={sigma:g}", **common))
    return specs


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    if "_policy_beams" not in vars(args):  # a model is loaded once per invocation
        args._policy_beams = _policy_beams(args)
    kw: dict[str, Any] = {"lidar_beams": args._policy_beams or args.lidar_beams}
    if getattr(args, "lidar_range", None) is not None:
        kw["lidar_range"] = args.lidar_range
    if getattr(args, "lidar_noise", None) is not None:
        kw["lidar_noise_std"] = args.lidar_noise
    if getattr(args, "footprint", None) is not None:
        kw["footprint"] = args.footprint
    return kw


def _policy_beams(args: argparse.Namespace) -> Optional[int]:
    """The LiDAR beam count a model policy's observation fixes (None: the policy takes any)."""
    from ..policies import resolve_policy

    try:
        entry, cfg = resolve_policy(getattr(args, "policy", None))
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    if entry.needs_env:
        return None
    return getattr(entry(None, **cfg), "lidar_beams", None)


def _meta(args: argparse.Namespace, wall: float, argv: Optional[Sequence[str]]) -> dict[str, Any]:
    import gpcbf_gym

    return {
        "command": "gpcbf-gym " + " ".join(argv if argv is not None else sys.argv[1:]),
        "wall_time_s": wall,
        "workers": args.workers,
        "ray": args.ray,
        "version": gpcbf_gym.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _write_results(out: Path, records: list, meta: dict, summary: Optional[list] = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    path.write_text(json.dumps({"meta": meta, "summary": summary or [], "records": records}, indent=1, default=float))
    return path


def run_bench(args: argparse.Namespace, argv: Optional[Sequence[str]] = None) -> dict[str, Any]:
    """Run a ``bench`` invocation; returns ``{"records", "meta", "paths"}``."""
    from ..bench.tables import goal_table_markdown, table1_markdown

    if getattr(args, "barn", None) is not None:
        from ..bench.tables import barn_summary, barn_table_markdown

        res = _run_and_write(args, argv, bench_specs(args), "bench", barn_table_markdown, "barn.md", "BARN",
                             by=("method", "policy"), summarize=barn_summary)
        if not args.no_plots and any("error" not in r for r in res["records"]):
            from ..bench.plots import barn_solved

            res["paths"]["barn_solved"] = barn_solved(res["records"], Path(args.out) / "barn_solved.png")
        return res
    if getattr(args, "generated", None):
        # one figure per generated world would be hundreds: the table is the result
        return _run_and_write(args, argv, bench_specs(args), "bench", goal_table_markdown, "table.md",
                              "Goal completion on generated worlds", by=("world_kind", "method", "policy"))
    res = _run_and_write(args, argv, bench_specs(args), "bench", table1_markdown, "table.md", "Table I")
    if not args.no_plots:
        res["paths"].update(_plots(res["records"], Path(args.out), args.safe_set_method))
    return res


def _run_and_write(args: argparse.Namespace, argv: Optional[Sequence[str]], specs: list, what: str,
                   make_table, table_file: str, title: str,
                   by: Sequence[str] = ("world", "method", "policy"),
                   summarize: Optional[Callable[[list], list]] = None) -> dict[str, Any]:
    """Run ``specs``, write ``results.json`` (records, meta and the aggregates over seeds, grouped
    ``by``, or ``summarize(records)``) and the markdown table; ``{"records", "meta", "paths",
    "table", "summary"}``."""
    from ..bench.parallel import Journal, run_many
    from ..bench.tables import aggregate

    if getattr(args, "config", None):
        _check_method_configs(specs)
    out = Path(args.out)
    journal = Journal(out / "journal.jsonl", resume=getattr(args, "resume", False))
    reused = sum(journal.record(s) is not None for s in specs)
    if reused:
        print(f"{what}: {reused} of {len(specs)} runs taken from {journal.path}", file=sys.stderr)
    t0 = time.perf_counter()
    records = run_many(specs, workers=args.workers, ray_address=args.ray, progress=not args.no_progress,
                       desc=f"{what} runs", journal=journal)
    wall = time.perf_counter() - t0
    meta = _meta(args, wall, argv)
    meta["runs_from_journal"] = reused
    summary = aggregate(records, by) if summarize is None else summarize(records)
    paths = {"results": _write_results(out, records, meta, summary)}
    table = make_table(records)
    ran = f" for {len(specs) - reused} runs; {reused} taken from {journal.path.name}" if reused else ""
    (out / table_file).write_text(f"# {title} — `{meta['command']}`\n\nWall time {wall:.0f} s{ran}.\n\n" + table)
    paths["table"] = out / table_file
    return {"records": records, "meta": meta, "paths": paths, "table": table, "summary": summary}


def _check_method_configs(specs: list) -> None:
    """Build each distinct (method, config) once on its env before any run, so that a bad
    ``--config`` key fails at once with its reason instead of failing every run."""
    from ..bench.runner import build_method, make_spec_env

    seen = set()
    for spec in specs:
        key = (spec.method, spec.factory, spec.env, spec.world, json.dumps(spec.method_config, sort_keys=True, default=str))
        if key in seen:
            continue
        seen.add(key)
        env = make_spec_env(spec)
        try:
            build_method(spec, env).close()
        except (TypeError, ValueError) as exc:
            raise SystemExit(f"--config: method {spec.method!r} rejects its config {spec.method_config}: {exc}") from None
        finally:
            env.close()


def _plots(records: list, out: Path, safe_set_method: Optional[str]) -> dict[str, Path]:
    from ..bench.plots import fig2_trajectories, fig3_safety

    by_world: dict[str, list] = defaultdict(list)
    for r in records:
        if "error" not in r:
            by_world[r["world"]].append(r)
    paths = {}
    for world, rs in by_world.items():
        ran = {r["method"] for r in rs}
        drawn = safe_set_method or next((m for m in ("gpcbf", "gpcbf_paper") if m in ran), "gpcbf")
        paths[f"fig2_{world}"] = fig2_trajectories(rs, out / f"fig2_{world}.png", safe_set_method=drawn)
        paths[f"fig3_{world}"] = fig3_safety(rs, out / f"fig3_{world}.png")
    return paths


def run_ablation(args: argparse.Namespace, argv: Optional[Sequence[str]] = None) -> dict[str, Any]:
    """Run an ``ablation`` invocation; returns ``{"records", "meta", "paths"}``."""
    from ..bench.tables import table2_markdown

    return _run_and_write(args, argv, ablation_specs(args), "ablation", table2_markdown, "table2.md", "Table II",
                          by=("world", "method", "policy", "label"))


def _common(p: argparse.ArgumentParser, out: str) -> None:
    p.add_argument("--seeds", type=int, nargs="+", default=[0],
                   help="reset seeds; the tables give mean ± std over them (a seed changes only the LiDAR noise,"
                        " unless --start-jitter)")
    p.add_argument("--world", default=None, help="a world name or file instead of the env's own (uses Nav-v0)")
    p.add_argument("--goals", type=int, default=None, help="keep only the first N goals of the world")
    p.add_argument("--max-time", type=float, default=None,
                   help="time budget per episode, simulated s (None: SimpleNav 400, Warehouse 3000, else 600;"
                        " bench --generated: the world's budget; bench --barn: the challenge's 100)")
    p.add_argument("--stall-time", type=float, default=120.0,
                   help="end an episode when the robot stays within 0.5 m for this long without a goal (0: never)")
    p.add_argument("--config", action="append", default=[], metavar="[METHOD.]KEY=VALUE",
                   help="method factory setting, e.g. map_resolution=0.2, n_theta=16, gpcbf.refine_hz=3 (repeatable)")
    p.add_argument("--preset", choices=("paper", "none"), default="paper",
                   help="per-env method settings of the paper (Warehouse: map_hz=2); 'none' for the factory defaults")
    p.add_argument("--map-resolution", type=float, default=None, help="map/value grid spacing in m for every method")
    p.add_argument("--lidar-beams", type=int, default=360, help="LiDAR beams per scan")
    p.add_argument("--snapshot-goals", type=int, nargs="+", default=[1, 2, 3, -1],
                   help="goal counts after which the safe set is stored for Fig. 2 (-1: all goals)")
    p.add_argument("--fraction-dt", type=float, default=2.0, help="sim seconds between certified-fraction samples")
    p.add_argument("--no-reference", action="store_true", help="skip the Oracle reference (no h*, no coverage)")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (1: in-process)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="send the runs to Ray: 'local' starts a private instance (num_cpus=--workers), else ray.init(address=ADDRESS)")
    p.add_argument("--policy", default="pd", metavar="NAME|MODEL.zip",
                   help="the nominal policy behind every method: 'pd' (the paper's PD controller), 'planner'"
                        " (PlannerPolicy), another registered one, or a saved SB3 policy file")
    p.add_argument("--policy-config", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the policy's factory, e.g. resolution=0.2 for the planner (repeatable)")
    p.add_argument("--start-jitter", default=None, metavar="METRES[,RADIANS]",
                   help="move each seed's start by a draw from the seed: uniform within METRES, heading within"
                        " ±RADIANS, keeping 0.3 m clearance (without it a seed changes only the LiDAR noise)")
    p.add_argument("--stall-window", type=float, default=10.0,
                   help="count a stall per this many s without 0.5 m of progress along the shortest path to the goal")
    p.add_argument("--out", default=out, help="output directory")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished runs of OUT/journal.jsonl (written as each run ends) and run only the rest;"
                        " runs match by their whole spec, not by the code version. Without it the journal starts empty")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _cmd_bench(args: argparse.Namespace) -> int:
    res = run_bench(args, getattr(args, "_argv", None))
    print(res["table"])
    for name, path in res["paths"].items():
        print(f"  {name:<16} {path}")
    print(f"  {'wall_time_s':<16} {res['meta']['wall_time_s']:.1f}")
    return 1 if any("error" in r for r in res["records"]) else 0


def _cmd_ablation(args: argparse.Namespace) -> int:
    res = run_ablation(args, getattr(args, "_argv", None))
    print(res["table"])
    for name, path in res["paths"].items():
        print(f"  {name:<16} {path}")
    return 1 if any("error" in r for r in res["records"]) else 0


_BENCH_EPILOG = """\
examples:
  gpcbf-gym bench --envs SimpleNav --seeds 0 --map-resolution 0.2
  gpcbf-gym bench --methods gpcbf oracle --envs SimpleNav Warehouse --seeds 0 1 2 --workers 4
  gpcbf-gym bench --methods mine=my_pkg.methods:make_mine --config mine.gain=2 --envs SimpleNav
  gpcbf-gym bench --methods gpcbf oracle --policy planner --envs Warehouse --map-resolution 0.2
  gpcbf-gym bench --generated forest:50 rooms:50 maze:50 warehouse:50 --methods gpcbf oracle none --policy planner
  gpcbf-gym bench --envs SimpleNav --seeds 0 1 2 3 4 5 6 7 8 9 --start-jitter 0.3,0.5
  gpcbf-gym bench --barn 0-299:6 --methods gpcbf oracle none --policy planner --out barn_out
  gpcbf-gym bench --barn all --methods gpcbf --policy planner --out barn_out --resume   # all 300, resumable
  gpcbf-gym bench --barn 0,30,60 --methods none --policy planner --max-time 20 --workers 1
"""

_ABLATION_EPILOG = """\
examples:
  gpcbf-gym ablation --seeds 0
  gpcbf-gym ablation --env SimpleNav --ranges 8 30 --noises 0.01 0.05 --map-resolution 0.2
"""


def add_subcommands(subparsers) -> None:
    """Add ``bench`` and ``ablation`` to the ``gpcbf-gym`` parser."""
    bench = subparsers.add_parser("bench", help="Table I: methods × envs × seeds → results.json, table.md, Figs. 2–3;"
                                               " or the generated worlds (--generated) or BARN (--barn)",
                                  description="The paper's Table I: methods × envs × seeds on a process pool or Ray; "
                                              "writes results.json, table.md (with the paper's numbers) and Figs. 2–3. "
                                              "--generated runs generated worlds instead (table.md); --barn runs the "
                                              "BARN challenge's worlds under its rules (barn.md, barn_solved.png).",
                                  epilog=_BENCH_EPILOG)
    bench.add_argument("--methods", nargs="+", default=None,
                       help=f"methods (None: the registered methods with a row in the paper's Table I: {', '.join(paper_methods())});"
                            " NAME=module:attr benchmarks any factory(env, **config) under NAME; METHOD@POLICY runs"
                            " METHOD behind POLICY instead of --policy's (e.g. gpcbf@planner)")
    bench.add_argument("--envs", nargs="+", default=None,
                       help="env ids or short names (None: SimpleNav Warehouse; with --world: the first one only)")
    bench.add_argument("--lidar-range", type=float, default=None, help="LiDAR range, m (None: the env's, 30)")
    bench.add_argument("--lidar-noise", type=float, default=None, help="LiDAR noise σ, m (None: the env's, 0.05)")
    add_footprint_argument(bench, "in every env and filter")
    bench.add_argument("--generated", nargs="+", default=None, metavar="KIND:COUNT[@DIFFICULTY]",
                       help="the goal-completion benchmark on generated worlds instead of --envs, e.g. forest:50"
                            " rooms:50@0.7 (difficulty 0.5 unless given); budget max(60 s, 3 × shortest path / 0.5 m/s)"
                            " unless --max-time")
    bench.add_argument("--barn", default=None, metavar="SPEC",
                       help="the BARN challenge instead of --envs: its worlds 'all', '0-299:6' (every 6th, the"
                            " challenge's local test), '0,30,60' or '5-9', each in BARN-v0 under its rules (goal within"
                            " 1 m, collision ends the episode, 100 s: --max-time's default and largest value);"
                            " writes barn.md (success, collision, timeout, mean score on k = 2 and k = 4, by narrowest"
                            " passage) and barn_solved.png. --stall-time ends an episode only if below the time limit")
    bench.add_argument("--world-seed0", type=int, default=GENERATED_WORLD_SEED0,
                       help="world i of each --generated kind uses world seed WORLD_SEED0 + i")
    bench.add_argument("--reference", action="store_true",
                       help="with --generated or --barn: compute the Oracle reference too (only for the safe-set"
                            " share; expensive)")
    bench.add_argument("--safe-set-method", default=None,
                       help="whose safe set Fig. 2 draws (None: gpcbf if it ran, else gpcbf_paper, else any that mapped)")
    bench.add_argument("--no-plots", action="store_true", help="skip Figs. 2-3 (with --barn: barn_solved.png)")
    _common(bench, "bench_out")
    bench.set_defaults(func=_cmd_bench)

    abl = subparsers.add_parser("ablation", help="Table II: one method over a LiDAR range × noise σ grid",
                                description="The paper's Table II: one method on one env over a LiDAR range × noise σ "
                                            "grid (default: the paper's five cells); writes results.json and table2.md.",
                                epilog=_ABLATION_EPILOG)
    abl.add_argument("--method", default="gpcbf_paper",
                     help="the method (gpcbf_paper: the paper's bound, whose row Table II has; gpcbf: the default filter)")
    abl.add_argument("--env", default="Warehouse", help="env id or short name")
    abl.add_argument("--ranges", type=float, nargs="+", default=None, help="LiDAR ranges, m (with --noises: full grid)")
    abl.add_argument("--noises", type=float, nargs="+", default=None, help="noise σ values, m")
    _common(abl, "ablation_out")
    abl.set_defaults(func=_cmd_ablation)
    # Table II uses the Warehouse's first 7 goals
    for action in abl._actions:
        if action.dest == "goals":
            action.help = "keep only the first N goals (None: 7, as in Table II, where the world has 7 or more; else all)"
