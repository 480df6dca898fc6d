"""ℓ_sdf stays below the exact clearance on generated worlds it was never tuned on.

A handful of scans from fixed poses (the start of a PD episode) in three generated worlds whose
geometry defeats the BHM's smoothing: a thin wall's end seen from a few metres (rooms), a
sliver seen edge-on and an occlusion shadow (forest), and a shelf face seen edge-on from 2–7 m
by a robot turning in place at the end of the aisle (warehouse: every heading shifts the beams,
and some scan grazes the face). After every scan at most 1 % of the
certified nodes may over-estimate the exact clearance and at most 0.1 % may truly be in
collision, while a fair share of the free space is still certified. The setting is
``GPSDFConfig.sound()``; the paper's bound (the default) fails these cases.
"""
import numpy as np
import pytest

from _scans import make_scan
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.mapping import GPSDFConfig, GPSDFMapper
from gpcbf_gym.mapping.beams import shadowed
from gpcbf_gym.worlds import generate_world

CASES = {
    ("forest", 2): ([(4.46, 4.93, 0.87), (5.12, 5.6, 0.79), (5.68, 6.76, 1.95), (5.42, 7.36, 1.8),
                     (5.53, 8.0, 0.98)], 0.3),
    ("rooms", 1): ([(9.41, 13.1, 3.14), (9.17, 13.04, -2.84), (8.52, 12.82, -2.8), (7.68, 12.52, -2.8),
                    (6.78, 12.19, -2.8)], 0.15),
    ("warehouse", 0): ([(9.15, 2.02, th) for th in np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)], 0.05),
}
# its 40 scans put the warehouse case in the slow tier
PARAMS = [pytest.param(c, marks=pytest.mark.slow) if c == ("warehouse", 0) else c for c in sorted(CASES)]


@pytest.mark.parametrize("case", PARAMS)
def test_certified_nodes_do_not_over_estimate_on_generated_worlds(case):
    poses, min_free_share = CASES[case]
    world = generate_world(case[0], case[1], 0.5)
    grid = Grid2D.from_bounds(world.bounds, 0.1)
    true = world.clearance(grid.points())
    mapper = GPSDFMapper(grid, GPSDFConfig.sound())
    rng = np.random.default_rng(0)
    for p in poses:
        assert world.clearance(np.array(p[:2])) > 0
        mapper.update(make_scan(world, p, noise_std=0.05, rng=rng), np.r_[p, 0.0])
        sdf = mapper.sdf
        cert = sdf >= 0
        n = cert.sum()
        assert n > 0
        over = np.sum(cert & (sdf > true)) / n
        coll = np.sum(cert & (true < 0)) / n
        assert over <= 0.01 and coll <= 0.001, (p, over, coll)
    assert cert.sum() / np.sum(true > 0) >= min_free_share


def _worst_over(case, config: GPSDFConfig) -> float:
    """The largest share of certified nodes over-estimating the exact clearance after any scan."""
    poses, _ = CASES[case]
    world = generate_world(case[0], case[1], 0.5)
    grid = Grid2D.from_bounds(world.bounds, 0.1)
    true = world.clearance(grid.points())
    mapper = GPSDFMapper(grid, config)
    rng = np.random.default_rng(0)
    worst = 0.0
    for p in poses:
        mapper.update(make_scan(world, p, noise_std=0.05, rng=rng), np.r_[p, 0.0])
        cert = mapper.sdf >= 0
        worst = max(worst, np.sum(cert & (mapper.sdf > true)) / max(1, cert.sum()))
    return worst


@pytest.mark.parametrize("case", PARAMS)
def test_the_paper_bound_over_estimates_on_the_same_scans(case):
    """The same poses with the default (paper's) bound: the cases above are ones it fails."""
    assert _worst_over(case, GPSDFConfig.paper()) > 0.01


def test_shadowed_matches_its_definition():
    """A sample is dropped iff a beam within the margin (laterally) is shorter than its range."""
    rng = np.random.default_rng(1)
    ang = np.sort(rng.uniform(-np.pi, np.pi, 60))
    r = rng.uniform(0.5, 5.0, 60)
    t = rng.uniform(0.05, 5.0, (60, 6))
    got = shadowed(ang, t, ang, r, 0.3)
    d = np.abs((ang[None, :] - ang[:, None] + np.pi) % (2 * np.pi) - np.pi)
    want = np.array([[np.any((d[b] <= np.arcsin(min(1.0, 0.3 / t[b, k]))) & (r < t[b, k])) for k in range(6)]
                     for b in range(60)])
    np.testing.assert_array_equal(got, want)
    # a circle of equal ranges (a robot inside a round room) casts no shadow on its samples
    assert not shadowed(ang, np.full((60, 3), 2.0), ang, np.full(60, 2.5), 0.3).any()
    # a margin per sample (growing with range) is the scalar one, sample by sample
    m = 0.3 + 0.04 * t
    want = np.array([[np.any((d[b] <= np.arcsin(min(1.0, m[b, k] / t[b, k]))) & (r < t[b, k])) for k in range(6)]
                     for b in range(60)])
    np.testing.assert_array_equal(shadowed(ang, t, ang, r, m), want)


@pytest.mark.slow
def test_flat_occlusion_margin_misses_the_edge_on_shelf():
    """The warehouse case with a margin that does not grow with range (0.3 m flat): a shelf face
    seen edge-on from far certifies nodes beyond the true clearance."""
    assert _worst_over(("warehouse", 0), GPSDFConfig.sound(occlusion_margin_per_m=0.0, occlusion_margin_beam_gaps=0.0)) > 0.01


def test_the_occlusion_margin_grows_with_the_beam_gap():
    """Three scans of 90 beams (4° apart) on a forest world at difficulty 0.8, recorded from a
    random-policy episode (``benchmarks/soundness.py --beams 90 --resolution 0.2``): a margin that
    grows 0.04 m per m, enough at 360 beams, certifies nodes up to 0.1 m beyond the exact
    clearance; growing with 2.29 beam gaps per m (``sound()``) it certifies none beyond."""
    from pathlib import Path

    data = np.load(Path(__file__).parent / "data" / "forest_s3_d08_90_beams.npz")
    world = generate_world("forest", 3, 0.8)
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    true = world.clearance(grid.points())
    worst = {}
    for gaps in (0.0, GPSDFConfig.sound().occlusion_margin_beam_gaps):
        mapper = GPSDFMapper(grid, GPSDFConfig.sound(occlusion_margin_beam_gaps=gaps))
        for i in range(int(data["n"])):
            scan = {k: data[f"{k}_{i}"] for k in ("origin", "angles", "ranges", "hit")}
            mapper.update({**scan, "noise_std": float(data["noise"]), "range_max": 30.0}, data[f"state_{i}"])
        cert = mapper.sdf >= 0
        assert cert.sum() > 100
        worst[gaps] = float(np.max(np.where(cert, mapper.sdf - true, -np.inf)))
    assert worst[0.0] > 0.05 and worst[2.29] < 0.0, worst


def test_near_hit_cap_keeps_the_map_below_every_hit():
    """With the near cap, a newly certified node is at most |x − hit| − σ − snap −
    radius for every hit."""
    world = generate_world("rooms", 1, 0.5)
    grid = Grid2D.from_bounds(world.bounds, 0.1)
    pose = CASES[("rooms", 1)][0][0]
    scan = make_scan(world, pose, noise_std=0.05)
    m = GPSDFMapper(grid, GPSDFConfig.sound())
    m.update(scan, np.r_[pose, 0.0])
    hits = scan["points"][scan["hit"]]
    lo, hi = np.asarray(grid.lo), np.asarray(grid.hi)
    hits = hits[np.all((hits >= lo) & (hits <= hi), axis=1)]  # the cap ignores hits off the grid
    snapped = grid.points()[tuple(grid.index_of(hits).T)]
    X = grid.points().reshape(-1, 2)
    d = np.min(np.linalg.norm(X[:, None] - snapped[None], axis=-1), axis=1).reshape(grid.shape)
    near = d <= m.config.distance_cap
    bound = d - m.config.hit_cap_sigmas * 0.05 - 0.5 * np.hypot(*grid.spacing) - m.robot_radius
    assert np.all(m.sdf[near] <= bound[near] + 1e-9)


@pytest.mark.parametrize("kw", [{"hit_cap": "middle"}, {"occlusion_margin": -0.1}, {"occlusion_margin": float("nan")},
                                {"occlusion_margin_per_m": -0.01}])
def test_config_rejects_bad_soundness_options(kw):
    with pytest.raises(ValueError):
        GPSDFConfig.paper(**kw)
