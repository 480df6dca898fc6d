"""The set a barrier certifies, read from its value array: the one place that turns ``h ≥ 0`` on
a grid into the masks the CLI's plot, the video, Fig. 2 and Fig. 3 draw or count.

- :func:`certified_xy`: positions certified at some heading at one speed (a 2-D mask), for
  pictures;
- :func:`certified_on_grid`: the certified set on a 4-D state grid, for comparing with the
  Oracle's safe set.

A barrier declaring ``has_value_grid`` (:class:`~gpcbf_gym.barriers.Barrier`) has ``values``
on its ``grid`` (a 4-D ``StateGrid``), or, where ``grid`` is None, 2-D values on its map grid
(h = ℓ_sdf(px, py), the GP-SDF baseline), which certify {ℓ_sdf ≥ 0 and v ≥ v_min}. Any other
barrier has no certified set to read.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .barriers.base import Barrier

__all__ = ["certified_xy", "certified_xy_mask", "certified_on_grid"]


def certified_xy(barrier: Barrier, v: Optional[float] = None) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(xs, ys, mask): positions certified safe at some heading at speed ``v``, i.e. max over θ
    of h(px, py, θ, v) ≥ 0, or None for a barrier without a 4-D value grid.

    :param barrier: a barrier; one declaring ``has_value_grid`` with a state ``grid`` answers.
    :param v: the speed, m/s (default: the slowest grid speed ≥ the barrier's ``v_min``).
    """
    if not barrier.has_value_grid or barrier.grid is None:
        return None
    grid = barrier.grid
    h = np.asarray(barrier.values)
    vs = grid.coordinate_vectors[3]
    v_min = barrier.v_min
    iv = int(np.searchsorted(vs, v_min + 1e-6)) if v is None else int(np.argmin(np.abs(vs - v)))
    iv = min(iv, len(vs) - 1)
    mask = h[:, :, :, iv].max(axis=2) >= 0.0
    return np.asarray(grid.coordinate_vectors[0]), np.asarray(grid.coordinate_vectors[1]), mask


def certified_xy_mask(barrier: Barrier) -> Optional[tuple[np.ndarray, list[float]]]:
    """:func:`certified_xy` at the default speed as (mask, ``[xmin, xmax, ymin, ymax]``) (nodal
    extent), or None where the barrier has no 4-D grid or no values yet.

    :param barrier: any barrier.
    """
    try:
        got = certified_xy(barrier)
    except (RuntimeError, ValueError):  # no map yet
        return None
    if got is None:
        return None
    xs, ys, mask = got
    return mask, [float(xs[0]), float(xs[-1]), float(ys[0]), float(ys[-1])]


def certified_on_grid(barrier: Barrier, shape: tuple[int, ...], v_coords: np.ndarray, v_min: float) -> Optional[np.ndarray]:
    """The barrier's certified set {h ≥ 0} on a 4-D grid of ``shape``, or None if it has no value
    grid, no values yet, or its values are on another grid.

    :param barrier: any barrier.
    :param shape: the 4-D grid's shape (px, py, θ, v).
    :param v_coords: the grid's speed nodes (for a barrier with 2-D values).
    :param v_min: the speed floor a 2-D barrier's set also requires, m/s.
    """
    if not barrier.has_value_grid:
        return None
    try:
        vals = np.asarray(barrier.values)
    except RuntimeError:  # no map yet
        return None
    if vals.shape == shape:
        return vals >= 0.0
    if vals.shape == shape[:2]:
        return np.broadcast_to((vals >= 0.0)[:, :, None, None] & (v_coords >= v_min)[None, None, None, :], shape)
    return None
