"""The ``gpcbf-gym`` command line.

``gpcbf-gym run``: one episode of one method on one env — a progress bar, a printed summary (the
DESIGN.md episode record) and a saved trajectory plot. Methods plug in through ``METHODS``, a
dict of name → ``factory(env, **kw)`` returning the (wrapped) env; the nominal PD controller
(``gpcbf_gym.baselines.PDController``) drives every method, so a method is just a wrapper.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

__all__ = ["METHODS", "register_method", "make_env", "run_episode", "save_trajectory_plot", "main"]

#: Modules that contribute subcommands through ``add_subcommands(subparsers)``.
EXTRA_COMMAND_MODULES: tuple[str, ...] = (
    "gpcbf_gym.bench.bench_cli",  # bench, ablation (Table I / II, figures)
    "gpcbf_gym.training.cli",  # train
    "gpcbf_gym.envs.ros2.cli",  # sim-bridge, replay
)

#: name → factory(env, **kw) returning the env wrapped by that method.
METHODS: dict[str, Callable[..., gym.Env]] = {}


def register_method(name: str, factory: Callable[..., gym.Env]) -> None:
    """Make ``--method name`` available: ``factory(env, **kw)`` must return a gymnasium env."""
    METHODS[name] = factory


def _no_filter(env: gym.Env, **config: Any) -> gym.Env:
    """The nominal controller alone, no safety filter: the unsafe reference.

    It filters nothing, but takes the grid keys (``map_resolution`` and the ``RefineConfig``
    fields) that ``bench`` gives every method, because they set the grid its Oracle reference is
    computed on; any other key raises ``TypeError``, as every method's unknown keys do."""
    import dataclasses

    from ..reachability import RefineConfig

    grid_keys = {f.name for f in dataclasses.fields(RefineConfig)} | {"map_resolution"}
    unknown = sorted(set(config) - grid_keys)
    if unknown:
        raise TypeError(f"method 'none' got unknown config keys: {unknown} (it takes only the reference grid's keys)")
    return env


def _gpcbf(env: gym.Env, **config: Any) -> gym.Env:
    """The paper's GP-CBF filter (GP-SDF mapper → refineCBF → OSQP QP)."""
    from ..wrappers import GPCBF

    return GPCBF(env, **config)


register_method("none", _no_filter)
register_method("gpcbf", _gpcbf)


def _baseline(cls_name: str, doc: str) -> Callable[..., gym.Env]:
    """A factory for ``gpcbf_gym.baselines.<cls_name>``, imported on use (keeps the CLI import light)."""

    def factory(env: gym.Env, **config: Any) -> gym.Env:
        from .. import baselines

        return getattr(baselines, cls_name)(env, **config)

    factory.__doc__ = doc
    return factory


register_method("oracle", _baseline("Oracle", "Oracle: the true SDF → refineCBF → QP (upper bound)."))
register_method("gpsdf", _baseline("GPSDF", "GP-SDF used directly as h in the QP, no refinement."))
register_method("sdfcbf", _baseline("SDFCBF", "SDF-CBF (No GP): occupancy + distance transform → refineCBF → QP."))
register_method("isdf", _baseline("ISDF", "iSDF: online neural SDF → refineCBF → QP."))
register_method("dstar", _baseline("DStarLite", "D* Lite on the GP-SDF map, PD waypoint tracking, no filter."))


def _env_id(name: str) -> str:
    import gpcbf_gym  # registers the envs

    if name in gym.registry:
        return name
    for candidate in (f"gpcbf_gym/{name}", f"gpcbf_gym/{name}-v0"):
        if candidate in gym.registry:
            return candidate
    raise SystemExit(f"unknown env {name!r}; registered: {', '.join(gpcbf_gym.ENV_IDS)}")


def make_env(env: str = "gpcbf_gym/SimpleNav-v0", world: Any = None, world_override: Any = None, **kwargs: Any) -> gym.Env:
    """``gym.make`` the env; ``world`` (a name, a world file or a World) selects ``Nav-v0`` with
    that world; ``world_override`` keeps the env's id and registration (horizon) but replaces
    its world (e.g. the same world with fewer goals)."""
    if world is not None:
        return gym.make("gpcbf_gym/Nav-v0", world=world, **kwargs)
    if world_override is not None:
        kwargs["world"] = world_override
    return gym.make(_env_id(env), **kwargs)


def run_episode(
    env: gym.Env,
    method: str = "none",
    seed: int = 0,
    max_time: float = 200.0,
    progress: bool = True,
    method_kwargs: dict | None = None,
    keep_env: bool = False,
    controller: Callable[[Any, dict], Any] | None = None,
    on_step: Callable[[Any, dict, int], None] | None = None,
) -> tuple[dict[str, Any], np.ndarray]:
    """Run one episode; returns the episode record and the trajectory of states (T + 1, 4).

    The episode ends when every goal is reached, on termination (a collision), or at
    ``max_time``. With ``keep_env`` the wrapped env is returned in ``record["_env"]`` (not
    JSON-serialisable; the caller pops it), e.g. to plot the filter's final safe set.

    :param env: a NavEnv (or a wrapper of one).
    :param method: a key of ``METHODS``.
    :param seed: reset seed (drives the LiDAR noise).
    :param max_time: stop after this much simulated time, s.
    :param progress: show a tqdm bar over simulated time.
    :param controller: ``action = controller(obs, info)`` proposing the nominal action (default:
        the PD controller); e.g. a learned policy from ``gpcbf_gym.training.load_policy``.
    :param on_step: ``on_step(wrapped_env, info, step)`` after reset (step 0) and every step,
        e.g. ``gpcbf_gym.bench.plots.VideoRecorder``.
    """
    from tqdm import tqdm

    from ..baselines import PDController

    if method not in METHODS:
        raise KeyError(f"unknown method {method!r}; available: {', '.join(sorted(METHODS))}")
    wrapped = METHODS[method](env, **(method_kwargs or {}))
    controller = PDController(wrapped) if controller is None else controller
    base = wrapped.unwrapped
    steps = int(round(max_time / base.dt))
    obs, info = wrapped.reset(seed=seed)
    if on_step is not None:
        on_step(wrapped, info, 0)
    from ..wrappers.safety_filter import filter_timing  # wall-clock times are not in info

    init_s = float(filter_timing(wrapped).get("init_time_s", 0.0))
    interventions = fallbacks = 0
    states = [info["state"]]
    min_clear = float(info["clearance"])
    collisions = int(info["collision"])
    completion = None
    t0 = time.perf_counter()
    bar = tqdm(total=steps, desc=f"{method} on {base.world.name}", unit="step", disable=not progress, leave=False)
    for _ in range(steps):
        obs, _, terminated, truncated, info = wrapped.step(controller(obs, info))
        bar.update(1)
        if on_step is not None:
            on_step(wrapped, info, len(states))
        states.append(info["state"])
        min_clear = min(min_clear, float(info["clearance"]))
        collisions += int(info["collision"])
        sf = info.get("safety_filter")
        if sf is not None:
            interventions += int(sf["intervened"])
            fallbacks += int(sf["fallback"])
        if info["goals_reached"] == info["goals_total"] and completion is None:
            completion = float(info["sim_time"])
            break
        if terminated or truncated:
            break
    bar.close()
    traj = np.asarray(states)
    record = {
        "env": env.spec.id if env.spec is not None else base.world.name,
        "world": base.world.name,
        "method": method,
        "seed": seed,
        "goals_reached": int(info["goals_reached"]),
        "goals_total": int(info["goals_total"]),
        "completion_time_s": completion,
        "distance_m": float(np.sum(np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1))),
        "collisions": collisions,
        "min_clearance_m": min_clear,
        "sim_time_s": float(info["sim_time"]),
        "wall_time_s": time.perf_counter() - t0,
        "interventions": interventions,
        "fallbacks": fallbacks,
        "init_time_s": init_s,
    }
    if keep_env:
        record["_env"] = wrapped
    return record, traj


def certified_xy(barrier, v: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(xs, ys, mask): positions certified safe at some heading at speed ``v`` (default: the
    slowest grid speed ≥ v_min), i.e. max over θ of h(px, py, θ, v) ≥ 0."""
    grid = getattr(barrier, "grid", None)
    if grid is None or not hasattr(barrier, "values"):
        return None
    h = np.asarray(barrier.values)
    vs = grid.coordinate_vectors[3]
    v_min = getattr(getattr(barrier, "config", None), "v_min", 0.1)
    iv = int(np.searchsorted(vs, v_min + 1e-6)) if v is None else int(np.argmin(np.abs(vs - v)))
    iv = min(iv, len(vs) - 1)
    mask = h[:, :, :, iv].max(axis=2) >= 0.0
    return np.asarray(grid.coordinate_vectors[0]), np.asarray(grid.coordinate_vectors[1]), mask


def save_trajectory_plot(world, traj: np.ndarray, record: dict[str, Any], path: Path, barrier=None) -> Path:
    """Map, goals and the driven path (coloured by speed) as a PNG; with ``barrier``, the
    certified safe set (green) under it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..envs.rendering import draw_robot, draw_world
    from .plots import _draw_mask  # the same safe-set drawing as Figs. 2 and the video

    w, h = world.size
    fig = Figure(figsize=(6.0, max(3.0, 6.0 * h / w)), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_world(ax, world, goals_reached=record["goals_reached"], goal_index=min(record["goals_reached"], len(world.goals) - 1))
    safe = certified_xy(barrier) if barrier is not None else None
    if safe is not None:
        xs, ys, mask = safe
        _draw_mask(ax, mask, [xs[0], xs[-1], ys[0], ys[-1]])
    sc = ax.scatter(traj[:, 0], traj[:, 1], c=traj[:, 3], s=2, cmap="viridis", vmin=0.0, vmax=1.0, zorder=3)
    fig.colorbar(sc, ax=ax, label="v [m/s]", shrink=0.8)
    draw_robot(ax, traj[-1])
    ax.set_title(
        f"{record['world']} · {record['method']} · seed {record['seed']}: goals {record['goals_reached']}/{record['goals_total']},"
        f" collisions {record['collisions']}, min clearance {record['min_clearance_m']:.2f} m"
        + (f", interventions {record['interventions']}" if record.get("interventions") else "")
        + ("\ngreen: certified safe set (h ≥ 0 for some heading at v = v_min)" if safe is not None else ""),
        fontsize=8,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _format_record(record: dict[str, Any]) -> str:
    lines = []
    for k, v in record.items():
        if isinstance(v, float):
            v = f"{v:.3f}"
        lines.append(f"  {k:<18} {v}")
    return "\n".join(lines)


def _cmd_run(args: argparse.Namespace) -> int:
    controller = None
    if getattr(args, "policy", None):
        from ..training.policies import load_policy

        controller = load_policy(args.policy)
        # A learned policy's observation fixes the LiDAR beam count (obs = 7 + beams).
        if controller.lidar_beams is not None:
            args.lidar_beams = controller.lidar_beams
    env = make_env(args.env, args.world, lidar_beams=args.lidar_beams)
    video = None
    if getattr(args, "video", None):
        from .plots import VideoRecorder

        video = VideoRecorder(Path(args.video), every=args.video_every)  # fails fast on .mp4 without ffmpeg
    kwargs: dict[str, Any] = {}
    if controller is not None and args.method == "gpcbf" and controller.metadata.get("filtered"):
        # Evaluate a learned policy behind the filter settings it was trained with.
        kwargs.update(controller.metadata.get("filter_config") or {})
    if args.method != "none" and args.map_resolution:
        kwargs["map_resolution"] = args.map_resolution
    if args.method == "gpcbf" and not args.no_progress:
        print("GP-CBF: mapping the first scan and refining the value function to convergence ...", flush=True)
    record, traj = run_episode(
        env, method=args.method, seed=args.seed, max_time=args.max_time, progress=not args.no_progress,
        method_kwargs=kwargs, keep_env=True, controller=controller, on_step=video,
    )
    wrapped = record.pop("_env")
    barrier = getattr(getattr(wrapped, "safety_filter", None), "barrier", None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{record['world']}_{record['method']}_seed{record['seed']}"
    png = save_trajectory_plot(env.unwrapped.world, traj, record, out / f"{stem}.png", barrier=barrier)
    (out / f"{stem}.json").write_text(json.dumps(record, indent=2))
    np.save(out / f"{stem}_states.npy", traj)
    if video is not None:
        record["video"] = str(video.save())
    env.close()
    print("episode summary")
    print(_format_record(record))
    print(f"  {'trajectory_plot':<18} {png}")
    return 0


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gpcbf-gym", description="GP-CBF safety filter benchmarks on Jackal navigation envs.")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run one episode: progress bar, printed summary, saved trajectory plot")
    run.add_argument("--env", default="gpcbf_gym/SimpleNav-v0", help="registered env id or short name (SimpleNav, SimpleNavHW, Warehouse)")
    run.add_argument("--world", default=None, help="a built-in world name or a world file (YAML/JSON/map_server); uses Nav-v0")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--max-time", type=float, default=200.0, help="simulated seconds before stopping (default 200)")
    run.add_argument("--method", default="gpcbf", help=f"safety method (default gpcbf; available: {', '.join(sorted(METHODS))}; 'none' = PD alone)")
    run.add_argument("--map-resolution", type=float, default=None, help="GP-CBF map/value grid spacing in m (default: the paper preset, 0.1)")
    run.add_argument("--out", default="runs", help="output directory for the plot, JSON record and states")
    run.add_argument("--lidar-beams", type=int, default=360)
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    run.add_argument("--video", default=None, metavar="OUT.gif|OUT.mp4",
                     help="also save a video of the episode with the certified safe set drawn (.mp4 needs imageio-ffmpeg)")
    run.add_argument("--video-every", type=int, default=8, help="control steps per video frame (default 8: 5 frames per sim second)")
    run.add_argument("--policy", default=None, help="a saved SB3 policy (.zip) to drive the episode instead of the PD controller, behind --method's filter")
    run.set_defaults(func=_cmd_run)
    for module in EXTRA_COMMAND_MODULES:
        # Each feature area adds its own subcommands (``add_subcommands(sub)``) so the CLI
        # grows without every feature editing this file. Modules not written yet are skipped;
        # a module that exists but fails to import raises as usual.
        if _module_exists(module):
            importlib.import_module(module).add_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        argv = ["run"]  # the main job: `gpcbf-gym` alone runs the default episode
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "method", None) is not None and args.method not in METHODS:
        parser.error(f"unknown --method {args.method!r}; available: {', '.join(sorted(METHODS))}")
    return run_command(f"gpcbf-gym {args.command}", args.func, args)


def run_command(prog: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``func(args)``, with bad input (a malformed world file, an unknown config key, a bad value:
    ``ValueError``/``TypeError``) reported in one line and exit status 2 instead of a traceback.
    ``GPCBF_DEBUG=1`` re-raises, for a bug rather than bad input."""
    try:
        return func(args)
    except (ValueError, TypeError) as exc:
        if os.environ.get("GPCBF_DEBUG"):
            raise
        import traceback

        frame = traceback.extract_tb(exc.__traceback__)[-1]  # where it was raised, for a bug report
        print(f"{prog}: error: {type(exc).__name__}: {exc}\n(raised at {Path(frame.filename).name}:{frame.lineno}; "
              "set GPCBF_DEBUG=1 for the traceback)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
