"""Pose-graph SLAM backend: one gtsam iSAM2 per episode, batched over B episodes (Sec. 4.3).

The robot's pose belief comes from four factor types (Sec. 4.3): odometry, LiDAR scan matching,
semantic landmarks and loop closures. The simulator runs no ICP and no place recognition, so
the last three are *detector-level models*: their measurements are synthesised from the ground
truth the episode engine hands over (``true_pose``, landmark line of sight) plus noise whose
sigma grows with the LiDAR degradation. The truth enters the belief only through these noisy
measurements; the estimate itself is never read from it. Loop-closure candidates are old
keyframes within ``loop_closure_radius`` of the *true* position: place recognition matches
appearance, so it does not depend on how far the estimate has drifted.

Between keyframes the pose is dead-reckoned from wheel odometry fused with the gyro, and the
covariance is propagated to first order (Sigma <- J Sigma J^T + Q). A keyframe is taken every
``keyframe_distance`` m or ``keyframe_angle`` rad. Between optimisations, the latest keyframe's
pose and covariance are composed from the last optimised keyframe through the pending odometry
and scan-matching constraints fused in information form (exact for a chain); iSAM2 runs every
``optimize_every`` keyframes or at once on a loop closure, and its marginal covariance of the
latest pose then replaces the composed one.
A keyframe's measurements are kept as plain numbers until the iSAM2 update that takes them;
only then are its gtsam factors and initial values built (in the order the keyframes were
taken), so keyframes that an episode's end leaves pending cost no gtsam objects at all.

Frames: poses are (x, y, theta) in the world frame; covariances returned by :meth:`step` are in
world coordinates (x, y, theta). gtsam's Pose2 covariances live in the body frame and are
rotated on the way in and out.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from ucmesl_cli._jit import njit
from ucmesl_cli.config import OdometryConfig, SlamConfig
from ucmesl_cli.sim.odometry import HEADING_PER_METRE, SCALE_BIAS_FRACTION, WATER_SLIP_BIAS
from ucmesl_cli.streams import RowStreams, as_streams, call_key, element_normal, element_uniform

_NO_WATER = np.zeros(0)
PRIOR_SIGMA = np.array([1e-3, 1e-3, 1e-3])
"""Sigmas of the prior on the known start pose, m, m, rad (ours)."""
GYRO_BIAS_TIME = 60.0
"""Horizon in s over which the per-episode gyro bias is treated as fully correlated (ours).

Biases are not states of the graph. Each enters the per-step variance as a random walk
whose accumulated variance equals that of the constant bias at the horizon: here
``(gyro_bias dt)^2 GYRO_BIAS_TIME / dt`` per step.
"""
ODOM_BIAS_DISTANCE = 5.0
"""The same horizon, in m travelled, for the odometry scale bias (ours)."""
ROT_BIAS_ANGLE = np.pi
"""The same horizon, in rad turned, for the odometry rotational scale bias (ours)."""
ODOM_STEP_FLOOR = 1e-4
"""Per-step floor on the odometry translation sigma in m (ours; keeps Sigma positive)."""
ODOM_FACTOR_FLOOR = np.array([2e-3, 2e-3, 1e-3])
"""Sigma floor added to an odometry factor's covariance, m, m, rad (ours)."""
SCAN_SIGMA = np.array([0.01, 0.01, 0.005])
"""Scan-matching sigma per keyframe pair at perfect scan quality, m, m, rad (ours)."""
SCAN_MIN_QUALITY = 0.05
"""Below this scan quality scan matching and loop closure fail (no factor) (ours)."""
SCAN_NOISE_REF = 0.1
"""Range-noise sigma in m that halves the scan quality in :func:`scan_quality` (ours)."""
LANDMARK_BEARING_SIGMA = 0.02
"""Bearing sigma of a landmark observation at perfect scan quality in rad (ours); divided by
the square root of the scan quality, so it grows with the sensing degradation."""
LANDMARK_RANGE_SIGMA = 0.05
"""Range sigma of a landmark observation at perfect scan quality in m (ours; same scaling)."""
LANDMARK_QUALITY_FLOOR = 0.25
"""Scan quality below which the landmark sigmas stop growing (ours: at most twice the clean
sigmas; a doorway jamb stays recognisable in a poor scan)."""
LANDMARK_DETECTION = (0.5, 1.0)
"""Probability that a landmark in view is detected, at scan quality 0 and 1 (ours; linear
in between: features are found less often in a degraded scan)."""
LANDMARK_MISASSOCIATION = 0.3
"""A landmark observation is attributed to a look-alike (another landmark within
``LANDMARK_CONFUSION_RADIUS``) with probability this times (1 - scan quality) (ours: data
association is imperfect, worse on degraded scans)."""
LANDMARK_CONFUSION_RADIUS = 1.5
"""Landmarks closer than this to each other in m can be confused (the two jambs of a doorway,
neighbouring debris corners; ours)."""
LANDMARK_HUBER = 1.345
"""Huber threshold (in sigmas) of the robust landmark factors, which bound the pull of a
mis-associated observation (ours; the usual 95%-efficiency constant)."""
LOOP_RECOGNITION = 0.8
"""Place-recognition probability at perfect scan quality, per keyframe in range (ours)."""
LOOP_SIGMA = np.array([0.03, 0.03, 0.01])
"""Loop-closure sigma at match confidence 1, m, m, rad (ours)."""
X0, L0 = X(0), L(0)
"""gtsam keys of pose 0 and landmark 0: X(k) = X0 + k and L(j) = L0 + j (a symbol's index is
its key's low 56 bits)."""
NOISE_MODELS_KEPT = 4096
"""At most this many noise models are kept for reuse by a PoseGraphSlam (ours)."""
LOOP_MIN_GAP = 10
"""A loop closure links keyframes at least this many keyframes apart (ours)."""
LOOP_COOLDOWN = 20
"""Keyframes between two accepted loop closures of an episode (ours; bounds iSAM2 cost)."""
LANDMARK_MAX_PER_KEYFRAME = 3
"""At most this many (the nearest) landmark observations enter the graph per keyframe (ours)."""
LANDMARK_REOBSERVE = 3
"""Keyframes between two factors to the same landmark (ours; bounds iSAM2 cost)."""


def scan_quality(missing_fraction: np.ndarray, range_noise: np.ndarray | float) -> np.ndarray:
    """Scan quality in [0, 1] from LiDAR dropout and range noise (ours).

    Args:
        missing_fraction: (B,) fraction of rays without a return this step.
        range_noise: (B,) or scalar range-noise sigma in m of each episode's LiDAR.

    Returns:
        (B,) ``(1 - missing) / (1 + noise / SCAN_NOISE_REF)``.
    """
    return (1.0 - np.asarray(missing_fraction)) / (1.0 + np.asarray(range_noise) / SCAN_NOISE_REF)


# The kernels are serial on purpose: each call is ~5 us of work at B = 64, less than a
# parallel fork-join, which also stalls whenever the 2 cores are shared.


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _propagate(cov, px, py, c, s, q, out):  # pragma: no cover
    """out = A cov A^T + R q R^T for a planar compose, A = d(p1 (+) p2)/dp1, R = rot(theta1).

    cov, q: (3, 3); (px, py): translation of p2 in p1's frame; c, s: cos, sin of theta1.
    Written out by hand: small-matrix temporaries would dominate the cost.
    """
    a02 = -s * px - c * py
    a12 = c * px - s * py
    # A cov A^T with A = [[1, 0, a02], [0, 1, a12], [0, 0, 1]].
    m00 = cov[0, 0] + 2.0 * a02 * cov[0, 2] + a02 * a02 * cov[2, 2]
    m01 = cov[0, 1] + a02 * cov[1, 2] + a12 * cov[0, 2] + a02 * a12 * cov[2, 2]
    m11 = cov[1, 1] + 2.0 * a12 * cov[1, 2] + a12 * a12 * cov[2, 2]
    m02 = cov[0, 2] + a02 * cov[2, 2]
    m12 = cov[1, 2] + a12 * cov[2, 2]
    m22 = cov[2, 2]
    # R q R^T with R = [[c, -s, 0], [s, c, 0], [0, 0, 1]].
    r00 = c * c * q[0, 0] - 2.0 * c * s * q[0, 1] + s * s * q[1, 1]
    r11 = s * s * q[0, 0] + 2.0 * c * s * q[0, 1] + c * c * q[1, 1]
    r01 = c * s * (q[0, 0] - q[1, 1]) + (c * c - s * s) * q[0, 1]
    r02 = c * q[0, 2] - s * q[1, 2]
    r12 = s * q[0, 2] + c * q[1, 2]
    out[0, 0] = m00 + r00
    out[1, 1] = m11 + r11
    out[2, 2] = m22 + q[2, 2]
    out[0, 1] = out[1, 0] = m01 + r01
    out[0, 2] = out[2, 0] = m02 + r02
    out[1, 2] = out[2, 1] = m12 + r12


@njit(cache=True)
def _dead_reckon(rel, rel_cov, odom, gyro, dt, k_t, k_r, water, water_slip, gyro_var,
                 active):  # pragma: no cover
    """Compose one odometry step into the keyframe-relative pose and covariance, in place.

    rel (B, 3), rel_cov (B, 3, 3), odom (B, 3), gyro (B,) in rad/s; per episode (B,): k_t and
    k_r the drift model's slip and rotational stds, water the depth at the robot (empty:
    none), whose slip std is ``water_slip * np.maximum(depth, 0)``; gyro_var the gyro
    variance in rad^2/s^2 per sample; active (B,).
    The variances follow the wheel-slip model of ``ucmesl_cli.sim.odometry`` (the robot's
    calibrated sensor model), biases as in GYRO_BIAS_TIME.
    """
    q = np.zeros((3, 3))  # its (0, 2) and (1, 2) terms stay 0
    before = np.empty((3, 3))
    has_water = water.shape[0] > 0
    for b in range(rel.shape[0]):
        if not active[b]:
            continue
        slip_b = 0.0
        if has_water:
            w = water[b]
            slip_b = water_slip * (w if (w >= 0.0 or w != w) else 0.0)
        # Water makes the wheels over-read (drag slows the body): undo the expected part.
        scale = 1.0 / (1.0 + WATER_SLIP_BIAS * slip_b)
        dx, dy, dth_o = odom[b, 0] * scale, odom[b, 1] * scale, odom[b, 2]
        d = np.sqrt(dx * dx + dy * dy)
        # Heading: inverse-variance fusion of wheel odometry and gyro (Sec. 4.3 "IMU").
        turn = abs(dth_o)
        var_o = k_r[b] ** 2 * (turn + HEADING_PER_METRE * d + turn * ROT_BIAS_ANGLE) + 1e-12
        var_g = gyro_var * dt * dt
        w = var_g / (var_o + var_g)
        dth = w * dth_o + (1.0 - w) * gyro[b] * dt
        # Slip acts along the motion; its variance grows with the distance of the step.
        var_along = ((k_t[b] + slip_b) ** 2 * d
                     + (SCALE_BIAS_FRACTION * k_t[b]) ** 2 * d * ODOM_BIAS_DISTANCE)
        var_lat = ODOM_STEP_FLOOR ** 2
        ux, uy = (dx / d, dy / d) if d > 0.0 else (1.0, 0.0)
        q[0, 0] = var_along * ux * ux + var_lat * uy * uy + var_lat
        q[1, 1] = var_along * uy * uy + var_lat * ux * ux + var_lat
        q[0, 1] = q[1, 0] = (var_along - var_lat) * ux * uy
        q[2, 2] = var_o * var_g / (var_o + var_g)
        th = rel[b, 2]
        c, s = np.cos(th), np.sin(th)
        # First-order propagation: Sigma <- Jx Sigma Jx^T + Ju Q Ju^T (Sec. 4.3).
        before[:] = rel_cov[b]
        _propagate(before, dx, dy, c, s, q, rel_cov[b])
        rel[b, 0] += c * dx - s * dy
        rel[b, 1] += s * dx + c * dy
        rel[b, 2] = _wrap(th + dth)


@njit(cache=True)
def _compose_cov(p1, cov1, p2, cov2, out_p, out_cov):  # pragma: no cover
    """out = p1 (+) p2 with first-order covariance; all (B, 3) / (B, 3, 3), world frame."""
    for b in range(p1.shape[0]):
        c, s = np.cos(p1[b, 2]), np.sin(p1[b, 2])
        x2, y2 = p2[b, 0], p2[b, 1]
        _propagate(cov1[b], x2, y2, c, s, cov2[b], out_cov[b])
        out_p[b, 0] = p1[b, 0] + c * x2 - s * y2
        out_p[b, 1] = p1[b, 1] + s * x2 + c * y2
        out_p[b, 2] = _wrap(p1[b, 2] + p2[b, 2])


@njit(cache=True)
def _close_keyframes(rows, q, true_now, true_prev, state, rel, rel_cov, kf_pose, kf_cov,
                     z_o, cov_o_body, z_s, sig_s):  # pragma: no cover
    """Turn the dead-reckoned relative pose of each row into keyframe measurements, in place.

    For row i (episode rows[i]) writes the odometry measurement z_o[i] with its body-frame
    covariance cov_o_body[i] (gtsam's Pose2 tangent space), the simulated scan match z_s[i]
    with sigmas sig_s[i] (zero sigmas: no scan match), and moves the episode's keyframe pose
    and world-frame covariance forward through both constraints fused in information form.
    Each row draws three standard normals (one call of its stream in ``state``, as
    ``RowStreams.standard_normal(3)``); true_now / true_prev (k, 3) are true poses.
    """
    zero = np.zeros((3, 3))
    eps = np.empty(3)
    for i in range(rows.shape[0]):
        b = rows[i]
        key = call_key(state, b)
        for j in range(3):
            eps[j] = element_normal(key, j)
        cov_o = rel_cov[b].copy()
        for j in range(3):
            z_o[i, j] = rel[b, j]
            cov_o[j, j] += ODOM_FACTOR_FLOOR[j] ** 2
        c, s = np.cos(z_o[i, 2]), np.sin(z_o[i, 2])
        _propagate(zero, 0.0, 0.0, c, -s, cov_o, cov_o_body[i])
        fused = z_o[i].copy()
        cov_f = cov_o
        sig_s[i] = 0.0
        if q[i] >= SCAN_MIN_QUALITY:
            # Detector-level scan matching: true relative pose plus degradation-scaled noise.
            cp, sp = np.cos(true_prev[i, 2]), np.sin(true_prev[i, 2])
            ddx, ddy = true_now[i, 0] - true_prev[i, 0], true_now[i, 1] - true_prev[i, 1]
            rx, ry = cp * ddx + sp * ddy, -sp * ddx + cp * ddy
            rth = _wrap(true_now[i, 2] - true_prev[i, 2])
            for j in range(3):
                sig_s[i, j] = SCAN_SIGMA[j] / q[i]
            ex, ey = eps[0] * sig_s[i, 0], eps[1] * sig_s[i, 1]
            cr, sr = np.cos(rth), np.sin(rth)
            z_s[i, 0] = rx + cr * ex - sr * ey
            z_s[i, 1] = ry + sr * ex + cr * ey
            z_s[i, 2] = _wrap(rth + eps[2] * sig_s[i, 2])
            cov_s = np.zeros((3, 3))
            diag = np.diag(sig_s[i] ** 2)
            _propagate(zero, 0.0, 0.0, np.cos(z_s[i, 2]), np.sin(z_s[i, 2]), diag, cov_s)
            innov = z_s[i] - z_o[i]
            innov[2] = _wrap(innov[2])
            gain = cov_o @ np.linalg.inv(cov_o + cov_s)
            fused = z_o[i] + gain @ innov
            cov_f = cov_o - gain @ cov_o
            cov_f = 0.5 * (cov_f + cov_f.T)
        th = kf_pose[b, 2]
        c, s = np.cos(th), np.sin(th)
        _propagate(kf_cov[b].copy(), fused[0], fused[1], c, s, cov_f, kf_cov[b])
        kf_pose[b, 0] += c * fused[0] - s * fused[1]
        kf_pose[b, 1] += s * fused[0] + c * fused[1]
        kf_pose[b, 2] = _wrap(th + fused[2])
        rel[b] = 0.0
        rel_cov[b] = 0.0


@njit(cache=True)
def _keyframe_inputs(rows, quality, true_pose, kf_count, kf_true, q, q_lm, kf, true_now,
                     true_prev):  # pragma: no cover
    """The per-row inputs of :meth:`PoseGraphSlam._keyframes` for episodes ``rows``, in one
    pass: q = ``np.clip(quality[rows], 0, 1)`` and q_lm = ``np.clip(q, SCAN_MIN_QUALITY,
    1)`` (NaN stays NaN; the sign of a zero q reaches no result, so either is fine), the
    keyframe counts, the true poses now and at each episode's last keyframe. Returns the
    largest count (-1 for no row)."""
    top = -1
    for i in range(rows.shape[0]):
        b = rows[i]
        x = quality[b]
        x = x if (x >= 0.0 or x != x) else 0.0
        x = x if (x <= 1.0 or x != x) else 1.0
        q[i] = x
        y = x if (x >= SCAN_MIN_QUALITY or x != x) else SCAN_MIN_QUALITY
        q_lm[i] = y if (y <= 1.0 or y != y) else 1.0
        k = kf_count[b]
        kf[i] = k
        top = max(top, k)
        for j in range(3):
            true_now[i, j] = true_pose[b, j]
            true_prev[i, j] = kf_true[b, k - 1, j]
    return top


@njit(cache=True)
def _loop_candidates(kf_true, kf_count, rows, true_now, gap):  # pragma: no cover
    """Nearest old keyframe (at least ``gap`` keyframes back) of each row by true distance.

    Returns (k,) keyframe indices (-1: none) and (k,) distances in m.
    """
    k = rows.shape[0]
    best = np.full(k, -1, dtype=np.int64)
    dist = np.full(k, np.inf)
    for i in range(k):
        b = rows[i]
        for j in range(kf_count[b] - gap):
            d = np.hypot(kf_true[b, j, 0] - true_now[i, 0], kf_true[b, j, 1] - true_now[i, 1])
            if d < dist[i]:
                dist[i], best[i] = d, j
    return best, dist


@njit(cache=True)
def _due_rows(rel, active, distance, angle):  # pragma: no cover
    """(k,) the active rows whose relative pose has reached a keyframe: ``hypot(x, y) >=
    distance`` or ``|theta| >= angle``."""
    due = np.empty(rel.shape[0], dtype=np.int64)
    k = 0
    for b in range(rel.shape[0]):
        if active[b] and (np.hypot(rel[b, 0], rel[b, 1]) >= distance
                          or abs(rel[b, 2]) >= angle):
            due[k] = b
            k += 1
    return due[:k]


@njit(cache=True)
def _loop_closures(kf_true, kf_count, pending, last_loop, rows, kf, true_now, q, state, gap,
                   radius, cooldown):  # pragma: no cover
    """Simulated place recognition of each row's keyframe kf[i], then the keyframe is kept.

    The candidate is the nearest old keyframe (:func:`_loop_candidates`); a loop closes if it
    lies within ``radius``, the scan quality q[i] allows scan matching, the episode's last
    loop is ``cooldown`` keyframes back and a uniform u < LOOP_RECOGNITION q[i]. Each row
    draws u (one call of its stream in ``state``, as ``RowStreams.random()``), then three
    standard normals for the closure's noise (the next call, as ``standard_normal(3)``).
    Then stores the true pose of keyframe kf[i] and counts it (kf_count, pending), in place.
    Returns (k,) candidates, their distances, the (k,) bool loop closures and the (k, 3)
    normals.
    """
    best, dist = _loop_candidates(kf_true, kf_count, rows, true_now, gap)
    loops = np.zeros(rows.shape[0], dtype=np.bool_)
    eps = np.empty((rows.shape[0], 3))
    for i in range(rows.shape[0]):
        b = rows[i]
        u = element_uniform(call_key(state, b), 0)
        key = call_key(state, b)
        for j in range(3):
            eps[i, j] = element_normal(key, j)
        loops[i] = (best[i] >= 0 and dist[i] <= radius and q[i] >= SCAN_MIN_QUALITY
                    and kf[i] - last_loop[b] >= cooldown and u < LOOP_RECOGNITION * q[i])
        for j in range(3):
            kf_true[b, kf[i], j] = true_now[i, j]
        kf_count[b] = kf[i] + 1
        pending[b] += 1
    return best, dist, loops, eps


@njit(cache=True)
def _select_landmarks(landmarks, rows, kf, true_now, vis, lm_last, max_range, max_per,
                      reobserve):  # pragma: no cover
    """The nearest ``max_per`` visible landmarks in range of each row, not re-observed too soon.

    Returns row index i, landmark j, true bearing (robot frame) and true range of each pick,
    and stamps ``lm_last[rows[i], j] = kf[i]``.
    """
    k, n_lm = rows.shape[0], landmarks.shape[1]
    out_i = np.empty(k * max_per, dtype=np.int64)
    out_j = np.empty(k * max_per, dtype=np.int64)
    out_b = np.empty(k * max_per)
    out_r = np.empty(k * max_per)
    m = 0
    best_d = np.empty(max_per)
    best_j = np.empty(max_per, dtype=np.int64)
    for i in range(k):
        b = rows[i]
        best_d[:] = np.inf
        best_j[:] = -1
        for j in range(n_lm):
            if not vis[i, j] or kf[i] - lm_last[b, j] < reobserve:
                continue
            d = np.hypot(landmarks[b, j, 0] - true_now[i, 0], landmarks[b, j, 1] - true_now[i, 1])
            if not d <= max_range or d >= best_d[max_per - 1]:
                continue
            c = max_per - 1
            while c > 0 and best_d[c - 1] > d:
                best_d[c], best_j[c] = best_d[c - 1], best_j[c - 1]
                c -= 1
            best_d[c], best_j[c] = d, j
        for c in range(max_per):
            j = best_j[c]
            if j < 0:
                break
            out_i[m], out_j[m], out_r[m] = i, j, best_d[c]
            out_b[m] = _wrap(np.arctan2(landmarks[b, j, 1] - true_now[i, 1],
                                        landmarks[b, j, 0] - true_now[i, 0]) - true_now[i, 2])
            lm_last[b, j] = kf[i]
            m += 1
    return out_i[:m], out_j[:m], out_b[:m], out_r[:m]


@njit(cache=True)
def _landmark_candidates(landmarks, rows, kf, true_now, lm_last, max_range, reobserve, cand,
                         targets):  # pragma: no cover
    """Landmarks in range of each row and not re-observed too soon, in place; returns any.

    cand (k, L): ``hypot(landmark - true_now[i]) <= max_range`` and ``kf[i] - lm_last >=
    reobserve`` (NaN landmarks are never candidates). targets (B, L, 2), NaN on entry:
    row ``rows[i]`` gets its candidates' positions (the sight-line queries), if not empty.
    """
    found = False
    for i in range(rows.shape[0]):
        b = rows[i]
        for j in range(landmarks.shape[1]):
            d = np.hypot(landmarks[b, j, 0] - true_now[i, 0], landmarks[b, j, 1] - true_now[i, 1])
            c = d <= max_range and kf[i] - lm_last[b, j] >= reobserve
            cand[i, j] = c
            if c:
                found = True
                if targets.shape[0]:
                    targets[b, j, 0] = landmarks[b, j, 0]
                    targets[b, j, 1] = landmarks[b, j, 1]
    return found


@njit(cache=True)
def _landmark_noise(landmarks, rows, cand, ii, jj, bearing, rng_true, eps, u, q, out_j,
                    out_b, out_r, out_s):  # pragma: no cover
    """Noisy landmark observations of the picks (ii, jj) of :func:`_select_landmarks`.

    Writes the observed landmark (a look-alike within ``LANDMARK_CONFUSION_RADIUS`` among
    the row's candidates on a mis-association), the noisy bearing and range and the sigma
    scale of each pick; returns (n,) bool, detected. eps (n, 2) normals, u (n, 3) uniforms.
    """
    lo, hi = LANDMARK_DETECTION
    detected = np.zeros(ii.shape[0], dtype=np.bool_)
    for k in range(ii.shape[0]):
        i, j = ii[k], jj[k]
        b = rows[i]
        qi = q[i]
        scale = 1.0 / np.sqrt(LANDMARK_QUALITY_FLOOR if qi < LANDMARK_QUALITY_FLOOR else qi)
        out_s[k] = scale
        out_b[k] = bearing[k] + LANDMARK_BEARING_SIGMA * scale * eps[k, 0]
        out_r[k] = rng_true[k] + LANDMARK_RANGE_SIGMA * scale * eps[k, 1]
        detected[k] = u[k, 0] < lo + (hi - lo) * qi
        out_j[k] = j
        if not detected[k] or not u[k, 1] < LANDMARK_MISASSOCIATION * (1.0 - qi):
            continue
        n_other = 0
        for m in range(landmarks.shape[1]):
            d = np.hypot(landmarks[b, m, 0] - landmarks[b, j, 0],
                         landmarks[b, m, 1] - landmarks[b, j, 1])
            if cand[i, m] and d > 0 and d <= LANDMARK_CONFUSION_RADIUS:
                n_other += 1
        if n_other == 0:
            continue
        pick = int(u[k, 2] * n_other)
        for m in range(landmarks.shape[1]):
            d = np.hypot(landmarks[b, m, 0] - landmarks[b, j, 0],
                         landmarks[b, m, 1] - landmarks[b, j, 1])
            if cand[i, m] and d > 0 and d <= LANDMARK_CONFUSION_RADIUS:
                if pick == 0:
                    out_j[k] = m
                    break
                pick -= 1
    return detected


def _compose(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    c, s = np.cos(p1[2]), np.sin(p1[2])
    return np.array([p1[0] + c * p2[0] - s * p2[1], p1[1] + s * p2[0] + c * p2[1],
                     (p1[2] + p2[2] + np.pi) % (2 * np.pi) - np.pi])


def _between(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    c, s = np.cos(p1[2]), np.sin(p1[2])
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy,
                     (p2[2] - p1[2] + np.pi) % (2 * np.pi) - np.pi])


class PoseGraphSlam:
    """Batched pose-graph SLAM with iSAM2 (Sec. 4.3); batch on axis 0.

    Args:
        n: number of episodes B.
        cfg: keyframe, optimisation, loop-closure and landmark settings.
        start_poses: (B, 3) known start poses (the prior of keyframe 0).
        rng: the episodes' streams of every simulated measurement noise and recognition draw.
        odometry: drift model; defaults to ``OdometryConfig()``.
        drift: "moderate" or "high", one for all or one per episode (App. A.6).
        landmarks: per episode an (L_b, 2) array of true landmark positions
            (``World.landmarks``), used only to synthesise bearing/range measurements.
    """

    def __init__(self, n: int, cfg: SlamConfig, start_poses: np.ndarray,
                 rng: RowStreams | np.random.Generator, *, odometry: OdometryConfig | None = None,
                 drift: str | Sequence[str] = "moderate",
                 landmarks: Sequence[np.ndarray] | None = None) -> None:
        start_poses = np.asarray(start_poses, dtype=np.float64)
        if start_poses.shape != (n, 3):
            raise ValueError(f"start_poses must be ({n}, 3), got {start_poses.shape}")
        odo = odometry or OdometryConfig()
        drifts = [drift] * n if isinstance(drift, str) else list(drift)
        if len(drifts) != n or any(d not in ("moderate", "high") for d in drifts):
            raise ValueError("drift must be 'moderate' or 'high', one value or one per episode")
        if landmarks is not None and len(landmarks) != n:
            raise ValueError(f"landmarks must hold one (L, 2) array per episode ({n})")
        self.n, self.cfg, self.rng = n, cfg, as_streams(rng, n)
        self.k_t = np.array([getattr(odo, f"{d}_trans") for d in drifts])
        """(B,) slip std of each episode's drift model (App. A.6)."""
        self.k_r = np.array([getattr(odo, f"{d}_rot") for d in drifts])
        self.gyro_noise2, self.gyro_bias2 = odo.gyro_noise ** 2, odo.gyro_bias ** 2
        self.water_slip = odo.water_slip
        n_lm = max((len(a) for a in landmarks), default=0) if landmarks is not None else 0
        self.landmarks = np.full((n, n_lm, 2), np.nan)
        """(B, L, 2) true landmark positions, NaN-padded."""
        for b, a in enumerate(landmarks or []):
            self.landmarks[b, :len(a)] = a
        self.lm_seen = np.zeros((n, n_lm), dtype=bool)
        """(B, L) landmarks already in each graph."""
        self._lm_last = np.full((n, n_lm), -LANDMARK_REOBSERVE, dtype=np.int64)

        self.kf_pose = start_poses.copy()
        """(B, 3) estimate of the latest keyframe."""
        self.kf_cov = np.tile(np.diag(PRIOR_SIGMA ** 2), (n, 1, 1))
        """(B, 3, 3) its covariance, world frame."""
        self.rel = np.zeros((n, 3))
        """(B, 3) dead-reckoned pose since the latest keyframe, in its frame."""
        self.rel_cov = np.zeros((n, 3, 3))
        self.est_pose = start_poses.copy()
        self.cov = self.kf_cov.copy()
        self.kf_count = np.ones(n, dtype=np.int64)
        self._kf_true = np.zeros((n, 64, 3))
        self._kf_true[:, 0] = start_poses
        self.pending = np.ones(n, dtype=np.int64)
        """(B,) keyframes added since the last iSAM2 update."""
        self.last_loop = np.full(n, -LOOP_COOLDOWN, dtype=np.int64)
        self.loop_closures = np.zeros(n, dtype=np.int64)
        """(B,) accepted loop closures."""
        self.optimisations = np.zeros(n, dtype=np.int64)
        """(B,) iSAM2 updates."""
        self.timing = {"dead_reckon": 0.0, "keyframe": 0.0, "update": 0.0, "marginals": 0.0,
                       "visibility": 0.0}
        """Cumulative seconds per component: dead reckoning, keyframe measurements and factor
        building (the factors of a keyframe are built at the iSAM2 update that takes them),
        iSAM2 update (with reading the latest estimate), marginal covariance, and the
        caller's ``landmark_visible`` callable."""

        self._isam = [gtsam.ISAM2(gtsam.ISAM2Params()) for _ in range(n)]
        self._start = start_poses.copy()
        """(B, 3) start pose of each episode's prior, added at its first iSAM2 update."""
        self._fresh = np.ones(n, dtype=bool)
        """(B,) the episode's iSAM2 has had no update yet (its prior is still to be added)."""
        self._kf_pending: list[list[tuple]] = [[] for _ in range(n)]
        """Per episode, the measurements of each keyframe since the last iSAM2 update; the
        gtsam factors and values are built from them only when an update runs."""
        self._prior = gtsam.noiseModel.Diagonal.Sigmas(PRIOR_SIGMA)
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(LANDMARK_HUBER)
        self._noise: dict[bytes | float, gtsam.noiseModel.Base] = {}
        """Noise models built so far, by their scan-match sigmas (bytes) or landmark sigma
        scale (float): a few dozen distinct values recur over many keyframes, and gtsam's
        noise models are immutable, so factors share them."""

    def reset_rows(self, rows: np.ndarray, start_poses: np.ndarray, drift: Sequence[str],
                   landmarks: Sequence[np.ndarray], odometry: OdometryConfig | None = None
                   ) -> None:
        """Episodes ``rows`` start again: new start poses, drift models and landmark sets
        (one per row) and an empty pose graph with only the start prior."""
        rows = np.asarray(rows, dtype=np.int64)
        start_poses = np.asarray(start_poses, dtype=np.float64).reshape(rows.size, 3)
        odo = odometry or OdometryConfig()
        drifts = [str(d) for d in drift]
        if len(drifts) != rows.size or any(d not in ("moderate", "high") for d in drifts):
            raise ValueError("drift must be 'moderate' or 'high', one per row")
        self.k_t[rows] = [getattr(odo, f"{d}_trans") for d in drifts]
        self.k_r[rows] = [getattr(odo, f"{d}_rot") for d in drifts]
        n_lm = max([self.landmarks.shape[1]] + [len(a) for a in landmarks])
        if n_lm > self.landmarks.shape[1]:
            extra = n_lm - self.landmarks.shape[1]
            self.landmarks = np.concatenate(
                [self.landmarks, np.full((self.n, extra, 2), np.nan)], axis=1)
            self.lm_seen = np.concatenate(
                [self.lm_seen, np.zeros((self.n, extra), dtype=bool)], axis=1)
            self._lm_last = np.concatenate(
                [self._lm_last, np.full((self.n, extra), -LANDMARK_REOBSERVE, dtype=np.int64)],
                axis=1)
        for i, b in enumerate(rows.tolist()):
            self.landmarks[b] = np.nan
            self.landmarks[b, :len(landmarks[i])] = landmarks[i]
            self._isam[b] = gtsam.ISAM2(gtsam.ISAM2Params())
            self._kf_pending[b] = []
        self._start[rows] = start_poses
        self._fresh[rows] = True
        self.lm_seen[rows] = False
        self._lm_last[rows] = -LANDMARK_REOBSERVE
        self.kf_pose[rows] = start_poses
        self.kf_cov[rows] = np.diag(PRIOR_SIGMA ** 2)
        self.rel[rows] = 0.0
        self.rel_cov[rows] = 0.0
        self.est_pose[rows] = start_poses
        self.cov[rows] = self.kf_cov[rows]
        self.kf_count[rows] = 1
        self._kf_true[rows] = 0.0
        self._kf_true[rows, 0] = start_poses
        self.pending[rows] = 1
        self.last_loop[rows] = -LOOP_COOLDOWN
        self.loop_closures[rows] = 0
        self.optimisations[rows] = 0

    def step(self, odom_delta: np.ndarray, gyro: np.ndarray, dt: float,
             scan_quality: np.ndarray, true_pose: np.ndarray,
             landmark_visible: np.ndarray | Callable[[np.ndarray], np.ndarray] | None = None,
             active: np.ndarray | None = None,
             water: np.ndarray | None = None, covariance: bool = True,
             ) -> tuple[np.ndarray, np.ndarray | None]:
        """Advance every episode by one control step.

        Args:
            odom_delta: (B, 3) wheel-odometry increment dx, dy, dtheta in the previous robot frame.
            gyro: (B,) IMU yaw rate in rad/s.
            dt: control period in s.
            scan_quality: (B,) LiDAR scan quality in [0, 1] (see :func:`scan_quality`).
            true_pose: (B, 3) ground-truth pose, read only to synthesise the scan-matching,
                landmark and loop-closure measurements at keyframes.
            landmark_visible: line of sight from the true pose to each landmark of
                :attr:`landmarks`: a (B, L) bool array, or a callable
                ``f(targets (B, L, 2)) -> (B, L) bool`` (``ucmesl_cli.sim.lidar.line_of_sight``
                with the scene and true positions bound) called only on steps with keyframes,
                with every target NaN except the in-range candidates of the keyframing
                episodes; None means no landmark is visible.
            active: (B,) bool; inactive (finished) episodes are left untouched.
            water: (B,) water depth in m at the robot; extra wheel slip (Sec. 7.1).
            covariance: return the covariance too (else None; :attr:`cov` holds it).

        Returns:
            est_pose: (B, 3) estimated pose.
            cov: (B, 3, 3) its covariance, world frame (a copy, as est_pose).
        """
        n = self.n
        active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        depth = _NO_WATER if water is None else np.asarray(water, dtype=np.float64)
        if depth.shape != (n,) and water is not None:
            depth = np.full(n, depth)
        depth = np.ascontiguousarray(depth)
        gyro_var = self.gyro_noise2 + self.gyro_bias2 * GYRO_BIAS_TIME / dt
        t0 = time.perf_counter()
        _dead_reckon(self.rel, self.rel_cov, np.ascontiguousarray(odom_delta, dtype=np.float64),
                     np.ascontiguousarray(gyro, dtype=np.float64), float(dt), self.k_t, self.k_r,
                     depth, float(self.water_slip), float(gyro_var), active)
        t1 = time.perf_counter()
        rows = _due_rows(self.rel, active, float(self.cfg.keyframe_distance),
                         float(self.cfg.keyframe_angle))
        if rows.size:
            self._keyframes(rows, np.ascontiguousarray(scan_quality, dtype=np.float64),
                            np.ascontiguousarray(true_pose, dtype=np.float64), landmark_visible)
        t2 = time.perf_counter()
        _compose_cov(self.kf_pose, self.kf_cov, self.rel, self.rel_cov, self.est_pose, self.cov)
        self.timing["dead_reckon"] += (t1 - t0) + (time.perf_counter() - t2)
        return self.est_pose.copy(), self.cov.copy() if covariance else None

    def _keyframes(self, rows: np.ndarray, quality: np.ndarray, true_pose: np.ndarray,
                   landmark_visible: np.ndarray | Callable[[np.ndarray], np.ndarray] | None,
                   ) -> None:
        """Close a keyframe in each episode of ``rows``: add its factors, optimise when due.
        ``quality`` (B,) and ``true_pose`` (B, 3) are every episode's."""
        t0, vis_before = time.perf_counter(), self.timing["visibility"]
        k = rows.size
        q, q_lm, kf = np.empty(k), np.empty(k), np.empty(k, dtype=np.int64)
        true_now, true_prev = np.empty((k, 3)), np.empty((k, 3))
        if _keyframe_inputs(rows, quality, true_pose, self.kf_count, self._kf_true, q, q_lm, kf,
                            true_now, true_prev) >= self._kf_true.shape[1]:
            self._kf_true = np.concatenate([self._kf_true, np.zeros_like(self._kf_true)], axis=1)
        z_o, cov_o, z_s, sig_s = (np.zeros((k, 3)), np.zeros((k, 3, 3)), np.zeros((k, 3)),
                                  np.zeros((k, 3)))
        # The draws of each row (scan match, place recognition, loop noise) are its streams'
        # next three calls, made inside the kernels.
        state = self.rng.state
        _close_keyframes(rows, q, true_now, true_prev, state, self.rel, self.rel_cov,
                         self.kf_pose, self.kf_cov, z_o, cov_o, z_s, sig_s)
        radius = self.cfg.loop_closure_radius
        # Simulated place recognition; its probability falls with the scan quality. The
        # keyframe's true pose is stored and counted after its candidate search.
        cand, cand_dist, loops, eps_loop = _loop_closures(
            self._kf_true, self.kf_count, self.pending, self.last_loop, rows, kf, true_now, q,
            state, LOOP_MIN_GAP, float(radius), LOOP_COOLDOWN)
        lm_obs = self._landmark_measurements(rows, kf, true_now, landmark_visible, q_lm,
                                             clipped=True)
        # Only the measurements are kept here; _optimise turns them into gtsam factors.
        z_o_l, z_s_l, kf_l = z_o.tolist(), z_s.tolist(), kf.tolist()
        poses, lm_seen = self.kf_pose[rows].tolist(), self.lm_seen
        scan_l, loops_l = (sig_s[:, 0] > 0.0).tolist(), loops.tolist()
        every = self.cfg.optimize_every
        due = [i for i, p in enumerate(self.pending[rows].tolist()) if loops_l[i] or p >= every]
        for i, b in enumerate(rows.tolist()):
            p, obs, loop = poses[i], [], None
            for j, bearing, rng_meas, scale in lm_obs[i]:
                init = None
                if not lm_seen[b, j]:
                    init = np.array([p[0] + rng_meas * np.cos(p[2] + bearing),
                                     p[1] + rng_meas * np.sin(p[2] + bearing)])
                    lm_seen[b, j] = True
                obs.append((j, bearing, rng_meas, scale, init))
            if loops_l[i]:
                # Information weight scaled by the match confidence (Sec. 4.3).
                conf = max(q[i] * (1.0 - cand_dist[i] / radius), 0.1)
                sig = LOOP_SIGMA / np.sqrt(conf)
                z = _compose(_between(self._kf_true[b, cand[i]], true_now[i]), eps_loop[i] * sig)
                loop = (int(cand[i]), z.tolist(), sig)
                self.last_loop[b] = kf_l[i]
                self.loop_closures[b] += 1
            self._kf_pending[b].append((kf_l[i], z_o_l[i], cov_o[i],
                                        z_s_l[i] if scan_l[i] else None, sig_s[i], p,
                                        obs, loop))
        elapsed = time.perf_counter() - t0 - (self.timing["visibility"] - vis_before)
        self.timing["keyframe"] += elapsed
        rows_l = rows.tolist()
        for i in due:
            self._optimise(rows_l[i], kf_l[i])

    def _landmark_measurements(self, rows: np.ndarray, kf: np.ndarray, true_now: np.ndarray,
                               landmark_visible: np.ndarray | Callable | None,
                               q: np.ndarray | None = None, *, clipped: bool = False,
                               ) -> list[list[tuple[int, float, float, float]]]:
        """Noisy (landmark, bearing, range, sigma scale) of visible landmarks in range, per row.

        The front end degrades with the scan quality q (Sec. 4.3, 7.2): a landmark in view is
        detected with a probability rising linearly over ``LANDMARK_DETECTION``, its sigmas
        scale with 1 / sqrt(max(q, LANDMARK_QUALITY_FLOOR)), and with probability ``LANDMARK_MISASSOCIATION * (1 - q)`` it is
        associated with a look-alike within ``LANDMARK_CONFUSION_RADIUS``. ``clipped``: q is
        clipped to [SCAN_MIN_QUALITY, 1] already.
        """
        out: list[list[tuple[int, float, float, float]]] = [[] for _ in range(rows.size)]
        if q is None:
            q = np.ones(rows.size)
        elif not clipped:
            q = np.clip(q, SCAN_MIN_QUALITY, 1.0)
        n_lm = self.landmarks.shape[1]
        if landmark_visible is None or n_lm == 0:
            return out
        cand = np.empty((rows.size, n_lm), dtype=np.bool_)
        asks = callable(landmark_visible)
        # Only the candidates are asked for: every other target is NaN padding.
        targets = np.full_like(self.landmarks, np.nan) if asks else np.empty((0, n_lm, 2))
        kf = np.ascontiguousarray(kf, dtype=np.int64)
        if not _landmark_candidates(self.landmarks, rows, kf, true_now, self._lm_last,
                                    float(self.cfg.landmark_range), LANDMARK_REOBSERVE, cand,
                                    targets):
            return out
        t0 = time.perf_counter()
        if asks:
            vis = np.asarray(landmark_visible(targets), dtype=bool)[rows]
        else:
            vis = np.asarray(landmark_visible, dtype=bool)[rows]
        self.timing["visibility"] += time.perf_counter() - t0
        ii, jj, bearing, rng_true = _select_landmarks(
            self.landmarks, rows, kf, true_now, np.ascontiguousarray(vis[:, :n_lm] & cand),
            self._lm_last, self.cfg.landmark_range, LANDMARK_MAX_PER_KEYFRAME,
            LANDMARK_REOBSERVE)
        if ii.size == 0:
            return out
        owners = rows[ii]
        eps = self.rng.normal_items(owners, 2)
        u = self.rng.random_items(owners, 3)
        n_obs = ii.size
        obs_j, obs_b, obs_r, obs_s = (np.empty(n_obs, dtype=np.int64), np.empty(n_obs),
                                      np.empty(n_obs), np.empty(n_obs))
        detected = _landmark_noise(self.landmarks, rows, cand, ii, jj, bearing, rng_true, eps,
                                   u, np.ascontiguousarray(q, dtype=np.float64), obs_j, obs_b,
                                   obs_r, obs_s)
        keep = np.flatnonzero(detected)
        for i, j, br, rg, sc in zip(ii[keep].tolist(), obs_j[keep].tolist(),
                                    obs_b[keep].tolist(), obs_r[keep].tolist(),
                                    obs_s[keep].tolist(), strict=True):
            out[i].append((j, br, rg, sc))
        return out

    def _optimise(self, b: int, k: int) -> None:
        """iSAM2 update, then the latest pose and its marginal covariance (Sec. 4.3)."""
        isam = self._isam[b]
        t0 = time.perf_counter()
        graph, values = self._graph_values(b)
        t_built = time.perf_counter()
        isam.update(graph, values)
        key = X0 + k  # X(k), without a gtsam call
        # iSAM2 back-substitutes lazily, so reading the estimate is part of the update's cost.
        pose = isam.calculateEstimatePose2(key)
        t1 = time.perf_counter()
        cov_body = isam.marginalCovariance(key)
        t2 = time.perf_counter()
        theta = pose.theta()
        self.kf_pose[b] = (pose.x(), pose.y(), theta)
        c, s = np.cos(theta), np.sin(theta)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.kf_cov[b] = r @ cov_body @ r.T
        self.pending[b] = 0
        self.optimisations[b] += 1
        self.timing["keyframe"] += t_built - t0
        self.timing["update"] += t1 - t_built
        self.timing["marginals"] += t2 - t1

    def _graph_values(self, b: int) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The factors and initial values of episode ``b``'s keyframes since its last update
        (with the start prior before its first), in the order the keyframes were taken."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if self._fresh[b]:
            pose = gtsam.Pose2(*self._start[b])
            graph.add(gtsam.PriorFactorPose2(X(0), pose, self._prior))
            values.insert(X(0), pose)
            self._fresh[b] = False
        between, pose2 = gtsam.BetweenFactorPose2, gtsam.Pose2
        sigmas, gaussian = gtsam.noiseModel.Diagonal.Sigmas, gtsam.noiseModel.Gaussian.Covariance
        robust, huber, bearing_range = (gtsam.noiseModel.Robust.Create, self._huber,
                                        gtsam.BearingRangeFactor2D)
        models = self._noise
        if len(models) > NOISE_MODELS_KEPT:
            models.clear()
        for kf, z_o, cov_o, z_s, sig_s, p, obs, loop in self._kf_pending[b]:
            key = X0 + kf  # X(kf), without a gtsam call
            graph.add(between(key - 1, key, pose2(*z_o), gaussian(cov_o)))
            if z_s is not None:
                tag = sig_s.tobytes()
                noise = models.get(tag)
                if noise is None:
                    noise = models[tag] = sigmas(sig_s)
                graph.add(between(key - 1, key, pose2(*z_s), noise))
            values.insert(key, pose2=pose2(*p))  # by keyword: no overload tried before it
            for j, bearing, rng_meas, scale, init in obs:
                # A keyframe's observations share their sigmas (one scan quality).
                noise = models.get(scale)
                if noise is None:
                    noise = models[scale] = robust(huber, sigmas(np.array(
                        [LANDMARK_BEARING_SIGMA * scale, LANDMARK_RANGE_SIGMA * scale])))
                graph.add(bearing_range(key, L0 + j, gtsam.Rot2(bearing), rng_meas, noise))
                if init is not None:
                    values.insert(L0 + j, init)
            if loop is not None:
                graph.add(between(X0 + loop[0], key, pose2(*loop[1]), sigmas(loop[2])))
        self._kf_pending[b] = []
        return graph, values

    def trace_pp(self) -> np.ndarray:
        """(B,) position uncertainty Tr(Sigma_pp) of the current pose (Eq. 15)."""
        return self.cov[:, 0, 0] + self.cov[:, 1, 1]

    def logdet(self) -> np.ndarray:
        """(B,) log det(Sigma) of the current pose (Eq. 16)."""
        return np.linalg.slogdet(self.cov)[1]

    def landmark_estimates(self, b: int) -> dict[int, np.ndarray]:
        """Optimised positions of the landmarks episode ``b`` has seen (for plots)."""
        est = self._isam[b].calculateEstimate()
        return {int(j): np.asarray(est.atPoint2(L(int(j))))
                for j in np.flatnonzero(self.lm_seen[b]) if est.exists(L(int(j)))}
