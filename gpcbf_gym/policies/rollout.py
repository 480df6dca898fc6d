"""The planner's local planner: unicycle rollouts scored along the global path, on the scan's
clearance and, behind a filter, on the filter's own h.

Each call rolls the robot forward from its state under every candidate input (``n_accel``
accelerations × ``n_omega`` turn rates across the input box), held for ``hold_s`` and then
braking at full deceleration with the same turn rate until it stops (at most ``brake_s``). A
rollout is admissible when the robot disk keeps ``clearance_min`` from every obstacle point
along all of it, the braking tail included, and, with a filter's barrier, when h keeps above
the filter's own decay bound h(now)·exp(−γt) while the input is held and in the safe set on
the tail (which brakes to the barrier's speed floor): the filter would let the robot drive
it. Among the admissible rollouts the best scores highest on

    w_progress · (progress along the path) − w_lateral · (distance from the path)
    − w_heading · |heading error to the path ahead| + w_speed · v / v_max
    − w_clearance · clearance shortfall − w_h · h shortfall,

the first four read at the end of the hold, the clearance shortfall (below ``clearance_band``)
over the whole rollout and the h shortfall (below ``h_band``) over the hold. When none is
admissible the one that violates least is taken (the largest worst margin), so the robot turns
away from what it is closest to; a filter then does the rest.

Pure numpy; the filter's h comes from its value grid, read at every rollout state at once
(:meth:`~gpcbf_gym.reachability.grid.StateGrid.interpolate`).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["RolloutPlanner"]


class RolloutPlanner:
    """The candidate inputs and their rollouts for one robot (see the module docstring).

    :param u_lo: the input box's lower corner [a, ω] (a < 0: the braking deceleration).
    :param u_hi: its upper corner.
    :param v_max: the robot's top speed, m/s (speeds are kept in [0, v_max]).
    :param radius: the robot disk's radius, m.
    :param config: the :class:`~gpcbf_gym.policies.PlannerConfig` (its ``rollout_*`` fields).
    """

    def __init__(self, u_lo: np.ndarray, u_hi: np.ndarray, v_max: float, radius: float, config) -> None:
        c = config
        self.config = c
        self.radius = float(radius)
        self.v_max = float(v_max)
        accels = np.linspace(float(u_lo[0]), float(u_hi[0]), c.rollout_accels)
        omegas = np.linspace(float(u_lo[1]), float(u_hi[1]), c.rollout_omegas)
        a, w = np.meshgrid(accels, omegas, indexing="ij")
        self.inputs = np.stack([a.ravel(), w.ravel()], axis=1)  # (C, 2)
        self.brake = float(u_lo[0])
        self.dt = float(c.rollout_step_s)
        self.n_hold = max(1, int(round(c.rollout_hold_s / self.dt)))
        self.n_brake = max(1, int(round(c.rollout_brake_s / self.dt)))

    def rollouts(self, state: np.ndarray, v_floor: float = 0.0) -> np.ndarray:
        """States (C, n_hold + n_brake, 4) after each step of every candidate's rollout
        (midpoint heading per step, speed clamped to [0, v_max]; the braking tail stops at
        ``v_floor``, a barrier's speed floor, and goes on at that speed)."""
        C = len(self.inputs)
        n = self.n_hold + self.n_brake
        out = np.empty((C, n, 4))
        x = np.full(C, float(state[0]))
        y = np.full(C, float(state[1]))
        th = np.full(C, float(state[2]))
        v = np.full(C, min(max(float(state[3]), 0.0), self.v_max))
        acc, om = self.inputs[:, 0], self.inputs[:, 1]
        dt = self.dt
        for k in range(n):
            if k < self.n_hold:
                v1 = np.clip(v + acc * dt, 0.0, self.v_max)
            else:
                v1 = np.maximum(np.clip(v + self.brake * dt, 0.0, self.v_max), np.minimum(v, v_floor))
            vm = 0.5 * (v + v1)
            tm = th + 0.5 * om * dt
            x = x + vm * np.cos(tm) * dt
            y = y + vm * np.sin(tm) * dt
            th = th + om * dt
            v = v1
            out[:, k, 0], out[:, k, 1], out[:, k, 2], out[:, k, 3] = x, y, th, v
        out[:, :, 2] = (out[:, :, 2] + math.pi) % (2.0 * math.pi) - math.pi
        return out

    def choose(self, state: np.ndarray, obstacles: Optional[cKDTree], path: np.ndarray, path_s: np.ndarray,
               index: int, h_of=None, v_floor: float = 0.0, gamma: float = 0.0,
               v_cap: float = math.inf) -> tuple[np.ndarray, dict]:
        """The best candidate input [a, ω] and what it scored.

        :param state: [px, py, θ, v].
        :param obstacles: a KD-tree of obstacle points (None: none seen).
        :param path: the global path's points (P, 2), P ≥ 2, from the robot on.
        :param path_s: their arc lengths (P,).
        :param index: the path point nearest the robot.
        :param h_of: ``h_of(states (..., 4)) -> h (...)``, the filter's barrier, or None.
        :param v_floor: the braking tails slow down to this speed, not below (a barrier's speed
            floor: below it h < 0), m/s.
        :param gamma: the filter's decay rate γ: while a rollout holds its input, h must stay
            above ``rollout_h_decay_share`` · h(now) · exp(−γt) (the filter's ḣ ≥ −γh), 1/s.
        :param v_cap: the largest speed wanted at the end of the hold, m/s (careful driving).
        :returns: the input and ``{"admissible": count, "clearance": worst, "h": worst or None}``.
        """
        c = self.config
        state = np.asarray(state, dtype=float)
        if state.shape[0] < 4 or not np.all(np.isfinite(state[:4])):
            raise ValueError(f"RolloutPlanner.choose: the state must be 4 finite numbers [px, py, θ, v], got {state}")
        if len(path) < 2:
            raise ValueError(f"RolloutPlanner.choose: the path needs at least 2 points, got {len(path)}")
        if not 0 <= int(index) < len(path):
            raise ValueError(f"RolloutPlanner.choose: index {index} is not a point of the {len(path)}-point path")
        traj = self.rollouts(state, v_floor)
        C, n, _ = traj.shape
        xy = traj[:, :, :2].reshape(-1, 2)
        # clearance of the robot disk along every rollout, the braking tail included
        if obstacles is None or obstacles.n == 0:
            clear = np.full(C, math.inf)
        else:
            d, _ = obstacles.query(xy, k=1, distance_upper_bound=c.rollout_clearance_band + self.radius + 1.0)
            clear = (np.minimum(d, 1e3) - self.radius).reshape(C, n).min(axis=1)
        margin = clear - c.rollout_clearance_min
        h_worst = None
        if h_of is not None:
            # the hold against the filter's decay bound; the braking tail only in the safe set
            h = np.asarray(h_of(traj), dtype=float).reshape(C, n)
            h0 = float(np.asarray(h_of(np.asarray(state, dtype=float)[None, :4]))[0])
            t = self.dt * np.arange(1, self.n_hold + 1)
            bound = c.rollout_h_decay_share * h0 * np.exp(-gamma * t) if h0 > 0.0 else np.full(self.n_hold, h0)
            hold = h[:, :self.n_hold]
            h_worst = hold.min(axis=1)
            margin = np.minimum(margin, np.min(hold - np.maximum(bound, c.rollout_h_min)[None, :], axis=1))
            margin = np.minimum(margin, h[:, self.n_hold:].min(axis=1) - c.rollout_h_min + 1e-6)
        end = traj[:, self.n_hold - 1]
        # progress and lateral offset of the hold's end, projected on the path near the robot
        lo = min(max(index - 1, 0), len(path) - 2)
        hi = max(min(len(path), index + c.rollout_path_window), lo + 2)
        seg_a, seg_b, s_a = path[lo:hi - 1], path[lo + 1:hi], path_s[lo:hi - 1]
        ab = seg_b - seg_a
        L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
        rel = end[:, None, :2] - seg_a[None]
        t = np.clip(np.sum(rel * ab[None], axis=2) / L2[None], 0.0, 1.0)
        foot = seg_a[None] + t[..., None] * ab[None]
        dist = np.linalg.norm(end[:, None, :2] - foot, axis=2)
        k = np.argmin(dist, axis=1)
        rows = np.arange(C)
        lateral = dist[rows, k]
        s_end = s_a[k] + t[rows, k] * np.sqrt(L2[k])
        s_robot = float(path_s[index])
        progress = s_end - s_robot
        # heading error to the path point ``rollout_heading_ahead`` m past the projection
        s_ahead = np.minimum(s_end + c.rollout_heading_ahead, path_s[-1])
        j = np.clip(np.searchsorted(path_s, s_ahead), 1, len(path) - 1)
        w = np.clip((s_ahead - path_s[j - 1]) / np.maximum(path_s[j] - path_s[j - 1], 1e-12), 0.0, 1.0)
        target = path[j - 1] + w[:, None] * (path[j] - path[j - 1])
        to = target - end[:, :2]
        far = np.hypot(to[:, 0], to[:, 1]) > 1e-3
        bearing = np.arctan2(to[:, 1], to[:, 0]) - end[:, 2]
        bearing = np.where(far, np.abs((bearing + math.pi) % (2.0 * math.pi) - math.pi), 0.0)
        score = (c.rollout_w_progress * progress - c.rollout_w_lateral * lateral - c.rollout_w_heading * bearing
                 + c.rollout_w_speed * end[:, 3] / max(self.v_max, 1e-9))
        score -= c.rollout_w_clearance * np.clip(1.0 - clear / c.rollout_clearance_band, 0.0, 1.0)
        if h_worst is not None:
            score -= c.rollout_w_h * np.clip(1.0 - h_worst / c.rollout_h_band, 0.0, 1.0)
        score = np.where(end[:, 3] > v_cap + 1e-9, score - 10.0 * (end[:, 3] - v_cap), score)
        ok = margin >= 0.0
        if ok.any():
            best = int(np.argmax(np.where(ok, score, -np.inf)))
        else:
            best = int(np.argmax(margin + 1e-3 * score))  # the least violation; the score breaks ties
        info = {"admissible": int(ok.sum()), "clearance": float(clear[best]),
                "h": None if h_worst is None else float(h_worst[best])}
        return self.inputs[best].copy(), info
