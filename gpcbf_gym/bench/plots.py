"""The paper's figures from episode records (``runner.run_spec``), and episode videos.

- :func:`fig2_trajectories` (Fig. 2): one panel per chosen goal — every method's trajectory up to
  the moment it reached that goal (all of it if it never did), over the safe set certified by
  one method (GP-CBF by default) at that moment.
- :func:`fig3_safety` (Fig. 3): top, the ground-truth safety value h*(x) (the Oracle's converged
  CBVF, eq. (18) on the exact SDF) along each executed trajectory (each method's lowest seed),
  minimum per sample interval; bottom, the share of the Oracle's safe set S* that each method
  certifies over time: the mean over seeds and a band of ± one standard deviation.
- :func:`barn_solved`: which BARN worlds each method solved (``bench --barn``): a strip per
  method (and seed) of success / collision / timeout over the worlds, sorted by the clearance
  their narrowest passage leaves, under that clearance.
- :class:`VideoRecorder`: frames of an episode with the certified safe set drawn, saved as GIF
  (pillow) or MP4 (imageio-ffmpeg).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ..certified import certified_xy
from ..methods import METHODS, method_label
from .reference import decode_mask

__all__ = ["fig2_trajectories", "fig3_safety", "coverage_band", "barn_solved", "BARN_OUTCOME_COLORS", "VideoRecorder", "world_of", "draw_mask", "save_trajectory_plot"]


def _color(method: str) -> Optional[str]:
    entry = METHODS.get(method)
    return None if entry is None else entry.color


def world_of(record: dict[str, Any]):
    """The World a record was run in (rebuilt from its spec, goals cut to ``n_goals``)."""
    from .runner import make_spec_env
    from .spec import EpisodeSpec

    env = make_spec_env(EpisodeSpec.from_dict(record["spec"]))
    world = env.unwrapped.world
    env.close()
    return world


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _first_per_method(records: Sequence[dict[str, Any]], figure: str) -> tuple[list[dict[str, Any]], dict[str, dict]]:
    """The successful records, and each method's lowest-seed one (a figure shows one run per method)."""
    records = [r for r in records if "error" not in r]
    if not records:
        raise ValueError(f"{figure} needs at least one successful record")
    first: dict[str, dict] = {}
    for r in sorted(records, key=lambda r: r["seed"]):
        first.setdefault(r["method"], r)
    return records, first


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def draw_mask(ax: Any, mask: np.ndarray, extent: Sequence[float]) -> None:
    """Draw a certified (px, py) mask (green, outlined) on a matplotlib axes, as ``env.render()`` does.

    :param ax: the axes. :param mask: boolean (nx, ny) on nodal points.
    :param extent: ``[xmin, xmax, ymin, ymax]`` of the nodes.
    """
    from ..envs.rendering import draw_safe_set

    draw_safe_set(ax, mask, extent)


def _until(record: dict[str, Any], t_end: Optional[float]) -> tuple[np.ndarray, np.ndarray]:
    s = record["series"]
    t = np.asarray(s["t"], dtype=float)
    keep = np.ones_like(t, bool) if t_end is None else t <= t_end + 1e-9
    return np.asarray(s["x"], float)[keep], np.asarray(s["y"], float)[keep]


def fig2_trajectories(records: Sequence[dict[str, Any]], path: Path, safe_set_method: str = "gpcbf",
                      goals: Optional[Sequence[int]] = None, world=None) -> Path:
    """Fig. 2 for the records of ONE world: a panel per goal count in ``goals``.

    :param records: episode records of one world (one per method; the first seed of each is used).
    :param path: output PNG.
    :param safe_set_method: whose certified set to draw (falls back to any record with snapshots).
    :param goals: goal counts of the panels (default: the snapshots of the safe-set record).
    :param world: the World (default: rebuilt from the first record's spec).
    """
    from ..envs.rendering import draw_world

    records, first = _first_per_method(records, "fig2_trajectories")
    world = world_of(records[0]) if world is None else world
    safe_rec = first.get(safe_set_method) or next(
        (r for r in first.values() if any(s.get("mask") for s in r.get("snapshots", []))), None)
    snaps = {s["goals_reached"]: s for s in (safe_rec or {}).get("snapshots", [])}
    n = len(world.goals)
    panels = list(goals) if goals is not None else sorted(k for k in snaps if k > 0) or [max(snaps, default=0)]
    panels = [n if g == -1 else int(g) for g in panels]
    cols = min(4, len(panels))
    rows = int(np.ceil(len(panels) / cols))
    w, h = world.size
    panel_w = 3.6
    fig = _figure(panel_w * cols, rows * max(2.5, panel_w * h / w) + 0.6)
    for k, g in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1)
        draw_world(ax, world, goals_reached=g, goal_index=min(g, n - 1), label_goals=n <= 12)
        snap = snaps.get(g)
        if snap is None and safe_rec is not None and g >= safe_rec["goals_reached"]:
            snap = safe_rec["snapshots"][-1]  # it never got there: its final safe set
        if snap is not None and snap.get("mask"):
            draw_mask(ax, decode_mask(snap["mask"]), snap["extent"])
        for m, r in first.items():
            times = r.get("goal_times_s", [])
            t_end = times[g - 1] if 0 < g <= len(times) else None
            x, y = _until(r, t_end)
            ax.plot(x, y, "-", lw=1.1, color=_color(m), label=method_label(m), zorder=3)
            if len(x) and r["collisions"] and t_end is None:
                ax.plot(x[-1], y[-1], "x", color=_color(m) or "k", ms=7, mew=2, zorder=4)
        t_safe = f", {method_label(safe_rec['method'])} safe set at t = {snap['t']:.0f} s" if snap is not None and safe_rec else ""
        ax.set_title(f"after goal {g}{t_safe}", fontsize=8)
        ax.tick_params(labelsize=7)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(7, len(labels)), fontsize=8, frameon=False)
    fig.suptitle(f"{world.name}: trajectories (× = collision)\ngreen: certified safe set (some heading, v = v_min)", fontsize=8)
    fig.tight_layout(rect=(0, 0.06, 1, 0.93))
    return _save(fig, path)


def coverage_band(records: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The certified share of S* over the seeds of ONE method: ``(t, mean, std, n)`` on the
    sample times of the longest episode; at each time only the episodes still running (and with
    a coverage value there) count, std is the sample std (0 where n < 2).

    :param records: the method's records (one per seed) with ``certified``.
    """
    series = []
    for r in records:
        c = r.get("certified") or {}
        t = np.asarray(c.get("t", []), float)
        cov = np.array([np.nan if v is None else v for v in c.get("coverage", [])], float)
        series.append((t, cov))
    if not series or max(len(t) for t, _ in series) == 0:
        empty = np.zeros(0)
        return empty, empty, empty, empty
    t_ref = max(series, key=lambda tc: len(tc[0]))[0]
    table = np.full((len(series), len(t_ref)), np.nan)
    for k, (t, cov) in enumerate(series):
        # the samples sit on one grid of fraction_dt (plus each episode's last step): match by time
        idx = np.searchsorted(t_ref, t - 1e-6)
        ok = (idx < len(t_ref)) & (np.abs(t_ref[np.minimum(idx, len(t_ref) - 1)] - t) < 1e-3)
        table[k, idx[ok]] = cov[ok]
    n = np.sum(np.isfinite(table), axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.where(n > 0, np.nansum(table, axis=0) / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(table), table - mean, 0.0)
        std = np.where(n > 1, np.sqrt(np.sum(dev ** 2, axis=0) / np.maximum(n - 1, 1)), 0.0)
    return t_ref, mean, std, n


def fig3_safety(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """Fig. 3 for the records of ONE world: h*(x) along the trajectory (each method's lowest
    seed), and the certified share of the Oracle's safe set over time (mean over seeds, band
    ± one standard deviation, :func:`coverage_band`).

    :param records: episode records of one world.
    :param path: output PNG.
    """
    from ..policies import DEFAULT_POLICY, policy_label

    records, first = _first_per_method(records, "fig3_safety")
    by_row: dict[tuple[str, str], list] = {}
    for r in records:
        by_row.setdefault((r["method"], str(r.get("policy") or DEFAULT_POLICY)), []).append(r)
    fig = _figure(7.0, 5.2)
    top = fig.add_subplot(2, 1, 1)
    bottom = fig.add_subplot(2, 1, 2, sharex=top)
    for m, r in first.items():
        s = r["series"]
        t = np.asarray(s["t"], float)
        ht = np.array([np.nan if v is None else v for v in s["h_true"]], float)
        if np.isfinite(ht).any():
            top.plot(t, ht, lw=1.0, color=_color(m), label=method_label(m))
    for (m, policy), rs in by_row.items():
        t, mean, std, n = coverage_band(rs)
        if np.isfinite(mean).any():
            seeds = len(rs)
            label = method_label(m) + ("" if policy == DEFAULT_POLICY else f" + {policy_label(policy)}")
            line, = bottom.plot(t, mean, lw=1.2, color=_color(m) if policy == DEFAULT_POLICY else None,
                                ls="-" if policy == DEFAULT_POLICY else "--",
                                label=label + (f" ({seeds} seeds)" if seeds > 1 else ""))
            if seeds > 1:
                bottom.fill_between(t, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1),
                                    color=line.get_color(), alpha=0.2, lw=0)
    top.axhline(0.0, color="k", lw=0.8, ls="--")
    top.set_ylabel("h*(x) [m]")
    top.set_title(f"{records[0]['world']}: ground-truth safety value along the trajectory"
                  " (< 0: unsafe; −v_min while accelerating from rest)", fontsize=8)
    top.legend(fontsize=7, ncol=3)
    bottom.set_ylim(-0.02, 1.05)
    bottom.set_ylabel("certified share of S*")
    bottom.set_xlabel("simulated time [s]")
    bottom.set_title("|{h ≥ 0} ∩ S*| / |S*|, S* = Oracle's converged safe set on the same grid;"
                     " mean over seeds, band ± 1 std", fontsize=8)
    if bottom.get_legend_handles_labels()[0]:
        bottom.legend(fontsize=7, ncol=3)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _save(fig, path)


#: The colours of :func:`barn_solved`'s outcomes (and of a world a row did not run).
BARN_OUTCOME_COLORS: dict[str, str] = {"success": "#2ca02c", "collision": "#d62728", "timeout": "#b0b0b0",
                                       "not run": "#ffffff"}


_BARN_SPARE_AXIS_M = 0.4


def barn_solved(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """Which BARN worlds each method solved: one strip per (method, policy) — per seed too when
    there are several — with a cell per world coloured by its outcome (success, collision,
    timeout), the worlds sorted by the clearance their narrowest passage leaves the robot (the
    top panel; dotted lines at the table's bin edges), narrowest first.

    :param records: episode records with ``barn_index`` (``bench --barn``); failed runs are left out.
    :param path: output PNG.
    :raises ValueError: no finished BARN record.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from ..policies import DEFAULT_POLICY
    from ..worlds import JACKAL_RADIUS
    from ..worlds.barn import barn_widest_radius
    from .tables import BARN_SPARE_BINS, _barn_outcome, _row_label

    records = [r for r in records if "error" not in r and r.get("barn_index") is not None]
    if not records:
        raise ValueError("barn_solved needs at least one finished BARN record")
    worlds = sorted({int(r["barn_index"]) for r in records}, key=lambda i: (barn_widest_radius(i), i))
    column = {w: k for k, w in enumerate(worlds)}
    seeds = sorted({r["seed"] for r in records}, key=str)
    rows: dict[tuple, dict[int, str]] = {}
    order = [m for m in METHODS if any(r["method"] == m for r in records)] + sorted(
        {r["method"] for r in records if r["method"] not in METHODS})
    for m in order:
        for r in sorted((r for r in records if r["method"] == m), key=lambda r: (str(r.get("policy")), str(r["seed"]))):
            policy = str(r.get("policy") or DEFAULT_POLICY)
            key = (m, policy, r["seed"] if len(seeds) > 1 else None)
            rows.setdefault(key, {})[int(r["barn_index"])] = _barn_outcome(r)
    names = list(BARN_OUTCOME_COLORS)
    grid = np.full((len(rows), len(worlds)), names.index("not run"))
    labels = []
    for i, ((m, policy, seed), outcomes) in enumerate(rows.items()):
        for w, outcome in outcomes.items():
            grid[i, column[w]] = names.index(outcome)
        solved = sum(o == "success" for o in outcomes.values())
        labels.append(_row_label(m, policy) + ("" if seed is None else f", seed {seed}") + f": {solved}/{len(outcomes)}")
    spare = np.array([barn_widest_radius(w) - JACKAL_RADIUS for w in worlds])
    fig = _figure(min(16.0, max(7.0, 0.045 * len(worlds) + 3.5)), 2.4 + 0.3 * len(rows))
    fig.set_layout_engine("constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[1.0, max(1.0, 0.4 * len(rows))])
    x = np.arange(len(worlds))
    top.bar(x, spare, width=1.0, color="#4c72b0")
    for edge in BARN_SPARE_BINS:
        top.axhline(edge, color="k", lw=0.6, ls=":")
    # the bins are all below 0.15 m: a few very open worlds would flatten them, so the axis stops at 0.4 m
    clipped = float(spare.max()) > _BARN_SPARE_AXIS_M
    top.set_ylim(min(0.0, float(spare.min())), _BARN_SPARE_AXIS_M if clipped else max(0.2, 1.05 * float(spare.max())))
    top.set_ylabel("spare (m)", fontsize=7)
    top.set_title("BARN: outcome per world; worlds sorted by the clearance their narrowest passage leaves"
                  f"\n(widest crossing disk − robot radius {JACKAL_RADIUS:.3f} m; dotted: the table's bins"
                  + (f"; axis cut at {_BARN_SPARE_AXIS_M:g} m" if clipped else "") + ")", fontsize=8)
    top.tick_params(labelbottom=False, labelsize=7)
    top.grid(alpha=0.3, axis="y")
    bottom.imshow(grid, aspect="auto", interpolation="nearest", cmap=ListedColormap([BARN_OUTCOME_COLORS[n] for n in names]),
                  vmin=-0.5, vmax=len(names) - 0.5, extent=(-0.5, len(worlds) - 0.5, len(rows) - 0.5, -0.5))
    bottom.set_yticks(range(len(rows)))
    bottom.set_yticklabels(labels, fontsize=7)
    step = max(1, int(np.ceil(len(worlds) / 50)))
    bottom.set_xticks(x[::step])
    bottom.set_xticklabels([str(w) for w in worlds[::step]], rotation=90, fontsize=6)
    bottom.set_xlabel("BARN world index (narrowest passage first)", fontsize=7)
    present = [n for n in names if n != "not run" or np.any(grid == names.index("not run"))]
    fig.legend(handles=[Patch(facecolor=BARN_OUTCOME_COLORS[n], edgecolor="k", lw=0.5, label=n) for n in present],
               fontsize=7, ncol=len(present), loc="outside lower center", frameon=False)
    return _save(fig, path)


class VideoRecorder:
    """Collects frames of an episode (the filtered env's ``render()`` picture: world, path, LiDAR
    hits, robot, the certified safe set at the robot's speed, h and the u_nom / u_safe previews)
    and writes them as ``.gif`` (pillow) or ``.mp4`` (imageio-ffmpeg).

    Use as ``runner.run_spec(spec, on_step=rec)``; every ``every`` control steps one frame.

    :param path: output file; its suffix picks the format.
    :param every: control steps between frames (40 = one frame per simulated second).
    :param fps: playback frame rate.
    :param size_px: frame width in pixels.
    """

    def __init__(self, path: Path, every: int = 8, fps: int = 20, size_px: int = 480) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise ValueError(f"video must end in .gif or .mp4, got {self.path.name!r}")
        if suffix == ".mp4":
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError as exc:
                from gymnasium.error import DependencyNotInstalled

                raise DependencyNotInstalled(
                    "MP4 output needs imageio-ffmpeg: pip install imageio-ffmpeg (or write a .gif instead)") from exc
        if every < 1 or fps < 1:
            raise ValueError(f"every and fps must be >= 1, got {every}, {fps}")
        self.every, self.fps, self.size_px = int(every), int(fps), int(size_px)
        self.frames: list[np.ndarray] = []
        self._overlay = None

    def __call__(self, wrapped, info: dict, step: int) -> None:
        done = info["goals_reached"] == info["goals_total"]
        if step % self.every and not done:
            return
        self.frames.append(self._draw(wrapped, info))

    def _draw(self, wrapped, info: dict) -> np.ndarray:
        # the filtered env's own render() picture, so a video and RecordVideo show the same
        from ..wrappers.filter_wrapper import filter_barrier
        from ..wrappers.rendering import FilterOverlay

        if self._overlay is None:
            self._overlay = FilterOverlay(wrapped.unwrapped.world, size_px=self.size_px)
        return self._overlay.draw(wrapped, info, filter_barrier(wrapped))

    def save(self) -> Path:
        """Write the collected frames; returns the path."""
        if not self.frames:
            raise RuntimeError("no frames recorded")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            from PIL import Image

            imgs = [Image.fromarray(f).convert("P", palette=Image.ADAPTIVE, colors=64) for f in self.frames]
            imgs[0].save(self.path, save_all=True, append_images=imgs[1:], duration=int(1000 / self.fps), loop=0)
        else:
            import imageio.v2 as imageio

            with imageio.get_writer(self.path, fps=self.fps) as w:
                for f in self.frames:
                    w.append_data(f)
        return self.path


def save_trajectory_plot(world: Any, traj: np.ndarray, record: dict[str, Any], path: Path, barrier: Any = None) -> Path:
    """Map, goals and the driven path (coloured by speed) as a PNG; with ``barrier``, the
    certified safe set (green) under it.

    :param world: the World. :param traj: states (T, 4). :param record: the episode record
        (``world``, ``method``, ``seed``, ``goals_reached``, ``goals_total``, ``collisions``,
        ``min_clearance_m``; ``interventions`` if any; ``footprint``, the robot's
        :meth:`~gpcbf_gym.footprint.Footprint.to_dict` where it is not the disk: the shape drawn
        at the final state). :param path: the PNG.
    :param barrier: the filter's barrier (its final certified set is drawn).
    """
    from ..envs.rendering import draw_robot, draw_world

    w, h = world.size
    fig = _figure(6.0, max(3.0, 6.0 * h / w))
    fig.set_dpi(120)
    ax = fig.add_subplot(1, 1, 1)
    draw_world(ax, world, goals_reached=record["goals_reached"], goal_index=min(record["goals_reached"], len(world.goals) - 1))
    safe = certified_xy(barrier) if barrier is not None else None
    if safe is not None:
        xs, ys, mask = safe
        draw_mask(ax, mask, [xs[0], xs[-1], ys[0], ys[-1]])
    sc = ax.scatter(traj[:, 0], traj[:, 1], c=traj[:, 3], s=2, cmap="viridis", vmin=0.0, vmax=1.0, zorder=3)
    fig.colorbar(sc, ax=ax, label="v [m/s]", shrink=0.8)
    draw_robot(ax, traj[-1], footprint=record.get("footprint"))
    ax.set_title(
        f"{record['world']} · {record['method']} · seed {record['seed']}: goals {record['goals_reached']}/{record['goals_total']},"
        f" collisions {record['collisions']}, min clearance {record['min_clearance_m']:.2f} m"
        + (f", interventions {record['interventions']}" if record.get("interventions") else "")
        + ("\ngreen: certified safe set (h ≥ 0 for some heading at v = v_min)" if safe is not None else ""),
        fontsize=8,
    )
    fig.tight_layout()
    return _save(fig, path)
