"""Per-slot clocks and BatchSim.reset_slots: a slot starts a new episode, the others go on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.sim.helpers import open_loop_actions
from ucmesl_cli.config import load_config
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.hazards import HazardField
from ucmesl_cli.sim.lidar import dynamic_segments

CFG = load_config("smoke", overrides={"episode": {"t_max": 60.0}})


def _plume_world(seed=34, release=1.5):
    """An urban world (it has dynamic obstacles) with a plume released at its start pose."""
    w = generate_world("urban", seed, CFG)
    assert len(w.dynamic) > 0
    x, y = w.start_pose[:2]
    return dataclasses.replace(w, plumes=np.array([[x, y, 0.9, release]]))


def _actions(steps, n, seed=0):
    return open_loop_actions(steps, n, seed, v=(0.0, 0.5), omega=(-0.8, 0.8))


def _sim(worlds, seed=3):
    return BatchSim(CFG, worlds, sensing=Sensing.for_level(CFG, worlds, "none"), seed=seed)


def test_hazards_follow_each_episodes_clock():
    w = _plume_world()
    field = HazardField.from_worlds([w, w], CFG.hazards)
    pos = np.tile(w.start_pose[:2], (2, 1))
    both = field.cost(pos, np.array([0.0, 3.0]))
    assert both[0] == field.cost(pos, 0.0)[0] and both[0] < 0.05
    assert both[1] == field.cost(pos, 3.0)[1] and both[1] > 0.5


def test_dynamic_obstacles_follow_each_worlds_clock():
    w = generate_world("urban", 34, CFG)
    seg, start = dynamic_segments([w, w], np.array([0.0, 7.0]))
    at0, _ = dynamic_segments([w], 0.0)
    at7, _ = dynamic_segments([w], 7.0)
    np.testing.assert_array_equal(seg[start[0]:start[1]], at0)
    np.testing.assert_array_equal(seg[start[1]:start[2]], at7)
    assert not np.array_equal(at0, at7)


def test_reset_slot_leaves_the_other_rows_alone_and_starts_fresh():
    """Under fixed open-loop actions the other slots' true trajectories and their noisy
    readings are bit-identical to a run without the reset (each episode draws from streams of
    its own); the reset slot reads what its world alone, under the same episode seed, reads."""
    worlds = [generate_world("rubble", s, CFG) for s in range(3)]
    new = _plume_world()
    before, after = 25, 40
    acts = _actions(before + after, 3)
    ref = _sim(worlds)
    ref.reset()
    ref_frames = [ref.step(a) for a in acts]

    sim = _sim(worlds)
    sim.reset()
    for a in acts[:before]:
        sim.step(a)
    fresh = sim.reset_slots([1], [new], Sensing.for_level(CFG, [new], "none"), [77])
    assert fresh.t[1] == 0.0 and fresh.t[0] == fresh.t[2] == pytest.approx(before * CFG.episode.dt)
    np.testing.assert_array_equal(fresh.true_pose[1], new.start_pose)
    assert sim.energy_used[1] == 0.0 and sim.collisions[1] == 0 and not sim.done[1]
    assert sim.worlds[1] is new
    frames = [sim.step(a) for a in acts[before:]]
    for f, r in zip(frames, ref_frames[before:], strict=True):
        for row in (0, 2):
            np.testing.assert_array_equal(f.true_pose[row], r.true_pose[row])
            np.testing.assert_array_equal(f.true_lidar[row], r.true_lidar[row])
            np.testing.assert_array_equal(f.lidar_ranges[row], r.lidar_ranges[row])
            np.testing.assert_array_equal(f.odom_delta[row], r.odom_delta[row])
            assert f.true_hazard[row] == r.true_hazard[row] and f.t[row] == r.t[row]
            assert f.done[row] == r.done[row]

    # The reset slot behaves as the same world alone in a fresh batch of one.
    solo = _sim([new], seed=np.array([77], dtype=np.uint64))
    s0 = solo.reset()
    np.testing.assert_allclose(s0.true_lidar[0], fresh.true_lidar[1], atol=1e-9)
    solo_frames = [solo.step(a[1:2]) for a in acts[before:]]
    hazard = []
    for f, s in zip(frames, solo_frames, strict=True):
        np.testing.assert_allclose(f.true_pose[1], s.true_pose[0], atol=1e-9)
        np.testing.assert_allclose(f.true_lidar[1], s.true_lidar[0], atol=1e-6)
        # Same noise draws: the noisy readings differ only through the true ones.
        np.testing.assert_array_equal(f.lidar_missing[1], s.lidar_missing[0])
        np.testing.assert_allclose(f.lidar_ranges[1], s.lidar_ranges[0], atol=1e-6)
        np.testing.assert_allclose(f.odom_delta[1], s.odom_delta[0], atol=1e-9)
        assert f.true_hazard[1] == pytest.approx(s.true_hazard[0], abs=1e-9)
        assert f.t[1] == s.t[0]
        hazard.append(f.true_hazard[1])
    # The plume at the start is released at the slot's 1.5 s, not the batch's.
    times = np.array([f.t[1] for f in frames])
    assert max(hazard[:int(np.sum(times < 1.4))], default=0.0) < 0.05
    assert hazard[int(np.sum(times < 1.6)) + 2] > 0.3


def test_reset_slots_validates_its_arguments():
    worlds = [generate_world("rubble", s, CFG) for s in range(2)]
    sim = _sim(worlds)
    with pytest.raises(RuntimeError):
        sim.reset_slots([0], worlds[:1], Sensing.for_level(CFG, worlds[:1], "none"), [1])
    sim.reset()
    with pytest.raises(ValueError):
        sim.reset_slots([0, 1], worlds[:1], Sensing.for_level(CFG, worlds[:1], "none"), [1])
    with pytest.raises(ValueError):
        sim.reset_slots([2], worlds[:1], Sensing.for_level(CFG, worlds[:1], "none"), [1])
    with pytest.raises(ValueError):
        sim.reset_slots([0], worlds[:1], Sensing.for_level(CFG, worlds[:1], "none"), [1, 2])


def test_a_larger_world_gets_its_own_place_in_the_physics_space():
    small = [generate_world("rubble", s, CFG) for s in range(2)]
    big = generate_world("urban", 34, CFG)
    assert np.any(np.asarray(big.size) > np.max([w.size for w in small], axis=0))
    sim = _sim(small)
    sim.reset()
    f = sim.reset_slots([0], [big], Sensing.for_level(CFG, [big], "none"), [5])
    np.testing.assert_allclose(f.true_pose[0], big.start_pose, atol=1e-12)
    for _ in range(20):
        f = sim.step(np.array([[0.3, 0.2], [0.3, -0.2]]))
    solo = _sim([big])
    solo.reset()
    for _ in range(20):
        s = solo.step(np.array([[0.3, 0.2]]))
    np.testing.assert_allclose(f.true_pose[0], s.true_pose[0], atol=1e-9)


def test_the_frame_reports_the_landmarks_in_range_and_in_sight():
    from ucmesl_cli.sim.lidar import line_of_sight_reference

    worlds = [generate_world("rubble", s, CFG) for s in (0, 1, 2)]
    seen = _sim(worlds).reset().landmark_visible()
    assert seen.shape == (3, max(len(w.landmarks) for w in worlds))
    reach = CFG.slam.landmark_range
    for b, w in enumerate(worlds):
        k = len(w.landmarks)
        d = np.hypot(*(w.landmarks - w.start_pose[:2]).T)
        assert not seen[b, :k][d > reach].any() and not seen[b, k:].any()
        want = line_of_sight_reference(w, w.start_pose[:2], w.landmarks[d <= reach], t=0.0)
        np.testing.assert_array_equal(seen[b, :k][d <= reach], want)
    assert seen.any()


def test_sensing_concat_keeps_each_part_in_order():
    cfg = CFG
    worlds = [generate_world(f, 5, cfg) for f in ("rubble", "flood", "urban")]
    levels = ("none", "low", "high")
    parts = [Sensing.for_level(cfg, [w], lv) for w, lv in zip(worlds, levels, strict=True)]
    both = Sensing.concat(parts)
    assert len(both) == 3
    for i, p in enumerate(parts):
        one = both.take(np.array([i]))
        for name in ("dropout", "noise", "max_range", "fp_scale", "comms_enabled", "drift"):
            assert getattr(one, name).tolist() == getattr(p, name).tolist()
    with pytest.raises(ValueError):
        Sensing.concat([])
