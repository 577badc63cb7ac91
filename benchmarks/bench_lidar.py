"""Throughput of the batched LiDAR kernel against per-ray pymunk queries.

A rubble-like scene per episode (15 x 20 m, 8 rooms of thin walls with doorways, ~30 rubble
polygons, a few hundred edges), B = 64 episodes, R = 180 rays. Prints the median time per
``cast_rays`` call for several grid cell sizes, rays/s, and the pymunk reference on the same
rays. Run: ``python benchmarks/bench_lidar.py [--batch 64] [--calls 30]``.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
import pymunk

from ucmesl_cli.config import Config
from ucmesl_cli.experiments.bench import median_seconds
from ucmesl_cli.sim.lidar import (
    LidarScene,
    cast_rays,
    cast_rays_pymunk,
    dynamic_segments,
    line_of_sight,
    ray_angles,
)
from ucmesl_cli.sim.world import RUBBLE, WALL, World, box


def rubble_like_world(rng: np.random.Generator, size: tuple[float, float] = (15.0, 20.0),
                      n_rubble: int = 30, wall: float = 0.15, door: float = 1.0) -> World:
    """2 x 4 rooms of thin walls with one doorway per shared wall, plus rubble polygons."""
    w, h = size
    polys = [box(-wall, -wall, w + wall, 0.0), box(-wall, h, w + wall, h + wall),
             box(-wall, 0.0, 0.0, h), box(w, 0.0, w + wall, h)]
    xs = rng.uniform(0.4, 0.6) * w
    ys = np.sort(rng.uniform(0.2, 0.8, 3)) * h
    rows = np.concatenate([[0.0], ys, [h]])
    for y0, y1 in zip(rows[:-1], rows[1:], strict=True):
        d = rng.uniform(y0 + 0.3, max(y1 - door - 0.3, y0 + 0.3))
        polys += [box(xs, y0, xs + wall, d), box(xs, d + door, xs + wall, y1)]
    for y in ys:
        for x0, x1 in ((0.0, xs), (xs + wall, w)):
            d = rng.uniform(x0 + 0.3, x1 - door - 0.3)
            polys += [box(x0, y, d, y + wall), box(d + door, y, x1, y + wall)]
    kinds = [WALL] * len(polys)
    for _ in range(n_rubble):
        c = rng.uniform([0.8, 0.8], [w - 0.8, h - 0.8])
        k = int(rng.integers(4, 8))
        a = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
        polys.append(c + rng.uniform(0.15, 0.6) * np.c_[np.cos(a), np.sin(a)])
        kinds.append(RUBBLE)
    n = len(polys)
    return World(family="rubble", seed=0, size=size, obstacles=polys,
                 obstacle_kind=np.array(kinds), obstacle_reflective=np.zeros(n, dtype=bool),
                 start_pose=np.zeros(3), victims=np.zeros((0, 2)),
                 victim_signature=np.zeros((0, 3)), rooms=np.zeros((0, 4)),
                 doorways=np.zeros((0, 4)), heat_pockets=np.zeros((0, 4)),
                 unstable_zones=np.zeros((0, 4)), plumes=np.zeros((0, 4)))


def free_pose(world: World, rng: np.random.Generator, clearance: float = 0.35) -> np.ndarray:
    """A random pose at least ``clearance`` from every edge and outside every polygon."""
    seg, _ = world.segments()
    a, e = seg[:, :2], seg[:, 2:] - seg[:, :2]
    while True:
        p = rng.uniform([0.0, 0.0], world.size)
        u = np.clip(((p - a) * e).sum(1) / (e * e).sum(1), 0.0, 1.0)
        if np.min(np.hypot(*(a + u[:, None] * e - p).T)) < clearance:
            continue
        inside = any(np.all((np.roll(q, -1, 0)[:, 0] - q[:, 0]) * (p[1] - q[:, 1])
                            - (np.roll(q, -1, 0)[:, 1] - q[:, 1]) * (p[0] - q[:, 0]) >= 0)
                     for q in world.obstacles)
        if not inside:
            return np.array([p[0], p[1], rng.uniform(-np.pi, np.pi)])


def pymunk_spaces(worlds: list[World], poses: np.ndarray) -> list[pymunk.Space]:
    """Every episode's polygons and robot in a space of its own, as the simulator has them."""
    spaces = []
    for b, w in enumerate(worlds):
        space = pymunk.Space()
        for poly in w.obstacles:
            shape = pymunk.Poly(space.static_body, [tuple(v) for v in poly])
            shape.filter = pymunk.ShapeFilter(categories=0b1)
            space.add(shape)
        robot = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        robot.position = tuple(poses[b, :2])
        robot.angle = float(poses[b, 2])
        body_shape = pymunk.Poly.create_box(robot, (0.6, 0.4))
        body_shape.filter = pymunk.ShapeFilter(categories=0b10)
        space.add(robot, body_shape)
        spaces.append(space)
    return spaces


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--calls", type=int, default=30)
    ap.add_argument("--pymunk-calls", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    cfg = Config()
    rng = np.random.default_rng(args.seed)
    worlds = [rubble_like_world(rng) for _ in range(args.batch)]
    poses = np.stack([free_pose(w, rng) for w in worlds])
    angles = ray_angles(cfg.lidar.n_rays, cfg.lidar.fov)
    max_range = np.full(args.batch, cfg.scenarios.rubble.lidar_max_range)
    dseg, dstart = dynamic_segments(worlds, 0.0)
    n_rays = args.batch * len(angles)
    n_seg = np.mean([len(w.segments()[0]) for w in worlds])
    print(f"B={args.batch} R={len(angles)} edges/world={n_seg:.0f} "
          f"median of {args.calls} calls after warm-up")

    threads = numba.get_num_threads()
    LidarScene.from_worlds(worlds[:1])  # load the compiled index builder before timing it
    ranges = None
    for cs in (0.25, 0.5, 1.0, 2.0):
        t0 = time.perf_counter()
        scene = LidarScene.from_worlds(worlds, cell_size=cs)
        t_build = time.perf_counter() - t0
        ranges, _ = cast_rays(scene, poses, angles, max_range, dseg, dstart)
        line = f"cell {cs:4.2f} m:"
        for n in sorted({1, threads}):
            numba.set_num_threads(n)
            t = median_seconds(lambda s=scene: cast_rays(s, poses, angles, max_range, dseg,
                                                      dstart), args.calls)
            line += f"  {n} thread(s) {t * 1e3:6.3f} ms ({n_rays / t / 1e6:5.1f} Mrays/s)"
        numba.set_num_threads(threads)
        print(f"{line}  index {t_build * 1e3:.0f} ms, "
              f"{len(scene.cell_seg) / (len(scene.cell_start) - 1):.2f} edges/cell")

    scene = LidarScene.from_worlds(worlds)
    targets = np.stack([np.stack([free_pose(w, rng)[:2] for _ in range(4)]) for w in worlds])
    t_los = median_seconds(lambda: line_of_sight(scene, poses[:, :2], targets, dseg, dstart),
                        args.calls)
    print(f"line_of_sight B x 4 targets: {t_los * 1e6:.1f} us")

    spaces = pymunk_spaces(worlds, poses)
    shape_filter = pymunk.ShapeFilter(mask=0b1)
    t_pm = median_seconds(lambda: cast_rays_pymunk(spaces, poses, angles, max_range,
                                                shape_filter), args.pymunk_calls)
    ref = cast_rays_pymunk(spaces, poses, angles, max_range, shape_filter)
    print(f"pymunk segment_query_first: {t_pm * 1e3:.1f} ms (median of {args.pymunk_calls}), "
          f"{n_rays / t_pm / 1e3:.0f} krays/s; max |kernel - pymunk| = "
          f"{np.abs(ranges - ref).max():.2e} m")
    for n in sorted({1, threads}):
        numba.set_num_threads(n)
        t_k = median_seconds(lambda: cast_rays(scene, poses, angles, max_range, dseg, dstart),
                          args.calls)
        print(f"kernel at the default {scene.cell_size} m cell, {n} thread(s): "
              f"{t_pm / t_k:.0f}x faster than pymunk")
    numba.set_num_threads(threads)

if __name__ == "__main__":
    main()
