"""The same refine of eq. (18) through ``hj_reachability.step`` (optional ``hj`` extra).

For users who want hj's higher-order schemes (ENO/WENO, TVD-RK), and the independent reference
our tests compare the fast kernel against. ℓ enters as hj's ``value_postprocessor``
h ← min(h, ℓ) after every time step, exactly as the public refineCBF code does.
"""
from __future__ import annotations

import numpy as np

from ..dynamics import ControlAffineDynamics
from .grid import StateGrid
from .hj_import import import_hj

__all__ = ["hj_dynamics", "hj_refine"]


_DYN_CACHE: dict = {}


def hj_dynamics(dynamics: ControlAffineDynamics):
    """Our control-affine dynamics as an ``hj.ControlAndDisturbanceAffineDynamics`` (control maximises)."""
    if dynamics in _DYN_CACHE:
        return _DYN_CACHE[dynamics]
    hj = import_hj()
    import jax.numpy as jnp

    class _Adapter(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self):
            super().__init__(
                control_mode="max",
                disturbance_mode="min",
                control_space=hj.sets.Box(jnp.asarray(dynamics.u_lo), jnp.asarray(dynamics.u_hi)),
                disturbance_space=hj.sets.Box(jnp.zeros(1), jnp.zeros(1)),
            )

        def open_loop_dynamics(self, state, time):
            return dynamics.f(state, jnp)

        def control_jacobian(self, state, time):
            return dynamics.g(state, jnp)

        def disturbance_jacobian(self, state, time):
            return jnp.zeros((dynamics.state_dim, 1))

    adapter = _Adapter()
    _DYN_CACHE[dynamics] = adapter
    return adapter


def hj_refine(values, l, dynamics: ControlAffineDynamics, grid: StateGrid, horizon: float,
              accuracy: str = "low", cfl: float = 0.75):
    """Refine ``values`` for ``horizon`` seconds (backward time) with ``hj.step``.

    :param values: warm start h, shape ``grid.shape``.
    :param l: constraint ℓ on the grid.
    :param accuracy: hj preset: ``"low"``, ``"medium"``, ``"high"``, ``"very_high"``.
    :returns: refined h (JAX array).
    """
    hj = import_hj()
    import jax.numpy as jnp

    l = jnp.asarray(l, jnp.float32)
    settings = hj.SolverSettings.with_accuracy(
        accuracy, value_postprocessor=lambda t, v: jnp.minimum(v, l), CFL_number=cfl
    )
    return hj.step(settings, hj_dynamics(dynamics), grid.to_hj(), 0.0, jnp.asarray(values, jnp.float32),
                   -float(horizon), progress_bar=False)
