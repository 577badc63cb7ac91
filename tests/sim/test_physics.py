"""pymunk batch physics: motion, collisions, isolation of episodes."""

from __future__ import annotations

import numpy as np

from tests.sim.helpers import walled_room
from ucmesl_cli.config import RobotConfig
from ucmesl_cli.sim.physics import BatchPhysics, world_offsets


def test_offsets_separate_worlds():
    worlds = [walled_room() for _ in range(5)]
    off = world_offsets(worlds)
    for i in range(5):
        for j in range(i + 1, 5):
            d = np.abs(off[i] - off[j])
            assert d[0] >= 10.0 or d[1] >= 10.0


def test_straight_drive_moves_along_heading():
    ph = BatchPhysics([walled_room(start=(2.0, 5.0, 0.0))], robot=RobotConfig())
    for k in range(20):
        ph.step(np.array([0.5]), np.array([0.0]), 0.1 * k, 0.1)
    x, y, th = ph.poses()[0]
    assert abs(x - 3.0) < 0.02 and abs(y - 5.0) < 1e-6 and abs(th) < 1e-6


def test_driving_into_a_wall_counts_one_collision_and_stops():
    ph = BatchPhysics([walled_room(start=(8.0, 5.0, 0.0)), walled_room(start=(5.0, 5.0, np.pi / 2))],
                      robot=RobotConfig())
    hits = np.zeros(2, dtype=int)
    for k in range(80):
        hits += ph.step(np.array([0.5, 0.0]), np.array([0.0, 0.0]), 0.1 * k, 0.1)
    assert hits.tolist() == [1, 0]
    # The front of the 0.6 m long robot rests against the wall's inner face at x = 9.85.
    assert ph.poses()[0, 0] < 9.85 - 0.25
    assert ph.contacts[0] >= 1 and ph.contacts[1] == 0


def test_robots_of_different_episodes_do_not_interact():
    # Same start in two worlds: they would overlap if they shared a frame.
    worlds = [walled_room(start=(5.0, 5.0, 0.0)), walled_room(start=(5.0, 5.0, 0.0))]
    ph = BatchPhysics(worlds, robot=RobotConfig())
    hits = ph.step(np.array([0.3, 0.3]), np.array([0.2, 0.2]), 0.0, 0.1)
    assert not hits.any()
    assert np.allclose(ph.poses()[0], ph.poses()[1])


def test_physics_is_deterministic():
    def run():
        ph = BatchPhysics([walled_room(start=(7.5, 5.0, 0.3))], robot=RobotConfig())
        for k in range(60):
            ph.step(np.array([0.5]), np.array([0.4 * np.sin(k / 5)]), 0.1 * k, 0.1)
        return ph.poses()

    assert np.array_equal(run(), run())
