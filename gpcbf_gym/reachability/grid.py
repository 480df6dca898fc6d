"""The state grid on which the refined CBVF h lives (paper section IV-B).

Its (px, py) nodes are exactly the nodes of the mapper's :class:`~gpcbf_gym.grid2d.Grid2D`, so a
mapper's ℓ_sdf plugs in without resampling. The remaining axes span the dynamics' state box:
periodic axes (θ) have ``n`` nodes over [lo, hi) without a duplicated endpoint, the others
(v) ``n`` nodes including both ends — the same convention as ``hj_reachability.Grid``, so the
two backends share one grid node for node.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics import ControlAffineDynamics
from ..grid2d import Grid2D

__all__ = ["StateGrid"]


@dataclass(frozen=True)
class StateGrid:
    """A regular grid over the state box; axis order is the dynamics' state order.

    :param lo: lower bound per axis.
    :param hi: upper bound per axis (for a periodic axis, the period end, not a node).
    :param shape: nodes per axis.
    :param periodic_dims: axes that wrap around.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    periodic_dims: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not (len(self.lo) == len(self.hi) == len(self.shape)):
            raise ValueError("lo, hi and shape must have the same length")
        for d, (lo, hi, n) in enumerate(zip(self.lo, self.hi, self.shape)):
            if not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo:
                raise ValueError(f"axis {d}: need finite lo < hi, got [{lo}, {hi}]")
            if n < 2:
                raise ValueError(f"axis {d}: need at least 2 nodes, got {n}")

    @classmethod
    def from_grid2d(
        cls,
        grid2d: Grid2D,
        dynamics: ControlAffineDynamics,
        shape_rest: tuple[int, ...],
    ) -> "StateGrid":
        """Extend a map grid over the remaining state axes of ``dynamics``.

        :param grid2d: the (px, py) map grid (state axes 0 and 1).
        :param dynamics: supplies the box of axes 2.. and which of them are periodic.
        :param shape_rest: nodes for axes 2.. (e.g. ``(n_theta, n_v)`` for the Jackal).
        """
        n_rest = dynamics.state_dim - 2
        if len(shape_rest) != n_rest:
            raise ValueError(f"{type(dynamics).__name__} has {n_rest} non-position axes, got shape_rest={shape_rest}")
        lo = [grid2d.lo[0], grid2d.lo[1]]
        hi = [grid2d.hi[0], grid2d.hi[1]]
        for d in range(2, dynamics.state_dim):
            a, b = dynamics.state_lo[d], dynamics.state_hi[d]
            if not (np.isfinite(a) and np.isfinite(b)):
                raise ValueError(f"state axis {d} ({dynamics.state_names[d] if dynamics.state_names else d}) is unbounded")
            lo.append(float(a))
            hi.append(float(b))
        return cls(tuple(map(float, lo)), tuple(map(float, hi)), (*grid2d.shape, *map(int, shape_rest)),
                   tuple(dynamics.periodic_dims))

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def spacings(self) -> tuple[float, ...]:
        return tuple(
            (hi - lo) / (n if d in self.periodic_dims else n - 1)
            for d, (lo, hi, n) in enumerate(zip(self.lo, self.hi, self.shape))
        )

    @property
    def coordinate_vectors(self) -> tuple[np.ndarray, ...]:
        return tuple(lo + np.arange(n) * dx for lo, n, dx in zip(self.lo, self.shape, self.spacings))

    @property
    def grid2d(self) -> Grid2D:
        return Grid2D((self.lo[0], self.lo[1]), (self.hi[0], self.hi[1]), (self.shape[0], self.shape[1]))

    def states(self) -> np.ndarray:
        """All nodes, shape ``shape + (ndim,)`` (memory: avoid on large grids)."""
        return np.stack(np.meshgrid(*self.coordinate_vectors, indexing="ij"), axis=-1)

    def to_hj(self):
        """The identical ``hj_reachability.Grid`` (needs the ``hj`` extra)."""
        from .hj_import import import_hj

        hj = import_hj()
        return hj.Grid.from_lattice_parameters_and_boundary_conditions(
            hj.sets.Box(np.asarray(self.lo), np.asarray(self.hi)), self.shape, periodic_dims=self.periodic_dims
        )

    def interpolate(self, values: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Multilinear interpolation of nodal ``values`` (shape :attr:`shape`) at ``states``
        (..., ndim): periodic axes wrapped, the others clamped to the box, the rule of the
        barrier's own lookup, for many states at once.

        :returns: an array of ``states.shape[:-1]``.
        """
        states = np.asarray(states, dtype=float)
        flat = states.reshape(-1, states.shape[-1])
        q = self.fractional_index(flat)
        i0 = np.floor(q)
        lower, upper, weight = [], [], []
        for d, n in enumerate(self.shape):
            if d in self.periodic_dims:
                # the weight before the wrap: a q that rounds to n is node 0 at weight 0
                w = q[:, d] - i0[:, d]
                a = np.mod(i0[:, d].astype(np.int64), n)
                b = np.mod(a + 1, n)
            else:
                a = np.clip(i0[:, d].astype(np.int64), 0, n - 2)
                b = a + 1
                w = np.clip(q[:, d] - a, 0.0, 1.0)
            lower.append(a)
            upper.append(b)
            weight.append(w)
        out = np.zeros(len(flat))
        for corner in range(1 << self.ndim):
            w = np.ones(len(flat))
            idx = []
            for d in range(self.ndim):
                high = corner >> d & 1
                w = w * (weight[d] if high else 1.0 - weight[d])
                idx.append(upper[d] if high else lower[d])
            out += w * values[tuple(idx)]
        return out.reshape(states.shape[:-1])

    def fractional_index(self, state: np.ndarray) -> np.ndarray:
        """Continuous node index of ``state`` (..., ndim); periodic axes wrapped, others clamped."""
        state = np.asarray(state, dtype=float)
        lo, dx, n = np.asarray(self.lo), np.asarray(self.spacings), np.asarray(self.shape)
        q = (state - lo) / dx
        for d in range(self.ndim):
            if d in self.periodic_dims:
                q[..., d] = np.mod(q[..., d], n[d])
            else:
                q[..., d] = np.clip(q[..., d], 0.0, n[d] - 1)
        return q
