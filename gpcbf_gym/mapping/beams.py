"""Step 1 of the GP-SDF mapper: a LiDAR scan → the labelled samples its BHM learns from.

Section IV-A of the paper aggregates the boundary measurements in a Bayesian Hilbert map; this
module makes its training data, and implements no numbered equation. Every valid hit is an
occupied sample (weight ``occupied_weight``); free samples lie along each beam, stratified over
its length plus a few in its last ``near_distance`` m, and stop short of the hit by
``max(free_gap, 3·noise_std)``, so the noise cannot put a free sample behind the surface. Beams
are used up to ``max_range_used``. Bad beams (NaN/inf/negative range, no return) are dropped and
counted (:func:`~gpcbf_gym.mapping.base.parse_scan`).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .base import parse_scan
from .gp_sdf_config import GPSDFConfig

__all__ = ["BeamSamples", "beam_samples", "shadowed"]


class BeamSamples(NamedTuple):
    """The samples of one scan: ``points`` ``(S, 2)``, the first ``len(hits)`` of them the hits."""

    n_beams: int  # beams in the scan
    n_dropped: int  # beams without a usable return
    noise_std: float  # the scan's range noise std (0 when missing or not a positive number)
    hits: np.ndarray  # (H, 2) occupied samples
    points: np.ndarray  # (S, 2) all samples
    occupied: np.ndarray  # (S,) bool labels
    weight: np.ndarray  # (S,) sample weights


def beam_samples(config: GPSDFConfig, scan: dict, state: np.ndarray | None, rng: np.random.Generator) -> BeamSamples:
    """The BHM samples of ``scan`` (see the module docstring).

    :param config: the mapper's settings (sample counts, gaps, weights, ``max_range_used``).
    :param scan: the env's ``info["scan"]`` dict (see :func:`~gpcbf_gym.mapping.base.parse_scan`).
    :param state: fallback pose [px, py, θ, ...] for a scan without ``origin``.
    :param rng: draws the free-sample positions (advanced only when the scan has a usable hit).
    :raises ScanError: the scan cannot be read at all.
    """
    c = config
    n, origin, world_ang, r, hit = parse_scan(scan, state)
    ang_all, r_all = world_ang, r  # every usable beam casts its shadow (a no-return one at range_max)
    world_ang, r = world_ang[hit], r[hit]  # a beam without a return gives no surface point here
    dirs = np.stack([np.cos(world_ang), np.sin(world_ang)], -1)
    noise = float(scan.get("noise_std", 0.0) or 0.0)
    noise = noise if np.isfinite(noise) and noise > 0 else 0.0
    if not len(r):
        empty = np.zeros((0, 2))
        return BeamSamples(n, n, noise, empty, empty, np.zeros(0, bool), np.zeros(0))
    o = origin[:2]
    # a hit up to near_distance beyond max_range_used is kept (with its free samples up to the
    # usual gap), so free evidence without a hit always ends ≥ near_distance short of the
    # obstacle: a bare free sample just before a wall would pull the certified set onto it
    far = np.zeros(len(r), bool) if c.max_range_used is None else r > c.max_range_used + c.near_distance
    hits = o + r[~far, None] * dirs[~far]
    free_end = np.maximum(r - max(c.free_gap, 3.0 * noise), 0.0)
    free_end = np.where(far, np.minimum(free_end, c.max_range_used or np.inf), free_end)
    kf, kn = c.free_samples_per_beam, c.near_samples_per_beam
    u = (np.arange(kf)[None, :] + rng.random((len(r), kf))) / kf
    t_far = u * free_end[:, None]
    nd = np.minimum(c.near_distance, free_end)[:, None]
    t_near = free_end[:, None] - nd * rng.random((len(r), kn))
    t = np.concatenate([t_far, t_near], 1)
    free = o + t[..., None] * dirs[:, None, :]
    per_m = c.occlusion_margin_per_m
    if c.occlusion_margin_beam_gaps > 0 and len(ang_all) > 1:
        # the beams' fan-out: t·Δθ apart at range t, whatever the beam count
        gaps = np.diff(np.sort(np.mod(ang_all, 2.0 * np.pi)))
        per_m = max(per_m, c.occlusion_margin_beam_gaps * float(np.median(gaps)))
    if c.occlusion_margin > 0 or per_m > 0:
        # a neighbour counts as an occluder only if it is shorter by more than the range noise
        # (3σ): a surface seen head-on, with noisy ranges, casts no shadow on its own free side
        margin = c.occlusion_margin + per_m * t
        free = free[~shadowed(world_ang, t, ang_all, r_all, margin, 3.0 * noise)]
    pts = np.concatenate([hits, free.reshape(-1, 2)])
    occ = np.zeros(len(pts), bool)
    occ[: len(hits)] = True
    return BeamSamples(n, n - len(r), noise, hits, pts, occ, np.where(occ, c.occupied_weight, 1.0))


def shadowed(angles: np.ndarray, t: np.ndarray, all_angles: np.ndarray, all_ranges: np.ndarray,
             margin: float | np.ndarray, slack: float = 0.0) -> np.ndarray:
    """Which free samples lie within ``margin`` (laterally) of another beam's shadow.

    The shadow of a beam j is the part of its ray beyond its hit, which no beam of the scan saw.
    A free sample at range t on beam i lies within ``margin`` of it when some beam j passes
    within ``margin`` of the sample (t·sin|θ_j − θ_i| < margin, |θ_j − θ_i| < π/2) and its
    range r_j is shorter than t − ``slack``. The BHM's RBFs spread a free sample's evidence over about their
    width, so such a sample would certify part of the unseen shadow: beside an occlusion edge, and
    along a surface seen at a grazing angle (a thin wall's end or a sliver seen edge-on, which
    few or no beams hit). Near a surface seen head-on the neighbouring ranges are longer than the
    samples in front of it, so nothing is dropped there.

    :param angles: ``(B,)`` world angles of the beams the samples lie on.
    :param t: ``(B, K)`` ranges of the samples along them.
    :param all_angles: ``(A,)`` world angles of every usable beam of the scan.
    :param all_ranges: ``(A,)`` their ranges (where each shadow starts).
    :param margin: the lateral distance, m: a scalar, or one per sample (broadcast to ``t``).
    :param slack: how much shorter an occluding range must be, m (the caller's range noise, so
        that noise alone makes no shadow).
    :returns: ``(B, K)`` bool, True for a sample to drop.
    """
    if not len(angles) or not t.size:
        return np.zeros(t.shape, bool)
    two_pi = 2.0 * np.pi
    a = np.mod(all_angles, two_pi)
    order = np.argsort(a, kind="stable")
    a, r = a[order], all_ranges[order]
    # three copies around the circle, so a window never wraps; the minimum over a window is a
    # range-minimum query on a sparse table (doubling windows), vectorised over the samples
    ext_a = np.concatenate([a - two_pi, a, a + two_pi])
    table = [np.tile(r, 3)]
    while 2 ** len(table) <= len(ext_a):
        prev, w = table[-1], 2 ** (len(table) - 1)
        table.append(np.minimum(prev[:-w], prev[w:]))
    theta = np.broadcast_to(np.mod(angles, two_pi)[:, None], t.shape)
    half = np.arcsin(np.minimum(1.0, margin / np.maximum(t, 1e-12)))  # angular half-width
    lo = np.searchsorted(ext_a, theta - half, side="left")
    hi = np.searchsorted(ext_a, theta + half, side="right")  # the sample's own beam is inside
    hi = np.maximum(hi, lo + 1)
    k = np.floor(np.log2(hi - lo)).astype(np.int64)
    nearest = np.full(t.shape, np.inf)
    for level in np.unique(k):
        sel = k == level
        row = table[level]
        nearest[sel] = np.minimum(row[lo[sel]], row[hi[sel] - 2 ** level])
    return nearest + slack < t
