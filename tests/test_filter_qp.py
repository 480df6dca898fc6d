"""The OSQP filter QP against an exact reference solve and a brute-force grid search."""
import numpy as np
import pytest

from gpcbf_gym.filters import CBFQP, FilterConfig, solve_box_halfspace_qp

LO, HI = np.array([-0.5, -1.5]), np.array([0.5, 1.5])


def _random_problems(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.normal(size=2), rng.normal(), rng.uniform(-0.2, 1.0), rng.uniform(LO, HI)


def test_reference_solver_matches_brute_force():
    w = 1.0 / (HI - LO) ** 2
    g = np.stack(np.meshgrid(np.linspace(LO[0], HI[0], 401), np.linspace(LO[1], HI[1], 401)), -1).reshape(-1, 2)
    for lg, lf, h, un in _random_problems(40, seed=1):
        b = -(lf + 0.2 * h)
        ref = solve_box_halfspace_qp(w, un, lg, b, LO, HI)
        feas = g @ lg >= b
        if not feas.any():
            assert ref is None or lg @ ref >= b - 1e-9
            continue
        assert ref is not None
        cost = ((g - un) ** 2 * w).sum(-1)
        best = g[feas][np.argmin(cost[feas])]
        assert lg @ ref >= b - 1e-9
        # the grid optimum can only be worse than the exact one (up to grid resolution)
        assert ((ref - un) ** 2 * w).sum() <= ((best - un) ** 2 * w).sum() + 1e-9


def test_osqp_matches_exact_solution_and_meets_cbf_row():
    qp = CBFQP(LO, HI, FilterConfig(gamma=0.2))
    statuses = set()
    for lg, lf, h, un in _random_problems(1500):
        r = qp.solve(h, lf, lg, un)
        statuses.add(r.status)
        assert np.all(np.isfinite(r.u)) and np.all(r.u >= LO) and np.all(r.u <= HI)
        ref = solve_box_halfspace_qp(qp.weights, un, lg, -(lf + 0.2 * h), LO, HI)
        if ref is None:
            assert r.fallback and r.status == "infeasible"
            np.testing.assert_array_equal(r.u, qp.best_control(lg))
            continue
        assert r.residual >= -1e-6
        if not r.fallback:
            assert np.abs(r.u - ref).max() <= 1e-5
    assert {"nominal", "solved", "infeasible"} <= statuses


def test_extension_fast_path_equals_public_osqp_api():
    """CBFQP calls OSQP's pybind11 solver directly when it can; the public API must agree."""
    fast, public = CBFQP(LO, HI), CBFQP(LO, HI)
    assert fast._ext is not None  # the installed osqp has the extension methods we use
    public._ext = None
    for lg, lf, h, un in _random_problems(400, seed=5):
        a, b = fast.solve(h, lf, lg, un), public.solve(h, lf, lg, un)
        assert a.status == b.status and a.fallback == b.fallback
        np.testing.assert_allclose(a.u, b.u, atol=1e-12)


def test_nominal_safe_action_passes_unchanged():
    qp = CBFQP(LO, HI)
    r = qp.solve(h=1.0, lf=0.0, lg=np.array([1.0, 0.0]), u_nom=np.array([0.1, 0.2]))
    assert r.status == "nominal" and not r.fallback
    np.testing.assert_array_equal(r.u, [0.1, 0.2])


def test_infeasible_reports_fallback_to_best_control():
    qp = CBFQP(LO, HI)
    # need lg·u ≥ 10 but max over the box is 0.5
    r = qp.solve(h=0.0, lf=-10.0, lg=np.array([1.0, 0.0]), u_nom=np.array([-0.5, 0.0]))
    assert r.fallback and r.status == "infeasible"
    np.testing.assert_array_equal(r.u, [0.5, 0.0])


def test_osqp_does_not_print(capfd):
    qp = CBFQP(LO, HI)
    for lg, lf, h, un in _random_problems(200, seed=3):
        qp.solve(h, lf, lg, un)
    out, _ = capfd.readouterr()
    assert out == ""


def test_concurrent_solves_keep_stdout(capfd):
    """Solves in two threads share the stdout redirect; fd 1 ends where it started (unguarded
    save/restore pairs once interleaved and left it on /dev/null)."""
    import os
    import threading

    before = os.fstat(1)

    def work(seed):
        qp = CBFQP(LO, HI)
        rng = np.random.default_rng(seed)
        for _ in range(5000):  # an unsafe nominal input: every call goes through OSQP
            qp.solve(0.1, -0.5, rng.normal(size=2), np.array([-0.5, 0.0]))

    threads = [threading.Thread(target=work, args=(s,)) for s in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    after = os.fstat(1)
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)
    print("still visible")
    assert capfd.readouterr().out == "still visible\n"


@pytest.mark.parametrize("kw", [dict(gamma=-1.0), dict(gamma=float("nan")), dict(gamma=float("inf")),
                                dict(cbf_tol=-1.0), dict(cbf_tol=float("nan")), dict(eps_abs=0.0, eps_rel=0.0),
                                dict(eps_rel=float("inf")), dict(max_iter=0), dict(max_iter=2.5),
                                dict(max_iter=float("inf"))])
def test_bad_config_values(kw):
    with pytest.raises(ValueError):
        FilterConfig(**kw)


def test_edge_config_values_are_valid():
    FilterConfig(eps_abs=0.0)  # OSQP takes it when eps_rel > 0
    FilterConfig(cbf_tol=0.0)


def test_bad_config():
    with pytest.raises(ValueError):
        FilterConfig(gamma=-1.0)
    with pytest.raises(ValueError):
        FilterConfig(nan_action="ignore")
    with pytest.raises(ValueError):
        CBFQP([0.0, 1.0], [0.0, 2.0])
