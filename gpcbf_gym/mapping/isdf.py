"""The iSDF baseline's mapper: a continually learned neural SDF (after Ortiz et al., "iSDF:
Real-Time Neural Signed Distance Fields for Robot Perception", RSS 2022), in 2-D, trained online
in JAX with optax (paper section V, baseline 5).

Model: f(p) = MLP(γ(p)) with a positional embedding γ(p) = [p̂, sin(ω_k p), cos(ω_k p)]
(frequencies ω_k = 2π/λ_k geometric between ``min_wavelength`` and the map's extent) and
softplus hidden layers, so ∇f is smooth for the Eikonal term.

Training data: LiDAR rays. Every update puts the scan into a ring buffer of ``keyframes`` scans
(iSDF's replay, which keeps the model from forgetting earlier views), then runs
``iterations_per_update`` Adam steps; each step samples ``rays_current`` rays of the newest
scan and ``rays_replay`` of the whole buffer, and on each ray ``samples_per_ray`` stratified
free-space points in [0, r − gap) plus ``near_samples`` in the last ``near_distance`` before the
hit, and the hit itself. Losses (iSDF section III-C):

* surface: |f(hit)|;
* free-space bound: every point p of a ray gets the batch bound b(p) = min over the batch's hit
  points s of |p − s| (an upper bound on its distance to the surface); the loss is
  |f − b| where b < ``truncation`` (near the surface the bound is tight) and otherwise
  relu(f − b) + relu(−f) (the point is free: 0 ≤ f ≤ b);
  plus ``bound_weight``·|f − b| beyond the truncation (see :class:`ISDFConfig`);
* Eikonal: (‖∇f‖ − 1)² at the free points farther than ``truncation`` from the batch surface.

All shapes are fixed (the buffer is padded with a validity mask, rays are drawn with
``jax.random.categorical`` over it), so the training step compiles once per mapper geometry.

Map: ℓ_sdf = min(f, distance_cap) − robot_radius on the grid nodes any beam has passed through
(:func:`~gpcbf_gym.mapping.occupancy.observe_beams`), and −distance_cap − robot_radius on
unobserved nodes, like the other mappers. There is no confidence bound: early in learning the
field is wrong in places, which is the failure the paper reports for this baseline.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from ..grid2d import Grid2D
from ..worlds.world import JACKAL_RADIUS
from .base import Mapper, MapUpdate, bilinear, changed_box
from .occupancy import observe_beams, trace_beams

__all__ = ["ISDFConfig", "ISDFMapper"]


@dataclass(frozen=True)
class ISDFConfig:
    """Parameters of the iSDF mapper.

    :param hidden: width of each hidden layer. :param layers: hidden layers.
    :param n_frequencies: positional-embedding frequencies per axis.
    :param min_wavelength: shortest embedding wavelength, m (shorter ones let the field oscillate
        between scans; 0.5 m doubled the error on SimpleNav).
    :param learning_rate: Adam step size.
    :param iterations_per_update: Adam steps per scan.
    :param rays_current: rays of the newest scan per step. :param rays_replay: rays drawn from
        the whole replay buffer per step.
    :param samples_per_ray: stratified free-space samples per ray.
    :param near_samples: extra samples in the last ``near_distance`` m before the hit.
    :param near_distance: see above, m. :param free_gap: free samples stop this short of the hit, m.
    :param truncation: below this batch bound, the bound loss is |f − b| (iSDF's truncation), m.
    :param surface_weight: weight of the surface loss. :param eikonal_weight: weight of the Eikonal loss.
    :param bound_weight: weight of an L1 pull toward the batch bound beyond the truncation. The
        pure 0 ≤ f ≤ b constraint lets the network zig-zag at |∇f| = 1 far below the true
        distance (we measured a −0.6 m mean bias); the pull (b ≥ d, so it errs high) removes most of it.
    :param keyframes: scans kept in the replay buffer. :param max_beams: beams stored per scan
        (a longer scan is subsampled evenly; fixed so the step compiles once).
    :param distance_cap: saturation distance, m. :param max_range_used: beams are used up to
        this range, m (``None``: full range); longer beams give free points only.
    :param seed: seed of the initialisation and of the ray sampling.
    """

    hidden: int = 64
    layers: int = 3
    n_frequencies: int = 8
    min_wavelength: float = 2.0
    learning_rate: float = 3e-3
    iterations_per_update: int = 10
    rays_current: int = 64
    rays_replay: int = 64
    samples_per_ray: int = 8
    near_samples: int = 2
    near_distance: float = 0.3
    free_gap: float = 0.05
    truncation: float = 0.1
    surface_weight: float = 1.0
    eikonal_weight: float = 1.0
    bound_weight: float = 0.3
    keyframes: int = 20
    max_beams: int = 360
    distance_cap: float = 1.5
    max_range_used: float | None = 8.0
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.hidden, self.layers, self.n_frequencies, self.iterations_per_update, self.rays_current,
               self.samples_per_ray, self.keyframes, self.max_beams) < 1 or self.rays_replay < 0 or self.near_samples < 0:
            raise ValueError("iSDF sizes must be >= 1 (rays_replay, near_samples >= 0)")
        if not (self.learning_rate > 0 and self.distance_cap > 0 and self.min_wavelength > 0 and self.truncation >= 0):
            raise ValueError("learning_rate, distance_cap, min_wavelength must be > 0 and truncation >= 0")
        if self.max_range_used is not None and not self.max_range_used > 0:
            raise ValueError(f"max_range_used must be positive or None, got {self.max_range_used}")

    @classmethod
    def paper(cls, **overrides) -> "ISDFConfig":
        """Defaults for the baseline (iSDF's losses and replay; sizes chosen for a 2-D map)."""
        return replace(cls(), **overrides)


def _init_params(key, n_in: int, hidden: int, layers: int):
    sizes = [n_in] + [hidden] * layers + [1]
    params = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        key, sub = jax.random.split(key)
        w = jax.random.normal(sub, (a, b), jnp.float32) * jnp.sqrt(2.0 / a)
        params.append((w, jnp.zeros(b, jnp.float32)))
    return params


def _embed(p, center, half, omegas):
    """[p̂, sin(ω p), cos(ω p)] with p̂ the position scaled to [−1, 1] over the map."""
    z = p[..., :, None] * omegas  # (..., 2, F)
    z = z.reshape(p.shape[:-1] + (-1,))
    return jnp.concatenate([(p - center) / half, jnp.sin(z), jnp.cos(z)], -1)


def _mlp(params, x):
    for w, b in params[:-1]:
        x = jax.nn.softplus(x @ w + b)
    w, b = params[-1]
    return (x @ w + b)[..., 0]


class ISDFMapper(Mapper):
    """Online neural SDF → ℓ_sdf on ``grid`` (a :class:`~gpcbf_gym.mapping.Mapper`).

    :param grid: the output grid. :param config: see :class:`ISDFConfig`.
    :param robot_radius: radius of the robot disk subtracted from the distance.
    """

    #: each update trains the network and evaluates it on the grid at once
    supports_pipelining = False
    supports_lazy = False

    def __init__(self, grid: Grid2D, config: ISDFConfig | None = None, robot_radius: float = JACKAL_RADIUS) -> None:
        import optax

        self.grid = grid
        self.config = c = config if config is not None else ISDFConfig.paper()
        self.robot_radius = float(robot_radius)
        lo, hi = np.asarray(grid.lo, float), np.asarray(grid.hi, float)
        self._center = jnp.asarray(0.5 * (lo + hi), jnp.float32)
        self._half = jnp.asarray(0.5 * (hi - lo), jnp.float32)
        extent = float(np.max(hi - lo))
        wavelengths = np.geomspace(c.min_wavelength, max(2.0 * extent, 2.0 * c.min_wavelength), c.n_frequencies)
        self._omegas = jnp.asarray(2.0 * np.pi / wavelengths, jnp.float32)
        self._n_in = 2 + 4 * c.n_frequencies
        self._opt = optax.adam(c.learning_rate)
        self._nodes = jnp.asarray(grid.points().reshape(-1, 2), jnp.float32)
        self._train = jax.jit(functools.partial(_train_steps, self._opt, c, self._center, self._half, self._omegas))
        self._predict = jax.jit(lambda params, p: _mlp(params, _embed(p, self._center, self._half, self._omegas)))
        self.reset()

    def reset(self) -> None:
        """Forget everything: a fresh network, an empty replay buffer, nothing observed."""
        c = self.config
        key = jax.random.PRNGKey(c.seed)
        key, sub = jax.random.split(key)
        self.params = _init_params(sub, self._n_in, c.hidden, c.layers)
        self._opt_state = self._opt.init(self.params)
        self._key = key
        K, B = c.keyframes, c.max_beams
        self._buf = {
            "origin": np.zeros((K, 2), np.float32),
            "dirs": np.tile(np.array([1.0, 0.0], np.float32), (K, B, 1)),
            "r": np.zeros((K, B), np.float32),
            "hit": np.zeros((K, B), bool),
            "valid": np.zeros((K, B), bool),
        }
        self._slot = -1
        self.observed = np.zeros(self.grid.shape, bool)
        self._sdf = np.full(self.grid.shape, -c.distance_cap - self.robot_radius)
        self.n_updates = 0
        self.last_loss = float("nan")

    @property
    def sdf(self) -> np.ndarray:
        """ℓ_sdf on ``grid`` (float64)."""
        return self._sdf

    def distance(self, points: np.ndarray) -> np.ndarray:
        """The network's distance f(p) at ``points`` (..., 2), uncapped, no robot radius."""
        p = np.asarray(points, dtype=np.float32)
        return np.asarray(self._predict(self.params, jnp.asarray(p.reshape(-1, 2))), dtype=float).reshape(p.shape[:-1])

    def update(self, scan: dict, state: np.ndarray | None = None) -> MapUpdate:
        """Add the scan to the replay buffer, train, and re-evaluate ℓ_sdf on the grid."""
        t0 = time.perf_counter()
        c = self.config
        n, origin, dirs, r, hit = trace_beams(scan, state)
        n_drop = n - len(r)
        if len(r) == 0:
            return MapUpdate(None, n, n_drop, int(self._buf["hit"].sum()), time.perf_counter() - t0)
        hit, obs = observe_beams(self.grid, origin, dirs, r, hit, c.max_range_used)
        self.observed.flat[obs] = True
        if c.max_range_used is not None:  # beams beyond it are free space up to it (used hits are nearer)
            r = np.minimum(r, c.max_range_used)
        if len(r) > c.max_beams:
            keep = np.linspace(0, len(r) - 1, c.max_beams).round().astype(int)
            dirs, r, hit = dirs[keep], r[keep], hit[keep]
        self._slot = (self._slot + 1) % c.keyframes
        k, m = self._slot, len(r)
        b = self._buf
        b["origin"][k] = origin
        b["dirs"][k, :m], b["r"][k, :m], b["hit"][k, :m], b["valid"][k, :m] = dirs, r, hit, True
        b["valid"][k, m:] = False
        b["hit"][k, m:] = False
        self.params, self._opt_state, self._key, loss = self._train(
            self.params, self._opt_state, self._key, jnp.int32(k),
            *(jnp.asarray(b[name]) for name in ("origin", "dirs", "r", "hit", "valid")))
        self.last_loss = float(loss)
        self.n_updates += 1
        f = np.asarray(self._predict(self.params, self._nodes), dtype=float).reshape(self.grid.shape)
        new = np.where(self.observed, np.clip(f, -c.distance_cap, c.distance_cap), -c.distance_cap) - self.robot_radius
        dirty = changed_box(self._sdf, new)
        self._sdf = new
        return MapUpdate(dirty, n, n_drop, int(b["hit"].sum()), time.perf_counter() - t0)

    def query(self, points: np.ndarray) -> np.ndarray:
        """ℓ_sdf at arbitrary points: bilinear interpolation of :attr:`sdf`; outside: unsafe."""
        return bilinear(self.grid, self._sdf, points, -self.config.distance_cap - self.robot_radius)


def _sample_batch(c: ISDFConfig, key, slot, origin, dirs, r, hit, valid):
    """Rays from the newest slot and from the whole buffer; points along them (fixed shapes)."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    K, B = valid.shape
    cur_logits = jnp.where(valid[slot], 0.0, -jnp.inf)
    cur = jax.random.categorical(k1, cur_logits, shape=(c.rays_current,))
    ray_k = [jnp.full(c.rays_current, slot)]
    ray_b = [cur]
    if c.rays_replay > 0:
        flat = jax.random.categorical(k2, jnp.where(valid.reshape(-1), 0.0, -jnp.inf), shape=(c.rays_replay,))
        ray_k.append(flat // B)
        ray_b.append(flat % B)
    rk, rb = jnp.concatenate(ray_k), jnp.concatenate(ray_b)
    o, d, rr, hh = origin[rk], dirs[rk, rb], r[rk, rb], hit[rk, rb]
    n_rays = rk.shape[0]
    free_end = jnp.where(hh, jnp.maximum(rr - c.free_gap, 0.0), rr)
    S = c.samples_per_ray
    u = (jnp.arange(S)[None, :] + jax.random.uniform(k3, (n_rays, S))) / S
    t = u * free_end[:, None]
    if c.near_samples > 0:
        nd = jnp.minimum(c.near_distance, free_end)[:, None]
        t_near = free_end[:, None] - nd * jax.random.uniform(k4, (n_rays, c.near_samples))
        t = jnp.concatenate([t, t_near], 1)
    free_pts = o[:, None, :] + t[..., None] * d[:, None, :]
    hits = o + rr[:, None] * d
    return free_pts.reshape(-1, 2), hits, hh


def _loss(params, c: ISDFConfig, center, half, omegas, free_pts, hits, hit_mask):
    f_single = lambda p: _mlp(params, _embed(p, center, half, omegas))  # noqa: E731
    # batch bound: distance to the nearest hit point of the batch (an upper bound on the SDF)
    d2 = jnp.sum((free_pts[:, None, :] - hits[None, :, :]) ** 2, -1)
    bound = jnp.sqrt(jnp.min(jnp.where(hit_mask[None, :], d2, jnp.inf), axis=1))
    bound = jnp.minimum(bound, 1e3)  # no hit in the batch: only f ≥ 0 constrains the point
    f_free, grad = jax.vmap(jax.value_and_grad(f_single))(free_pts)
    near = bound < c.truncation
    free_loss = jnp.where(near, jnp.abs(f_free - bound),
                          jax.nn.relu(f_free - bound) + jax.nn.relu(-f_free) + c.bound_weight * jnp.abs(f_free - bound))
    far = (~near).astype(jnp.float32)
    eik = ((jnp.linalg.norm(grad + 1e-12, axis=-1) - 1.0) ** 2 * far).sum() / jnp.maximum(far.sum(), 1.0)
    f_hit = f_single(hits)
    w = hit_mask.astype(jnp.float32)
    surf = (jnp.abs(f_hit) * w).sum() / jnp.maximum(w.sum(), 1.0)
    return free_loss.mean() + c.surface_weight * surf + c.eikonal_weight * eik


def _train_steps(opt, c: ISDFConfig, center, half, omegas, params, opt_state, key, slot, origin, dirs, r, hit, valid):
    import optax

    def body(carry, _):
        params, opt_state, key = carry
        key, sub = jax.random.split(key)
        free_pts, hits, hm = _sample_batch(c, sub, slot, origin, dirs, r, hit, valid)
        loss, g = jax.value_and_grad(_loss)(params, c, center, half, omegas, free_pts, hits, hm)
        updates, opt_state = opt.update(g, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, key), loss

    (params, opt_state, key), losses = jax.lax.scan(body, (params, opt_state, key), None, length=c.iterations_per_update)
    return params, opt_state, key, losses[-1]
