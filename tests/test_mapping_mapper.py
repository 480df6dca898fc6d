"""GPSDFMapper against the exact World SDF: sign, soundness, growth, bad input, locality."""
import numpy as np
import pytest

from _scans import make_scan, path_poses, warehouse_like
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper, GroundTruthMapper, Mapper, MapUpdate
from gpcbf_gym.worlds.builtin import simple_nav

WORLD = simple_nav()
GRID = Grid2D.from_bounds(WORLD.bounds, 0.1)
TRUE = WORLD.clearance(GRID.points())
# a collision-free tour of SimpleNav
TOUR = [(1, 1), (8.5, 1.5), (8.5, 5.2), (5, 5.2), (5, 8.8), (1.5, 8.8), (1.5, 4.5)]
_RUNS = {}


def _run(noise, seed, step=1.0, config=None):
    """Map the tour; cached so several tests share one run."""
    key = (noise, seed, step, config)
    if key not in _RUNS:
        poses = path_poses(WORLD, TOUR, step)
        assert min(WORLD.clearance(np.array(p[:2])) for p in poses) > 0
        m = GPSDFMapper(GRID, config)
        rng = np.random.default_rng(seed)
        hist = []
        for p in poses:
            u = m.update(make_scan(WORLD, p, noise_std=noise, rng=rng), np.r_[p, 0.0])
            hist.append((u, m.sdf.copy()))
        _RUNS[key] = (m, hist)
    return _RUNS[key]


def test_protocol_and_shapes():
    m, hist = _run(0.05, 0)
    assert isinstance(m, Mapper)
    assert m.sdf.shape == GRID.shape and m.sdf.dtype == np.float64
    u = hist[0][0]
    assert isinstance(u, MapUpdate) and u.n_beams == 360 and u.n_dropped == 0 and u.n_surface_points > 0
    assert u.dirty is not None
    # query agrees with the grid on nodes
    P = GRID.points()[::7, ::7].reshape(-1, 2)
    np.testing.assert_allclose(m.query(P), m.sdf[::7, ::7].ravel(), atol=1e-9)


@pytest.mark.parametrize("noise", [0.01, 0.05, 0.1])
@pytest.mark.parametrize("seed", [0, 1])
def test_soundness(noise, seed):
    """ℓ_sdf ≤ true clearance on ≥ 99% of the grid after every scan, and most free space near
    observed surfaces is certified at the end."""
    m, hist = _run(noise, seed)
    for u, sdf in hist:
        assert np.mean(sdf > TRUE) <= 0.01
    sdf = hist[-1][1]
    # the certified set is truly safe (with a margin for what the 1% may contain)
    assert np.mean(TRUE[sdf >= 0] < 0) <= 0.01
    free = TRUE > 0.1
    assert np.mean(sdf[free] >= 0) > 0.6, np.mean(sdf[free] >= 0)


def test_sign_correctness():
    m, hist = _run(0.05, 0)
    sdf = hist[-1][1]
    d_true = TRUE + m.robot_radius
    # every node inside an obstacle is negative; deep free nodes are mostly positive (certified)
    assert np.all(sdf[d_true < 0] < 0)
    deep_free = d_true > 1.0
    assert np.mean(sdf[deep_free] > 0) > 0.8
    # the model evaluated off-grid gives the same signs
    rng = np.random.default_rng(5)
    X = rng.uniform(0, 10, (2000, 2))
    lm = m.query_model(X)
    assert np.all(lm[WORLD.signed_distance(X) < 0] < 0)
    assert np.mean(lm > WORLD.clearance(X)) <= 0.01


def test_distance_accuracy_in_certified_space():
    """Where certified, the bound is not uselessly loose: within 0.6 m of the truth for ≥ 90%."""
    _, hist = _run(0.05, 0)
    sdf = hist[-1][1]
    ok = sdf >= 0
    gap = TRUE[ok] - sdf[ok]
    assert np.mean(gap < 0.6) > 0.9, np.percentile(gap, [50, 90])


def test_monotone_growth_default():
    assert GPSDFConfig.paper().monotone
    _, hist = _run(0.1, 0)
    for (_, a), (_, b) in zip(hist[:-1], hist[1:]):
        safe = a >= 0
        assert np.all(b[safe] >= a[safe])  # Assumption 2: ℓ_{j+1} ≥ ℓ_j on the old safe set ⊆ new one


def test_dirty_region_covers_every_change():
    _, hist = _run(0.05, 0)
    prev = np.full(GRID.shape, hist[0][1].min())
    for u, sdf in hist:
        diff = sdf != prev
        if u.dirty is None:
            assert not diff.any()
        else:
            i0, i1, j0, j1 = u.dirty
            outside = diff.copy()
            outside[i0:i1, j0:j1] = False
            assert not outside.any()
        prev = sdf


def test_bad_input_is_dropped_and_counted():
    m = GPSDFMapper(GRID)
    s = make_scan(WORLD, (5.0, 5.0, 0.3), noise_std=0.05)
    s["ranges"] = s["ranges"].copy()
    s["ranges"][:5] = np.nan
    s["ranges"][5:8] = np.inf
    s["ranges"][8:10] = -1.0
    s["hit"] = s["hit"].copy()
    s["hit"][10:14] = False
    s["ranges"][10:14] = s["range_max"]
    s["points"] = None  # endpoints are recomputed from origin/angles/ranges
    u = m.update(s, np.array([5.0, 5.0, 0.3, 0.0]))
    assert u.n_dropped == 14 and u.n_beams == 360
    assert np.isfinite(m.sdf).all()
    before = m.sdf.copy()
    empty = {"ranges": np.zeros(0), "angles": np.zeros(0), "points": np.zeros((0, 2)), "hit": np.zeros(0, bool),
             "origin": np.array([5.0, 5.0, 0.0]), "range_max": 30.0, "noise_std": 0.05}
    u = m.update(empty, np.zeros(4))
    assert u.dirty is None and u.n_beams == 0
    all_bad = dict(s, ranges=np.full(360, np.nan))
    u = m.update(all_bad, np.zeros(4))
    assert u.dirty is None and u.n_dropped == 360
    np.testing.assert_array_equal(m.sdf, before)
    with pytest.raises(ValueError, match="ranges"):
        m.update({"angles": np.zeros(3)}, np.zeros(4))
    with pytest.raises(ValueError, match="dict"):
        m.update([1, 2, 3], np.zeros(4))


def test_unobserved_is_negative_and_reset():
    m = GPSDFMapper(GRID)
    assert np.all(m.sdf < 0)
    m.update(make_scan(WORLD, (1.0, 1.0, 0.0)), np.zeros(4))
    assert np.any(m.sdf > 0)
    m.reset()
    assert np.all(m.sdf < 0) and len(m.surface_points) == 0


def test_config_validation():
    with pytest.raises(ValueError, match="distance_cap"):
        GPSDFConfig.paper(distance_cap=3.0)
    with pytest.raises(ValueError, match="tau"):
        GPSDFConfig.paper(tau=0.5)
    c = GPSDFConfig.paper()
    assert (c.cell_half_width, c.hinges_per_cell, c.max_surface_points, c.lam) == (2.5, 10, 256, 20.0)


def test_ground_truth_mapper():
    gt = GroundTruthMapper(WORLD, GRID)
    assert isinstance(gt, Mapper)
    np.testing.assert_allclose(gt.sdf, TRUE)
    u = gt.update({}, np.zeros(4))
    assert u.dirty == (0, GRID.shape[0], 0, GRID.shape[1])
    assert gt.update({}, np.zeros(4)).dirty is None
    np.testing.assert_allclose(gt.query(np.array([[3.5, 3.0]])), [-0.8 - gt.robot_radius])


@pytest.mark.slow
def test_warehouse_scale_locality_and_soundness():
    """In a 30 × 50 m world an update touches only the local cells near the robot's beams, and
    the map stays sound."""
    w = warehouse_like()
    grid = Grid2D.from_bounds(w.bounds, 0.1)
    m = GPSDFMapper(grid)
    true = w.clearance(grid.points())
    rng = np.random.default_rng(0)
    poses = path_poses(w, [(1.5, 1.5), (1.5, 20.0), (6.75, 20.0)], 2.0)
    for p in poses:
        u = m.update(make_scan(w, p, rng=rng), np.zeros(4))
    assert np.mean(m.sdf > true) <= 0.01
    assert np.mean(true[m.sdf >= 0] < 0) == 0.0
    i0, i1, j0, j1 = u.dirty
    assert (i1 - i0) * (j1 - j0) < grid.shape[0] * grid.shape[1]


def test_max_range_used_limits_evidence():
    """Beams longer than max_range_used give free evidence up to it and no hit: nothing beyond
    it (plus an RBF width) is certified, the hits beyond it make no surface points, and the
    limited map is still sound."""
    pose = (5.0, 5.0, 0.3)
    scan = make_scan(WORLD, pose, noise_std=0.05)
    m = GPSDFMapper(GRID, GPSDFConfig.paper(max_range_used=2.0))
    u = m.update(scan, np.r_[pose, 0.0])
    assert u.n_dropped == 0
    r = np.linalg.norm(GRID.points() - np.array(pose[:2]), axis=-1)
    assert np.any(m.sdf >= 0)
    assert np.all(m.sdf[r > 2.0 + 1.0 + 0.5] < 0)  # max_range_used + near_distance + an RBF reach
    assert np.mean(m.sdf > TRUE) <= 0.01
    full = GPSDFMapper(GRID, GPSDFConfig.paper(max_range_used=None))
    full.update(scan, np.r_[pose, 0.0])
    assert np.sum(full.sdf >= 0) > np.sum(m.sdf >= 0)
    with pytest.raises(ValueError, match="max_range_used"):
        GPSDFConfig.paper(max_range_used=0.0)


def test_begin_update_then_flush_is_update():
    """The two halves of an update (the pipelined map of the scheduler) give bit for bit what
    ``update`` gives, ``sdf`` completes a pending update, and ``reset`` drops one."""
    poses = path_poses(WORLD, TOUR[:3], 1.0)[:8]
    scans = [make_scan(WORLD, p, noise_std=0.05, rng=np.random.default_rng(k)) for k, p in enumerate(poses)]
    ref, split = GPSDFMapper(GRID), GPSDFMapper(GRID)
    for p, scan in zip(poses, scans):
        before = split._sdf.copy()
        u_ref = ref.update(scan, np.r_[p, 0.0])
        split.begin_update(scan, np.r_[p, 0.0])
        assert split.pending
        np.testing.assert_array_equal(split._sdf, before)  # nothing combined yet
        u = split.flush()
        assert not split.pending and split.flush() is None
        np.testing.assert_array_equal(split.sdf, ref.sdf)
        assert (u.dirty, u.n_surface_points, u.n_refit) == (u_ref.dirty, u_ref.n_surface_points, u_ref.n_refit)
    split.begin_update(scans[0], np.r_[poses[0], 0.0])
    ref.update(scans[0], np.r_[poses[0], 0.0])
    np.testing.assert_array_equal(split.sdf, ref.sdf)  # the property flushes
    split.begin_update(scans[1], np.r_[poses[1], 0.0])
    split.reset()
    assert not split.pending and split.flush() is None
    assert np.all(split.sdf < 0)

    # nothing is lost when calls mix: a begun update completed by the next call is reported
    ref, split = GPSDFMapper(GRID), GPSDFMapper(GRID)
    u0 = ref.update(scans[0], np.r_[poses[0], 0.0])
    u1 = ref.update(scans[1], np.r_[poses[1], 0.0])
    u2 = ref.update(scans[2], np.r_[poses[2], 0.0])
    assert split.begin_update(scans[0], np.r_[poses[0], 0.0]) is None
    assert split.begin_update(scans[1], np.r_[poses[1], 0.0]).dirty == u0.dirty
    both = split.update(scans[2], np.r_[poses[2], 0.0])  # completes scan 1, then maps scan 2
    (a0, a1, b0, b1), (c0, c1, d0, d1) = u1.dirty, u2.dirty
    assert both.dirty == (min(a0, c0), max(a1, c1), min(b0, d0), max(b1, d1))
    assert both.n_beams == u1.n_beams + u2.n_beams and both.n_refit == u1.n_refit + u2.n_refit
    np.testing.assert_array_equal(split.sdf, ref.sdf)


def test_fuse_defers_the_surface_and_gps_but_keeps_every_scan():
    """``fuse`` (the scheduler's lazy map): the BHM posterior and the hit cap take every scan at
    once, bit for bit as ``update`` would, while ℓ_sdf is left for later; one fused scan then
    ``refresh`` is exactly ``update``; several fused scans give a sound map of all of them (the
    same criterion as the eager map's). Readers (``sdf``, ``query``, the surface points) see the
    map as last built and change nothing; ``reset`` drops stale scans."""
    poses = path_poses(WORLD, TOUR, 1.0)[:12]
    scans = [make_scan(WORLD, p, noise_std=0.05, rng=np.random.default_rng(k)) for k, p in enumerate(poses)]
    ref, lazy = GPSDFMapper(GRID), GPSDFMapper(GRID)
    u_ref = ref.update(scans[0], np.r_[poses[0], 0.0])
    first = int(np.sum(ref.sdf >= 0))
    assert lazy.fuse(scans[0], np.r_[poses[0], 0.0]) is None
    assert lazy.stale and not lazy.pending
    assert np.all(lazy._sdf < 0)  # nothing combined yet
    u = lazy.refresh()
    assert not lazy.stale and lazy.refresh() is None
    np.testing.assert_array_equal(lazy._sdf, ref.sdf)  # one scan: exactly update
    assert (u.dirty, u.n_beams, u.n_refit) == (u_ref.dirty, u_ref.n_beams, u_ref.n_refit)

    eager_certified = []
    for k in range(1, len(scans)):
        x = np.r_[poses[k], 0.0]
        ref.update(scans[k], x)
        eager_certified.append(int(np.sum(ref.sdf >= 0)))
        before = lazy._sdf.copy()
        lazy.fuse(scans[k], x)
        np.testing.assert_array_equal(lazy._state.mean, ref._state.mean)  # every scan in the BHM
        np.testing.assert_array_equal(lazy._state.var, ref._state.var)
        np.testing.assert_array_equal(lazy._hit_cap, ref._hit_cap)
        np.testing.assert_array_equal(lazy._sdf, before)  # ℓ waits for a reader
    u = lazy.refresh()  # eleven scans at once
    assert u.n_beams == 11 * 360 and u.dirty is not None
    sdf = lazy.sdf
    assert not lazy.stale
    assert np.mean(sdf > TRUE) <= 0.01 and np.mean(TRUE[sdf >= 0] < 0) <= 0.01
    # the lazy map certifies what the eager one does at the end (all the scans are in it)
    assert np.sum(sdf >= 0) >= 0.95 * eager_certified[-1], (np.sum(sdf >= 0), eager_certified[-1])
    assert np.sum(sdf >= 0) > 1.5 * first  # and more than the first scan's map: the later scans count

    # readers see the map as last built and build nothing: sdf, query, surface points
    a, b = GPSDFMapper(GRID), GPSDFMapper(GRID)
    a.update(scans[0], np.r_[poses[0], 0.0])
    b.update(scans[0], np.r_[poses[0], 0.0])
    built = a.sdf.copy()
    for k in range(1, 4):
        a.fuse(scans[k], np.r_[poses[k], 0.0])
        b.fuse(scans[k], np.r_[poses[k], 0.0])
    P = GRID.points()[::9, ::9].reshape(-1, 2)
    np.testing.assert_allclose(a.query(P), built[::9, ::9].ravel(), atol=1e-9)
    np.testing.assert_array_equal(a.sdf, built)
    assert a.stale and len(a.surface_points) == len(b.surface_points) > 0
    a.query_model(P)  # the current model: it builds the stale scans (a diagnostic)
    assert not a.stale
    assert b.refresh() is not None and not b.stale
    np.testing.assert_array_equal(a.sdf, b.sdf)  # the same build as refresh()
    b.fuse(scans[4], np.r_[poses[4], 0.0])
    b.reset()
    assert not b.stale and np.all(b.sdf < 0)

    # a pending update completed by a reader is reported by the next flush, as if completed there
    a, b = GPSDFMapper(GRID), GPSDFMapper(GRID)
    for m in (a, b):
        m.update(scans[0], np.r_[poses[0], 0.0])
        m.begin_update(scans[1], np.r_[poses[1], 0.0])
    _ = a.sdf  # completes scan 1 quietly
    assert not a.pending
    ua, ub = a.flush(), b.flush()
    assert ua is not None and (ua.dirty, ua.n_beams, ua.n_refit) == (ub.dirty, ub.n_beams, ub.n_refit)
    assert a.flush() is None
    np.testing.assert_array_equal(a.sdf, b.sdf)


@pytest.mark.parametrize("fail_at", [1, 2, 3])
def test_a_failed_build_keeps_the_fused_scans_and_the_retry_rebuilds_them(fail_at):
    """A build that fails part-way (a transient error in one cell's refit) leaves the fused scans
    stale, and the retry refits the cells in full: its map equals a build that never failed
    (a cell whose new mask was stored before its refit failed used to be skipped)."""
    grid = Grid2D.from_bounds(WORLD.bounds, 0.2)
    poses = path_poses(WORLD, TOUR, 1.0)[:6]
    scans = [make_scan(WORLD, p, noise_std=0.05, rng=np.random.default_rng(k)) for k, p in enumerate(poses)]
    clean, failed = GPSDFMapper(grid), GPSDFMapper(grid)
    for m in (clean, failed):
        m.update(scans[0], np.r_[poses[0], 0.0])
        for k in range(1, 5):
            m.fuse(scans[k], np.r_[poses[k], 0.0])
    clean.refresh()
    calls, inner = [0], failed._eval_field

    def flaky(*a):
        calls[0] += 1
        if calls[0] == fail_at:
            raise RuntimeError("transient")
        return inner(*a)
    failed._eval_field = flaky
    with pytest.raises(RuntimeError, match="transient"):
        failed.refresh()
    assert failed.stale
    failed._eval_field = inner
    assert failed.refresh().n_refit >= 1 and not failed.stale
    np.testing.assert_array_equal(failed.sdf, clean.sdf)


def test_a_reader_on_another_thread_loses_no_update():
    """A robot's dashboard reads the map from its own thread while the map loop updates it:
    every update still reports what it did (it returned None when the reader completed it
    between begin_update and flush: the filter then skipped the hand-over), and the map is the
    one built without a reader."""
    import threading
    import time

    grid = Grid2D.from_bounds(WORLD.bounds, 0.2)
    poses = path_poses(WORLD, TOUR, 0.5)[:20]
    scans = [make_scan(WORLD, p, noise_std=0.05, rng=np.random.default_rng(k)) for k, p in enumerate(poses)]
    ref, m = GPSDFMapper(grid), GPSDFMapper(grid)
    for p, scan in zip(poses, scans):
        ref.update(scan, np.r_[p, 0.0])
    errors, stop = [], threading.Event()
    finish = m._finish

    def slow_finish(*a):  # a reader completing an update takes its time: the writer meanwhile
        if threading.current_thread() is t:  # found nothing pending and reported nothing
            time.sleep(0.005)
        return finish(*a)
    m._finish = slow_finish
    flush = m.flush

    def slow_flush():  # and the writer pauses between begin_update and its flush
        if m.pending and threading.current_thread() is not t:
            time.sleep(0.005)
        return flush()
    m.flush = slow_flush

    def reader():
        try:
            while not stop.is_set():
                _ = m.sdf, len(m.surface_points), m.query(np.array([[5.0, 5.0]]))
        except Exception as e:  # noqa: BLE001 (reported below)
            errors.append(repr(e))
    t = threading.Thread(target=reader)
    t.start()
    try:
        reports = [m.update(scan, np.r_[p, 0.0]) for p, scan in zip(poses, scans)]
    finally:
        stop.set()
        t.join()
    assert not errors and all(u is not None and u.n_beams == 360 for u in reports)
    np.testing.assert_array_equal(m.sdf, ref.sdf)


def test_hits_bound_the_map_where_the_bhm_smooths_a_thin_pole_away():
    """A 10 cm pole seen from 1.5 m is hit by 3 beams among ~4,700 free samples: the 0.5 m RBFs
    keep q ≥ τ over it, no contour forms, and its centre was certified +1.1 m clear. The measured
    hits bound ℓ there (|x − hit| + noise + snap − radius), and later scans cannot lift it back
    (the monotone rule applies under that bound)."""
    from gpcbf_gym.worlds.world import Circle, World

    world = World("pole", (0.0, 0.0, 10.0, 10.0), (3.5, 5.0, 0.0), ((9.0, 9.0),), (Circle((5.0, 5.0), 0.05),))
    grid = Grid2D.from_bounds(world.bounds, 0.1)
    true = world.clearance(grid.points())

    def mapped(config=None, cap=True):
        m = GPSDFMapper(grid, config)
        if not cap:
            m._stamp_hits = lambda hits, noise: None
        rng = np.random.default_rng(0)
        for _ in range(3):
            m.update(make_scan(world, (3.5, 5.0, 0.0), noise_std=0.05, rng=rng), np.array([3.5, 5.0, 0.0, 0.0]))
        return m

    def certified_in_collision(m):
        return int(np.count_nonzero((m.sdf >= 0.0) & (true < 0.0)))

    # the BHM alone: no hit cap (and, at the default, no trimming of the free samples beside the pole's shadow)
    m, bare = mapped(), mapped(cap=False)
    assert bare.query(np.array([[5.0, 5.0]]))[0] > 1.0  # what the BHM alone certifies there
    # the shadow trimming of GPSDFConfig.sound() alone removes it too
    assert mapped(GPSDFConfig.sound(hit_cap="far"), cap=False).query(np.array([[5.0, 5.0]]))[0] < 0.0
    assert m.query(np.array([[5.0, 5.0]]))[0] < 0.0
    assert certified_in_collision(m) < certified_in_collision(bare)  # 37 < 45 (README)
    assert certified_in_collision(mapped(GPSDFConfig.paper(hinges_per_cell=20))) == 0  # the finer lattice's remedy
    cap = m._hit_cap
    assert np.isfinite(cap).any() and np.all(m.sdf <= cap + 1e-12)
    m.reset()
    assert np.all(np.isinf(m._hit_cap))


@pytest.mark.parametrize("kw", [dict(beta=float("nan")), dict(beta=-2.0), dict(noise_var=-0.1), dict(noise_var=float("nan")),
                                dict(surface_resolution=0.0), dict(rbf_scale=0.0), dict(lam=float("inf")),
                                dict(free_samples_per_beam=2.5)])
def test_config_rejects_values_that_made_the_bound_unsound(kw):
    with pytest.raises(ValueError):
        GPSDFConfig.paper(**kw)


def test_a_nan_field_value_is_unsafe_not_the_cap(monkeypatch):
    """np.fmin skips NaN (it marks 'not evaluated' where q < τ); where q certifies, a NaN field
    value would have become the distance cap: the most certified value there is."""
    m = GPSDFMapper(GRID)
    real = m._field_of
    monkeypatch.setattr(m, "_field_of", lambda cell: np.full_like(real(cell), np.nan))
    rng = np.random.default_rng(0)
    m.update(make_scan(WORLD, (1.0, 1.0, 0.0), noise_std=0.05, rng=rng), np.array([1.0, 1.0, 0.0, 0.0]))
    assert np.all(m.sdf < 0.0)


def test_bad_range_max_and_ground_truth_queries():
    from gpcbf_gym.mapping import ScanError

    m = GPSDFMapper(GRID)
    scan = make_scan(WORLD, (1.0, 1.0, 0.0), noise_std=0.05, rng=np.random.default_rng(0))
    m.update({**scan, "range_max": None}, np.array([1.0, 1.0, 0.0, 0.0]))  # None: no range limit
    for bad in ("far", float("nan"), -1.0):
        with pytest.raises(ScanError, match="range_max"):
            m.update({**scan, "range_max": bad}, np.array([1.0, 1.0, 0.0, 0.0]))
    gt = GroundTruthMapper(WORLD, GRID)
    out = gt.query(np.array([[np.nan, 1.0], [1.0, np.inf], [2.0, 2.0]]))
    assert np.all(np.isfinite(out)) and out[0] < 0 and out[1] < 0
    assert out[2] == pytest.approx(WORLD.clearance(np.array([2.0, 2.0])))


def test_an_update_revisits_every_cell_a_changed_hinge_reaches_when_a_reach_spans_three_cells():
    """With 4 hinges per cell a hinge's RBF reach (3 hinge spacings each way) spans 1.5 cells, so
    the cells of its reach's four corners leave out the middle row or column of the box they span.
    A single hit at (6.746, 6.422) changes hinges whose boxes have such a middle cell that no
    changed hinge has as a corner: the update must still revisit it. On a fresh mapper every
    revisited cell is refitted (it has no mask yet), so ``n_refit`` counts the revisited cells;
    the cells that must be revisited are computed here from the changed hinges, cell by cell."""
    config = GPSDFConfig.paper(hinges_per_cell=4, cell_half_width=1.0, distance_cap=1.0,
                               free_samples_per_beam=0, near_samples_per_beam=0)
    grid = Grid2D.from_bounds((0.0, 0.0, 12.0, 12.0), 0.25)
    m = GPSDFMapper(grid, config)
    origin, hit = np.array([5.5, 6.422]), np.array([6.746, 6.422])
    scan = {"ranges": np.array([hit[0] - origin[0]]), "angles": np.zeros(1), "hit": np.ones(1, bool),
            "origin": np.r_[origin, 0.0], "range_max": 30.0, "noise_std": 0.0}
    upd = m.update(scan)
    lat, C, n = m._lattice, config.cell_size, 6
    changed = np.argwhere(m._state.var != config.prior_var)  # the hinges the hit touched
    assert len(changed)
    hinges = np.asarray(lat.lo) + changed * lat.spacing
    reach = (lat.support // 2) * lat.spacing

    def cells_met(lo, hi):  # cells [a·C, (a+1)·C) that [lo, hi] meets (the outer ones unbounded)
        return [a for a in range(n) if (a == n - 1 or lo < (a + 1) * C) and (a == 0 or hi >= a * C)]

    boxes = [(cells_met(x - reach, x + reach), cells_met(y - reach, y + reach)) for x, y in hinges]
    expected = {(a, b) for xs, ys in boxes for a in xs for b in ys}
    corners = {(xs[i], ys[j]) for xs, ys in boxes for i in (0, -1) for j in (0, -1)}
    assert max(len(xs) for xs, _ in boxes) == 3 and expected - corners  # the case: a middle cell
    assert upd.n_refit == len(expected)


def test_monotone_growth_of_a_polygon_footprint():
    """A polygon's ℓ(x, y, θ) reads the map below ℓ_sdf = 0 (its cover disks are smaller than the
    map's disk): with the monotone rule reaching down to ``monotone_floor`` it only grows on its
    own certified set too; with the disk's floor of 0 it drops there."""
    from gpcbf_gym.footprint import Footprint, filter_cover, filter_covers, footprint_constraint, heading_drop
    from gpcbf_gym.worlds.world import JACKAL_RADIUS

    fp, n_theta = Footprint.jackal(), 24
    covers, body = filter_covers(fp, GRID.spacing, n_theta), filter_cover(fp, GRID.spacing, n_theta)
    drop, floor = heading_drop(body, n_theta), body.radius - JACKAL_RADIUS
    drops = {}
    for key, config in (("disk floor", None), ("footprint floor", GPSDFConfig.paper(monotone_floor=floor))):
        _, hist = _run(0.05, 0, config=config)
        drops[key] = 0
        for (_, a), (_, b) in zip(hist[:-1], hist[1:]):
            la = footprint_constraint(a + JACKAL_RADIUS, GRID.spacing, covers, drop)
            lb = footprint_constraint(b + JACKAL_RADIUS, GRID.spacing, covers, drop)
            safe = la >= 0
            drops[key] += int(np.sum(lb[safe] < la[safe]))
    assert drops["footprint floor"] == 0 and drops["disk floor"] > 0, drops


def test_monotone_floor_is_checked():
    with pytest.raises(ValueError, match="monotone_floor"):
        GPSDFConfig.paper(monotone_floor=0.1)
    with pytest.raises(ValueError, match="monotone_floor"):
        GPSDFConfig.paper(monotone_floor=float("nan"))
    with pytest.raises(ValueError, match="above −robot_radius"):
        GPSDFMapper(GRID, GPSDFConfig.paper(monotone_floor=-0.4))
