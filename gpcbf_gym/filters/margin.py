"""The clearance margin the filter keeps: what the grid and the control period cannot resolve.

The filter certifies the interpolated value function h at the control samples (the sampled-data
condition of :class:`~gpcbf_gym.filters.SafetyFilter`). Two things lie between that and the
true clearance, and each has a bound, so ℓ_sdf is lowered by their sum before it is refined:

* **Interpolation of ℓ between map nodes.** h ≤ ℓ at the nodes and interpolation is a positive
  combination, so the interpolated h is at most the interpolated ℓ, and a node-wise lower bound
  of the clearance interpolates to at most the interpolated exact clearance. Bilinear weights
  reproduce affine functions and have Σ wᵢ|cᵢ − x|² ≤ (Δx² + Δy²)/4, so by Taylor's theorem the
  interpolant exceeds a function by at most H·(Δx² + Δy²)/8, H the largest curvature on the
  segments from x to the cell's corners. The exact clearance of a disk robot is the distance to
  the obstacles minus the radius r; the distance to a convex obstacle is convex with curvature
  1/d at distance d, and interpolating a minimum of such distances gives at most the minimum of
  the interpolations. With d = r, the distance where the clearance is 0, that is
  (Δx² + Δy²)/(8·r): 7.5 mm at 0.1 m, 1.9 mm at 0.05 m for the 0.3328 m Jackal disk. It is the
  leading-order term, not a strict bound: the segments to the corners come closer to the
  obstacle than r (a strict bound takes d = r − the cell's diagonal, 13 mm at 0.1 m). Against
  the exact geometry the worst excess stays below it: ``tests/test_margin.py`` measures it
  around BARN's 0.075 m cylinders and at box corners (the sharpest case, a point obstacle).
* **Motion between samples.** Within one held period the robot moves at most v_max·dt along
  its path, and every point of it lies within v_max·dt/2 of the nearer sample; the clearance is
  1-Lipschitz, so it dips at most that much below the samples' (12.5 mm at 1 m/s and 40 Hz).

What the map's own bound gets wrong (ℓ above the exact clearance at a node) is not covered here:
that is the map's soundness (``GPSDFConfig.sound()``, ``docs/soundness.md``).
"""
from __future__ import annotations

from typing import Optional

from .._checks import check_number

__all__ = ["interpolation_margin", "period_margin", "clearance_margin"]


def interpolation_margin(dx: float, dy: float, robot_radius: float) -> float:
    """How far the bilinear interpolant of a node-wise clearance lower bound can exceed the
    exact clearance of a disk robot inside one map cell, m.

    :param dx: the map grid's x spacing, m. :param dy: its y spacing, m.
    :param robot_radius: the disk's radius, m (> 0).
    """
    dx, dy = check_number("dx", dx, positive=True), check_number("dy", dy, positive=True)
    r = check_number("robot_radius", robot_radius, positive=True)
    return (dx * dx + dy * dy) / (8.0 * r)


def period_margin(max_speed: Optional[float], sample_dt: Optional[float]) -> float:
    """How far the clearance can dip between two control samples, m (0 without a period or a
    known speed).

    :param max_speed: the robot's largest speed, m/s. :param sample_dt: the control period, s.
    """
    if max_speed is None or sample_dt is None:
        return 0.0
    return 0.5 * check_number("max_speed", max_speed) * check_number("sample_dt", sample_dt)


def clearance_margin(dx: float, dy: float, robot_radius: float, max_speed: Optional[float],
                     sample_dt: Optional[float]) -> float:
    """:func:`interpolation_margin` + :func:`period_margin`: what the filter subtracts from ℓ_sdf.

    :param dx: map x spacing, m. :param dy: map y spacing, m. :param robot_radius: m.
    :param max_speed: m/s (None: unknown). :param sample_dt: the control period, s (None: none).
    """
    return interpolation_margin(dx, dy, robot_radius) + period_margin(max_speed, sample_dt)
