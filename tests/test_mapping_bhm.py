"""The Bayesian Hilbert map update against a dense reference of the same model.

The reference builds Φ densely from the RBF definition (with the same support truncation),
solves the Jaakkola–Jordan posterior mean with a dense solve, and keeps the diagonal
covariance, so it shares no code with ``bhm.sparse_features`` / ``bhm.bhm_update``.
"""
import numpy as np
import pytest

from gpcbf_gym.mapping import bhm as B

LAT = B.HingeLattice.covering((0.0, 0.0), (4.0, 3.0), 0.5)


def dense_features(lat, pts):
    """Φ (S, N) straight from φ = exp(−γ‖x − h‖²) on the support² nearest hinges, φ ≤ 1e-6 dropped."""
    hx, hy = lat.axis(0), lat.axis(1)
    Phi = np.zeros((len(pts), lat.shape[0] * lat.shape[1]))
    s = lat.support
    for n, (x, y) in enumerate(pts):
        bx = int(np.floor((x - lat.lo[0]) / lat.spacing)) - (s // 2 - 1)
        by = int(np.floor((y - lat.lo[1]) / lat.spacing)) - (s // 2 - 1)
        for i in range(bx, bx + s):
            for j in range(by, by + s):
                if 0 <= i < lat.shape[0] and 0 <= j < lat.shape[1]:
                    v = np.exp(-lat.gamma * ((x - hx[i]) ** 2 + (y - hy[j]) ** 2))
                    if v > 1e-6:
                        Phi[n, i * lat.shape[1] + j] = v
    return Phi


def dense_update(mu0, var0, Phi, y, w, n_iter):
    lam = lambda xi: np.tanh(np.maximum(np.abs(xi), 1e-6) / 2) / (4 * np.maximum(np.abs(xi), 1e-6))
    mu, var = mu0.copy(), var0.copy()
    xi = np.sqrt(Phi**2 @ var0 + (Phi @ mu0) ** 2)
    for _ in range(n_iter):
        A = np.diag(1 / var0) + 2 * Phi.T @ ((w * lam(xi))[:, None] * Phi)
        mu = np.linalg.solve(A, mu0 / var0 + Phi.T @ (w * (y - 0.5)))
        var = 1 / np.diag(A)
        xi = np.sqrt(Phi**2 @ var + (Phi @ mu) ** 2)
    return mu, var


@pytest.mark.parametrize("seed", [0, 1])
def test_update_matches_dense_reference(seed):
    rng = np.random.default_rng(seed)
    # samples everywhere, including beyond the lattice edge (features clipped there)
    pts = rng.uniform((-1.0, -1.0), (5.0, 4.0), size=(300, 2))
    occ = rng.random(300) < 0.3
    w = np.where(occ, 2.0, 1.0)
    idx, phi = B.sparse_features(LAT, pts)
    Phi = dense_features(LAT, pts)
    # the sparse features are the dense ones
    rebuilt = np.zeros_like(Phi)
    for n in range(len(pts)):
        np.add.at(rebuilt[n], idx[n], np.where(phi[n] > 1e-6, phi[n], 0.0))
    np.testing.assert_allclose(rebuilt, Phi, rtol=1e-12, atol=1e-15)
    prior = B.BHMState.prior(LAT, 1.0)
    # a non-trivial prior: the posterior of a first batch
    state, _ = B.bhm_update(prior, idx[:100], phi[:100], occ[:100], w[:100], n_iter=2, cg_iter=500)
    mu_ref, var_ref = dense_update(prior.mean.ravel(), prior.var.ravel(), Phi[:100], occ[:100].astype(float), w[:100], 2)
    np.testing.assert_allclose(state.mean.ravel(), mu_ref, atol=1e-5)  # CG stops at its tolerance
    np.testing.assert_allclose(state.var.ravel(), var_ref, rtol=1e-6)  # ξ uses that mean
    post, touched = B.bhm_update(state, idx[100:], phi[100:], occ[100:], w[100:], n_iter=2, cg_iter=500)
    mu_ref2, var_ref2 = dense_update(mu_ref, var_ref, Phi[100:], occ[100:].astype(float), w[100:], 2)
    np.testing.assert_allclose(post.mean.ravel(), mu_ref2, atol=1e-5)
    np.testing.assert_allclose(post.var.ravel(), var_ref2, rtol=1e-6)
    # touched = the hinges some kept feature reaches; the others keep the prior exactly
    np.testing.assert_array_equal(touched, np.flatnonzero(np.abs(Phi[100:]).sum(0)))
    untouched = np.setdiff1d(np.arange(Phi.shape[1]), touched)
    np.testing.assert_array_equal(post.mean.ravel()[untouched], state.mean.ravel()[untouched])
    np.testing.assert_array_equal(post.var.ravel()[untouched], state.var.ravel()[untouched])


def test_prediction_on_a_grid_matches_points():
    rng = np.random.default_rng(3)
    state = B.BHMState(rng.normal(size=LAT.shape), rng.uniform(0.1, 1.0, LAT.shape))
    xs, ys = np.linspace(0.0, 4.0, 9), np.linspace(0.0, 3.0, 7)
    m, v = B.predict_logit_grid(LAT, state, xs, ys)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    mp, vp = B.predict_logit(LAT, state, np.stack([X, Y], -1))
    # the grid path uses every hinge within reach, the point path the support² nearest: the
    # difference is the truncated RBF tail
    np.testing.assert_allclose(m, mp, atol=1e-4)
    np.testing.assert_allclose(v, vp, atol=1e-4)


def test_one_sample_touches_exactly_its_kept_hinges():
    """The truncation: a hinge whose feature is ≤ 1e-6 is not touched and keeps its prior."""
    pts = np.array([[1.37, 2.11]])
    idx, phi = B.sparse_features(LAT, pts)
    Phi = dense_features(LAT, pts)
    assert 0 < np.count_nonzero(Phi) < np.count_nonzero(phi)  # some features are truncated
    prior = B.BHMState.prior(LAT, 1.0)
    post, touched = B.bhm_update(prior, idx, phi, np.array([True]))
    np.testing.assert_array_equal(touched, np.flatnonzero(Phi[0]))
    changed = np.flatnonzero((post.mean.ravel() != 0) | (post.var.ravel() != 1.0))
    np.testing.assert_array_equal(changed, touched)
