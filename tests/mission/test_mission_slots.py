"""Mission.reset_slots: a finished slot's results are collected, a new episode starts there."""

from __future__ import annotations

import numpy as np
import pytest

from tests.sim.helpers import open_loop_actions
from ucmesl_cli.config import load_config
from ucmesl_cli.mission.mission import Mission
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world

CFG = load_config("smoke", overrides={"episode": {"t_max": 60.0}})


def _actions(steps, n, seed=0):
    return open_loop_actions(steps, n, seed, v=(0.1, 0.5), omega=(-0.6, 0.6))


def _mission(worlds, level="none", seed=2):
    return Mission(CFG, worlds, Sensing.for_level(CFG, worlds, level), seed=seed,
                   safety=False)


def test_mission_slot_reset_mid_batch():
    """The reset row starts at t = 0 at its new start pose with empty metrics; under fixed
    open-loop actions the other rows' true trajectories, noisy scans and pose estimates are
    bit-identical to a run without the reset: every episode draws from streams of its own."""
    worlds = [generate_world("rubble", s, CFG) for s in range(3)]
    new = generate_world("urban", 34, CFG)
    before, after = 30, 40
    acts = _actions(before + after, 3, seed=9)
    ref = _mission(worlds)
    ref.reset()
    ref_poses, ref_scans, ref_est = [], [], []
    for a in acts:
        ref.step(a)
        ref_poses.append(ref.frame.true_pose.copy())
        ref_scans.append(ref.frame.lidar_ranges.copy())
        ref_est.append(ref.belief.est_pose.copy())

    m = _mission(worlds)
    m.reset()
    for a in acts[:before]:
        m.step(a)
    full = m.results()
    popped = m.results([1])
    for k, v in popped.metrics.items():
        np.testing.assert_array_equal(v, np.asarray(full.metrics[k])[[1]], err_msg=k)
    assert popped.robot_steps == before
    obs, g = m.reset_slots([1], [new], Sensing.for_level(CFG, [new], "none"))
    assert obs.shape == (1, m.obs.shape[1]) and g.shape == (1, 8)
    np.testing.assert_array_equal(obs[0], m.obs[1])
    assert m.t[1] == 0.0 and m.t[0] == pytest.approx(before * CFG.episode.dt)
    np.testing.assert_array_equal(m.frame.true_pose[1], new.start_pose)
    # The t = 0 frame dead-reckons zero motion through the gyro noise.
    np.testing.assert_allclose(m.belief.est_pose[1], new.start_pose, atol=1e-6)
    assert m.worlds[1] is new and not m.done[1]
    fresh = m.results([1]).metrics
    assert fresh["steps"][0] == 0 and fresh["victims"][0] == 0
    assert fresh["collisions"][0] == 0 and fresh["false_confirmations"][0] == 0
    # Only the first scan is in the new map: most of the new world is still unknown.
    assert fresh["S_coverage"][0] < 0.2
    for a, want, scan, est in zip(acts[before:], ref_poses[before:], ref_scans[before:],
                                  ref_est[before:], strict=True):
        m.step(a)
        np.testing.assert_array_equal(m.frame.true_pose[[0, 2]], want[[0, 2]])
        np.testing.assert_array_equal(m.frame.lidar_ranges[[0, 2]], scan[[0, 2]])
        np.testing.assert_array_equal(m.belief.est_pose[[0, 2]], est[[0, 2]])
    end = m.results().metrics
    assert end["steps"][1] == after and end["steps"][0] == before + after


def test_a_reset_slot_drives_like_a_fresh_mission_of_one():
    worlds = [generate_world("rubble", s, CFG) for s in range(2)]
    new = generate_world("rubble", 11, CFG)
    acts = _actions(50, 2, seed=5)
    m = _mission(worlds)
    m.reset()
    for a in acts[:15]:
        m.step(a)
    m.reset_slots([0], [new], Sensing.for_level(CFG, [new], "none"), [123])
    solo = _mission([new], seed=np.array([123], dtype=np.uint64))
    solo.reset()
    for a in acts[15:]:
        m.step(a)
        solo.step(a[:1])
        np.testing.assert_allclose(m.frame.true_pose[0], solo.frame.true_pose[0], atol=1e-9)
        np.testing.assert_allclose(m.belief.est_pose[0], solo.belief.est_pose[0], atol=1e-6)
        assert m.t[0] == solo.t[0]
    assert m.results([0]).metrics["steps"][0] == solo.results().metrics["steps"][0]


def test_reset_slots_is_refused_while_recording():
    worlds = [generate_world("rubble", 0, CFG)]
    m = Mission(CFG, worlds, Sensing.for_level(CFG, worlds, "none"), seed=0, record=True)
    m.reset()
    with pytest.raises(RuntimeError):
        m.reset_slots([0], worlds, Sensing.for_level(CFG, worlds, "none"))


@pytest.mark.slow
def test_run_chunk_keeps_the_batch_full_in_episode_order():
    """Five episodes on two slots: each episode's outcome matches the same episode run with a
    slot of its own (a robot standing still), in chunk order, and the same seed gives the
    same numbers."""
    from ucmesl_cli.mission.controllers import ControllerSpec
    from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk
    from ucmesl_cli.storage.results_file import EPISODE_KEYS

    cfg = load_config("smoke", overrides={"episode": {"t_max": 4.0}})
    scen = ScenarioSet.for_level(cfg, "urban", "low", 5)
    spec = ControllerSpec(kind="still")
    plain = make_chunks(cfg, scen, spec, seed=3, stream=0)
    assert len(plain) == 2  # the smoke batch is 4
    base = {k: np.concatenate([run_chunk(c)[k] for c in plain]) for k in EPISODE_KEYS}
    chunk = make_chunks(cfg, scen, spec, seed=3, stream=0, chunk_size=5, slots=2)[0]
    full = run_chunk(chunk)
    again = run_chunk(chunk)
    for k in EPISODE_KEYS:
        assert full[k].shape == (5,)
        np.testing.assert_array_equal(full[k], again[k], err_msg=k)
    np.testing.assert_array_equal(full["steps"], base["steps"])
    np.testing.assert_array_equal(full["termination"], base["termination"])
    assert full["robot_steps"] == int(base["steps"].sum())
    assert np.ptp(base["coverage"]) > 0.05
    np.testing.assert_allclose(full["coverage"], base["coverage"], atol=0.02)


def test_an_episode_scores_the_same_in_any_chunk_layout():
    """Each episode draws from its own streams and steps in its own physics space: one batch
    of six, six batches of one and six episodes refilled through two slots give each episode
    the same outcome, bit for bit."""
    from ucmesl_cli.mission.controllers import ControllerSpec
    from ucmesl_cli.mission.runner import ScenarioSet, concat, make_chunks, run_chunk

    cfg = load_config("smoke", overrides={"episode": {"t_max": 4.0}})
    scen = ScenarioSet.for_level(cfg, "rubble", "high", 6)

    def layout(size, slots):
        chunks = make_chunks(cfg, scen, ControllerSpec(kind="random"), seed=5, stream=2,
                             chunk_size=size, slots=slots)
        return concat([run_chunk(c) for c in chunks])

    alone = layout(1, 1)
    assert np.ptp(alone["coverage"]) > 0.01  # six different episodes
    for size, slots in ((6, 6), (6, 2)):
        other = layout(size, slots)
        for k in ("steps", "victims", "collisions", "termination", "false_confirmations", "rho",
                  "kappa", "eta", "coverage", "hazard", "mean_speed", "Q"):
            np.testing.assert_array_equal(other[k], alone[k], err_msg=k)
    # A different episode seed deals different noise: the layout test is not vacuous.
    shifted = concat([run_chunk(c) for c in make_chunks(
        cfg, scen, ControllerSpec(kind="random"), seed=6, stream=2, chunk_size=6, slots=6)])
    assert not np.allclose(shifted["coverage"], alone["coverage"])
