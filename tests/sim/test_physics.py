"""pymunk batch physics: motion, collisions, isolation of episodes."""

from __future__ import annotations

import numpy as np

from tests.sim.helpers import walled_room
from ucmesl_cli.config import RobotConfig
from ucmesl_cli.sim.physics import BatchPhysics


def test_each_episode_has_a_space_of_its_own_in_its_world_frame():
    worlds = [walled_room(start=(2.0 + i, 5.0, 0.1 * i)) for i in range(3)]
    ph = BatchPhysics(worlds, robot=RobotConfig())
    assert len({id(s) for s in ph.spaces}) == 3
    for b, w in enumerate(worlds):
        assert ph.bodies[b] in ph.spaces[b].bodies
        assert len(ph.spaces[b].shapes) == len(w.obstacles) + 1  # the robot's hull
        np.testing.assert_array_equal(ph.poses()[b], w.start_pose)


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
    """The robots driven one pymunk attribute at a time, every kinematic body written every
    step: the reference for the written-when-moved bodies and the drive kernel."""
    import math

    from ucmesl_cli.sim.world import dynamic_poses
    if ph._dyn_bodies:
        clock = np.full(ph.n, t)[ph._dyn_owner]
        p0 = dynamic_poses(*ph._dyn_params, clock)
        rate = (dynamic_poses(*ph._dyn_params, clock + dt) - p0) / dt
        for k, body in enumerate(ph._dyn_bodies):
            body.position = (p0[k, 0], p0[k, 1])
            body.angle = p0[k, 2]
            body.velocity = (rate[k, 0], rate[k, 1])
            body.angular_velocity = rate[k, 2]
    for b, body in enumerate(ph.bodies):
        a = body.angle + 0.5 * float(omega[b]) * dt
        body.velocity = (v[b] * math.cos(a), v[b] * math.sin(a))
        body.angular_velocity = float(omega[b])
        for _ in range(ph.substeps):
            ph.spaces[b].step(dt / ph.substeps)


def _poses_body_by_body(ph: BatchPhysics) -> np.ndarray:
    return np.array([(b.position.x, b.position.y, b.angle) for b in ph.bodies])


def test_batched_body_access_is_bit_for_bit_the_attribute_access():
    from ucmesl_cli.config import load_config
    from ucmesl_cli.sim.generate import generate_world
    cfg = load_config("smoke")
    # Urban worlds carry doors and debris: kinematic bodies share the batch records.
    worlds = [generate_world("urban", 40 + i, cfg) for i in range(4)]
    fresh = [generate_world("rubble", 90 + i, cfg) for i in range(2)]
    a, b = (BatchPhysics(worlds, robot=cfg.robot) for _ in range(2))
    assert a._dyn_bodies, "the test needs kinematic bodies"
    rng = np.random.default_rng(3)
    for k in range(120):
        v = rng.uniform(0.0, 0.8, 4)
        w = rng.uniform(-1.0, 1.0, 4)
        if k == 60:  # new worlds in fresh spaces
            a.reset_rows([1, 3], fresh)
            b.reset_rows([1, 3], fresh)
        a.step(v, w, 0.1 * k, 0.1)
        _drive_body_by_body(b, v, w, 0.1 * k, 0.1)
        np.testing.assert_array_equal(a.poses(), _poses_body_by_body(b))
    # The robots really moved, so the comparison is not of two standing batches.
    assert np.abs(a.poses()[:, :2] - np.array([w.start_pose[:2] for w in worlds[:1]
                                                + fresh[:1] + worlds[2:3] + fresh[1:]])).max() > 1


def test_an_episode_moves_the_same_alone_in_any_slot_and_batch():
    """Bit for bit: alone, as slot 2 of a batch of urban worlds with doors, and after a reset
    into another batch's slot 0 partway through that batch's own episodes."""
    from ucmesl_cli.config import load_config
    from ucmesl_cli.sim.generate import generate_world
    cfg = load_config("smoke")
    worlds = [generate_world("urban", 40 + i, cfg) for i in range(4)]
    target = worlds[2]
    rng = np.random.default_rng(9)
    v, w = rng.uniform(0.0, 0.8, 150), rng.uniform(-1.0, 1.0, 150)

    def drive(ph, b, first=0):
        out = []
        for k in range(150):
            vb = np.full(ph.n, 0.4)
            wb = np.full(ph.n, -0.3)
            vb[b], wb[b] = v[k], w[k]
            clock = np.full(ph.n, 0.1 * (first + k))
            clock[b] = 0.1 * k
            hits = ph.step(vb, wb, clock, 0.1)
            out.append((*ph.poses()[b], hits[b], ph.contacts[b]))
        return np.array(out)

    alone = drive(BatchPhysics([target], robot=cfg.robot), 0)
    batch = drive(BatchPhysics(worlds, robot=cfg.robot), 2)
    other = BatchPhysics([generate_world("rubble", 7 + i, cfg) for i in range(3)],
                         robot=cfg.robot)
    for k in range(30):
        other.step(np.full(3, 0.5), np.full(3, 0.4), 0.1 * k, 0.1)
    other.reset_rows([0], [target])
    refilled = drive(other, 0, first=30)
    assert np.abs(alone[:, :2] - target.start_pose[:2]).max() > 1.0  # it really drove
    np.testing.assert_array_equal(batch, alone)
    np.testing.assert_array_equal(refilled, alone)


def test_rows_that_are_not_stepped_stand_still_and_leave_the_others_alone():
    worlds = [walled_room(start=(2.0, 5.0, 0.0)), walled_room(start=(8.0, 5.0, 0.0))]
    a = BatchPhysics(worlds, robot=RobotConfig())
    b = BatchPhysics(worlds[:1], robot=RobotConfig())
    for k in range(40):
        # Row 1 is driven into the wall, but only stepped for the first 10 steps.
        hits = a.step(np.array([0.5, 0.5]), np.array([0.1, 0.0]), 0.1 * k, 0.1,
                      rows=np.array([True, k < 10]))
        b.step(np.array([0.5]), np.array([0.1]), 0.1 * k, 0.1)
        if k >= 10:
            assert not hits[1]
        if k == 9:
            parked = a.poses()[1].copy()
    np.testing.assert_array_equal(a.poses()[0], b.poses()[0])
    np.testing.assert_array_equal(a.poses()[1], parked)
    assert parked[0] > 8.0 + 0.5 * 0.1 * 9
