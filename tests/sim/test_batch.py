"""BatchSim: lockstep stepping, collisions, terminations, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.sim.helpers import walled_room
from ucmesl_cli.config import load_config
from ucmesl_cli.sim.batch import COLLISIONS, STUCK, TIME_UP, BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.world import box


def _sim(cfg, worlds, level="low", seed=0):
    return BatchSim(cfg, worlds, sensing=Sensing.for_level(cfg, worlds, level), seed=seed)


def test_frame_shapes(smoke_cfg):
    worlds = [generate_world(f, 3, smoke_cfg) for f in ("rubble", "flood", "urban")]
    sim = _sim(smoke_cfg, worlds)
    f = sim.reset()
    r = smoke_cfg.lidar.n_rays
    assert f.lidar_ranges.shape == (3, r) and f.lidar_missing.shape == (3, r)
    f = sim.step(np.tile([0.3, 0.1], (3, 1)))
    assert f.odom_delta.shape == (3, 3) and f.gyro.shape == (3,)
    assert f.detections.ndim == 2 and f.detections.shape[1] == 6
    assert np.all((f.true_hazard >= 0) & (f.true_hazard <= 1))
    assert np.all(f.lidar_ranges <= f.lidar_max_range[:, None] + 1e-9)
    assert f.lidar_max_range.tolist() == [10.0, 4.0, 8.0]


def test_same_seed_same_trajectory(smoke_cfg):
    def run(seed):
        worlds = [generate_world("rubble", s, smoke_cfg) for s in (1, 2)]
        sim = _sim(smoke_cfg, worlds, seed=seed)
        rng = np.random.default_rng(5)
        sim.reset()
        out = []
        for _ in range(30):
            f = sim.step(np.column_stack([rng.uniform(0, 0.5, 2), rng.uniform(-1, 1, 2)]))
            out.append(np.concatenate([f.true_pose.ravel(), f.lidar_ranges.ravel(),
                                       f.odom_delta.ravel()]))
        return np.array(out)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_driving_into_a_wall_counts_collisions_and_terminates(smoke_cfg):
    cfg = dataclasses.replace(smoke_cfg, episode=dataclasses.replace(smoke_cfg.episode,
                                                                     t_max=60.0))
    # Robot 1 drives into the east wall; robot 2 stays clear.
    worlds = [walled_room(start=(8.5, 5.0, 0.0)), walled_room(start=(5.0, 5.0, np.pi))]
    sim = _sim(cfg, worlds, level="none")
    sim.reset()
    # Bump, back off by turning around, bump again: three contacts in well under 60 s.
    for _ in range(3):
        for _ in range(20):
            sim.step(np.array([[0.5, 0.0], [0.0, 0.0]]))
        for _ in range(32):
            sim.step(np.array([[0.0, 1.0], [0.0, 0.0]]))
        for _ in range(10):
            sim.step(np.array([[0.5, 0.0], [0.0, 0.0]]))
        for _ in range(32):
            sim.step(np.array([[0.0, 1.0], [0.0, 0.0]]))
    assert sim.collisions[0] >= 3 and sim.collisions[1] == 0
    assert sim.done[0] and sim.reason[0] == COLLISIONS


def test_stuck_and_time_up(smoke_cfg):
    cfg = dataclasses.replace(smoke_cfg, episode=dataclasses.replace(
        smoke_cfg.episode, t_max=40.0, stuck_time=30.0))
    worlds = [walled_room(), walled_room(inner=[box(2.0, 2.0, 2.5, 2.5)])]
    sim = _sim(cfg, worlds, level="none")
    sim.reset()
    for _ in range(400):
        # Episode 0 sits still (stuck); episode 1 drives in circles, wider than 0.25 m.
        sim.step(np.array([[0.0, 0.0], [0.4, 0.3]]))
    assert sim.reason[0] == STUCK
    assert sim.reason[1] == TIME_UP
    assert sim.done.all()


def test_finished_episodes_stand_still(smoke_cfg):
    worlds = [walled_room()]
    sim = _sim(smoke_cfg, worlds)
    sim.reset()
    while not sim.done[0]:
        sim.step(np.array([[0.2, 0.0]]))
    p = sim.pose.copy()
    sim.step(np.array([[0.5, 0.5]]))
    assert np.array_equal(sim.pose, p)


def test_lidar_sees_the_wall_ahead(smoke_cfg):
    cfg = load_config("smoke")
    sim = _sim(cfg, [walled_room(start=(5.0, 5.0, 0.0))], level="none")
    f = sim.reset()
    centre = np.argmin(np.abs(f.lidar_angles))
    # The east wall's inner face is at x = 9.85; the central ray is half a degree off axis.
    expected = 4.85 / np.cos(f.lidar_angles[centre])
    assert f.true_lidar[0, centre] == pytest.approx(expected, abs=1e-9)
