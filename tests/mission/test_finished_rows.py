"""A finished episode's robot is switched off: its kernels stop, and nothing else changes."""

from __future__ import annotations

import numpy as np

from tests.sim.helpers import open_loop_actions
from ucmesl_cli.config import load_config
from ucmesl_cli.mission.mission import Mission
from ucmesl_cli.sim.batch import STUCK, Sensing
from ucmesl_cli.sim.generate import generate_world

CFG = load_config("smoke", overrides={"episode": {"t_max": 12.0, "stuck_time": 3.0}})


def _run(actions: np.ndarray) -> tuple[Mission, list[dict[str, np.ndarray]]]:
    worlds = [generate_world(fam, s, CFG) for fam, s in (("rubble", 1), ("urban", 2),
                                                          ("flood", 3))]
    m = Mission(CFG, worlds, Sensing.for_level(CFG, worlds, "high"), seed=4)
    m.reset()
    log = []
    for a in actions:
        obs, g, done, _ = m.step(a)
        f = m.frame
        log.append({"obs": obs.copy(), "g": g.copy(), "done": done.copy(),
                    "pose": f.true_pose.copy(), "scan": f.lidar_ranges.copy(),
                    "missing": f.lidar_missing.copy(), "true_scan": f.true_lidar.copy(),
                    "est": m.belief.est_pose.copy(), "hazard": m.belief.hazard.copy(),
                    "filtered": m._filtered.copy(), "gas": f.gas.copy(),
                    "water": f.water.copy(), "thermal": f.thermal_points.copy()})
        if done.all():
            break
    return m, log


def test_a_finished_episode_stands_still_and_the_others_do_not_notice():
    steps = int(round(CFG.episode.t_max / CFG.episode.dt))
    drive = open_loop_actions(steps, 3, seed=8, v=(0.2, 0.5), omega=(-0.4, 0.4))
    parked = drive.copy()
    parked[:, 1] = 0.0  # episode 1 stands still: stuck after stuck_time
    m_parked, log_parked = _run(parked)
    m_drive, log_drive = _run(drive)

    end = next(i for i, s in enumerate(log_parked) if s["done"][1])
    assert m_parked.sim.reason[1] == STUCK
    assert end < len(log_parked) - 20  # the others ran on long after it
    assert not m_drive.done[1] or m_drive.sim.reason[1] != STUCK
    # Its scan (true and measured), filtered scan, hazard reading and o_t stand at the frame
    # of its last step.
    last = log_parked[end]
    for later in log_parked[end + 1:]:
        for key in ("scan", "missing", "true_scan", "filtered", "hazard", "obs", "gas",
                    "water", "thermal"):
            np.testing.assert_array_equal(later[key][1], last[key][1], err_msg=key)
    # The other episodes are bit for bit the same as beside an episode that kept driving.
    for a, b in zip(log_parked, log_drive, strict=True):
        for key in ("obs", "g", "pose", "scan", "est", "filtered", "gas", "thermal"):
            np.testing.assert_array_equal(a[key][[0, 2]], b[key][[0, 2]], err_msg=key)
    got, want = m_parked.results().metrics, m_drive.results().metrics
    for key, v in got.items():
        np.testing.assert_array_equal(np.asarray(v)[[0, 2]], np.asarray(want[key])[[0, 2]],
                                      err_msg=key)
    # The test is not vacuous: the parked episode did end early, with fewer steps.
    assert got["steps"][1] == end + 1 < want["steps"][1]


def test_row_subset_kernels_compute_those_rows_and_keep_the_rest():
    """Each kernel a finished episode skips, run on some rows into ``out``, gives those rows
    exactly the full run's values and leaves the other rows of ``out`` as they were."""
    import copy

    from ucmesl_cli.features import window_median
    from ucmesl_cli.sim.lidar import cast_rays, dynamic_segments
    from ucmesl_cli.sim.lidar_noise import apply_lidar_degradation

    steps = 25
    m, _ = _run(open_loop_actions(steps, 3, seed=2))
    sim, belief, f = m.sim, m.belief, m.frame
    rows = np.array([2, 0])
    keep = np.array([1])
    est = belief.est_pose

    def check(full, part, sentinel):
        np.testing.assert_array_equal(part[rows], full[rows])
        np.testing.assert_array_equal(part[keep], sentinel[keep])

    dseg, dstart = dynamic_segments(sim.worlds, sim.t)
    full = cast_rays(sim.scene, sim.pose, sim.angles, sim.sensing.max_range, dseg, dstart)
    out = (np.full(full[0].shape, -1.0), np.ones(full[1].shape, dtype=bool))
    sentinel = copy.deepcopy(out)
    part = cast_rays(sim.scene, sim.pose, sim.angles, sim.sensing.max_range, dseg, dstart,
                     rows=rows, out=out)
    for a, b, s in zip(full, part, sentinel, strict=True):
        check(a, b, s)

    streams = copy.deepcopy(sim.rng)
    args = (full[0], full[1], sim.sensing.max_range, sim.sensing.dropout, sim.sensing.noise)
    want = apply_lidar_degradation(*args, copy.deepcopy(streams), CFG.lidar)
    out = (np.full(full[0].shape, -1.0), np.zeros(full[1].shape, dtype=bool))
    sentinel = copy.deepcopy(out)
    part = apply_lidar_degradation(*args, streams, CFG.lidar, rows=rows, out=out)
    for a, b, s in zip(want, part, sentinel, strict=True):
        check(a, b, s)
    assert (streams.state[keep] == sim.rng.state[keep]).all()  # skipped rows do not advance
    assert (streams.state[rows] != sim.rng.state[rows]).all()

    from ucmesl_cli.sim.detectors import hazard_readings

    streams = copy.deepcopy(sim.rng)
    args = (sim.hazards, sim.pose, sim.t, f.true_lidar, sim.angles, CFG.detectors)
    want = hazard_readings(*args, copy.deepcopy(streams))
    out = (np.full(want[0].shape, -1.0), np.full(want[1].shape, -1.0),
           np.full(want[2].shape, -1.0))
    part = hazard_readings(*args, streams, rows=rows, out=out)
    assert np.isfinite(want[0]).any() and (want[1] > 0).any()
    for a, b, s in zip(want, part, out, strict=True):
        check(a, b, s)

    full = window_median(f.lidar_ranges, f.lidar_missing, 9)
    out = np.full(full.shape, -1.0)
    check(full, window_median(f.lidar_ranges, f.lidar_missing, 9, rows=rows, out=out.copy()),
          out)
    full = belief.sem.patch(est)
    out = np.full(full.shape, -1.0, dtype=np.float32)
    check(full, belief.sem.patch(est, rows=rows, out=out.copy()), out)
    full = belief.hazmap.local_hazard(est)
    assert (full > 0).any()  # the flood and urban hazards are in view: not all zeros
    out = np.full(full.shape, -1.0)
    check(full, belief.hazmap.local_hazard(est, rows=rows, out=out.copy()), out)


def test_map_features_of_a_finished_episode_are_kept_not_recomputed(monkeypatch):
    """h_local and the victim statistics are recomputed only for the rows whose maps changed
    this step; those rows then equal a recomputation, and a finished episode's are kept."""
    import ucmesl_cli.estimation.onboard as robot

    steps = int(round(CFG.episode.t_max / CFG.episode.dt))
    actions = open_loop_actions(steps, 3, seed=8, v=(0.2, 0.5), omega=(-0.4, 0.4))
    actions[:, 1] = 0.0  # episode 1 gets stuck and finishes early
    worlds = [generate_world(fam, s, CFG) for fam, s in (("rubble", 1), ("urban", 2),
                                                          ("flood", 3))]
    m = Mission(CFG, worlds, Sensing.for_level(CFG, worlds, "high"), seed=4)
    m.reset()
    belief = m.belief
    seen = []
    stale_rows = robot._stale_rows

    def spy(changed, *args):
        seen.append(changed.copy())
        return stale_rows(changed, *args)

    monkeypatch.setattr(robot, "_stale_rows", spy)
    checked = finished = 0
    for a in actions:
        seen.clear()
        before = (belief.h_local.copy(), belief._victim_stats.copy())
        _, _, done, _ = m.step(a)
        changed = seen[0] if seen else np.zeros(3, dtype=bool)
        est = belief.est_pose
        want_h = belief.occ.entropy_local(est[:, :2], CFG.maps.local_radius)
        want_v = belief.victims.local_stats(est)
        assert belief.h_local[changed].tobytes() == want_h[changed].tobytes()
        assert belief._victim_stats[changed].tobytes() == want_v[changed].tobytes()
        assert belief.h_local[~changed].tobytes() == before[0][~changed].tobytes()
        assert belief._victim_stats[~changed].tobytes() == before[1][~changed].tobytes()
        checked += int(changed.any())
        finished += int(done.any() and changed[~done].any())
        if done.all():
            break
    assert checked > 10 and finished > 5
