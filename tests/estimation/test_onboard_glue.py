"""The estimator's compiled per-step glue against the numpy forms it replaces, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from ucmesl_cli.estimation.slam import SCAN_NOISE_REF
from ucmesl_cli.numerics import and_rows


def _bits_equal(got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))


@pytest.mark.parametrize("n", [1, 5, 33])
@pytest.mark.parametrize("with_decided", [True, False])
def test_update_masks_are_the_numpy_expressions(n, with_decided):
    from ucmesl_cli.estimation.onboard import _NO_ROWS, _update_masks

    rng = np.random.default_rng(n)
    missing = rng.random((n, 36)) < 0.3
    missing[0] = True
    noise = rng.choice([0.0, 0.02, 0.1, np.inf], n)
    steps = rng.integers(0, 12, n).astype(np.int64)
    steps[0] = 0
    last = rng.choice([0.0, -0.0, 0.3, np.nan], n)
    water = rng.choice([0.0, -0.0, 0.25, np.nan], n)
    active = rng.random(n) < 0.7
    decided = rng.random(n) < 0.5
    touched = rng.random(n) < 0.2
    # The numpy forms of OnboardEstimator._update before they were compiled.
    want_q = (1.0 - missing.mean(axis=1)) / (1.0 + noise / SCAN_NOISE_REF)
    want_before = np.where(steps > 0, last, water)
    want_last = np.where(active, water, last)
    want_map = active & (steps % 5 == 0)
    want_neg = (decided & active) if with_decided else np.zeros(n, dtype=bool)
    want_touched = touched | active
    out = [np.empty(n), np.empty(n), np.empty(n, dtype=bool), np.empty(n, dtype=bool)]
    got = _update_masks(missing, noise, steps, last, water, active,
                        decided if with_decided else _NO_ROWS, 5, *out, touched)
    for a, b in zip(out + [last, touched], [want_q, want_before, want_map, want_neg, want_last,
                                            want_touched], strict=True):
        _bits_equal(a, b)
    assert got == (want_map.any(), want_neg.any())


def test_stale_rows_are_the_numpy_expressions():
    from ucmesl_cli.estimation.onboard import _stale_rows

    rng = np.random.default_rng(2)
    for n in (1, 4, 40):
        est = rng.choice([0.0, -0.0, 1.5, np.nan], (n, 3))
        local = est[:, :2].copy()
        flip = rng.random((n, 2)) < 0.3
        local[flip] = rng.choice([0.0, -0.0, 2.0, np.nan], flip.sum())
        touched = rng.random(n) < 0.3
        changed = rng.random(n) < 0.7
        stale = changed & (touched | (est[:, :2] != local).any(axis=1))
        want_local = local.copy()
        want_local[stale] = est[:, :2][stale]
        want_touched = touched & ~changed
        rows = np.empty(n, dtype=np.int64)
        k = _stale_rows(changed, touched, est, local, rows)
        np.testing.assert_array_equal(rows[:k], np.flatnonzero(stale))
        _bits_equal(local, want_local)
        np.testing.assert_array_equal(touched, want_touched)
        assert not changed.any()


def test_clearance_is_numpys_row_minimum():
    from ucmesl_cli.estimation.onboard import _clearance

    rng = np.random.default_rng(3)
    for n in (1, 3, 50):
        r = rng.random((n, 180)) * 5
        r[0, 7] = np.inf
        if n > 1:
            r[1, :] = np.inf
        if n > 2:
            r[2, 11] = np.nan
        off = 0.2 + rng.random(180) * 0.2
        out = np.empty(n)
        _clearance(r, off, out)
        _bits_equal(out, (r - off).min(axis=1))


def test_goal_angles_are_the_numpy_expressions():
    from ucmesl_cli.estimation.onboard import _goal_angles

    rng = np.random.default_rng(5)
    n = 30
    g = rng.normal(size=(n, 2))
    g[:4] = [[0.0, 0.0], [-0.0, 0.0], [np.nan, 0.0], [np.inf, np.nan]]
    est = rng.normal(size=(n, 3))
    due = rng.random(n) < 0.6
    due[:4] = True
    goal = rng.normal(size=n)
    want = goal.copy()
    with np.errstate(invalid="ignore"):
        ok = np.hypot(g[:, 0], g[:, 1]) > 0
        angle = np.where(ok, np.arctan2(g[:, 1], g[:, 0]) + est[:, 2], np.nan)
    want[due] = angle[due]
    _goal_angles(g, np.arctan2(g[:, 1], g[:, 0]), np.ascontiguousarray(est[:, 2]), due, goal)
    _bits_equal(goal, want)


def test_speed_history_hypot_matches_numpy_on_many_values():
    from ucmesl_cli.estimation.onboard import _push_history

    rng = np.random.default_rng(8)
    n = 20000
    odom = rng.normal(size=(n, 3)) * rng.choice([1e-3, 0.05, 1.0, 1e3], (n, 1))
    v_hist, w_hist = np.zeros((n, 3)), np.zeros((n, 3))
    _push_history(v_hist, w_hist, odom, 0.1, np.zeros(n), np.ones(n, dtype=bool),
                  np.zeros(n, dtype=np.int64))
    _bits_equal(v_hist[:, 0], np.hypot(odom[:, 0], odom[:, 1]) / 0.1)


def _numpy_footprints(decided, det_mod, det_b, modalities):
    """The rows of each modality that decided and detected nothing, in numpy."""
    hit = np.zeros((4, decided.size), dtype=bool)
    hit[det_mod, det_b] = True
    return [np.flatnonzero(decided & ~hit[m]) for m in modalities]


@pytest.mark.parametrize("n", [1, 2, 7, 64, 200])
def test_footprint_counts_are_numpys(n):
    from ucmesl_cli.estimation.victims import _footprint_counts

    rng = np.random.default_rng(n)
    modalities = np.array([0, 1, 2, 3], dtype=np.int64)
    for trial in range(6):
        decided = rng.random(n) < (1.0 if trial == 0 else 0.8)
        n_det = int(rng.integers(0, 6))
        det_mod = rng.integers(0, 4, n_det).astype(np.int64)
        det_b = rng.integers(0, n, n_det).astype(np.int64)
        counts = np.empty((4, n), dtype=np.int64)
        found = _footprint_counts(decided, det_mod, det_b, modalities, counts)
        want = _numpy_footprints(decided, det_mod, det_b, modalities)
        assert found == any(rows.size for rows in want)
        for m, rows in enumerate(want):
            np.testing.assert_array_equal(np.flatnonzero(counts[m]), rows)
            assert counts[m].max(initial=0) <= 1


def _numpy_median_capped(ranges, missing, window, rows, cap):
    h = window // 2
    filtered = np.full(ranges.shape, np.inf)
    for i in rows:
        r = np.where(missing[i], np.inf, ranges[i])
        filtered[i] = np.median(sliding_window_view(np.pad(r, h, mode="edge"), window), axis=1)
    return np.minimum(filtered, cap[:, None])


@pytest.mark.parametrize("n", [1, 6])
def test_window_median_capped_is_the_numpy_form(n):
    from ucmesl_cli.features import window_median_capped

    rng = np.random.default_rng(10 + n)
    ranges = rng.choice([0.5, 1.0, 2.0, 8.0, np.inf], (n, 60)) + rng.random((n, 60))
    ranges[0, 5] = np.nan
    missing = rng.random((n, 60)) < 0.2
    cap = rng.choice([1.5, 4.0, 8.0], n)
    if n > 2:
        cap[2] = np.nan
    for rows in (np.arange(n), np.array([0]), np.zeros(0, dtype=np.int64),
                 np.arange(1, n, 2)):
        with np.errstate(invalid="ignore"):
            want = _numpy_median_capped(ranges, missing, 9, rows, cap)
        _bits_equal(window_median_capped(ranges, missing, 9, rows, cap), want)
        mask = np.zeros(n, dtype=bool)
        mask[rows] = True
        _bits_equal(window_median_capped(ranges, missing, 9, mask, cap), want)


def test_observe_empty_decided_is_the_footprint_list():
    """The estimator's compiled footprint bookkeeping gives the log odds of the list form."""
    from ucmesl_cli.config import load_config
    from ucmesl_cli.estimation.victims import VictimLikelihood
    from ucmesl_cli.sim.frame import DET_BATCH, DET_COLUMNS, DET_MODALITY

    cfg = load_config("quick")
    n = 9
    rng = np.random.default_rng(12)
    sizes = np.tile([20.0, 16.0], (n, 1))
    est = np.column_stack([rng.uniform(2, 18, n), rng.uniform(2, 14, n),
                           rng.uniform(-np.pi, np.pi, n)])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 181)[:-1]
    ranges = rng.uniform(0.5, 6.0, (n, 180))
    fp_scale = rng.choice([1.0, 2.0, 3.5999999999999996], n)
    footprints = ((0, 6.0, np.deg2rad(60), 0.0), (1, 8.0, 2 * np.pi, 0.4),
                  (2, 5.0, np.deg2rad(90), 0.0), (3, 3.0, 2 * np.pi, 0.0))
    for trial in range(4):
        decided = rng.random(n) < 0.7
        det = np.zeros((3, DET_COLUMNS))
        det[:, DET_MODALITY] = rng.integers(0, 4, 3)
        det[:, DET_BATCH] = rng.integers(0, n, 3)
        if trial == 0:
            det = det[:0]
        a, b = VictimLikelihood(n, sizes, cfg), VictimLikelihood(n, sizes, cfg)
        a.observe_empty_decided(est, decided, det, footprints, fp_scale, scan=(angles, ranges))
        hit = np.zeros((4, n), dtype=bool)
        hit[det[:, DET_MODALITY].astype(int), det[:, DET_BATCH].astype(int)] = True
        listed = []
        for mod, rad, fov, occ in footprints:
            rows = np.flatnonzero(decided & ~hit[mod])
            if rows.size:
                listed.append((rows, mod, rad, fov, fp_scale[rows], occ))
        b.observe_empty_footprints(est, listed, scan=(angles, ranges))
        _bits_equal(a.log_odds, b.log_odds)
        _bits_equal(a.v, b.v)


def test_mission_prior_is_kept_per_world():
    from ucmesl_cli.config import load_config
    from ucmesl_cli.estimation.onboard import mission_prior, observable_cells
    from ucmesl_cli.estimation.semantic import SEM_FACTOR, semantic_truth
    from ucmesl_cli.sim.generate import generate_world

    cfg = load_config("quick")
    res = cfg.maps.resolution
    w1, w2 = generate_world("rubble", 1, cfg), generate_world("rubble", 2, cfg)
    p1 = mission_prior(w1, res)
    assert mission_prior(w1, res) is p1
    assert mission_prior(w2, res) is not p1
    np.testing.assert_array_equal(p1.observable, observable_cells(w1.free_mask, res))
    np.testing.assert_array_equal(p1.semantic_truth, semantic_truth(w1, res * SEM_FACTOR))
    assert not p1.observable.flags.writeable and not p1.semantic_truth.flags.writeable


def test_keyframe_inputs_are_the_numpy_expressions():
    from ucmesl_cli.estimation.slam import SCAN_MIN_QUALITY, _keyframe_inputs

    rng = np.random.default_rng(14)
    n = 12
    quality = rng.choice([-0.5, 0.0, 0.02, 0.3, 1.0, 1.7, np.nan, np.inf], n)
    true_pose = rng.normal(size=(n, 3))
    kf_count = rng.integers(1, 8, n).astype(np.int64)
    kf_true = rng.normal(size=(n, 8, 3))
    for rows in (np.arange(n), np.array([3]), np.array([7, 0, 5]), np.zeros(0, np.int64)):
        k = rows.size
        out = [np.empty(k), np.empty(k), np.empty(k, np.int64), np.empty((k, 3)),
               np.empty((k, 3))]
        top = _keyframe_inputs(rows, quality, true_pose, kf_count, kf_true, *out)
        q = np.clip(quality[rows], 0.0, 1.0)
        kf = kf_count[rows]
        want = [q, np.clip(q, SCAN_MIN_QUALITY, 1.0), kf, true_pose[rows], kf_true[rows, kf - 1]]
        for got, w in zip(out, want, strict=True):
            np.testing.assert_array_equal(got, w)
        assert top == (kf.max() if k else -1)


def test_candidate_grid_and_goal_masks_are_the_numpy_expressions():
    from ucmesl_cli.estimation.infogain import (
        IG_GRID,
        IG_SPACING,
        _grid_offsets,
        candidate_grid,
    )

    rng = np.random.default_rng(15)
    for n in (1, 9):
        poses = rng.normal(size=(n, 3)) * rng.choice([1e-3, 1.0, 1e3])
        poses[0, 0] = -0.0
        _bits_equal(candidate_grid(poses), poses[:, None, :2] + _grid_offsets(IG_SPACING, IG_GRID)[None])
        a, b = (rng.random(n) < 0.5 for _ in range(2))
        out = np.empty(n, dtype=bool)
        assert (and_rows(a, b, out) > 0) == (a & b).any()
        np.testing.assert_array_equal(out, a & b)


@pytest.mark.parametrize("n_det", [0, 1, 5, 12])
def test_detection_kernels_are_the_numpy_expressions(n_det):
    from ucmesl_cli.estimation.victims import _detection_kernels
    from ucmesl_cli.sim.frame import (
        DET_BATCH,
        DET_BEARING,
        DET_COLUMNS,
        DET_CONFIDENCE,
        DET_MODALITY,
        DET_RANGE,
    )

    rng = np.random.default_rng(16 + n_det)
    n = 4
    det = np.zeros((n_det, DET_COLUMNS))
    det[:, DET_BATCH] = rng.integers(0, n, n_det)
    det[:, DET_MODALITY] = rng.integers(0, 4, n_det)
    det[:, DET_BEARING] = rng.normal(size=n_det)
    det[:, DET_RANGE] = rng.choice([-2.0, -0.0, 0.0, 0.01, 3.0, np.nan], n_det)
    det[:, DET_CONFIDENCE] = rng.choice([-0.2, -0.0, 0.0, 0.3, 1.0, 1.4, np.nan], n_det)
    est = rng.normal(size=(n, 3))
    fp = np.array([0.05, 0.1, 0.0, 0.2])
    scale = rng.choice([0.0, 1.0, 3.5999999999999996, np.nan], n)
    pos_var = rng.choice([0.0, 1e-3, 0.5], n)
    b = det[:, DET_BATCH].astype(np.int64)
    out = [np.empty(n_det) for _ in range(4)]
    _detection_kernels(det, b, est, fp, scale, pos_var, 0.05, 0.03, 0.125, *out)
    # VictimLikelihood.update's numpy form before it was compiled.
    with np.errstate(invalid="ignore", divide="ignore"):
        mod = det[:, DET_MODALITY].astype(np.int64)
        tp = np.clip(det[:, DET_CONFIDENCE], 0.0, 1.0)
        f = np.clip(fp[mod] * scale[b], 1e-6, 1.0)
        gain = np.maximum(tp / f, 1.0) - 1.0
        r = np.abs(det[:, DET_RANGE])
        sig_a = np.sqrt(np.maximum(0.05 * r, 0.125) ** 2 + pos_var[b])
        sig_c = np.sqrt(np.maximum(0.03 * r, 0.125) ** 2 + pos_var[b])
    for got, want in zip(out, [est[b, 2] + det[:, DET_BEARING], gain, sig_a, sig_c],
                         strict=True):
        _bits_equal(got, want)
