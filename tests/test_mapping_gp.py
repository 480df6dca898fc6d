"""Log-GPIS pieces against independent closed-form references (eqs. (9), (15)–(17))."""
import numpy as np
import pytest

from gpcbf_gym.mapping import log_gpis as lg
from gpcbf_gym.worlds.world import Box, Circle

LAM = 20.0


def _ref_kernel(a, b):
    r = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return (1 + LAM * r) * np.exp(-LAM * r)


def test_posterior_matches_closed_form():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, (40, 2))
    X = rng.uniform(-0.2, 1.2, (200, 2))
    noise = 0.01
    K = _ref_kernel(P, P) + noise * np.eye(40)
    k = _ref_kernel(X, P)
    mu_ref = k @ np.linalg.solve(K, np.ones(40))  # (9a)
    var_ref = 1.0 - np.einsum("ij,ji->i", k, np.linalg.solve(K, k.T))  # (9b)
    gp = lg.fit(P, np.full(40, 0.01), LAM, noise)
    np.testing.assert_allclose(lg.posterior_mean(gp, X), mu_ref, atol=1e-10)
    np.testing.assert_allclose(lg.posterior_var(gp, X), np.maximum(var_ref, 0), atol=1e-10)
    # the float32 JAX fit the mapper uses, with padding, gives the same weights
    Pp, y = lg.pad_points(P, 64)
    alpha = np.asarray(lg.fit_jax()(Pp, y, np.float32(LAM), np.float32(noise)))
    np.testing.assert_allclose(alpha[:40], gp.alpha, rtol=2e-3, atol=2e-3)
    np.testing.assert_allclose(alpha[40:], 0.0, atol=1e-6)


def test_softmin_variance_is_first_order_propagation():
    """Eq. (17) against a finite-difference gradient of the softmin distance (16)."""
    rng = np.random.default_rng(1)
    P = rng.uniform(0, 1, (12, 2))
    pv = rng.uniform(0.001, 0.01, 12)
    x = np.array([[0.4, 1.3]])
    a = 10.0

    def m(Pm):
        z = np.linalg.norm(Pm - x, axis=1)
        w = np.exp(-a * z) / np.exp(-a * z).sum()
        return w @ z

    var = 0.0
    h = 1e-6
    for i in range(12):
        g = []
        for d in range(2):
            Pp, Pm_ = P.copy(), P.copy()
            Pp[i, d] += h
            Pm_[i, d] -= h
            g.append((m(Pp) - m(Pm_)) / (2 * h))
        var += (g[0] ** 2 + g[1] ** 2) * pv[i]
    np.testing.assert_allclose(lg.softmin_variance(P, pv, x, a)[0], var, rtol=1e-5)


def test_jax_field_matches_numpy():
    rng = np.random.default_rng(2)
    P = rng.uniform(0, 2, (50, 2))
    pv = rng.uniform(0.001, 0.02, 50)
    X = rng.uniform(-1, 3, (300, 2))
    gp = lg.fit(P, pv, LAM, 0.01)
    Pp, _ = lg.pad_points(P, 256)
    alpha = np.zeros(256, np.float32); alpha[:50] = gp.alpha
    var = np.zeros(256, np.float32); var[:50] = pv
    dist, sig, lower = lg.field_jax()(X.astype(np.float32), Pp, alpha, var, np.float32(LAM), np.float32(10.0),
                                      np.float32(2.0), np.float32(2.5))
    d_ref = lg.distance(lg.posterior_mean(gp, X), LAM, 2.5)
    s_ref = np.sqrt(lg.softmin_variance(P, pv, X, 10.0))
    np.testing.assert_allclose(np.asarray(dist), d_ref, atol=2e-3)
    np.testing.assert_allclose(np.asarray(sig), s_ref, atol=1e-4)
    np.testing.assert_allclose(np.asarray(lower), np.minimum(d_ref - 2.0 * s_ref, 2.5), atol=2e-3)


@pytest.mark.parametrize("shape", [Circle((0.0, 0.0), 0.8), Box((0.0, 0.0), (1.6, 1.0))], ids=["circle", "box"])
def test_distance_accuracy_near_known_shapes(shape):
    """Log-GPIS on exact surface samples: near the surface it is accurate, and it under-estimates
    (the (1 + λd) prefactor of the Matérn kernel biases −ln μ/λ low), which keeps bounds bounds."""
    if isinstance(shape, Circle):
        t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        P = 0.8 * np.stack([np.cos(t), np.sin(t)], -1)
    else:
        v = shape.vertices()
        P = np.concatenate([v[k] + np.linspace(0, 1, 50, endpoint=False)[:, None] * (v[(k + 1) % 4] - v[k])
                            for k in range(4)])
    gp = lg.fit(P, np.full(len(P), 1e-4), LAM, 0.01)
    rng = np.random.default_rng(3)
    X = rng.uniform(-2.5, 2.5, (3000, 2))
    true = shape.signed_distance(X)
    out = X[(true > 0.02) & (true < 1.5)]
    d_true = shape.signed_distance(out)
    d = lg.distance(lg.posterior_mean(gp, out), LAM, 2.5)
    assert np.all(d <= d_true + 0.02), np.max(d - d_true)
    near = d_true < 0.3
    assert np.max(np.abs(d - d_true)[near]) < 0.15
    assert np.max(np.abs(d - d_true)) < 0.35
    # the gradient points away from the surface (unit-ish near it)
    g = lg.distance_gradient(gp, out[near])
    n_true = np.stack([(shape.signed_distance(out[near] + [1e-5, 0]) - shape.signed_distance(out[near] - [1e-5, 0])),
                       (shape.signed_distance(out[near] + [0, 1e-5]) - shape.signed_distance(out[near] - [0, 1e-5]))], -1) / 2e-5
    cos = np.sum(g * n_true, 1) / np.linalg.norm(g, axis=1) / np.linalg.norm(n_true, axis=1)
    assert np.median(cos) > 0.95


def test_conservative_bound_eq15():
    mu = np.array([0.5, 0.5, 1e-30, 0.9])
    sig = np.array([0.1, 0.1, 0.5, 0.0])
    free = np.array([True, False, False, True])
    out = lg.conservative_distance(mu, sig, free, LAM, 2.0, 2.5)
    assert out[0] == pytest.approx(-np.log(0.7) / LAM)
    assert out[1] == pytest.approx(np.log(0.3) / LAM)
    assert out[2] == pytest.approx(-2.5)  # the ε floor = −cap
    assert out[3] == pytest.approx(-np.log(0.9) / LAM)


@pytest.mark.parametrize("temperature", [10.0, 7.0], ids=["lam=2T", "generic"])
def test_fused_batch_kernel_matches_numpy(temperature):
    """The mapper's fused fit + field kernel (one exp per pair, bounding-box-referenced ln μ) equals
    the float64 reference of eqs. (9a), (15)–(17) with the cap, near and far from the points,
    with padding points and a batch of two GPs of different sizes."""
    rng = np.random.default_rng(4)
    cap, beta = 1.5, 2.0
    pts = np.zeros((2, 128, 2), np.float32)
    valid = np.zeros((2, 128), bool)
    pv = np.zeros((2, 128), np.float32)
    nodes = np.zeros((2, 900, 2), np.float32)
    refs = []
    for b, n in enumerate((128, 70)):
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        P = np.stack([1 + 0.8 * np.cos(t), 2 + 0.5 * np.sin(t)], -1)
        pts[b], _ = lg.pad_points(P, 128)
        valid[b, :n] = True
        pv[b, :n] = rng.uniform(0.001, 0.05, n)
        X = np.concatenate([P[: 300 // 2] + rng.normal(0, 0.1, (min(n, 150), 2)),
                            rng.uniform(-1.5, 3.5, (900 - min(n, 150), 2))])
        nodes[b] = X
        gp = lg.fit(P, pv[b, :n], LAM, 0.01)
        d = lg.distance(lg.posterior_mean(gp, X), LAM, cap)
        s = np.sqrt(lg.softmin_variance(P, pv[b, :n].astype(float), X, temperature))
        refs.append(np.minimum(d - beta * s, cap))
    f = lg.fields_batch_jax(lam_is_twice_temperature=(LAM == 2 * temperature))
    with lg.single_thread_blas():
        out = np.asarray(f(pts, valid, pv, nodes, *map(np.float32, (LAM, 0.01, temperature, beta, cap))))
    for b in range(2):
        np.testing.assert_allclose(out[b], refs[b], atol=3e-3)
        assert np.mean(out[b] < cap - 1e-3) > 0.2  # the test exercises unsaturated nodes


@pytest.mark.parametrize("temperature", [10.0, 7.0], ids=["lam=2T", "generic"])
def test_cell_kernel_the_mapper_runs_matches_numpy(temperature):
    """field_cell_jax (what GPSDFMapper dispatches per refitted cell) against the float64
    reference, on a node count that is not a multiple of the chunk: only the first n_nodes are
    defined, the rest is the cap."""
    rng = np.random.default_rng(5)
    cap, beta, n, n_nodes = 1.5, 2.0, 90, lg.NODE_CHUNK + 37
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    P = np.stack([1 + 0.8 * np.cos(t), 2 + 0.5 * np.sin(t)], -1)
    pts, _ = lg.pad_points(P, 128)
    valid = np.zeros(128, bool)
    valid[:n] = True
    pv = np.zeros(128, np.float32)
    pv[:n] = rng.uniform(0.001, 0.05, n)
    M = 3 * lg.NODE_CHUNK
    nodes = np.zeros((M, 2), np.float32)
    nodes[:n_nodes] = np.concatenate([P[:60] + rng.normal(0, 0.1, (60, 2)), rng.uniform(-1.5, 3.5, (n_nodes - 60, 2))])
    X = nodes[:n_nodes].astype(float)
    gp = lg.fit(P, pv[:n].astype(float), LAM, 0.01)
    d = lg.distance(lg.posterior_mean(gp, X), LAM, cap)
    ref = np.minimum(d - beta * np.sqrt(lg.softmin_variance(P, pv[:n].astype(float), X, temperature)), cap)
    kernel = lg.field_cell_jax(lam_is_twice_temperature=(LAM == 2 * temperature))
    with lg.single_thread_blas():
        out = np.asarray(kernel(pts, valid, pv, nodes, np.int32(n_nodes), *map(np.float32, (LAM, 0.01, temperature, beta, cap))))
    assert out.shape == (M,)
    np.testing.assert_allclose(out[:n_nodes], ref, atol=3e-3)
    assert np.mean(out[:n_nodes] < cap - 1e-3) > 0.2
    np.testing.assert_array_equal(out[2 * lg.NODE_CHUNK:], cap)  # chunks past n_nodes are not computed
