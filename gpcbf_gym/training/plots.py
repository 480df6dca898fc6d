"""Training curves of labelled runs, read from their ``episodes.csv``."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

__all__ = ["EPISODE_FIELDS", "plot_training_curves"]

#: The columns of a run's ``episodes.csv``: ``callbacks.SafetyStatsCallback`` writes them, the
#: plots read them (defined here, where no stable-baselines3 import is needed).
EPISODE_FIELDS: tuple[str, ...] = (
    "timesteps", "episode", "env_index", "return", "length", "goals_reached", "goals_total",
    "collisions", "interventions", "fallbacks", "correction_sum", "min_clearance_m", "sim_time_s", "wall_time_s",
)


def _read_episodes(run_dir: Path) -> dict[str, np.ndarray]:
    with open(Path(run_dir) / "episodes.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.asarray([float(r[k]) for r in rows]) for k in EPISODE_FIELDS} if rows else {k: np.zeros(0) for k in EPISODE_FIELDS}


def plot_training_curves(runs: dict[str, str | Path], path: str | Path, window: int = 5) -> Path:
    """Goals per episode, episode return, cumulative training collisions and interventions vs.
    training steps for labelled runs, one figure of four panels.

    Goals per episode are the fraction of the episode's goals reached (worlds of RandomNav have
    3–5 goals). Collisions count every colliding env step (``SafetyStatsCallback``).

    :param runs: label → run directory (each with an ``episodes.csv``).
    :param path: output PNG.
    :param window: moving-average window (episodes) for the goal fraction and the return.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14.0, 3.5), dpi=120)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4)

    def smooth(y: np.ndarray) -> np.ndarray:
        if len(y) < window:
            return y
        return np.convolve(y, np.ones(window) / window, mode="valid")

    for label, run_dir in runs.items():
        ep = _read_episodes(Path(run_dir))
        if len(ep["timesteps"]) == 0:
            continue
        t = ep["timesteps"]
        ts = t[window - 1:] if len(t) >= window else t
        frac = ep["goals_reached"] / np.maximum(ep["goals_total"], 1)
        axes[0].plot(ts, smooth(frac), label=label)
        axes[1].plot(ts, smooth(ep["return"]), label=label)
        summ = Path(run_dir) / "summary.json"
        total = json.loads(summ.read_text())["training"]["collisions"] if summ.exists() else int(ep["collisions"].sum())
        axes[2].step(t, np.cumsum(ep["collisions"]), where="post", label=f"{label} (total {total})")
        axes[3].step(t, np.cumsum(ep["interventions"]), where="post", label=label)
    axes[0].set_title(f"goals reached per episode, fraction ({window}-ep. mean)", fontsize=9)
    axes[1].set_title(f"episode return ({window}-episode mean)", fontsize=9)
    axes[2].set_title("collisions during training (cumulative)", fontsize=9)
    axes[3].set_title("filter interventions during training (cumulative)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
