"""The robot footprint: its exact clearance against pymunk, its cover, and ℓ(x, y, θ) ≤ the exact
footprint clearance at every node of random layouts."""
from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest

from gpcbf_gym.footprint import (Footprint, filter_cover, filter_covers, footprint_constraint, heading_drop, offset_lower_bound,
                                 polygon_clearance)
from gpcbf_gym.grid2d import Grid2D
from gpcbf_gym.worlds.world import JACKAL_RADIUS, Box, Circle, Polygon, World


def _random_world(rng: np.random.Generator, n: int = 12) -> World:
    obstacles = []
    while len(obstacles) < n:
        c = (float(rng.uniform(0.5, 5.5)), float(rng.uniform(0.5, 5.5)))
        kind = rng.integers(3)
        if kind == 0:
            ob = Circle(c, float(rng.uniform(0.05, 0.4)))
        elif kind == 1:
            ob = Box(c, (float(rng.uniform(0.05, 0.8)), float(rng.uniform(0.05, 0.8))), float(rng.uniform(-3, 3)))
        else:
            t = 2 * np.pi * (np.arange(5) + rng.uniform(-0.3, 0.3, 5)) / 5  # star-shaped: every edge spans < π
            r = rng.uniform(0.1, 0.4, 5)
            ob = Polygon(tuple((c[0] + float(a * math.cos(b)), c[1] + float(a * math.sin(b))) for a, b in zip(r, t)))
        if float(ob.signed_distance(np.array([0.3, 0.3]))) > 0.2:
            obstacles.append(ob)
    return World("random", (0.0, 0.0, 6.0, 6.0), (0.3, 0.3, 0.0), ((5.7, 5.7),), tuple(obstacles))


def _pymunk_overlaps(world: World, verts: np.ndarray, inflate: float) -> bool:
    """Whether the polygon, rounded by ``inflate``, touches an obstacle or leaves the room (pymunk)."""
    from gpcbf_gym.envs.nav_env import build_space

    space = build_space(world)
    body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    shape = pymunk.Poly(body, [tuple(v) for v in verts.tolist()], radius=inflate)
    space.add(body, shape)
    return len(space.shape_query(shape)) > 0


class TestFootprint:
    def test_presets_and_parse(self):
        j = Footprint.jackal()
        assert Footprint.parse("jackal") == j and Footprint.parse(j.to_dict()) == j
        assert Footprint.parse(None) == Footprint.disk() and Footprint.parse(None).radius == JACKAL_RADIUS
        assert Footprint.parse(0.2).radius == 0.2
        assert math.isclose(j.circumradius, JACKAL_RADIUS) and math.isclose(j.inradius, 0.215)
        # clockwise input is reoriented; a concave one is refused
        assert Footprint.polygon([(-0.2, 0.1), (0.2, 0.1), (0.2, -0.1), (-0.2, -0.1)]).vertices[0] == (-0.2, -0.1)
        with pytest.raises(ValueError, match="convex"):
            Footprint.polygon([(-0.2, -0.2), (0.2, -0.2), (0.0, -0.1), (0.2, 0.2), (-0.2, 0.2)])
        with pytest.raises(ValueError, match="origin"):
            Footprint.polygon([(0.1, 0.1), (0.3, 0.1), (0.3, 0.3), (0.1, 0.3)])
        with pytest.raises(ValueError, match="unknown footprint"):
            Footprint.parse("square")
        with pytest.raises(TypeError):
            Footprint.parse(True)
        with pytest.raises(ValueError):
            Footprint.parse(float("nan"))

    @pytest.mark.parametrize("vertices, error, match", [
        # a pentagram turns left at every vertex, through 4π: a convexity check on the turns alone takes it
        ([(0.3 * math.cos(a), 0.3 * math.sin(a)) for a in np.arange(5) * 4 * math.pi / 5], ValueError, "simple convex"),
        ([(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)] * 2, ValueError, "simple convex"),  # walked twice
        ([(-0.2, -0.2), (0.0, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)], ValueError, "collinear"),
        ([(-0.2, -0.2), (0.2, -0.2)], ValueError, "at least 3"),
        ([(-0.2, -0.2), (0.2, float("nan")), (0.0, 0.2)], ValueError, "finite"),
        ([(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2, 0.0)], ValueError, "pairs"),
        ([0.2, 0.1, -0.2, 0.1, 0.0, -0.2], TypeError, "pairs"),  # flat numbers are not silently paired up
        ([("a", "b")] * 3, TypeError, "numbers"),
        (None, TypeError, "pairs"),
    ])
    def test_malformed_polygons_are_refused(self, vertices, error, match):
        with pytest.raises(error, match=match):
            Footprint.polygon(vertices)

    def test_malformed_radii_and_names_are_refused(self):
        for spec in ("-0.3", "nan", "0", -1.0, float("inf")):
            with pytest.raises(ValueError, match="positive finite"):
                Footprint.parse(spec)
        with pytest.raises(TypeError, match="number"):
            Footprint(radius="0.3")
        with pytest.raises(TypeError, match="number"):
            Footprint.parse({"radius": "wide"})
        with pytest.raises(ValueError, match="'radius' or 'vertices'"):
            Footprint.parse({"vertices": None})
        with pytest.raises(TypeError):
            Footprint.disk(True)

    def test_fields_are_normalised_and_named_geometry_compares(self):
        """A list-of-lists polygon is the same hashable body as the preset, whatever its name; a
        closed ROS ring drops its repeated vertex; the filter config takes the robot's own box
        spelled out."""
        from gpcbf_gym.filters.config import check_footprint

        j = Footprint.jackal()
        listed = Footprint(vertices=[list(p) for p in j.vertices], name="mine")
        assert listed.vertices == j.vertices and hash(listed) != 0 and listed.same_shape(j) and listed != j
        ring = Footprint.polygon(list(j.vertices) + [j.vertices[0]])
        assert ring.vertices == j.vertices
        check_footprint(listed, "jackal")  # no error: the same body
        with pytest.raises(ValueError, match="does not hold"):
            check_footprint(Footprint.rectangle(0.4, 0.3), "jackal")

    def test_cover_holds_the_polygon(self):
        rng = np.random.default_rng(0)
        for fp in (Footprint.jackal(), Footprint.rectangle(0.9, 0.3),
                   Footprint.polygon([(-0.3, -0.2), (0.25, -0.25), (0.4, 0.0), (0.2, 0.3), (-0.3, 0.2)])):
            for k in (None, 1, 3):
                cov = fp.cover(n_disks=k)
                # points of the polygon (its vertices and random interior points) lie in some disk
                v = np.asarray(fp.vertices)
                w = rng.dirichlet(np.ones(len(v)), 2000)
                pts = np.concatenate([v, w @ v])
                d = np.linalg.norm(pts[:, None] - cov.centres[None], axis=-1).min(1)
                assert np.all(d <= cov.radius + 1e-12)
        cov = Footprint.jackal().cover()
        assert cov.radius < 0.23 and cov.reach < 0.22  # the corners' 0.333 m disk is not needed

    def test_heading_covers_hold_the_turned_polygon(self):
        rng = np.random.default_rng(1)
        fp = Footprint.jackal()
        covers = filter_covers(fp, (0.1, 0.1), 24)
        for k, cov in enumerate(covers):
            verts = fp.world_vertices((0.0, 0.0, -np.pi + 2 * np.pi * k / 24))
            pts = np.concatenate([verts, rng.dirichlet(np.ones(4), 3000) @ verts])
            d = np.linalg.norm(pts[:, None] - cov.centres[None], axis=-1).min(1)
            assert np.all(d <= cov.radius)
        assert heading_drop(filter_cover(fp, (0.1, 0.1), 24), 24) < 0.25

    def test_exact_clearance_against_pymunk(self):
        """The polygon's clearance to circles, boxes, polygons and walls: pymunk finds no contact
        when the polygon is rounded by just less than it, and one when rounded by just more."""
        fp = Footprint.jackal()
        checked = 0
        for seed in range(6):
            rng = np.random.default_rng(seed)
            world = _random_world(rng)
            for _ in range(40):
                state = (float(rng.uniform(0.2, 5.8)), float(rng.uniform(0.2, 5.8)), float(rng.uniform(-np.pi, np.pi)))
                verts = fp.world_vertices(state)
                c = fp.clearance(world, state)
                # reference: the SDF sampled densely on the box's boundary (1-Lipschitz, so the
                # sampled minimum is at most half the spacing above the boundary's true minimum)
                if c > 0:
                    step = 0.005
                    sampled = float(world.signed_distance(Polygon(tuple(map(tuple, verts))).boundary_points(step)).min())
                    assert sampled - step / 2 - 1e-9 <= c <= sampled + 1e-9
                if c > 2e-3:
                    assert not _pymunk_overlaps(world, verts, c - 1e-3)
                    assert _pymunk_overlaps(world, verts, c + 1e-3)
                    checked += 1
                elif c < -2e-3:
                    assert _pymunk_overlaps(world, verts, 0.0)
        assert checked > 100

    def test_spellings_and_containment(self):
        from gpcbf_gym.filters.config import check_footprint

        ring = [(-0.2, -0.1), (0.2, -0.1), (0.2, 0.1), (-0.2, 0.1), (-0.2, -0.1)]  # closed, as ROS writes it
        assert len(Footprint.polygon(ring).vertices) == 4
        assert Footprint.parse("0.3328") == Footprint.disk() and Footprint.parse({"radius": 0.2}).name == "disk(0.2)"
        assert not Footprint.parse(0.2).is_default and Footprint.disk().is_default
        check_footprint(Footprint.disk(), "jackal")  # the circumscribed disk holds the box
        check_footprint(Footprint.jackal(), "jackal")
        with pytest.raises(ValueError, match="does not hold"):
            check_footprint(Footprint.jackal(), None)  # certifying the box for the larger disk
        with pytest.raises(ValueError, match="does not hold"):
            check_footprint(Footprint.disk(0.2), "jackal")

    def test_disk_clearance_is_the_worlds(self):
        world = _random_world(np.random.default_rng(1))
        p = np.array([2.0, 3.0, 0.4])
        assert Footprint.disk().clearance(world, p) == pytest.approx(float(world.clearance(p[:2])))


class TestBound:
    def test_offset_lower_bound_is_a_lower_bound(self):
        """From the exact SDF at the nodes, the bound at c + offset stays below the exact SDF there."""
        rng = np.random.default_rng(3)
        world = _random_world(rng)
        grid = Grid2D.from_bounds(world.bounds, 0.1)
        exact = world.signed_distance(grid.points())
        pts = grid.points()
        for _ in range(20):
            off = rng.uniform(-0.4, 0.4, 2)
            lb = offset_lower_bound(exact, grid.spacing, off)
            truth = world.signed_distance(pts + off)
            assert np.all(lb <= truth + 1e-9)
            # and it is not the trivial bound: within a cell diagonal of the truth
            assert np.all(lb >= truth - float(np.hypot(*grid.spacing)) - 1e-9)

    @pytest.mark.slow
    @pytest.mark.parametrize("n_theta", [16, 24])
    def test_constraint_below_exact_at_every_node(self, n_theta):
        """ℓ(x, y, θ) ≤ the exact footprint clearance at every (x, y, θ) node and at headings between
        the nodes (what the heading term covers, through linear interpolation), on random layouts."""
        fp = Footprint.jackal()
        for seed in range(2):
            rng = np.random.default_rng(10 + seed)
            world = _random_world(rng, n=10)
            grid = Grid2D.from_bounds(world.bounds, 0.1)
            covers = filter_covers(fp, grid.spacing, n_theta)
            thetas = -np.pi + 2 * np.pi * np.arange(n_theta) / n_theta
            ell = footprint_constraint(world.signed_distance(grid.points()), grid.spacing, covers,
                                       heading_drop(covers[0], n_theta))
            pts = grid.points()
            idx = rng.choice(pts.shape[0] * pts.shape[1], 120, replace=False)
            ii, jj = np.unravel_index(idx, pts.shape[:2])
            for i, j in zip(ii, jj):
                x, y = pts[i, j]
                for k in range(n_theta):
                    exact = fp.clearance(world, (x, y, thetas[k]))
                    assert ell[i, j, k] <= exact + 1e-9
                # linear interpolation between heading nodes stays below the exact clearance
                k = int(rng.integers(n_theta))
                w = float(rng.uniform())
                th = thetas[k] + (1 - w) * 2 * np.pi / n_theta
                interp = w * ell[i, j, k] + (1 - w) * ell[i, j, (k + 1) % n_theta]
                assert interp <= fp.clearance(world, (x, y, th)) + 1e-9

    def test_interpolated_constraint_within_the_margin_off_nodes(self):
        """Between nodes the filter reads ℓ interpolated (bilinear in (x, y), linear in θ); over
        random states it stays below the exact footprint clearance plus the interpolation margin
        the config subtracts (computed with the covers' smallest radius)."""
        from gpcbf_gym.filters.margin import interpolation_margin

        fp = Footprint.jackal()
        worst = -np.inf
        for seed in range(2):
            rng = np.random.default_rng(30 + seed)
            world = _random_world(rng, n=14)
            grid = Grid2D.from_bounds(world.bounds, 0.1)
            covers = filter_covers(fp, grid.spacing, 24)
            ell = footprint_constraint(world.signed_distance(grid.points()), grid.spacing, covers,
                                       heading_drop(covers[0], 24))
            margin = interpolation_margin(*grid.spacing, covers[0].radius)
            for _ in range(1500):
                i, j = int(rng.integers(2, grid.shape[0] - 3)), int(rng.integers(2, grid.shape[1] - 3))
                fx, fy, w = rng.uniform(size=3)
                k = int(rng.integers(24))
                c = np.array([[(1 - fx) * (1 - fy), (1 - fx) * fy], [fx * (1 - fy), fx * fy]])
                li = sum(c[a, b] * (w * ell[i + a, j + b, k] + (1 - w) * ell[i + a, j + b, (k + 1) % 24])
                         for a in (0, 1) for b in (0, 1))
                x, y = grid.points()[i, j] + np.array([fx, fy]) * np.asarray(grid.spacing)
                th = -np.pi + 2 * np.pi * (k + 1 - w) / 24
                worst = max(worst, li - margin - fp.clearance(world, (x, y, th)))
        assert worst <= 0.0

    def test_constraint_is_tighter_than_the_disk_along_a_corridor(self):
        """In a 0.62 m corridor the aligned rectangle is certified; the disk's ℓ is negative."""
        walls = (Box((3.0, 2.59), (6.0, 0.2)), Box((3.0, 3.41), (6.0, 0.2)))  # a gap from 2.69 to 3.31
        world = World("corridor", (0.0, 0.0, 6.0, 6.0), (0.5, 1.0, 0.0), ((5.5, 1.0),), walls)
        grid = Grid2D.from_bounds(world.bounds, 0.1)
        fp = Footprint.jackal()
        thetas = -np.pi + 2 * np.pi * np.arange(24) / 24
        exact = world.signed_distance(grid.points())
        covers = filter_covers(fp, grid.spacing, 24)
        ell = footprint_constraint(exact, grid.spacing, covers, heading_drop(covers[0], 24))
        i, j = grid.index_of(np.array([3.0, 3.0]))
        k0 = int(np.argmin(np.abs(thetas)))
        assert ell[i, j, k0] > 0.0  # along the corridor
        assert ell[i, j, (k0 + 6) % 24] < 0.0  # across it
        assert exact[i, j] - JACKAL_RADIUS < 0.0  # the disk does not fit



def _door(gap: float) -> World:
    """A 6 × 3 m room split at x = 3 by a 0.4 m thick wall with one gap of ``gap`` m at y = 1.5."""
    lo, hi = 1.5 - gap / 2.0, 1.5 + gap / 2.0
    walls = (Box((3.0, lo / 2.0), (0.4, lo)), Box((3.0, (hi + 3.0) / 2.0), (0.4, 3.0 - hi)))
    return World("door", (0.0, 0.0, 6.0, 3.0), (0.8, 1.5, 0.0), ((5.2, 1.5),), walls)


def _aligned(obs, info):
    """Drive along y = 1.5 at 0.3 m/s, heading held at 0 (normalised action)."""
    x, y, th, v = info["state"]
    a = np.clip(0.3 - v, -0.5, 0.5)
    w = np.clip(-2.0 * th - 2.0 * (y - 1.5), -1.5, 1.5)
    return np.array([a / 0.5, w / 1.5], dtype=np.float32)


@pytest.mark.slow
def test_rectangle_passes_a_door_the_disk_cannot():
    """A 0.80 m door: the Jackal's box drives through it aligned behind the Oracle, the 0.666 m disk
    is held in front of it (0.067 m to spare each side, less than the grid certifies); neither
    touches the walls, the true clearance checked every step. γ = 2: the door's h falls 0.15 over
    the last 0.6 m, faster than the paper's γ = 0.2 lets it at 0.3 m/s."""
    import gymnasium as gym

    from gpcbf_gym.episode import run_episode

    out = {}
    for fp in ("jackal", None):
        env = gym.make("gpcbf_gym/Nav-v0", world=_door(0.80), footprint=fp)
        record, traj = run_episode(env, method="oracle", seed=0, max_time=40.0, progress=False, controller=_aligned,
                                   method_kwargs={"map_resolution": 0.1, "gamma": 2.0})
        env.close()
        assert record["collisions"] == 0 and record["min_clearance_m"] > 0.0
        out[fp] = (record, traj)
    (rec, traj), (disk, disk_traj) = out["jackal"], out[None]
    assert rec["goals_reached"] == 1 and rec["footprint"]["name"] == "jackal" and rec["fallbacks"] == 0
    assert disk["goals_reached"] == 0 and "footprint" not in disk
    assert disk_traj[:, 0].max() < 2.7  # never into the door


def test_barrier_takes_any_disk_and_a_polygon_per_heading():
    """A disk of another radius shifts the map's ℓ_sdf by the radii's difference; the box's ℓ has
    the heading axis, and both stay below the exact clearance at the nodes."""
    from gpcbf_gym.barriers import RefinedBarrier
    from gpcbf_gym.reachability import RefineConfig

    world = _random_world(np.random.default_rng(5), n=6)
    grid = Grid2D.from_bounds(world.bounds, 0.2)
    cfg = RefineConfig(n_theta=8, n_v=3, window_m=12.0)
    l_sdf = (world.signed_distance(grid.points()) - JACKAL_RADIUS).astype(np.float32)
    small = RefinedBarrier(grid, config=cfg, footprint=0.2)
    small.set_constraint(l_sdf)
    lv = np.asarray(small.constraint_values())
    assert np.allclose(lv[..., 0, -1], np.minimum(l_sdf + (JACKAL_RADIUS - 0.2), 1.0 - cfg.v_min), atol=1e-6)
    box = RefinedBarrier(grid, config=cfg, footprint="jackal")
    box.set_constraint(l_sdf)
    lb = np.asarray(box.constraint_values())[..., -1]
    thetas = box.grid.coordinate_vectors[2]
    pts = grid.points()
    for i in range(0, grid.shape[0], 3):
        for j in range(0, grid.shape[1], 3):
            for k in range(8):
                assert lb[i, j, k] <= Footprint.jackal().clearance(world, (*pts[i, j], thetas[k])) + 1e-6
    assert not np.allclose(lb[..., 0], lb[..., 2])  # it depends on the heading
    # the map's ℓ_sdf each reads down to: its cover disks' radius less the map's
    assert small.map_floor == pytest.approx(0.2 - JACKAL_RADIUS)
    assert box.map_floor == pytest.approx(filter_cover(Footprint.jackal(), grid.spacing, 8).radius - JACKAL_RADIUS)


@pytest.mark.slow
def test_gpcbf_on_a_box_robot_keeps_its_map_growing():
    """GP-CBF built for the box: the mapper's monotone rule reaches down to what the box's cover
    disks read (the barrier's ``map_floor``), and the first convergence starts there too."""
    import gymnasium as gym

    import gpcbf_gym  # noqa: F401
    from gpcbf_gym.wrappers import GPCBF

    env = gym.make("gpcbf_gym/Nav-v0", world="simple_nav", footprint="jackal")
    sf = GPCBF(env, map_resolution=0.25, n_theta=8, n_v=5).safety_filter
    cover = filter_cover(Footprint.jackal(), sf.mapper.grid.spacing, 8)
    assert sf.barrier.map_floor == pytest.approx(cover.radius - JACKAL_RADIUS) and sf.barrier.map_floor < 0
    assert sf.mapper.config.monotone_floor == pytest.approx(sf.barrier.map_floor)
    disk = GPCBF(gym.make("gpcbf_gym/Nav-v0", world="simple_nav"), map_resolution=0.25, n_theta=8, n_v=5).safety_filter
    assert disk.barrier.map_floor == 0.0 and disk.mapper.config.monotone_floor == 0.0
    env.close()


def test_env_clearance_and_collision_are_the_boxs():
    """Driven into a wall, the box env's ``info["clearance"]`` is the box's (sampled on its
    boundary), and its first collision step is the first where pymunk finds the box touching."""
    import gymnasium as gym

    import gpcbf_gym  # noqa: F401

    world = World("wall", (0.0, 0.0, 6.0, 4.0), (1.0, 2.0, 0.3), ((5.0, 2.0),), (Box((4.0, 2.0), (0.2, 3.0), 0.0),))
    env = gym.make("gpcbf_gym/Nav-v0", world=world, footprint="jackal")
    _, info = env.reset(seed=0)
    fp = Footprint.jackal()
    seen_collision = False
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        verts = fp.world_vertices(info["state"])
        if info["clearance"] > 0:
            ring = Polygon(tuple(map(tuple, verts))).boundary_points(0.005)
            assert info["clearance"] <= float(world.signed_distance(ring).min()) + 1e-9
        assert info["collision"] == _pymunk_overlaps(world, verts, 0.0) or abs(info["clearance"]) < 1e-6
        seen_collision |= bool(info["collision"])
        if term or trunc:
            break
    assert seen_collision
    env.close()
