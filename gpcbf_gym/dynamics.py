"""Control-affine dynamics ẋ = f(x) + g(x) u with box inputs and a box state space.

The extension point is deliberately small (the hj_reachability pattern): a new robot writes
``open_loop_dynamics`` (f) and ``control_jacobian`` (g) once, in array-namespace-generic form,
and gets a numpy version (for the simulator and the QP) and a JAX-traceable version (for the
reachability kernel) for free. The Jackal model is eq. (21) of the paper.

Every function takes an ``xp`` argument, the array namespace (``numpy`` or ``jax.numpy``), and
operates on the *last* axis of ``x``, so the same code evaluates one state or a whole grid.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Optional

import numpy as np

__all__ = ["ControlAffineDynamics", "Jackal4D", "Unicycle3D", "wrap_angle"]


def wrap_angle(theta, xp: Any = np):
    """Wrap angles to [-π, π): floats, numpy arrays and JAX arrays or tracers alike.

    ``(θ + π) mod 2π − π`` alone can round to +π for θ just below −π (the modulo of a tiny
    negative number is 2π in floating point); those are mapped to −π.

    :param xp: not used (the arithmetic works on every array type); accepted so that calls
        written ``wrap_angle(x, jnp)`` keep working.
    """
    r = (theta + np.pi) % (2.0 * np.pi) - np.pi
    return r - 2.0 * np.pi * (r >= np.pi)  # arithmetic, not a select: works on floats, arrays and JAX tracers


@dataclass(frozen=True)
class ControlAffineDynamics:
    """Base class: ẋ = f(x) + g(x) u, u ∈ [control_lo, control_hi], x ∈ [state_lo, state_hi].

    :param state_lo: lower bounds of the state box (``-inf`` where unbounded).
    :param state_hi: upper bounds of the state box.
    :param control_lo: lower bounds of the input box.
    :param control_hi: upper bounds of the input box.
    :param periodic_dims: state indices that are angles (periodic with period 2π).
    :param state_names: names of the state components, for plots and errors.
    :param control_names: names of the inputs.
    """

    state_lo: tuple[float, ...]
    state_hi: tuple[float, ...]
    control_lo: tuple[float, ...]
    control_hi: tuple[float, ...]
    periodic_dims: tuple[int, ...] = ()
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if len(self.state_lo) != len(self.state_hi):
            raise ValueError("state_lo and state_hi must have the same length")
        if len(self.control_lo) != len(self.control_hi):
            raise ValueError("control_lo and control_hi must have the same length")
        if any(lo > hi for lo, hi in zip(self.control_lo, self.control_hi)):
            raise ValueError("control_lo must be <= control_hi")

    # --- the two methods a subclass writes -------------------------------------------------
    def open_loop_dynamics(self, x, xp: Any = np):
        """f(x): drift, shape ``x.shape``."""
        raise NotImplementedError

    def control_jacobian(self, x, xp: Any = np):
        """g(x): input matrix, shape ``x.shape + (control_dim,)``."""
        raise NotImplementedError

    # --- derived ---------------------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_lo)

    @property
    def control_dim(self) -> int:
        return len(self.control_lo)

    # The bounds as arrays are built once per instance and read-only, so the 40 Hz callers (the
    # filter, the env's action mapping, the controllers) can read them every step for free.
    @cached_property
    def u_lo(self) -> np.ndarray:
        return _readonly(self.control_lo)

    @cached_property
    def u_hi(self) -> np.ndarray:
        return _readonly(self.control_hi)

    @cached_property
    def x_lo(self) -> np.ndarray:
        return _readonly(self.state_lo)

    @cached_property
    def x_hi(self) -> np.ndarray:
        return _readonly(self.state_hi)

    def f(self, x, xp: Any = np):
        return self.open_loop_dynamics(x, xp)

    def g(self, x, xp: Any = np):
        return self.control_jacobian(x, xp)

    def __call__(self, x, u, xp: Any = np):
        """ẋ = f(x) + g(x) u (broadcast over leading axes)."""
        return self.f(x, xp) + xp.einsum("...ij,...j->...i", self.g(x, xp), u)

    def clip_state(self, x, xp: Any = np):
        """Project onto the state box; periodic dims are wrapped instead."""
        lo = [(-np.inf if i in self.periodic_dims else b) for i, b in enumerate(self.state_lo)]
        hi = [(np.inf if i in self.periodic_dims else b) for i, b in enumerate(self.state_hi)]
        x = xp.clip(x, xp.asarray(lo), xp.asarray(hi))
        if self.periodic_dims:
            d = list(self.periodic_dims)
            if xp is np:
                x[..., d] = wrap_angle(x[..., d])  # np.clip returned a fresh float array
            else:
                x = x.at[..., d].set(wrap_angle(x[..., d]))
        return x

    def clip_control(self, u, xp: Any = np):
        return xp.clip(u, xp.asarray(self.control_lo), xp.asarray(self.control_hi))

    def lie_derivatives(self, grad: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(L_f h, L_g h) = (∇h·f(x), ∇h·g(x)) at one state (numpy): what the filter QP needs.

        Subclasses may override it with scalar code; the 40 Hz filter calls it every step.
        """
        return float(grad @ self.f(x)), grad @ self.g(x)

    def reach_m(self) -> float | None:
        """How far (m, in position) a change of the constraint can move the value function: the
        braking distance plus the turning radius at full speed. A refine window must extend at
        least this far around what changed. ``None``: unknown for this model."""
        return None

    def optimal_control(self, grad, x, xp: Any = np):
        """u* = argmax_u ∇h·g(x) u over the input box (bang-bang, mid-box where the gain is 0).

        :param grad: ∇h(x), shape ``x.shape``.
        """
        gain = xp.einsum("...i,...ij->...j", grad, self.g(x, xp))
        lo, hi = xp.asarray(self.control_lo), xp.asarray(self.control_hi)
        return xp.where(gain > 0, hi, xp.where(gain < 0, lo, 0.5 * (lo + hi)))

    def hamiltonian(self, grad, x, xp: Any = np):
        """H(x, ∇h) = max_u ∇h·(f + g u), in closed form for a box input set."""
        gain = xp.einsum("...i,...ij->...j", grad, self.g(x, xp))
        lo, hi = xp.asarray(self.control_lo), xp.asarray(self.control_hi)
        drift = xp.sum(grad * self.f(x, xp), axis=-1)
        return drift + xp.sum(xp.maximum(gain * lo, gain * hi), axis=-1)

    def max_speed(self) -> Optional[float]:
        """The largest speed of the position (px, py) over the state and input boxes, m/s: how far
        the robot can move within one control period (None: not known for this model)."""
        return None

    def step(self, x, u, dt: float) -> np.ndarray:
        """The state after holding ``u`` for ``dt`` (numpy): RK4 here; a model with a closed form
        overrides it (the safety filter's sampled-data check predicts with it)."""
        return np.asarray(self.rk4_step(np.asarray(x, dtype=float), np.asarray(u, dtype=float), dt))

    def rk4_step(self, x, u, dt: float, xp: Any = np):
        """One RK4 step with zero-order-hold input, followed by the state-box projection."""
        k1 = self(x, u, xp)
        k2 = self(x + 0.5 * dt * k1, u, xp)
        k3 = self(x + 0.5 * dt * k2, u, xp)
        k4 = self(x + dt * k3, u, xp)
        return self.clip_state(x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), xp)


def _readonly(values: tuple[float, ...]) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Jackal4D(ControlAffineDynamics):
    """Clearpath Jackal as a unicycle with acceleration, eq. (21) of the paper.

    x = [px, py, θ, v], u = [a, ω]; ẋ = [v cos θ, v sin θ, ω, a].
    v ∈ [0, 1] m/s, a ∈ [−0.5, 0.5] m/s², ω ∈ [−1.5, 1.5] rad/s.
    """

    state_lo: tuple[float, ...] = (-np.inf, -np.inf, -np.pi, 0.0)
    state_hi: tuple[float, ...] = (np.inf, np.inf, np.pi, 1.0)
    control_lo: tuple[float, ...] = (-0.5, -1.5)
    control_hi: tuple[float, ...] = (0.5, 1.5)
    periodic_dims: tuple[int, ...] = (2,)
    state_names: tuple[str, ...] = ("px", "py", "theta", "v")
    control_names: tuple[str, ...] = ("a", "omega")

    def open_loop_dynamics(self, x, xp: Any = np):
        theta, v = x[..., 2], x[..., 3]
        zero = xp.zeros_like(v)
        return xp.stack([v * xp.cos(theta), v * xp.sin(theta), zero, zero], axis=-1)

    def control_jacobian(self, x, xp: Any = np):
        zero = xp.zeros_like(x[..., 0])
        one = xp.ones_like(zero)
        rows = [
            xp.stack([zero, zero], axis=-1),
            xp.stack([zero, zero], axis=-1),
            xp.stack([zero, one], axis=-1),
            xp.stack([one, zero], axis=-1),
        ]
        return xp.stack(rows, axis=-2)

    def lie_derivatives(self, grad: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Scalar form of the generic one: ∇h·f = v(∂x h cosθ + ∂y h sinθ), ∇h·g = (∂v h, ∂θ h)."""
        theta, v = float(x[2]), float(x[3])
        lf = v * (float(grad[0]) * math.cos(theta) + float(grad[1]) * math.sin(theta))
        return lf, np.array([float(grad[3]), float(grad[2])])

    def reach_m(self) -> float:
        """v_max²/(2 a_max) (braking) + v_max/ω_max (turning radius): 1.0 + 0.67 m for the Jackal."""
        v = float(self.state_hi[3])
        return v * v / (2.0 * float(self.control_hi[0])) + v / float(self.control_hi[1])

    def max_speed(self) -> float:
        """v_max (1 m/s)."""
        return float(self.state_hi[3])

    def step(self, x, u, dt: float) -> np.ndarray:
        """:meth:`exact_step`: the env integrates with it, so the filter's prediction is exact."""
        return self.exact_step(x, u, dt)

    def exact_step(self, x, u, dt: float) -> np.ndarray:
        """Closed-form solution for a constant input over ``dt`` (numpy), honouring v ∈ [v_lo, v_hi].

        The speed saturates at the box edge during the step; the position integral is split at
        the saturation time so the result is exact, not just projected.
        """
        x = np.asarray(x, dtype=float)
        a, w = float(u[0]), float(u[1])
        px, py, th, v = x
        v_lo, v_hi = self.state_lo[3], self.state_hi[3]
        # time until v hits a bound
        if a > 0 and v < v_hi:
            t_sat = min(dt, (v_hi - v) / a)
        elif a < 0 and v > v_lo:
            t_sat = min(dt, (v_lo - v) / a)
        else:
            t_sat = 0.0
        a_eff = a if t_sat > 0 else 0.0
        px, py, th, v = _unicycle_arc(px, py, th, v, a_eff, w, t_sat)
        rest = dt - t_sat
        if rest > 0:
            px, py, th, v = _unicycle_arc(px, py, th, np.clip(v, v_lo, v_hi), 0.0, w, rest)
        return np.array([px, py, float(wrap_angle(th)), float(np.clip(v, v_lo, v_hi))])


def _unicycle_arc(px, py, th, v, a, w, t):
    """Exact integral of ẋ = v cosθ, ẏ = v sinθ, θ̇ = w, v̇ = a over t (constant a, w).

    By parts, ``Δx = (v₁ sin θ₁ − v sin θ)/w + a (cos θ₁ − cos θ)/w²`` (and Δy alike). The a/w²
    term cancels catastrophically as w → 0: its error is ~ a t² ε/(wt)², so at w = 1e-9 rad/s a
    25 ms step moved the robot 27 m. Below |wt| = 1e-4 (error there ≤ 1e-11 m) the complex form
    ``Δx + iΔy = e^{iθ} (v t E₁(iwt) + a t² E₂(iwt))`` is used instead, with the Taylor series of
    ``E₁(z) = (eᶻ − 1)/z`` and ``E₂(z) = ∫₀¹ s e^{zs} ds`` (six terms: relative truncation error
    below |z|⁶/7! < 1e-27); below |w| = 1e-9 the straight step along the mid-step heading (error
    < 1e-11 m).
    """
    if t <= 0:
        return px, py, th, v
    th1 = th + w * t
    v1 = v + a * t
    if abs(w) < 1e-9:
        dist = v * t + 0.5 * a * t * t
        c, s = np.cos(th + 0.5 * w * t), np.sin(th + 0.5 * w * t)
        return px + dist * c, py + dist * s, th1, v1
    if abs(w * t) < 1e-4:
        z = 1j * w * t
        e1 = e2 = 0.0
        zk, fact = 1.0 + 0j, 1.0
        for k in range(6):  # E₁ = Σ zᵏ/(k+1)!,  E₂ = Σ zᵏ/(k!(k+2))
            e1 += zk / (fact * (k + 1))
            e2 += zk / (fact * (k + 2))
            fact *= k + 1
            zk *= z
        d = cmath.exp(1j * th) * (v * t * e1 + a * t * t * e2)
        return px + d.real, py + d.imag, th1, v1
    dx = (v1 * np.sin(th1) - v * np.sin(th)) / w + a * (np.cos(th1) - np.cos(th)) / w**2
    dy = (-v1 * np.cos(th1) + v * np.cos(th)) / w + a * (np.sin(th1) - np.sin(th)) / w**2
    return px + dx, py + dy, th1, v1


@dataclass(frozen=True)
class Unicycle3D(ControlAffineDynamics):
    """Kinematic unicycle x = [px, py, θ], u = [v, ω]: shows the abstraction is not Jackal-only."""

    state_lo: tuple[float, ...] = (-np.inf, -np.inf, -np.pi)
    state_hi: tuple[float, ...] = (np.inf, np.inf, np.pi)
    control_lo: tuple[float, ...] = (0.0, -1.5)
    control_hi: tuple[float, ...] = (1.0, 1.5)
    periodic_dims: tuple[int, ...] = (2,)
    state_names: tuple[str, ...] = ("px", "py", "theta")
    control_names: tuple[str, ...] = ("v", "omega")

    def open_loop_dynamics(self, x, xp: Any = np):
        return xp.zeros_like(x)

    def control_jacobian(self, x, xp: Any = np):
        theta = x[..., 2]
        zero = xp.zeros_like(theta)
        one = xp.ones_like(theta)
        rows = [
            xp.stack([xp.cos(theta), zero], axis=-1),
            xp.stack([xp.sin(theta), zero], axis=-1),
            xp.stack([zero, one], axis=-1),
        ]
        return xp.stack(rows, axis=-2)

    def max_speed(self) -> float:
        """v_max, the speed input's upper bound."""
        return float(self.control_hi[0])

    def reach_m(self) -> float:
        """v_max/ω_max, the turning radius at full speed (it stops at once: v is an input)."""
        return float(self.control_hi[0]) / float(self.control_hi[1])
