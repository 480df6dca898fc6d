"""Drawing a ``World`` and a robot with matplotlib: env frames (``rgb_array``/``human``) and plots.

Matplotlib rather than pygame because it is already a runtime dependency (the CLI's plots) and
the same ``draw_world`` serves both the live view and the saved figures.
"""
from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..footprint import Footprint, FootprintSpec
from ..worlds.world import World

__all__ = ["draw_world", "draw_robot", "draw_safe_set", "draw_motion", "NavRenderer"]

_OBSTACLE = "#4a4a4a"
_GOAL = "#1f9e3a"
_GOAL_DONE = "#9ecfa8"
_SAFE_FILL = "#7fd17f"
_SAFE_EDGE = "#2e8b2e"


def draw_world(ax, world: World, goals_reached: int = 0, goal_index: int = 0, label_goals: bool = True) -> None:
    """Walls, obstacles and numbered goals on a matplotlib axis (equal aspect, world bounds)."""
    import matplotlib.patches as mpatches

    xmin, ymin, xmax, ymax = world.bounds
    ax.add_patch(mpatches.Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=3, ec=_OBSTACLE))
    for ob in world.obstacles:
        ax.add_patch(ob.patch(fc=_OBSTACLE, ec="none"))
    for i, g in enumerate(world.goals):
        done = i < goals_reached
        current = i == goal_index and not done
        ax.add_patch(mpatches.Circle(g, world.goal_radius, fc=_GOAL_DONE if done else _GOAL, ec="k" if current else "none", lw=1.5, alpha=0.9))
        if label_goals:
            ax.annotate(str(i + 1), g, ha="center", va="center", fontsize=7, color="w", weight="bold")
    pad = 0.02 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_robot(ax, state: np.ndarray, color: str = "#1f5fbf", footprint: FootprintSpec = None) -> None:
    """The robot's footprint at ``state`` and a heading tick from its centre to its front.

    :param footprint: the robot's shape (any spelling :meth:`Footprint.parse` reads; None: the
        disk of radius ``JACKAL_RADIUS``).
    """
    fp = Footprint.parse(footprint)
    px, py, th = float(state[0]), float(state[1]), float(state[2])
    ax.add_patch(fp.patch((px, py, th), fc=color, ec="k", lw=1, alpha=0.85, zorder=5))
    reach = _front_reach(fp)
    ax.plot([px, px + reach * np.cos(th)], [py, py + reach * np.sin(th)], "w-", lw=2, zorder=6)


def _front_reach(footprint: Footprint) -> float:
    """How far the footprint's boundary lies ahead of the body origin along the heading (+x), m."""
    if footprint.is_disk:
        return float(footprint.radius)
    v = np.asarray(footprint.vertices, dtype=float)
    e = np.roll(v, -1, axis=0) - v
    normal = np.stack([e[:, 1], -e[:, 0]], -1)  # outward for a counter-clockwise polygon
    ahead = normal[:, 0] > 0
    return float(np.min(np.sum(normal[ahead] * v[ahead], -1) / normal[ahead, 0]))


def draw_safe_set(ax, mask: np.ndarray, extent: Sequence[float]) -> None:
    """A boolean (px, py) mask on a nodal grid as a filled green region with its boundary.

    :param mask: shape ``(nx, ny)``, True where certified safe.
    :param extent: ``[xmin, xmax, ymin, ymax]`` of the first and last nodes, m.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or min(mask.shape) < 2:
        raise ValueError(f"mask must be a 2-D array of at least 2 x 2 nodes, got shape {mask.shape}")
    xs = np.linspace(extent[0], extent[1], mask.shape[0])
    ys = np.linspace(extent[2], extent[3], mask.shape[1])
    m = mask.T.astype(float)
    ax.contourf(xs, ys, m, levels=[0.5, 1.5], colors=[_SAFE_FILL], alpha=0.45, zorder=1)
    ax.contour(xs, ys, m, levels=[0.5], colors=[_SAFE_EDGE], linewidths=0.7, zorder=1)


def draw_motion(ax, path_xy: np.ndarray, color: str, label: Optional[str] = None, dashed: bool = False) -> None:
    """A predicted motion (positions, shape ``(n, 2)``) as a line ending in an arrowhead; a path
    that does not move (the robot at rest turning in place) draws as a dot."""
    path_xy = np.asarray(path_xy, dtype=float)
    ls = "--" if dashed else "-"
    if len(path_xy) < 2 or np.linalg.norm(path_xy[-1] - path_xy[0]) < 1e-3:
        ax.plot(path_xy[0, 0], path_xy[0, 1], "o", color=color, ms=3, zorder=7, label=label)
        return
    ax.plot(path_xy[:-1, 0], path_xy[:-1, 1], ls, color=color, lw=1.6, zorder=7, label=label)
    ax.annotate("", xy=tuple(path_xy[-1]), xytext=tuple(path_xy[-2]), zorder=7,
                arrowprops=dict(arrowstyle="-|>", color=color, lw=1.6, shrinkA=0, shrinkB=0, mutation_scale=10))


class NavRenderer:
    """Renders env frames; one figure reused across frames.

    :param world: the world to draw.
    :param human: show a window (``plt.pause``) instead of only returning arrays.
    :param fps: the human-mode frame rate.
    :param footprint: the robot's shape drawn at its state (None: the disk of radius
        ``JACKAL_RADIUS``; an env passes its ``env.footprint``).
    """

    def __init__(self, world: World, human: bool = False, fps: int = 40, size_px: int = 480,
                 footprint: FootprintSpec = None) -> None:
        self.world = world
        self.footprint: Footprint = Footprint.parse(footprint)
        self.human = human
        self.fps = fps
        w, h = world.size
        aspect = h / w
        dpi = 100
        if human:
            import matplotlib.pyplot as plt

            self.fig = plt.figure(figsize=(size_px / dpi, size_px * aspect / dpi), dpi=dpi)
            plt.ion()
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size_px / dpi, max(size_px * aspect, 200) / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        # fixed margins (inches), not tight_layout: a frame then depends on what it shows only, not
        # on the frames drawn before it in the same figure (tick choice follows the axes' size)
        fw, fh = self.fig.get_size_inches()
        self.fig.subplots_adjust(left=0.6 / fw, right=1.0 - 0.15 / fw, bottom=0.5 / fh, top=1.0 - 0.55 / fh)
        self.ax = self.fig.add_subplot(1, 1, 1)

    def draw(self, state: np.ndarray, scan: dict[str, Any], goal_index: int, goals_reached: int, trajectory: np.ndarray,
             sim_time: float, overlay: Optional[Callable[[Any], str]] = None) -> np.ndarray:
        """One frame as an RGB array ``(H, W, 3)`` uint8.

        :param overlay: ``overlay(ax) -> str`` draws on top of the scene (e.g. a safety filter's
            safe set and correction) and returns text appended to the title.
        """
        ax = self.ax
        ax.clear()
        draw_world(ax, self.world, goals_reached=goals_reached, goal_index=goal_index)
        if len(trajectory) > 1:
            ax.plot(trajectory[:, 0], trajectory[:, 1], "-", color="#1f5fbf", lw=1.2)
        if scan:
            pts, hit = scan["points"], scan["hit"]
            ax.scatter(pts[hit, 0], pts[hit, 1], s=2, c="#d62728", zorder=4, linewidths=0)
        draw_robot(ax, state, footprint=self.footprint)
        extra = overlay(ax) if overlay is not None else ""
        ax.set_title(f"t = {sim_time:6.2f} s   goals {goals_reached}/{len(self.world.goals)}" + (extra or ""), fontsize=9)
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            import matplotlib.pyplot as plt

            plt.pause(1.0 / self.fps)
        return frame

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.fig = None
