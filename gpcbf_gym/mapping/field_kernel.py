"""Step 4 of the GP-SDF mapper: a local GP's distance bound on grid nodes, as dispatched kernels.

One call of :func:`~gpcbf_gym.mapping.log_gpis.field_cell_jax` fits a cell's Log-GPIS on its
surface points (the posterior mean of the GP regression section II recalls, targets y_i = 1)
and evaluates the free branch of eq. (15) on up to ``m_pad`` nodes: ``r(μ_s) − β·σ̃``, with
r(z) = −ln(z)/λ, σ̃² the softmin fusion of eqs. (16)–(17), saturated at ``distance_cap``, in
float32; the kernel works with ln μ relative to the distance to the points' bounding box, so
float32 never underflows. JAX runs the kernel asynchronously: :class:`FieldKernel` dispatches it and
:class:`CellField` keeps the device arrays until the bound is read, so the CPU extracts the
next cells' contours meanwhile.

The kernel's shapes are fixed so that it compiles a few times per process: the surface points
are padded to a bucket (a multiple of 32, at least 64), whose cost is ∝ padded points; the
nodes to ``m_pad``, looped over in chunks of ``NODE_CHUNK``.
"""
from __future__ import annotations

import numpy as np

from . import log_gpis as _lg
from .gp_sdf_config import GPSDFConfig

__all__ = ["CellField", "FieldKernel"]


class CellField:
    """One local GP's lower distance bound on its influence box (flat node order).

    ``values``: NaN where not evaluated yet; ``pending``: dispatched kernels ``(node indices,
    device array)`` not collected into ``values`` yet; ``evaluated``: nodes that have a value or
    a pending kernel (so what is missing is known without waiting for the kernels).

    :param size: the influence box's node count.
    """

    __slots__ = ("values", "pending", "evaluated")

    def __init__(self, size: int) -> None:
        self.values = np.full(size, np.nan)
        self.pending: list = []
        self.evaluated = np.zeros(size, bool)

    def collect(self) -> np.ndarray:
        """Wait for the pending kernels and store their values; returns ``values``."""
        for sel, out in self.pending:
            self.values[sel] = np.asarray(out, dtype=float)[: len(sel)]
        self.pending.clear()
        return self.values


class FieldKernel:
    """The compiled field kernel for one mapper's settings and node padding.

    :param config: ``lam``, ``noise_var``, ``softmin_temperature``, ``beta``, ``distance_cap``
        and ``max_surface_points`` (the largest point bucket).
    :param m_pad: nodes per kernel call (a whole number of ``NODE_CHUNK``).
    """

    _compiled: set = set()  # (m_pad, buckets, kernel) already compiled in this process

    def __init__(self, config: GPSDFConfig, m_pad: int) -> None:
        c = config
        self.m_pad = m_pad
        mp = c.max_surface_points
        # multiples of 32, not powers of two: padding to the next power wasted much of the kernel
        self.buckets = sorted({min(mp, max(64, 32 * k)) for k in range(2, -(-mp // 32) + 1)} | {min(mp, 64)})
        self.kernel = _lg.field_cell_jax(abs(c.lam - 2.0 * c.softmin_temperature) < 1e-12)
        import jax  # (field_cell_jax above imported it) constants on the device once: each call
        # would otherwise transfer five numpy scalars

        self._const = tuple(jax.device_put(np.float32(v)) for v in (c.lam, c.noise_var, c.softmin_temperature,
                                                                    c.beta, c.distance_cap))

    def dispatch(self, points: np.ndarray, point_var: np.ndarray, nodes: np.ndarray, sel: np.ndarray):
        """Dispatch the bound of the GP on ``points`` at ``nodes[sel]``.

        :param points: the cell's surface points, ``(n, 2)``, ``n ≤ max_surface_points``.
        :param point_var: their position variances, ``(n,)``.
        :param nodes: the cell's influence-box nodes, ``(m_pad, 2)`` float32.
        :param sel: flat indices of the nodes to evaluate (1 to ``m_pad`` of them).
        :returns: a device array whose first ``len(sel)`` values are those nodes' bounds.
        """
        Pn = next(b for b in self.buckets if b >= len(points))
        self.warm_up(nodes)
        pts, y = _lg.pad_points(points, Pn)
        var = np.zeros(Pn, np.float32)
        var[: len(points)] = point_var
        batch = np.empty((self.m_pad, 2), np.float32)
        batch[: len(sel)] = nodes[sel]
        batch[len(sel):] = nodes[sel[0]]  # padding: a copy of a real node
        return self.kernel(pts, y > 0, var, batch, np.int32(len(sel)), *self._const)

    def warm_up(self, nodes: np.ndarray) -> None:
        """Compile the kernel for every point bucket at once (first call per process only), so
        no compile lands in the middle of a run.

        :param nodes: any ``(m_pad, 2)`` float32 nodes (their values do not matter).
        """
        key = (self.m_pad, tuple(self.buckets), self.kernel)
        if key in FieldKernel._compiled:
            return
        for Pn in self.buckets:
            pts, y = _lg.pad_points(np.zeros((1, 2)), Pn)
            np.asarray(self.kernel(pts, y > 0, np.zeros(Pn, np.float32), nodes, np.int32(1), *self._const))
        FieldKernel._compiled.add(key)
