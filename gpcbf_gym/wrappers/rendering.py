"""What a safety filter draws over the env's frame: the certified safe set, h and the correction.

One drawing serves ``SafetyFilterWrapper.render()`` (and so ``gymnasium.wrappers.RecordVideo``)
and ``gpcbf-gym run --video`` (:class:`gpcbf_gym.bench.plots.VideoRecorder`), so both give the
same picture:

- green: the (px, py) positions certified safe at some heading at the robot's speed, i.e.
  max over θ of h(px, py, θ, v) ≥ 0 on the barrier's grid, with v the speed node nearest the
  robot's speed and at least v_min (below v_min, h ≤ v − v_min < 0 everywhere, eq. (19)'s
  deadlock-mitigation floor, so the slowest certified speed is drawn instead);
- h(x) at the robot, in the title;
- the correction: the motion the nominal input u_nom would give over the next
  :data:`PREVIEW_S` seconds (dashed orange) against the one of the filtered u_safe (solid blue),
  both held constant from the current state (``dynamics.exact_step``).
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from ..barriers.base import Barrier
from ..envs.rendering import NavRenderer, draw_motion, draw_safe_set
from ..footprint import Footprint

__all__ = ["PREVIEW_S", "safe_set_at_speed", "preview_path", "draw_filter", "FilterOverlay"]

#: seconds of motion drawn for u_nom and u_safe: long enough to see a turn or a brake at 1 m/s
PREVIEW_S = 1.5
_NOMINAL = "#ff7f0e"
_SAFE = "#1f3fbf"


def safe_set_at_speed(barrier: Barrier, v: float) -> Optional[tuple[np.ndarray, list[float], float]]:
    """``(mask, extent, v_drawn)``: the (px, py) nodes certified at some heading at speed
    ``v_drawn`` (the barrier's speed node nearest ``max(v, v_min)``, at least v_min), and the nodal
    extent ``[xmin, xmax, ymin, ymax]``; None for a barrier without a value grid
    (``has_value_grid``) or without values yet (before reset).

    :param barrier: a 4-D value function on ``barrier.grid`` (``RefinedBarrier``), or a 2-D one on
        ``barrier.grid2d`` (``SDFBarrier``: h = min(ℓ_sdf, v − v_min), safe where ℓ_sdf ≥ 0 at v ≥ v_min).
    :param v: the robot's speed, m/s.
    """
    if not barrier.has_value_grid:
        return None
    try:
        h = np.asarray(barrier.values)
    except (RuntimeError, ValueError):
        return None
    v_min = float(barrier.v_min)
    v_at = max(float(v), v_min)
    if h.ndim == 2 and barrier.grid2d is not None:
        g = barrier.grid2d
        xs, ys, mask = g.xs, g.ys, h >= 0.0
    elif h.ndim == 4 and barrier.grid is not None:
        xs, ys, vs = (np.asarray(c) for c in barrier.grid.coordinate_vectors[:2] + barrier.grid.coordinate_vectors[3:4])
        iv = int(np.argmin(np.abs(vs - v_at)))
        if vs[iv] < v_min - 1e-9:  # the nearest node lies below the floor: the next one up
            iv = min(iv + 1, len(vs) - 1)
        v_at = float(vs[iv])
        mask = h[:, :, :, iv].max(axis=2) >= 0.0
    else:
        return None
    return mask, [float(xs[0]), float(xs[-1]), float(ys[0]), float(ys[-1])], v_at


def preview_path(dynamics: Any, state: np.ndarray, u: np.ndarray, horizon: float = PREVIEW_S, n: int = 12) -> np.ndarray:
    """Positions (n + 1, 2) over ``horizon`` s under the constant input ``u`` from ``state``.

    :param dynamics: the robot model (``exact_step(x, u, dt)``).
    :param state: [px, py, θ, v]. :param u: the input in physical units.
    :param horizon: seconds. :param n: segments.
    """
    x = np.asarray(state, dtype=float)
    pts = [x[:2].copy()]
    for _ in range(n):
        x = dynamics.exact_step(x, u, horizon / n)
        pts.append(x[:2].copy())
    return np.asarray(pts)


def draw_filter(ax, barrier: Optional[Barrier], dynamics: Any, info: dict) -> str:
    """Draw the safe set at the robot's speed and the u_nom / u_safe previews on ``ax``; returns
    the title text (h at the robot, the speed drawn, whether the filter changed the input).

    :param barrier: the filter's value function (or None: nothing drawn but the record's h).
    :param dynamics: the robot model, for the previews.
    :param info: the env's info with ``state`` and, after a step, ``info["safety_filter"]``.
    """
    state = np.asarray(info["state"], dtype=float)
    sf = info.get("safety_filter") or {}
    parts = []
    got = safe_set_at_speed(barrier, float(state[3])) if barrier is not None else None
    if got is not None:
        mask, extent, v_at = got
        draw_safe_set(ax, mask, extent)
        parts.append(f"green: safe at v = {v_at:.2f} m/s")
    if sf.get("h") is not None:
        parts.insert(0, f"h = {float(sf['h']):+.2f}")
    u_nom, u_safe = sf.get("u_nom"), sf.get("u_safe")
    if u_nom is not None and u_safe is not None and np.all(np.isfinite(u_nom)):
        draw_motion(ax, preview_path(dynamics, state, np.asarray(u_nom, float)), _NOMINAL, "u_nom", dashed=True)
        draw_motion(ax, preview_path(dynamics, state, np.asarray(u_safe, float)), _SAFE, "u_safe")
        ax.legend(loc="upper right", fontsize=6, framealpha=0.7)
    if sf.get("fallback"):
        parts.append("[fallback]")
    elif sf.get("intervened"):
        parts.append("[filter active]")
    return ("\n" + "   ".join(parts)) if parts else ""


class FilterOverlay:
    """Frames of a (filtered) env: the env's scene (:class:`NavRenderer`, the robot drawn as the
    env's ``footprint``) with :func:`draw_filter` over it.

    :param world: the env's world. :param human: show a window instead of only returning arrays.
    :param fps: the human-mode frame rate. :param size_px: frame width in pixels.
    """

    def __init__(self, world: Any, human: bool = False, fps: int = 40, size_px: int = 480) -> None:
        self.renderer = NavRenderer(world, human=human, fps=fps, size_px=size_px)

    def draw(self, env: Any, info: dict, barrier: Optional[Barrier] = None) -> np.ndarray:
        """The frame of ``env`` (a NavEnv, filtered or not) for its latest ``info``, RGB uint8.

        :param env: the env. :param info: its latest info.
        :param barrier: the filter's barrier (``SafetyFilterWrapper.barrier``, or
            :func:`~gpcbf_gym.wrappers.filter_wrapper.filter_barrier` of a wrapped env); None for an
            unfiltered env: the scene alone.
        """
        base = env.unwrapped
        self.renderer.footprint = Footprint.parse(getattr(base, "footprint", None))
        trajectory = getattr(base, "trajectory", None)  # not part of RobotEnv: an env may keep none
        state = np.asarray(info["state"], dtype=float)
        if trajectory is None or len(trajectory) == 0:
            trajectory = state[None, :2]
        overlay = None
        if barrier is not None:
            def overlay(ax):
                return draw_filter(ax, barrier, base.dynamics, info)
        return self.renderer.draw(state=state, scan=info.get("scan") or {}, goal_index=int(info["goal_index"]),
                                  goals_reached=int(info["goals_reached"]), trajectory=np.asarray(trajectory),
                                  sim_time=float(info["sim_time"]), overlay=overlay)

    def close(self) -> None:
        self.renderer.close()
