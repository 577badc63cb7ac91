"""Tests of the victim-likelihood layer and the confirmation rule (Sec. 4.4, 5.2.2)."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import Config, QualityConfig
from ucmesl_cli.estimation.victims import (
    VictimConfirmation,
    VictimLikelihood,
    detection_positions,
    match_confirmations,
    relocate,
)
from ucmesl_cli.sim.frame import DET_COLUMNS, MOD_ACOUSTIC, MOD_THERMAL, MOD_VISUAL

_CFG = Config()
_TP = {MOD_THERMAL: _CFG.detectors.thermal_tp, MOD_ACOUSTIC: _CFG.detectors.acoustic_tp,
       MOD_VISUAL: _CFG.detectors.visual_tp}


def _det(b, modality, rng, bearing, confidence=None):
    """A detection row; the confidence defaults to the modality's nominal TP rate."""
    confidence = _TP[modality] if confidence is None else confidence
    row = np.zeros(DET_COLUMNS)
    row[:5] = (b, modality, rng, bearing, confidence)
    row[5] = -1
    return row


def _odds(p):
    return p / (1 - p)


def test_two_detections_match_hand_computed_posterior():
    cfg = Config()
    vl = VictimLikelihood(2, (15.0, 10.0), cfg)
    # Robot at a cell centre looking along +x; the detections land on the centre of cell
    # (iy=20, ix=30), 2.5 m ahead.
    poses = np.array([[5.125, 5.125, 0.0], [5.125, 5.125, 0.0]])
    dets = np.array([_det(0, MOD_THERMAL, 2.5, 0.0), _det(0, MOD_ACOUSTIC, 2.5, 0.0)])
    vl.update(poses, dets)
    d = cfg.detectors
    prior = cfg.maps.victim_prior
    lr_th, lr_ac = d.thermal_tp / d.thermal_fp, d.acoustic_tp / d.acoustic_fp
    post = _odds(prior) * lr_th * lr_ac
    assert vl.v[0, 20, 30] == pytest.approx(post / (1 + post), rel=1e-12)
    # One cell further along the ray: weight exp(-0.5 (0.25 / sigma_r)^2), sigma_r = 0.1 * 2.5.
    w = np.exp(-0.5)
    post1 = _odds(prior) * (1 + w * (lr_th - 1)) * (1 + w * (lr_ac - 1))
    assert vl.v[0, 20, 31] == pytest.approx(post1 / (1 + post1), rel=1e-12)
    # The other episode and far cells are untouched.
    assert np.all(vl.v[1] == prior)
    assert vl.v[0, 5, 5] == prior


def test_fp_scale_weakens_evidence_and_clip_holds():
    cfg = Config()
    vl = VictimLikelihood(2, (15.0, 10.0), cfg)
    poses = np.tile([5.125, 5.125, 0.0], (2, 1))
    vl.update(poses, np.array([_det(0, MOD_THERMAL, 2.5, 0.0), _det(1, MOD_THERMAL, 2.5, 0.0)]),
              fp_scale=np.array([1.0, 2.0]))
    d = cfg.detectors
    post = _odds(cfg.maps.victim_prior) * d.thermal_tp / (2 * d.thermal_fp)
    assert vl.v[1, 20, 30] == pytest.approx(post / (1 + post))
    assert vl.v[1, 20, 30] < vl.v[0, 20, 30]
    for _ in range(20):
        vl.update(poses, np.array([_det(0, MOD_VISUAL, 2.5, 0.0)]))
    assert vl.v[0, 20, 30] == pytest.approx(cfg.maps.victim_clip[1])


def test_features_point_at_the_peak():
    cfg = Config()
    vl = VictimLikelihood(1, (15.0, 10.0), cfg)
    vl.update(np.array([[5.125, 5.125, 0.0]]), np.array([_det(0, MOD_THERMAL, 2.5, 0.0)]))
    # Facing +y, the peak at +x lies to the right: bearing -pi/2.
    robot = np.array([[5.125, 5.125, np.pi / 2]])
    feat = vl.features(robot)
    assert feat[0, 0] == pytest.approx(vl.v[0, 20, 30])
    assert cfg.maps.victim_prior < feat[0, 1] < feat[0, 0]
    np.testing.assert_allclose(feat[0, 2:], [-1.0, 0.0], atol=1e-12)
    # Out of reach of the window: v_max is the prior and the direction is zero.
    far = np.array([[13.0, 9.0, 0.0]])
    assert vl.v_max(far, radius=1.0)[0] == cfg.maps.victim_prior
    np.testing.assert_array_equal(vl.peak_direction(far, radius=1.0), [[0.0, 0.0]])


def test_observe_empty_lowers_cells_in_view_only():
    cfg = Config()
    vl = VictimLikelihood(1, (10.0, 10.0), cfg)
    pose = np.array([[5.0, 5.0, 0.0]])
    vl.observe_empty(pose, np.array([0]), MOD_THERMAL, radius=3.0, fov=np.pi / 2)
    prior = cfg.maps.victim_prior
    ahead, behind = vl.v[0, 20, 28], vl.v[0, 20, 12]  # (7.1, 5.1) and (3.1, 5.1)
    assert cfg.maps.victim_clip[0] <= ahead < prior
    assert behind == prior


def test_negative_evidence_of_an_episode_is_at_its_own_fp_scale():
    """A batch of three that all decided and saw nothing: each row's v is that of the same
    episode alone at its FP scale, whatever its neighbours' scales."""
    cfg = Config()
    pose = np.array([[5.0, 5.0, 0.3]])
    scales = np.array([0.5, 1.0, 3.0])
    footprints = [(MOD_THERMAL, 3.0, np.pi / 2, 0.0), (MOD_ACOUSTIC, 4.0, 2 * np.pi, 0.0)]
    batch = VictimLikelihood(3, (10.0, 10.0), cfg)
    batch.observe_empty_decided(np.repeat(pose, 3, axis=0), np.ones(3, dtype=bool),
                                np.zeros((0, DET_COLUMNS)), footprints, scales)
    for b, scale in enumerate(scales):
        alone = VictimLikelihood(1, (10.0, 10.0), cfg)
        alone.observe_empty_decided(pose, np.ones(1, dtype=bool), np.zeros((0, DET_COLUMNS)),
                                    footprints, np.array([scale]))
        assert batch.v[b].tobytes() == alone.v[0].tobytes()
    assert not np.array_equal(batch.v[0], batch.v[2])  # the scale matters


def test_observe_empty_with_a_scan_stops_at_the_returns():
    cfg = Config()
    prior = cfg.maps.victim_prior
    angles = (np.arange(180) + 0.5) * (np.pi / 180) - np.pi / 2
    ranges = np.full((1, 180), 1.5)  # an obstacle 1.5 m ahead across the whole scan
    pose = np.array([[5.0, 5.0, 0.0]])
    seen = {}
    for occluded in (0.0, 0.8):
        vl = VictimLikelihood(1, (10.0, 10.0), cfg)
        vl.observe_empty(pose, np.array([0]), MOD_ACOUSTIC, radius=3.0, scan=(angles, ranges),
                         occluded_tp=occluded)
        seen[occluded] = vl.log_odds[0, 20, [24, 28, 12]]  # x = 6.1, 7.1 (behind), 3.1 (back)
    lo = np.log(prior / (1 - prior))
    ahead, behind, back = lo - seen[0.0]
    assert ahead > 0 and behind == 0 and back == 0
    ahead_o, behind_o, back_o = lo - seen[0.8]
    assert ahead_o == pytest.approx(ahead)
    assert 0 < behind_o < ahead and back_o == pytest.approx(behind_o)
    with pytest.raises(ValueError):
        VictimLikelihood(1, (10.0, 10.0), cfg).observe_empty(
            pose, np.array([0]), MOD_ACOUSTIC, radius=3.0, scan=(angles, ranges[:, :10]))


def test_relocate_keeps_the_place_relative_to_the_robot():
    est = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    true = np.array([[4.0, 6.0, np.pi / 2], [0.0, 0.0, 0.0]])
    out = relocate([(0, 3.0, 2.0, 7.0), (1, -1.0, 0.5, 8.0)], est, true)
    # 2 m ahead of the estimated pose -> 2 m ahead of the true pose, which faces +y.
    assert out[0][0] == 0 and out[0][3] == 7.0
    np.testing.assert_allclose(out[0][1:3], [4.0, 8.0], atol=1e-12)
    np.testing.assert_allclose(out[1][1:3], [-1.0, 0.5], atol=1e-12)  # no error, no move


def test_detection_positions_use_estimated_pose():
    poses = np.array([[1.0, 2.0, np.pi / 2]])
    pos = detection_positions(poses, np.array([_det(0, MOD_THERMAL, 2.0, -np.pi / 2)]))
    np.testing.assert_allclose(pos, [[3.0, 2.0]], atol=1e-12)


def _confirm_run(events, cfg=None):
    """events: (t, b, modality, x, y); the robot sits at the origin facing +x."""
    conf = VictimConfirmation(2, cfg or QualityConfig())
    poses = np.zeros((2, 3))
    out = []
    for t, b, m, x, y in events:
        det = _det(b, m, np.hypot(x, y), np.arctan2(y, x))
        out += conf.update(poses, det[None], t)
    return out


def test_one_modality_twice_does_not_confirm():
    assert _confirm_run([(0.0, 0, MOD_THERMAL, 4, 3), (5.0, 0, MOD_THERMAL, 4, 3)]) == []


def test_two_modalities_outside_window_do_not_confirm():
    window = QualityConfig().confirm_window
    events = [(0.0, 0, MOD_THERMAL, 4, 3), (window + 1.0, 0, MOD_ACOUSTIC, 4, 3)]
    assert _confirm_run(events) == []


def test_two_modalities_inside_window_at_same_place_confirm():
    out = _confirm_run([(0.0, 0, MOD_THERMAL, 4, 3), (10.0, 0, MOD_ACOUSTIC, 4.2, 3)])
    assert len(out) == 1
    b, x, y, t = out[0]
    assert (b, t) == (0, 10.0)
    assert x == pytest.approx(4.1) and y == pytest.approx(3.0)


def test_far_apart_or_other_episode_do_not_confirm():
    radius = QualityConfig().confirm_radius
    assert _confirm_run([(0.0, 0, MOD_THERMAL, 4, 3),
                         (5.0, 0, MOD_ACOUSTIC, 4 + 2 * radius, 3)]) == []
    assert _confirm_run([(0.0, 0, MOD_THERMAL, 4, 3), (5.0, 1, MOD_ACOUSTIC, 4, 3)]) == []


def test_same_place_is_confirmed_once_and_three_detection_variant():
    events = [(0.0, 0, MOD_THERMAL, 4, 3), (1.0, 0, MOD_ACOUSTIC, 4, 3),
              (2.0, 0, MOD_THERMAL, 4, 3), (3.0, 0, MOD_VISUAL, 4, 3)]
    assert len(_confirm_run(events)) == 1
    three = QualityConfig(confirm_detections=3)
    assert _confirm_run(events[:2], three) == []
    assert len(_confirm_run(events[:3], three)) == 1


def test_match_confirmations_counts_found_false_and_duplicates():
    victims = [np.array([[1.0, 1.0], [1.8, 1.0], [10.0, 10.0]]), np.zeros((0, 2))]
    confirmed = [(0, 1.7, 1.0, 20.0), (0, 1.2, 1.0, 5.0), (0, 1.4, 1.0, 30.0),
                 (0, 5.0, 5.0, 8.0), (1, 0.0, 0.0, 1.0)]
    m = match_confirmations(confirmed, victims, radius=1.0)
    # In time order: t=5 takes victim 0 (nearest), t=20 victim 1, t=30 is a duplicate.
    np.testing.assert_array_equal(m.found_time[0][:2], [5.0, 20.0])
    assert np.isnan(m.found_time[0][2])
    np.testing.assert_array_equal(m.n_false, [1, 1])
    np.testing.assert_array_equal(m.n_duplicate, [1, 0])


def test_bad_sizes_raise():
    with pytest.raises(ValueError, match="sizes"):
        VictimLikelihood(2, np.ones((3, 2)), Config())


def test_a_suppressed_place_stays_at_the_lower_clip():
    cfg = Config()
    vl = VictimLikelihood(1, (10.0, 10.0), cfg)
    pose = np.array([[5.0, 5.0, 0.0]])
    vl.suppress(0, 7.0, 5.0, 1.0)
    for _ in range(3):
        vl.update(pose, np.array([_det(0, MOD_THERMAL, 2.0, 0.0)]))
    lo = cfg.maps.victim_clip[0]
    assert vl.v_max(np.array([[7.0, 5.0]]), radius=0.9)[0] == pytest.approx(lo)
    # Elsewhere detections still raise v.
    vl.update(pose, np.array([_det(0, MOD_THERMAL, 2.0, np.pi / 2)]))
    assert vl.v_max(np.array([[5.0, 7.0]]), radius=0.5)[0] > cfg.maps.victim_prior


def test_per_episode_values():
    from ucmesl_cli.rowsel import per_episode

    own = np.array([1.0, 2.0, 3.0])
    assert per_episode(own, 3) is own
    np.testing.assert_array_equal(per_episode(2.5, 3), [2.5, 2.5, 2.5])
    np.testing.assert_array_equal(per_episode(np.array([1, 2, 3]), 3), [1.0, 2.0, 3.0])
    wide = np.arange(6.0)[::2]
    got = per_episode(wide, 3)
    assert got.flags.c_contiguous and got.tolist() == [0.0, 2.0, 4.0]
    with pytest.raises(ValueError):
        per_episode(np.ones(2), 3)
