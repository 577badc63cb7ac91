"""The compiled LiDAR kernel and line of sight against slow references."""

from __future__ import annotations

import numpy as np
import pymunk
import pytest

from ucmesl_cli.sim.lidar import (
    LidarScene,
    cast_rays,
    cast_rays_pymunk,
    cast_rays_reference,
    dynamic_segments,
    line_of_sight,
    line_of_sight_reference,
    ray_angles,
)
from ucmesl_cli.sim.world import (
    DYN_DEBRIS,
    DYN_DOOR,
    RUBBLE,
    WALL,
    DynamicObstacle,
    World,
    box,
    dynamic_pose,
    oriented_box,
    transform,
)

TOL = 1e-9


def make_world(polys: list[np.ndarray], size: tuple[float, float] = (15.0, 20.0),
               reflective: list[bool] | None = None,
               dynamic: list[DynamicObstacle] | None = None) -> World:
    """A world built by hand from convex CCW polygons."""
    n = len(polys)
    refl = np.zeros(n, dtype=bool) if reflective is None else np.array(reflective, dtype=bool)
    return World(family="rubble", seed=0, size=size, obstacles=list(polys),
                 obstacle_kind=np.full(n, RUBBLE), obstacle_reflective=refl,
                 start_pose=np.zeros(3), victims=np.zeros((0, 2)),
                 victim_signature=np.zeros((0, 3)), rooms=np.zeros((0, 4)),
                 doorways=np.zeros((0, 4)), heat_pockets=np.zeros((0, 4)),
                 unstable_zones=np.zeros((0, 4)), plumes=np.zeros((0, 4)),
                 dynamic=list(dynamic or []))


def boundary(w: float, h: float, t: float = 0.2) -> list[np.ndarray]:
    """Four wall boxes just outside the arena [0, w] x [0, h]."""
    return [box(-t, -t, w + t, 0.0), box(-t, h, w + t, h + t), box(-t, 0.0, 0.0, h),
            box(w, 0.0, w + t, h)]


def random_convex(rng: np.random.Generator, centre: np.ndarray, radius: float) -> np.ndarray:
    """A random convex CCW polygon: sorted angles on a circle."""
    k = int(rng.integers(3, 9))
    a = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
    return centre + radius * np.c_[np.cos(a), np.sin(a)]


def random_world(rng: np.random.Generator, n_polys: int = 15, n_dynamic: int = 2) -> World:
    w, h = float(rng.uniform(6.0, 15.0)), float(rng.uniform(6.0, 20.0))
    polys = boundary(w, h)
    for _ in range(n_polys):
        polys.append(random_convex(rng, rng.uniform([0.5, 0.5], [w - 0.5, h - 0.5]),
                                   float(rng.uniform(0.1, 1.5))))
    dyn = []
    for i in range(n_dynamic):
        anchor = np.array([*rng.uniform([1.0, 1.0], [w - 1.0, h - 1.0]), rng.uniform(-3, 3)])
        if i % 2 == 0:
            dyn.append(DynamicObstacle(kind=DYN_DOOR, vertices=box(0.0, -0.03, 0.9, 0.03),
                                       anchor=anchor, amplitude=1.2, period=8.0, phase=0.3))
        else:
            dyn.append(DynamicObstacle(kind=DYN_DEBRIS, vertices=box(-0.3, -0.3, 0.3, 0.3),
                                       anchor=anchor, amplitude=1.0, period=5.0, phase=1.0,
                                       direction=float(rng.uniform(-3, 3))))
    return make_world(polys, (w, h), reflective=list(rng.random(len(polys)) < 0.3),
                      dynamic=dyn)


def reference_batch(worlds, poses, angles, max_range, t=0.0):
    return np.stack([cast_rays_reference(w, p, angles, m, t)
                     for w, p, m in zip(worlds, poses, max_range, strict=True)])


def test_ray_angles_evenly_spaced_and_centred():
    a = ray_angles(180, np.pi)
    assert a.shape == (180,)
    np.testing.assert_allclose(np.diff(a), np.deg2rad(1.0), atol=1e-12)
    assert abs(a.mean()) < 1e-12
    np.testing.assert_allclose(a, -a[::-1], atol=1e-12)
    full = ray_angles(8, 2 * np.pi)
    # A full circle has no duplicate ray at +-pi.
    assert np.ptp(full) < 2 * np.pi - 1e-6


@pytest.mark.parametrize("cell_size", [0.25, 0.37, 0.5, 1.0, 3.0])
def test_cast_matches_reference_on_random_scenes(cell_size):
    rng = np.random.default_rng(int(cell_size * 100))
    angles = ray_angles(180, np.pi)
    for t in (0.0, 2.7):
        worlds = [random_world(rng) for _ in range(4)]
        poses = np.stack([np.array([*rng.uniform([0.0, 0.0], w.size), rng.uniform(-4, 4)])
                          for w in worlds])
        max_range = rng.uniform(2.0, 10.0, len(worlds))
        scene = LidarScene.from_worlds(worlds, cell_size=cell_size)
        dseg, dstart = dynamic_segments(worlds, t)
        ranges, refl = cast_rays(scene, poses, angles, max_range, dseg, dstart)
        ref = reference_batch(worlds, poses, angles, max_range, t)
        assert ranges.shape == refl.shape == (len(worlds), 180)
        assert np.abs(ranges - ref).max() < TOL
        assert np.all(ranges <= max_range[:, None])
        assert not refl[ranges >= max_range[:, None]].any()


def test_dynamic_segments_follow_dynamic_pose():
    rng = np.random.default_rng(2)
    worlds = [random_world(rng, n_polys=1, n_dynamic=k) for k in (0, 3, 1, 0, 2)]
    for t in (0.0, 1.1, 3.3, 6.0, 50.0):
        dseg, dstart = dynamic_segments(worlds, t)
        for b, w in enumerate(worlds):
            edges = [np.hstack([p, np.roll(p, -1, axis=0)]) for p in
                     (transform(o.vertices, dynamic_pose(o, t)) for o in w.dynamic)]
            want = np.vstack(edges) if edges else np.zeros((0, 4))
            np.testing.assert_allclose(dseg[dstart[b]:dstart[b + 1]], want, atol=1e-12)
    assert dynamic_segments(worlds[:1], 0.0)[0].shape == (0, 4)


def test_dynamic_obstacles_move_the_returns():
    door = DynamicObstacle(kind=DYN_DOOR, vertices=box(0.0, -0.05, 1.5, 0.05),
                           anchor=np.array([5.0, 3.0, np.pi / 2]), amplitude=np.pi / 2,
                           period=8.0, phase=0.0)
    world = make_world(boundary(10.0, 10.0), (10.0, 10.0), dynamic=[door])
    scene = LidarScene.from_worlds([world])
    pose = np.array([[3.0, 4.0, 0.0]])
    ang = np.array([0.0])
    shut = cast_rays(scene, pose, ang, np.array([10.0]), *dynamic_segments([world], 0.0))[0]
    # At t = 2 s the door has swung by pi/2 onto the x axis, out of the ray's way.
    opened = cast_rays(scene, pose, ang, np.array([10.0]), *dynamic_segments([world], 2.0))[0]
    assert shut[0, 0] == pytest.approx(1.95, abs=TOL)
    assert opened[0, 0] == pytest.approx(7.0, abs=TOL)
    for t, got in ((0.0, shut), (2.0, opened)):
        assert np.abs(got[0] - cast_rays_reference(world, pose[0], ang, 10.0, t)).max() < TOL


def test_axis_aligned_rays_cell_borders_and_grazing():
    # Walls on cell borders of a 0.5 m grid, the robot on a cell corner.
    polys = boundary(10.0, 10.0) + [box(4.0, 1.0, 5.0, 2.0), box(2.0, 6.0, 2.5, 9.0)]
    world = make_world(polys, (10.0, 10.0))
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.pi / 4, 3 * np.pi / 4])
    poses = np.array([[1.0, 1.0, 0.0],     # on a cell corner; ray 0 runs along the box bottom
                      [2.0, 4.0, 0.0],     # on a cell border below the tall box's left edge
                      [4.5, 0.5, 0.0],     # centred under the small box
                      [10.0, 5.0, 0.0],    # on the arena edge (a wall face)
                      [0.0, 0.0, 0.0]])    # on the arena corner
    for cs in (0.5, 1.0, 0.25):
        scene = LidarScene.from_worlds([world] * len(poses), cell_size=cs)
        dseg, dstart = dynamic_segments([world] * len(poses), 0.0)
        ranges, _ = cast_rays(scene, poses, angles, np.full(len(poses), 20.0), dseg, dstart)
        ref = reference_batch([world] * len(poses), poses, angles, np.full(len(poses), 20.0))
        assert np.abs(ranges - ref).max() < TOL
        # Exactly axis-parallel ray (heading 0, angle 0): grazing along y = 1 meets the box
        # corner at x = 4.
        assert ranges[0, 0] == pytest.approx(3.0, abs=TOL)
        assert ranges[1, 1] == pytest.approx(2.0, abs=TOL)
        assert ranges[2, 1] == pytest.approx(0.5, abs=TOL)
        assert ranges[2, 3] == pytest.approx(0.5, abs=TOL)
        assert ranges[3, 0] == 0.0 and ranges[4, 0] == 0.0


def test_ray_along_an_isolated_edge_hits_where_the_overlap_begins():
    # A two-vertex "polygon" is a lone edge (twice), with nothing else to hit.
    world = make_world([np.array([[3.0, 2.0], [6.0, 2.0]])], (10.0, 10.0))
    scene = LidarScene.from_worlds([world])
    pose = np.array([[1.0, 2.0, 0.0]])
    ranges, _ = cast_rays(scene, pose, np.array([0.0]), np.array([10.0]),
                          *dynamic_segments([world], 0.0))
    assert ranges[0, 0] == pytest.approx(2.0, abs=TOL)
    pose_on = np.array([[4.0, 2.0, 0.0]])
    ranges, _ = cast_rays(scene, pose_on, np.array([0.0]), np.array([10.0]),
                          *dynamic_segments([world], 0.0))
    assert ranges[0, 0] == 0.0


def test_robot_outside_the_indexed_box_and_empty_worlds():
    world = make_world(boundary(8.0, 8.0) + [box(3.0, 3.0, 4.0, 4.0)], (8.0, 8.0))
    empty = make_world([], (8.0, 8.0))
    worlds = [world, world, empty]
    poses = np.array([[-5.0, 3.5, 0.0], [20.0, 30.0, np.pi], [4.0, 4.0, 1.0]])
    angles = ray_angles(90, 2 * np.pi)
    max_range = np.array([30.0, 30.0, 6.0])
    scene = LidarScene.from_worlds(worlds, cell_size=0.5)
    ranges, refl = cast_rays(scene, poses, angles, max_range, *dynamic_segments(worlds, 0.0))
    ref = reference_batch(worlds, poses, angles, max_range)
    assert np.abs(ranges - ref).max() < TOL
    assert np.all(ranges[2] == 6.0) and not refl.any()


def test_reflective_flag_follows_the_first_hit():
    polys = boundary(10.0, 10.0) + [box(4.0, 4.0, 5.0, 6.0), box(7.0, 0.0, 8.0, 10.0)]
    world = make_world(polys, (10.0, 10.0), reflective=[False] * 4 + [True, False])
    scene = LidarScene.from_worlds([world])
    pose = np.array([[2.0, 5.0, 0.0]])
    angles = np.array([0.0, np.arctan2(-4.0, 5.0), np.pi])
    ranges, refl = cast_rays(scene, pose, angles, np.array([20.0]),
                             *dynamic_segments([world], 0.0))
    assert ranges[0, 0] == pytest.approx(2.0, abs=TOL)
    assert refl[0].tolist() == [True, False, False]


def test_batch_episodes_are_independent():
    rng = np.random.default_rng(7)
    worlds = [random_world(rng) for _ in range(5)]
    poses = np.stack([np.array([*rng.uniform([0.0, 0.0], w.size), 0.3]) for w in worlds])
    angles = ray_angles(180, np.pi)
    max_range = np.full(5, 8.0)
    together, _ = cast_rays(LidarScene.from_worlds(worlds), poses, angles, max_range,
                            *dynamic_segments(worlds, 1.0))
    for b, w in enumerate(worlds):
        alone, _ = cast_rays(LidarScene.from_worlds([w]), poses[b:b + 1], angles,
                             max_range[b:b + 1], *dynamic_segments([w], 1.0))
        np.testing.assert_array_equal(alone[0], together[b])


def test_index_lists_every_edge_in_every_cell_it_crosses():
    rng = np.random.default_rng(3)
    worlds = [random_world(rng) for _ in range(3)]
    scene = LidarScene.from_worlds(worlds, cell_size=0.4)
    for b in range(len(worlds)):
        nx, ny = scene.grid_shape[b]
        ox, oy = scene.grid_origin[b]
        for s in range(scene.seg_start[b], scene.seg_start[b + 1]):
            u = np.linspace(0.0, 1.0, 200)
            pts = scene.seg[s, :2] + u[:, None] * (scene.seg[s, 2:] - scene.seg[s, :2])
            ix = np.floor((pts[:, 0] - ox) / 0.4).astype(int)
            iy = np.floor((pts[:, 1] - oy) / 0.4).astype(int)
            assert np.all((ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny))
            for c in np.unique(scene.cell_base[b] + iy * nx + ix):
                assert s in scene.cell_seg[scene.cell_start[c]:scene.cell_start[c + 1]]


@pytest.mark.parametrize("cell_size", [0.3, 0.5, 2.0])
def test_line_of_sight_matches_brute_force(cell_size):
    rng = np.random.default_rng(11)
    worlds = [random_world(rng) for _ in range(4)]
    t = 1.5
    origins = np.stack([rng.uniform([0.0, 0.0], w.size) for w in worlds])
    targets = np.stack([rng.uniform([0.0, 0.0], w.size, size=(40, 2)) for w in worlds])
    targets[:, 30:35, 0] = origins[:, None, 0]            # exactly vertical sight lines
    targets[:, 35:38, 1] = origins[:, None, 1]            # exactly horizontal
    targets[:, 38] = origins                              # zero length
    targets[:, 39] = np.nan                               # padding
    scene = LidarScene.from_worlds(worlds, cell_size=cell_size)
    got = line_of_sight(scene, origins, targets, *dynamic_segments(worlds, t))
    for b, w in enumerate(worlds):
        np.testing.assert_array_equal(got[b], line_of_sight_reference(w, origins[b],
                                                                      targets[b], t))
    assert got[:, 38].all() and not got[:, 39].any()
    assert 0 < got[:, :30].mean() < 1  # the scenes do block some sight lines


def test_line_of_sight_endpoints_on_edges_are_not_blocked():
    world = make_world(boundary(10.0, 10.0) + [box(4.0, 4.0, 6.0, 6.0)], (10.0, 10.0))
    scene = LidarScene.from_worlds([world], cell_size=0.5)
    origins = np.array([[1.0, 5.0]])
    targets = np.array([[[4.0, 5.0], [6.0, 5.0], [1.0, 10.0], [1.0, 9.0], [9.0, 5.0]]])
    got = line_of_sight(scene, origins, targets, *dynamic_segments([world], 0.0))
    assert got[0].tolist() == [True, False, True, True, False]


def _pymunk_spaces(worlds, poses):
    spaces = []
    for w, p in zip(worlds, poses, strict=True):
        space = pymunk.Space()
        for poly in w.obstacles:
            shape = pymunk.Poly(space.static_body, [tuple(v) for v in poly], radius=0.0)
            shape.filter = pymunk.ShapeFilter(categories=0b1)
            space.add(shape)
        robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        robot.position = tuple(p[:2])
        robot.angle = float(p[2])
        hull = pymunk.Poly.create_box(robot, (0.6, 0.4))
        hull.filter = pymunk.ShapeFilter(categories=0b10)
        space.add(robot, hull)
        spaces.append(space)
    return spaces


def test_pymunk_reference_agrees_with_the_kernel():
    rng = np.random.default_rng(5)
    polys = boundary(12.0, 9.0) + [oriented_box(6.0, 4.5, 3.0, 0.3, 0.7)]
    for _ in range(8):
        polys.append(random_convex(rng, rng.uniform([1.5, 1.5], [10.5, 7.5]), 0.6))
    first = make_world(polys, (12.0, 9.0))
    second = make_world(boundary(12.0, 9.0) + [box(2.0, 2.0, 3.0, 7.0)], (12.0, 9.0))
    worlds = [first, second]
    poses = np.array([[1.0, 1.0, 0.4], [6.0, 4.5, -2.0]])
    angles = ray_angles(180, 2 * np.pi)
    max_range = np.array([10.0, 4.0])
    got = cast_rays_pymunk(_pymunk_spaces(worlds, poses), poses, angles, max_range,
                           pymunk.ShapeFilter(mask=0b1))
    ranges, _ = cast_rays(LidarScene.from_worlds(worlds), poses, angles, max_range,
                          *dynamic_segments(worlds, 0.0))
    assert np.abs(got - ranges).max() < 1e-6
    assert (ranges[1] < max_range[1]).any() and (ranges[1] == max_range[1]).any()


def test_wall_kind_world_from_the_data_model():
    # A room with a doorway gap, built from the world module's helpers only.
    polys = boundary(6.0, 6.0) + [box(3.0, 0.0, 3.1, 2.5), box(3.0, 3.5, 3.1, 6.0)]
    world = make_world(polys, (6.0, 6.0))
    world.obstacle_kind[:] = WALL
    scene = LidarScene.from_worlds([world])
    pose = np.array([[1.5, 3.0, 0.0]])
    ranges, _ = cast_rays(scene, pose, np.array([0.0, 0.5]), np.array([10.0]),
                          *dynamic_segments([world], 0.0))
    assert ranges[0, 0] == pytest.approx(4.5, abs=TOL)  # through the doorway to x = 6
    assert ranges[0, 1] == pytest.approx(1.5 / np.cos(0.5), abs=TOL)


def test_mismatched_batch_is_rejected_and_bad_poses_give_nan():
    world = make_world(boundary(5.0, 5.0), (5.0, 5.0))
    scene = LidarScene.from_worlds([world, world])
    dseg, dstart = dynamic_segments([world, world], 0.0)
    with pytest.raises(ValueError, match="must agree"):
        cast_rays(scene, np.zeros((3, 3)), ray_angles(4, np.pi), np.ones(3), dseg, dstart)
    ranges, _ = cast_rays(scene, np.array([[np.nan, 1.0, 0.0], [1.0, 1.0, np.nan]]),
                          ray_angles(4, np.pi), np.ones(2), dseg, dstart)
    assert np.isnan(ranges).all()
    with pytest.raises(ValueError, match="targets"):
        line_of_sight(scene, np.zeros((2, 2)), np.zeros((2, 2)), dseg, dstart)


def test_line_of_sight_with_reach_and_rows_equals_the_masked_query():
    # The landmark front end's query: the old numpy form masks the targets beyond reach
    # with NaN, traces every row and ands the mask back in.
    rng = np.random.default_rng(12)
    worlds = [random_world(rng) for _ in range(5)]
    t, reach = 0.5, 4.0
    origins = np.stack([rng.uniform([0.0, 0.0], w.size) for w in worlds])
    targets = np.stack([rng.uniform([0.0, 0.0], w.size, size=(30, 2)) for w in worlds])
    targets[:, 25] = origins + [reach, 0.0]               # at reach, up to rounding
    targets[:, 26] = origins                              # zero length
    targets[:, 27:] = np.nan                              # padding
    origins[4] = np.nan                                   # an episode without a pose
    scene = LidarScene.from_worlds(worlds, cell_size=0.5)
    dyn = dynamic_segments(worlds, t)
    with np.errstate(invalid="ignore"):
        near = (np.hypot(targets[..., 0] - origins[:, :1], targets[..., 1] - origins[:, 1:2])
                <= reach)
    want = line_of_sight(scene, origins, np.where(near[..., None], targets, np.nan),
                         *dyn) & near
    assert want[:4].any() and not near[:4, :25].all()  # some traced, some out of reach
    np.testing.assert_array_equal(line_of_sight(scene, origins, targets, *dyn, reach=reach),
                                  want)
    for rows in ([2], [0, 3, 4], []):
        got = line_of_sight(scene, origins, targets, *dyn, reach=reach, rows=np.array(rows))
        expect = np.zeros_like(want)
        expect[rows] = want[rows]
        np.testing.assert_array_equal(got, expect)
    with pytest.raises(ValueError, match="rows"):
        line_of_sight(scene, origins, targets, *dyn, rows=np.array([5]))
