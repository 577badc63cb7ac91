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


def _drive_body_by_body(ph: BatchPhysics, v: np.ndarray, omega: np.ndarray, t: float,
                        dt: float) -> None:
    """The robots driven one pymunk attribute at a time (kinematic bodies as ``step`` moves
    them): the reference for the batched reads and writes."""
    import math

    from ucmesl_cli.sim.world import dynamic_poses
    if ph._dyn:
        clock = np.full(ph.n, t)[ph._dyn_owner]
        p0 = dynamic_poses(*ph._dyn_params, clock)
        rate = (dynamic_poses(*ph._dyn_params, clock + dt) - p0) / dt
        p0[:, :2] += ph.offsets[ph._dyn_owner]
        for k, (_, _, body) in enumerate(ph._dyn):
            body.position = (p0[k, 0], p0[k, 1])
            body.angle = p0[k, 2]
            body.velocity = (rate[k, 0], rate[k, 1])
            body.angular_velocity = rate[k, 2]
    for b, body in enumerate(ph.bodies):
        a = body.angle + 0.5 * float(omega[b]) * dt
        body.velocity = (v[b] * math.cos(a), v[b] * math.sin(a))
        body.angular_velocity = float(omega[b])
    for _ in range(ph.substeps):
        ph.space.step(dt / ph.substeps)


def _poses_body_by_body(ph: BatchPhysics) -> np.ndarray:
    return np.array([(b.position.x - o[0], b.position.y - o[1], b.angle)
                     for b, o in zip(ph.bodies, ph.offsets, strict=True)])


def test_batched_body_access_is_bit_for_bit_the_attribute_access():
    from ucmesl_cli.config import load_config
    from ucmesl_cli.sim.generate import generate_world
    cfg = load_config("smoke")
    # Urban worlds carry doors and debris: kinematic bodies share the batch records.
    worlds = [generate_world("urban", 40 + i, cfg) for i in range(4)]
    fresh = [generate_world("rubble", 90 + i, cfg) for i in range(2)]
    a, b = (BatchPhysics(worlds, robot=cfg.robot) for _ in range(2))
    assert a._dyn, "the test needs kinematic bodies"
    rng = np.random.default_rng(3)
    for k in range(120):
        v = rng.uniform(0.0, 0.8, 4)
        w = rng.uniform(-1.0, 1.0, 4)
        if k == 60:  # new worlds change pymunk's body order
            a.reset_rows([1, 3], fresh)
            b.reset_rows([1, 3], fresh)
        a.step(v, w, 0.1 * k, 0.1)
        _drive_body_by_body(b, v, w, 0.1 * k, 0.1)
        np.testing.assert_array_equal(a.poses(), _poses_body_by_body(b))
    # The robots really moved, so the comparison is not of two standing batches.
    assert np.abs(a.poses()[:, :2] - np.array([w.start_pose[:2] for w in worlds[:1]
                                                + fresh[:1] + worlds[2:3] + fresh[1:]])).max() > 1
