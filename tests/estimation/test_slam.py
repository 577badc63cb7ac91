"""Tests of the batched pose-graph SLAM backend (Sec. 4.3)."""

from __future__ import annotations

import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from ucmesl_cli.config import OdometryConfig, SlamConfig
from ucmesl_cli.estimation.slam import PoseGraphSlam, scan_quality
from ucmesl_cli.sim.odometry import Odometry

DT = 0.1


def _drive(rng, n, steps, v, w, *, drift="moderate", odometry=None):
    """Unicycle run measured by the simulator's drifting odometry and gyro.

    Returns true poses (steps+1, n, 3), odometry increments (steps, n, 3), gyro (steps, n).
    """
    odo = Odometry(n, [drift] * n, odometry or OdometryConfig(), rng)
    pose = np.zeros((n, 3))
    poses, odom, gyro = [pose.copy()], [], []
    for _ in range(steps):
        d, dth = np.full(n, v * DT), np.full(n, w * DT)
        true_delta = np.stack([d * np.cos(dth / 2), d * np.sin(dth / 2), dth], axis=1)
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        dx, dy = true_delta[:, 0], true_delta[:, 1]
        pose = pose + np.stack([c * dx - s * dy, s * dx + c * dy, dth], axis=1)
        poses.append(pose.copy())
        o, g = odo.measure(true_delta, np.zeros(n), DT)
        odom.append(o)
        gyro.append(g)
    return np.array(poses), np.array(odom), np.array(gyro)


def _run(slam, poses, odom, gyro, q, visible=None):
    est, trace = [], []
    for t in range(len(odom)):
        e, _ = slam.step(odom[t], gyro[t], DT, np.full(slam.n, q), poses[t + 1], visible)
        est.append(e)
        trace.append(slam.trace_pp())
    return np.array(est), np.array(trace)


def test_trace_grows_along_open_corridor():
    rng = np.random.default_rng(0)
    poses, odom, gyro = _drive(rng, 2, 400, 0.4, 0.0)
    slam = PoseGraphSlam(2, SlamConfig(), poses[0], np.random.default_rng(1))
    _, trace = _run(slam, poses, odom, gyro, 0.7)
    assert slam.loop_closures.sum() == 0
    assert slam.optimisations.min() >= 2
    per_second = trace[::10]
    assert np.all(per_second[1:] >= per_second[:-1] * 0.999)
    assert np.all(trace[-1] > 10 * trace[50])


def test_trace_drops_after_loop_closure():
    rng = np.random.default_rng(2)
    radius = 2.5
    steps = int(2.3 * np.pi * radius / 0.4 / DT)
    poses, odom, gyro = _drive(rng, 1, steps, 0.4, 0.4 / radius, drift="high")
    slam = PoseGraphSlam(1, SlamConfig(), poses[0], np.random.default_rng(3), drift="high")
    closures = []
    trace = []
    for t in range(steps):
        slam.step(odom[t], gyro[t], DT, np.ones(1), poses[t + 1])
        closures.append(int(slam.loop_closures[0]))
        trace.append(float(slam.trace_pp()[0]))
    first = closures.index(1)
    assert trace[first] < 0.7 * trace[first - 1]


def test_landmarks_keep_estimate_near_truth():
    rng = np.random.default_rng(14)
    n, steps = 8, 500
    # A blind LiDAR (no scan matching) and a noisy gyro: heading drifts as a random walk.
    odometry = OdometryConfig(gyro_noise=0.05)
    poses, odom, gyro = _drive(rng, n, steps, 0.4, 0.0, drift="high", odometry=odometry)
    lm = np.stack([np.arange(0.0, 24.0, 2.0), np.tile([-2.0, 2.0], 6)], axis=1)
    final, nees = {}, {}
    for name, landmarks in (("none", None), ("landmarks", [lm] * n)):
        slam = PoseGraphSlam(n, SlamConfig(), poses[0], np.random.default_rng(5), drift="high",
                             landmarks=landmarks, odometry=odometry)
        visible = np.ones((n, len(lm)), dtype=bool)
        err, stat = [], []
        for t in range(steps):
            est, cov = slam.step(odom[t], gyro[t], DT, np.full(n, 0.04), poses[t + 1], visible)
            e = est - poses[t + 1]
            e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
            err.append(np.hypot(e[:, 0], e[:, 1]))
            stat.append(np.einsum("bi,bij,bj->b", e, np.linalg.inv(cov), e))
        final[name], nees[name] = err[-1], np.mean(stat[100:])
    # Blind scans also degrade the landmark front end (fewer, noisier, sometimes
    # mis-associated observations), but landmarks still bound the drift.
    assert np.median(final["landmarks"]) < 0.6
    # Medians: one or two robots of eight can end far off either way (mis-associations).
    assert np.median(final["landmarks"]) < 0.7 * np.median(final["none"])
    # The covariance is consistent with the error it claims (NEES near 3 for 3 dof).
    assert 1.0 < nees["landmarks"] < 6.0 and 1.0 < nees["none"] < 6.0


def test_composed_covariance_matches_isam_marginal():
    # Between optimisations the pose and covariance are composed through the pending chain;
    # for a chain this must agree with iSAM2's marginal (optimising at every keyframe).
    rng = np.random.default_rng(6)
    poses, odom, gyro = _drive(rng, 2, 300, 0.4, 0.2)
    out = []
    for every in (1, 10):
        slam = PoseGraphSlam(2, SlamConfig(optimize_every=every), poses[0],
                             np.random.default_rng(7))
        traces, logdets, ests = [], [], []
        for t in range(300):
            e, _ = slam.step(odom[t], gyro[t], DT, np.full(2, 0.5), poses[t + 1])
            traces.append(slam.trace_pp())
            logdets.append(slam.logdet())
            ests.append(e)
        out.append((np.array(ests), np.array(traces), np.array(logdets)))
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-2)
    np.testing.assert_allclose(out[0][2], out[1][2], atol=2e-2)
    np.testing.assert_allclose(out[0][0], out[1][0], atol=1e-3)


def test_same_seed_same_result_and_inactive_frozen():
    rng = np.random.default_rng(8)
    poses, odom, gyro = _drive(rng, 2, 120, 0.4, 0.3)
    results = []
    for _ in range(2):
        slam = PoseGraphSlam(2, SlamConfig(), poses[0], np.random.default_rng(9))
        active = np.array([True, False])
        for t in range(120):
            est, cov = slam.step(odom[t], gyro[t], DT, np.full(2, 0.5), poses[t + 1],
                                 active=active)
        results.append((est, cov, slam.logdet()))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][0][1], poses[0][1])
    assert slam.kf_count[1] == 1
    np.testing.assert_allclose(results[0][2], np.log(np.linalg.det(results[0][1])))


def test_landmark_callable_gets_only_in_range_candidates():
    rng = np.random.default_rng(10)
    poses, odom, gyro = _drive(rng, 2, 60, 0.4, 0.0)
    lm = np.array([[3.0, 1.0], [5.0, -1.0], [40.0, 0.0]])  # the last is never in range
    asked = []

    def visible(targets):
        asked.append(np.isfinite(targets[..., 0]))
        return np.ones(targets.shape[:2], dtype=bool)

    slam = PoseGraphSlam(2, SlamConfig(), poses[0], np.random.default_rng(11),
                         landmarks=[lm, lm[:2]])
    assert slam.landmarks.shape == (2, 3, 2) and np.isnan(slam.landmarks[1, 2]).all()
    for t in range(60):
        slam.step(odom[t], gyro[t], DT, np.full(2, 0.8), poses[t + 1], visible)
    asked = np.array(asked)
    assert 0 < len(asked) <= int(slam.kf_count.sum() - 2)
    assert not asked[:, :, 2].any()
    np.testing.assert_array_equal(slam.lm_seen, [[True, True, False], [True, True, False]])


def test_scan_quality_falls_with_degradation():
    q = scan_quality(np.array([0.0, 0.1, 0.3, 0.3]), np.array([0.02, 0.05, 0.05, 0.18]))
    assert np.all(np.diff(q) < 0) and np.all((q > 0) & (q <= 1))


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="start_poses"):
        PoseGraphSlam(2, SlamConfig(), np.zeros((3, 3)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="drift"):
        PoseGraphSlam(1, SlamConfig(), np.zeros((1, 3)), np.random.default_rng(0), drift="x")


def test_landmark_observations_degrade_with_scan_quality():
    # Doorway-like pairs of jambs 1 m apart, which a poor scan can confuse.
    lm = np.array([[x, y] for x in (1.0, 3.0, 5.0) for y in (-0.5, 0.5)])
    n = 200
    out = {}
    for q in (1.0, 0.1):
        slam = PoseGraphSlam(n, SlamConfig(), np.zeros((n, 3)), np.random.default_rng(0),
                             landmarks=[lm] * n)
        obs = slam._landmark_measurements(np.arange(n), np.full(n, 10), np.zeros((n, 3)),
                                          np.ones((n, len(lm)), dtype=bool), np.full(n, q))
        rows = [(i, j, r) for i, o in enumerate(obs) for j, _, r, _ in o]
        true = {j: float(np.hypot(*lm[j])) for j in range(len(lm))}
        err = np.array([r - true[j] for _, j, r in rows])
        # The nearest landmarks come first; confusing a pair member shows in the bearing.
        bearing_err = np.array([b - np.arctan2(*lm[j][::-1]) for i, o in enumerate(obs)
                                for j, b, _, _ in o])
        out[q] = (len(rows), np.mean(np.abs(bearing_err) > 0.15), np.std(err))
    count_hi, wrong_hi, sigma_hi = out[1.0]
    count_lo, wrong_lo, sigma_lo = out[0.1]
    assert count_lo < 0.75 * count_hi          # missed detections
    assert wrong_hi == 0.0 and wrong_lo > 0.05  # mis-associations only on degraded scans
    assert sigma_lo > 1.5 * sigma_hi           # noisier observations


def test_factors_reach_isam_at_updates_only_and_reset_drops_pending():
    # Keyframe factors are built when iSAM2 updates: none before the first update, all of
    # them after it (the prior plus odometry and scan match per keyframe), and a reset
    # discards an episode's pending keyframes instead of carrying them into its next graph.
    rng = np.random.default_rng(20)
    poses, odom, gyro = _drive(rng, 2, 400, 0.4, 0.0)
    slam = PoseGraphSlam(2, SlamConfig(), poses[0], np.random.default_rng(21))

    def factors(b):
        return slam._isam[b].getFactorsUnsafe().size()

    t = 0
    while slam.optimisations[0] == 0:
        assert factors(0) == 0
        slam.step(odom[t], gyro[t], DT, np.ones(2), poses[t + 1])
        t += 1
    assert factors(0) == 1 + 2 * (slam.kf_count[0] - 1)
    while slam.pending[0] < 3:
        slam.step(odom[t], gyro[t], DT, np.ones(2), poses[t + 1])
        t += 1
    start = np.array([[5.0, -3.0, 0.0]])
    slam.reset_rows(np.array([0]), start, ["moderate"], [np.zeros((0, 2))])
    assert factors(0) == 0
    offset = start[0] - poses[t][0]
    for u in range(t, 400):
        # Episode 0 drives on from the new start (same motion, shifted truth).
        truth = poses[u + 1].copy()
        truth[0] = poses[u + 1][0] + offset
        slam.step(odom[u], gyro[u], DT, np.ones(2), truth)
        if slam.optimisations[0] == 1:
            break
    assert slam.optimisations[0] == 1
    assert factors(0) == 1 + 2 * (slam.kf_count[0] - 1)
    first = slam._isam[0].calculateEstimate().atPose2(X(0))
    np.testing.assert_allclose([first.x(), first.y(), first.theta()], start[0], atol=1e-2)


def _landmark_measurements_numpy(slam, rows, kf, true_now, visible, q):
    """The landmark front end as numpy expressions (candidates, look-alikes), around the
    same selection kernel and stream draws."""
    from ucmesl_cli.estimation import slam as S
    out = [[] for _ in range(rows.size)]
    q = np.clip(q, S.SCAN_MIN_QUALITY, 1.0)
    lm = slam.landmarks[rows]
    with np.errstate(invalid="ignore"):
        cand = ((np.hypot(lm[..., 0] - true_now[:, :1], lm[..., 1] - true_now[:, 1:2])
                 <= slam.cfg.landmark_range)
                & (kf[:, None] - slam._lm_last[rows] >= S.LANDMARK_REOBSERVE))
    if not cand.any():
        return out, None
    targets = np.full_like(slam.landmarks, np.nan)
    targets[rows] = np.where(cand[..., None], lm, np.nan)
    vis = np.asarray(visible, dtype=bool)[rows]
    ii, jj, bearing, rng_true = S._select_landmarks(
        slam.landmarks, rows, kf, true_now, np.ascontiguousarray(vis & cand), slam._lm_last,
        slam.cfg.landmark_range, S.LANDMARK_MAX_PER_KEYFRAME, S.LANDMARK_REOBSERVE)
    if ii.size == 0:
        return out, targets
    eps = slam.rng.normal_items(rows[ii], 2)
    u = slam.rng.random_items(rows[ii], 3)
    scale = 1.0 / np.sqrt(np.maximum(q[ii], S.LANDMARK_QUALITY_FLOOR))
    bearing = bearing + S.LANDMARK_BEARING_SIGMA * scale * eps[:, 0]
    rng_meas = rng_true + S.LANDMARK_RANGE_SIGMA * scale * eps[:, 1]
    lo, hi = S.LANDMARK_DETECTION
    detected = u[:, 0] < lo + (hi - lo) * q[ii]
    wrong = u[:, 1] < S.LANDMARK_MISASSOCIATION * (1.0 - q[ii])
    for k, (i, j, br, rg) in enumerate(zip(ii.tolist(), jj.tolist(), bearing.tolist(),
                                           rng_meas.tolist(), strict=True)):
        if not detected[k]:
            continue
        if wrong[k]:
            d = np.hypot(*(lm[i] - lm[i, j]).T)
            others = np.flatnonzero(cand[i] & (d > 0) & (d <= S.LANDMARK_CONFUSION_RADIUS))
            if others.size:
                j = int(others[int(u[k, 2] * others.size)])
                slam.timing["switched"] = slam.timing.get("switched", 0) + 1
        out[i].append((j, br, rg, float(scale[k])))
    return out, targets


@pytest.mark.parametrize("n", [1, 6])
def test_landmark_front_end_equals_its_numpy_form_bit_for_bit(n):
    from ucmesl_cli.streams import RowStreams
    gen = np.random.default_rng(30 + n)
    checked = switched = 0
    for _ in range(60 // n + 20):
        n_lm = int(gen.integers(0, 14))
        lms = []
        for _ in range(n):
            a = gen.uniform(-7.0, 7.0, (int(gen.integers(0, n_lm + 1)), 2))
            if len(a) > 2:
                a[1] = a[0]                                   # two landmarks at one place
                a[2] = a[0] + [0.7, 0.0]                      # a look-alike within 1.5 m
            lms.append(a)
        seeds = gen.integers(0, 2 ** 62, n).astype(np.uint64)
        a, b = (PoseGraphSlam(n, SlamConfig(), np.zeros((n, 3)), RowStreams(seeds, 4),
                              landmarks=lms) for _ in range(2))
        width = a.landmarks.shape[1]
        last = gen.integers(-5, 12, (n, width))
        a._lm_last[:], b._lm_last[:] = last, last
        rows = np.flatnonzero(gen.random(n) < 0.7) if n > 1 else np.zeros(1, dtype=np.int64)
        kf = gen.integers(8, 14, rows.size)
        true_now = np.column_stack([gen.uniform(-3, 3, (rows.size, 2)),
                                    gen.uniform(-np.pi, np.pi, rows.size)])
        vis = gen.random((n, width)) < 0.8
        q = gen.choice([0.0, 0.03, 0.1, 0.2, 0.5, 1.0, 1.3], rows.size)
        seen_targets = []

        def visible(targets, vis=vis, seen_targets=seen_targets):
            seen_targets.append(targets.copy())
            return vis
        got = a._landmark_measurements(rows, kf, true_now, visible, q)
        want, want_targets = _landmark_measurements_numpy(b, rows, kf, true_now, vis, q)
        assert got == want
        if want_targets is None:
            assert seen_targets == []
        else:
            np.testing.assert_array_equal(seen_targets[0], want_targets)
        np.testing.assert_array_equal(a._lm_last, b._lm_last)
        np.testing.assert_array_equal(a.rng.state, b.rng.state)
        # A (B, L) array instead of a callable gives the same observations.
        c = PoseGraphSlam(n, SlamConfig(), np.zeros((n, 3)), RowStreams(seeds, 4), landmarks=lms)
        c._lm_last[:] = last
        assert c._landmark_measurements(rows, kf, true_now, vis, q) == want
        checked += sum(len(o) for o in want)
        switched += b.timing.get("switched", 0)
    assert checked > 20 and switched > 0  # some observations went to a look-alike


def test_keyframe_due_rows_equal_the_numpy_test():
    from ucmesl_cli.estimation.slam import _due_rows
    gen = np.random.default_rng(5)
    for n in (1, 7, 40):
        rel = gen.uniform(-0.8, 0.8, (n, 3))
        rel[::5] = [0.3, 0.4, 0.0]                   # exactly at the distance (0.5)
        rel[1::6] = [0.0, 0.0, -0.5]                 # exactly at the angle
        rel[2::7] = [np.nan, 0.0, 0.6]
        rel[3::9] = [np.inf, 0.0, 0.0]
        active = gen.random(n) < 0.8
        want = np.flatnonzero(active & ((np.hypot(rel[:, 0], rel[:, 1]) >= 0.5)
                                        | (np.abs(rel[:, 2]) >= 0.5)))
        got = _due_rows(rel, active, 0.5, 0.5)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)


def test_loop_closure_decision_equals_the_numpy_form():
    from ucmesl_cli.estimation import slam as S
    from ucmesl_cli.streams import RowStreams
    gen = np.random.default_rng(6)
    closed = 0
    for n in (1, 9, 30):
        kf_true = gen.uniform(0.0, 4.0, (n, 40, 3))
        kf_count = gen.integers(1, 30, n)
        pending = gen.integers(0, 9, n)
        last_loop = gen.integers(-20, 30, n)
        rows = np.flatnonzero(gen.random(n) < 0.7) if n > 1 else np.zeros(1, dtype=np.int64)
        kf = kf_count[rows].copy()
        true_now = gen.uniform(0.0, 4.0, (rows.size, 3))
        q = gen.choice([0.0, 0.04, 0.05, 0.5, 1.0], rows.size)
        seeds = gen.integers(0, 2 ** 62, n).astype(np.uint64)
        mine, ref = RowStreams(seeds, 8), RowStreams(seeds, 8)
        u = ref.random(None, rows=rows)
        want_eps = ref.standard_normal(3, rows=rows)
        radius = 1.5
        cand, dist = S._loop_candidates(kf_true, kf_count, rows, true_now, S.LOOP_MIN_GAP)
        want = ((cand >= 0) & (dist <= radius) & (q >= S.SCAN_MIN_QUALITY)
                & (kf - last_loop[rows] >= S.LOOP_COOLDOWN) & (u < S.LOOP_RECOGNITION * q))
        want_true, want_count, want_pending = kf_true.copy(), kf_count.copy(), pending.copy()
        want_true[rows, kf] = true_now
        want_count[rows] = kf + 1
        want_pending[rows] += 1
        got_c, got_d, got, got_eps = S._loop_closures(
            kf_true, kf_count, pending, last_loop, rows, kf, true_now, q, mine.state,
            S.LOOP_MIN_GAP, radius, S.LOOP_COOLDOWN)
        np.testing.assert_array_equal(got_c, cand)
        np.testing.assert_array_equal(got_d, dist)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_eps, want_eps)
        np.testing.assert_array_equal(mine.state, ref.state)
        np.testing.assert_array_equal(kf_true, want_true)
        np.testing.assert_array_equal(kf_count, want_count)
        np.testing.assert_array_equal(pending, want_pending)
        closed += int(want.sum())
    assert closed > 0


def test_keyframe_scan_match_takes_each_rows_next_normals():
    # _close_keyframes draws its scan-match noise itself: the row's next standard_normal(3)
    # call, every row (with or without a scan match), in row order.
    import math

    from ucmesl_cli.estimation import slam as S
    from ucmesl_cli.streams import RowStreams
    gen = np.random.default_rng(9)
    n = 5
    rows = np.array([0, 2, 3, 4])
    q = np.array([1.0, 0.3, 0.01, 0.7])              # row 3: no scan match
    true_prev = gen.uniform(-2, 2, (4, 3))
    true_now = true_prev + gen.uniform(-0.5, 0.5, (4, 3))
    seeds = gen.integers(0, 2 ** 62, n).astype(np.uint64)
    mine, ref = RowStreams(seeds, 2), RowStreams(seeds, 2)
    eps = ref.standard_normal(3, rows=rows)
    rel, rel_cov = gen.uniform(-0.3, 0.3, (n, 3)), np.tile(np.eye(3) * 1e-4, (n, 1, 1))
    kf_pose, kf_cov = np.zeros((n, 3)), np.tile(np.eye(3) * 1e-6, (n, 1, 1))
    z_o, cov_o, z_s, sig_s = np.zeros((4, 3)), np.zeros((4, 3, 3)), np.zeros((4, 3)), np.zeros((4, 3))
    S._close_keyframes(rows, q, true_now, true_prev, mine.state, rel, rel_cov, kf_pose, kf_cov,
                       z_o, cov_o, z_s, sig_s)
    np.testing.assert_array_equal(mine.state, ref.state)

    def wrap(a):
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    for i in range(4):
        if q[i] < S.SCAN_MIN_QUALITY:
            assert not sig_s[i].any()
            continue
        sig = [S.SCAN_SIGMA[j] / q[i] for j in range(3)]
        cp, sp = math.cos(true_prev[i, 2]), math.sin(true_prev[i, 2])
        ddx, ddy = true_now[i, 0] - true_prev[i, 0], true_now[i, 1] - true_prev[i, 1]
        rx, ry = cp * ddx + sp * ddy, -sp * ddx + cp * ddy
        rth = wrap(true_now[i, 2] - true_prev[i, 2])
        ex, ey = eps[i, 0] * sig[0], eps[i, 1] * sig[1]
        cr, sr = math.cos(rth), math.sin(rth)
        assert z_s[i].tolist() == [rx + cr * ex - sr * ey, ry + sr * ex + cr * ey,
                                   wrap(rth + eps[i, 2] * sig[2])]


def _perturbed_graph(graph):
    """``graph`` with the last factor's range one ulp longer (checks the comparison)."""
    import gtsam
    out = gtsam.NonlinearFactorGraph()
    for i in range(graph.size() - 1):
        out.add(graph.at(i))
    f = graph.at(graph.size() - 1)
    m = f.measured()
    out.add(gtsam.BearingRangeFactor2D(f.keys()[0], f.keys()[1], m.bearing(),
                                       float(np.nextafter(m.range(), 10.0)), f.noiseModel()))
    return out


def test_update_graph_equals_one_noise_model_per_factor():
    # _graph_values shares noise models between factors with the same sigmas (within a
    # keyframe and across keyframes and updates) and computes the keys without gtsam; each
    # update's graph and values must equal the ones built with a model per factor and
    # gtsam's symbols (gtsam compares the sigmas).
    import gtsam
    from gtsam.symbol_shorthand import L

    from ucmesl_cli.estimation import slam as S
    rng = np.random.default_rng(12)
    poses, odom, gyro = _drive(rng, 1, 160, 0.4, 0.05)
    lm = np.array([[x, y] for x in (1.0, 2.5, 4.0, 5.5) for y in (-1.0, 1.0)])
    slam = PoseGraphSlam(1, SlamConfig(optimize_every=1000), poses[0],
                         np.random.default_rng(13), landmarks=[lm])
    tiny = float(np.nextafter(0.0, 1.0))
    for half in range(2):
        for t in range(80 * half, 80 * half + 80):
            # Two scan qualities: the same sigmas recur across keyframes.
            slam.step(odom[t], gyro[t], DT, np.full(1, 0.6 if t % 20 < 10 else 0.9),
                      poses[t + 1], np.ones((1, len(lm)), dtype=bool))
        pending = list(slam._kf_pending[0])
        assert max(len(k[6]) for k in pending) > 1    # keyframes with several observations
        assert all(k[3] is not None for k in pending)  # every keyframe has a scan match
        want, want_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if half == 0:
            want.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*slam._start[0]), slam._prior))
            want_values.insert(X(0), gtsam.Pose2(*slam._start[0]))
        for kf, z_o, cov_o, z_s, sig_s, p, obs, _ in pending:
            want.add(gtsam.BetweenFactorPose2(X(kf - 1), X(kf), gtsam.Pose2(*z_o),
                                              gtsam.noiseModel.Gaussian.Covariance(cov_o)))
            want.add(gtsam.BetweenFactorPose2(X(kf - 1), X(kf), gtsam.Pose2(*z_s),
                                              gtsam.noiseModel.Diagonal.Sigmas(sig_s)))
            want_values.insert(X(kf), gtsam.Pose2(*p))
            for j, bearing, rng_meas, scale, init in obs:
                noise = gtsam.noiseModel.Robust.Create(
                    slam._huber, gtsam.noiseModel.Diagonal.Sigmas(
                        np.array([S.LANDMARK_BEARING_SIGMA * scale,
                                  S.LANDMARK_RANGE_SIGMA * scale])))
                want.add(gtsam.BearingRangeFactor2D(X(kf), L(j), gtsam.Rot2(bearing),
                                                    rng_meas, noise))
                if init is not None:
                    want_values.insert(L(j), init)
        got, got_values = slam._graph_values(0)
        assert got.size() == want.size() and got_values.size() == want_values.size()
        # The smallest positive tolerance: gtsam's Huber compares |k - k'| < tol (strictly),
        # the rest |a - b| <= tol, so every number must be equal.
        assert got.equals(want, tiny) and got_values.equals(want_values, tiny)
        assert list(got.keys()) == list(want.keys())
        assert not got.equals(_perturbed_graph(want), tiny)
        # Fewer models than factors with a noise model of their own: they are shared.
        assert len(slam._noise) < sum(1 + len(k[6]) for k in pending)
    assert S.X0 + 12345 == X(12345) and S.L0 + 7 == L(7)
