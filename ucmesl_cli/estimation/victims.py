"""Victim-likelihood layer (Sec. 4.4) and the two-modality confirmation rule (Sec. 5.2.2).

:class:`VictimLikelihood` keeps v_i = P(victim at cell i | o_{0:t}) per episode on a grid of
``VICTIM_RES`` m (coarser than the 0.1 m occupancy grid: a detection's position is uncertain to
tens of centimetres at best, so a finer grid only costs time). Each detection is a soft
likelihood over the cells near its measured position, fused by a per-cell odds update
(product of experts) with the modality's TP and FP rates.

:class:`VictimConfirmation` turns detections into confirmed places; :func:`match_confirmations`
scores confirmed places against the ground-truth victims (metrics and Q only).

Batch on axis 0; grids are (B, ny, nx) with cell (iy, ix) covering
``[ix*res, (ix+1)*res) x [iy*res, (iy+1)*res)`` (the ``ucmesl_cli.sim.world`` convention).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config, QualityConfig
from ucmesl_cli.estimation.negative_evidence import _observe_empty
from ucmesl_cli.rowsel import per_episode, selected_rows
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    DET_BEARING,
    DET_COLUMNS,
    DET_CONFIDENCE,
    DET_MODALITY,
    DET_RANGE,
    MOD_ACOUSTIC,
    MOD_CO2,
    MOD_THERMAL,
    MOD_VISUAL,
)

VICTIM_RES = 0.25
"""Cell size of the victim-likelihood grid in m (ours; the occupancy grid is 0.1 m)."""
CO2_TP = 0.6
"""CO2 true-positive rate near a victim for :meth:`VictimLikelihood.observe_empty` (ours;
Sec. 4.4 gives none; detections carry their own rate in DET_CONFIDENCE)."""
KERNEL_SIGMAS = 3.0
"""A detection touches cells within this many sigmas of its measured position (ours)."""
KERNEL_MAX = 4.0
"""... but never farther than this many metres (ours; bounds the cost of far detections)."""
NEGATIVE_WEIGHT = 0.1
"""Exponent tempering the no-detection likelihood ratio in :meth:`observe_empty` (ours)."""
STEPS_KEPT = 4096
"""At most this many no-detection log-odds steps are kept for reuse (ours)."""


def detection_positions(est_poses: np.ndarray, detections: np.ndarray) -> np.ndarray:
    """World positions of detections measured from the estimated poses.

    Args:
        est_poses: (B, 3) estimated poses.
        detections: (N, DET_COLUMNS) rows of ``SensorFrame.detections``.

    Returns:
        (N, 2) estimated world positions.
    """
    b = detections[:, DET_BATCH].astype(np.int64)
    ang = est_poses[b, 2] + detections[:, DET_BEARING]
    r = detections[:, DET_RANGE]
    out = np.empty((b.size, 2))
    out[:, 0] = est_poses[b, 0] + r * np.cos(ang)
    out[:, 1] = est_poses[b, 1] + r * np.sin(ang)
    return out


def grid_shapes(n: int, sizes: np.ndarray | Sequence, res: float) -> np.ndarray:
    """(B, 2) valid (ny, nx) per episode from (W, H) arena sizes, one or one per episode."""
    sizes = np.asarray(sizes, dtype=np.float64)
    if sizes.shape == (2,):
        sizes = np.tile(sizes, (n, 1))
    if sizes.shape != (n, 2) or np.any(sizes <= 0):
        raise ValueError(f"sizes must be (2,) or ({n}, 2) positive (W, H) in m, got {sizes.shape}")
    return np.stack([np.ceil(sizes[:, 1] / res - 1e-9), np.ceil(sizes[:, 0] / res - 1e-9)],
                    axis=1).astype(np.int64)


@njit(cache=True)
def _fuse_detections(log_odds, v, shapes, res, b_idx, px, py, ux, uy, sig_a, sig_c, gain,
                     lo, hi):  # pragma: no cover
    """Per-cell odds update for each detection (Sec. 4.4), in place on log_odds and v.

    Detection d at (px, py) along unit ray (ux, uy) with along/across sigmas touches cell i
    with weight w = exp(-0.5 (a^2/sig_a^2 + c^2/sig_c^2)) and likelihood ratio
    1 + w gain, where gain = TP / FP - 1.
    """
    for d in range(px.shape[0]):
        b = b_idx[d]
        ny, nx = shapes[b, 0], shapes[b, 1]
        half = min(KERNEL_SIGMAS * max(sig_a[d], sig_c[d]), KERNEL_MAX)
        x0 = max(int(np.floor((px[d] - half) / res)), 0)
        x1 = min(int(np.floor((px[d] + half) / res)), nx - 1)
        y0 = max(int(np.floor((py[d] - half) / res)), 0)
        y1 = min(int(np.floor((py[d] + half) / res)), ny - 1)
        for iy in range(y0, y1 + 1):
            dy = (iy + 0.5) * res - py[d]
            for ix in range(x0, x1 + 1):
                dx = (ix + 0.5) * res - px[d]
                a = dx * ux[d] + dy * uy[d]
                c = -dx * uy[d] + dy * ux[d]
                w = np.exp(-0.5 * (a * a / sig_a[d] ** 2 + c * c / sig_c[d] ** 2))
                if w < 1e-4:
                    continue
                lv = min(max(log_odds[b, iy, ix] + np.log1p(w * gain[d]), lo), hi)
                log_odds[b, iy, ix] = lv
                v[b, iy, ix] = 1.0 / (1.0 + np.exp(-lv))


@njit(cache=True)
def _detection_kernels(det, b_idx, est_poses, fp, fp_scale, pos_var, range_frac, bearing_noise,
                       floor, ang, gain, sig_a, sig_c):  # pragma: no cover
    """Per detection d of episode b: its bearing ``est[b, 2] + bearing``, its likelihood
    gain ``np.maximum(np.clip(conf, 0, 1) / np.clip(fp[m] fp_scale[b], 1e-6, 1), 1) - 1``
    (the peak likelihood ratio TP / FP, at least 1: a detection whose scaled FP rate reaches
    its TP rate carries no evidence) and kernel sigmas ``sqrt(np.maximum(k |range|, floor)^2 + pos_var[b])``: numpy's floats
    (NaN stays NaN through each clip and maximum; a zero TP's sign reaches no result)."""
    for d in range(det.shape[0]):
        b = b_idx[d]
        ang[d] = est_poses[b, 2] + det[d, DET_BEARING]
        tp = det[d, DET_CONFIDENCE]
        tp = tp if (tp >= 0.0 or tp != tp) else 0.0
        tp = tp if (tp <= 1.0 or tp != tp) else 1.0
        f = fp[int(det[d, DET_MODALITY])] * fp_scale[b]
        f = f if (f >= 1e-6 or f != f) else 1e-6
        f = f if (f <= 1.0 or f != f) else 1.0
        ratio = tp / f
        gain[d] = (ratio if (ratio >= 1.0 or ratio != ratio) else 1.0) - 1.0
        r = abs(det[d, DET_RANGE])
        extra = pos_var[b]
        a = range_frac * r
        a = a if (a >= floor or a != a) else floor
        sig_a[d] = np.sqrt(a * a + extra)
        c = bearing_noise * r
        c = c if (c >= floor or c != c) else floor
        sig_c[d] = np.sqrt(c * c + extra)


@njit(cache=True)
def _local_stats(v, shapes, res, positions, radius, prior, rows, out):  # pragma: no cover
    """Max, mean and argmax position of v over cells whose centre lies within radius.

    Writes out[b] for b in rows (out is (B, 4)): v_max, mean, peak x, peak y (the position
    itself if no cell is in range).
    """
    for i in range(rows.size):
        b = rows[i]
        ny, nx = shapes[b, 0], shapes[b, 1]
        x, y = positions[b, 0], positions[b, 1]
        x0, x1 = max(int(np.floor((x - radius) / res)), 0), min(int((x + radius) / res), nx - 1)
        y0, y1 = max(int(np.floor((y - radius) / res)), 0), min(int((y + radius) / res), ny - 1)
        vmax, total, count, pxm, pym = -1.0, 0.0, 0, x, y
        for iy in range(y0, y1 + 1):
            cy = (iy + 0.5) * res
            for ix in range(x0, x1 + 1):
                cx = (ix + 0.5) * res
                if (cx - x) ** 2 + (cy - y) ** 2 > radius * radius:
                    continue
                val = v[b, iy, ix]
                total += val
                count += 1
                if val > vmax:
                    vmax, pxm, pym = val, cx, cy
        if count == 0:
            out[b, 0], out[b, 1], out[b, 2], out[b, 3] = prior, prior, x, y
        else:
            out[b, 0], out[b, 1], out[b, 2], out[b, 3] = vmax, total / count, pxm, pym


@njit(cache=True)
def _footprint_counts(decided, det_mod, det_b, modalities, counts):  # pragma: no cover
    """counts[m, b] = 1 for the ``decided`` episodes b in which modality ``modalities[m]``
    detected nothing (no detection row of it), else 0. Returns whether any count is set."""
    n_m, n = counts.shape
    hit = np.zeros((n_m, n), dtype=np.bool_)
    for d in range(det_mod.shape[0]):
        for m in range(n_m):
            if modalities[m] == det_mod[d]:
                hit[m, det_b[d]] = True
    found = False
    for m in range(n_m):
        for b in range(n):
            c = decided[b] and not hit[m, b]
            counts[m, b] = c
            found |= c
    return found


def grow_rows(a: np.ndarray, ny: int, nx: int, fill: float = 0.0) -> np.ndarray:
    """(B, NY, NX, ...) padded grids enlarged to at least (ny, nx), new cells ``fill``."""
    if ny <= a.shape[1] and nx <= a.shape[2]:
        return a
    out = np.full((a.shape[0], max(ny, a.shape[1]), max(nx, a.shape[2]), *a.shape[3:]), fill,
                  dtype=a.dtype)
    out[:, :a.shape[1], :a.shape[2]] = a
    return out


class VictimLikelihood:
    """Per-episode victim-likelihood grids v_i (Sec. 4.4); batch on axis 0.

    Args:
        n: number of episodes B.
        sizes: (W, H) arena size in m (``World.size``), one for all or (B, 2).
        cfg: the whole config; reads ``maps`` (prior, clip, local radius) and ``detectors``.
        res: cell size in m.
    """

    def __init__(self, n: int, sizes: np.ndarray | Sequence, cfg: Config, *,
                 res: float = VICTIM_RES) -> None:
        self.n, self.res = n, float(res)
        self.shapes = grid_shapes(n, sizes, self.res)
        ny, nx = self.shapes.max(axis=0)
        self.prior = cfg.maps.victim_prior
        lo, hi = cfg.maps.victim_clip
        if not 0.0 < lo <= self.prior <= hi < 1.0:
            raise ValueError("maps.victim_clip must bracket maps.victim_prior inside (0, 1)")
        self.lo, self.hi = float(np.log(lo / (1 - lo))), float(np.log(hi / (1 - hi)))
        self.log_odds = np.full((n, ny, nx), np.log(self.prior / (1 - self.prior)))
        """(B, ny, nx) log odds of v_i."""
        self.v = np.full((n, ny, nx), self.prior)
        """(B, ny, nx) v_i; cells beyond an episode's own extent stay at the prior."""
        self.local_radius = cfg.maps.local_radius
        det = cfg.detectors
        self.tp = np.zeros(4)
        self.fp = np.zeros(4)
        self.tp[[MOD_THERMAL, MOD_ACOUSTIC, MOD_VISUAL, MOD_CO2]] = (
            det.thermal_tp, det.acoustic_tp, det.visual_tp, CO2_TP)
        self.fp[[MOD_THERMAL, MOD_ACOUSTIC, MOD_VISUAL, MOD_CO2]] = (
            det.thermal_fp, det.acoustic_fp, det.visual_fp, det.co2_fp)
        self.bearing_noise, self.range_noise_frac = det.bearing_noise, det.range_noise_frac
        self._suppressed: list[tuple[int, float, float, float]] = []
        self._steps: dict[tuple, tuple[float, float]] = {}
        """No-detection log-odds steps by (modality, FP rate, occluded factor, scan, TP)."""

    def reset_rows(self, rows: np.ndarray, sizes: np.ndarray) -> None:
        """Episodes ``rows`` start again in arenas of ``sizes`` (one (W, H) per row)."""
        rows = np.asarray(rows, dtype=np.int64)
        self.shapes[rows] = grid_shapes(rows.size, sizes, self.res)
        ny, nx = self.shapes.max(axis=0)
        prior_lo = np.log(self.prior / (1 - self.prior))
        self.log_odds = grow_rows(self.log_odds, ny, nx, prior_lo)
        self.v = grow_rows(self.v, ny, nx, self.prior)
        self.log_odds[rows] = prior_lo
        self.v[rows] = self.prior
        gone = set(rows.tolist())
        self._suppressed = [s for s in self._suppressed if s[0] not in gone]

    def suppress(self, b: int, x: float, y: float, radius: float) -> None:
        """Hold v_i at the lower clip within ``radius`` of a confirmed place of episode ``b``.

        A confirmed victim is reported: its place should stop drawing the robot (Sec. 5.4.2
        Rules 3-4), so later detections of it are not fused there (ours).
        """
        self._suppressed.append((int(b), float(x), float(y), float(radius)))
        self._apply_suppression({int(b)})

    def _apply_suppression(self, episodes: set[int]) -> None:
        for b, x, y, r in self._suppressed:
            if b not in episodes:
                continue
            ny, nx = self.shapes[b]
            x0, x1 = max(int((x - r) / self.res), 0), min(int((x + r) / self.res) + 1, nx)
            y0, y1 = max(int((y - r) / self.res), 0), min(int((y + r) / self.res) + 1, ny)
            if x1 <= x0 or y1 <= y0:
                continue
            cx = (np.arange(x0, x1) + 0.5) * self.res - x
            cy = (np.arange(y0, y1) + 0.5) * self.res - y
            inside = cx[None, :] ** 2 + cy[:, None] ** 2 <= r * r
            lo_v = 1.0 / (1.0 + np.exp(-self.lo))
            self.log_odds[b, y0:y1, x0:x1][inside] = self.lo
            self.v[b, y0:y1, x0:x1][inside] = lo_v

    def update(self, est_poses: np.ndarray, detections: np.ndarray,
               fp_scale: np.ndarray | None = None, pos_var: np.ndarray | None = None,
               positions: np.ndarray | None = None) -> None:
        """Fuse one step's detections (Sec. 4.4): v_i odds *= 1 + w_i (TP / FP - 1).

        The TP rate of a detection is its DET_CONFIDENCE, the detector's nominal detection
        probability at the measured range (``ucmesl_cli.sim.detectors``); the FP rate is the
        modality's, times ``fp_scale``. w_i is the measurement kernel at cell i (1 at the
        measured position).

        Args:
            est_poses: (B, 3) estimated poses.
            detections: (N, DET_COLUMNS) ``SensorFrame.detections``; DET_VICTIM is not read.
            fp_scale: (B,) factor on every modality's FP rate (``DegradationConfig.fp_scale``).
            pos_var: (B,) optional isotropic position variance in m^2 added to the kernel
                (e.g. ``PoseGraphSlam.trace_pp() / 2``).
            positions: the (N, 2) ``detection_positions(est_poses, detections)``, if the
                caller has them already.
        """
        if len(detections) == 0:
            return
        det = np.asarray(detections, dtype=np.float64)
        b = det[:, DET_BATCH].astype(np.int64)
        pos = detection_positions(est_poses, det) if positions is None else positions
        n_det = b.size
        ang, gain, sig_a, sig_c = (np.empty(n_det), np.empty(n_det), np.empty(n_det),
                                   np.empty(n_det))
        _detection_kernels(det, b, np.ascontiguousarray(est_poses, dtype=np.float64),
                           self.fp, per_episode(1.0 if fp_scale is None else fp_scale, self.n),
                           per_episode(0.0 if pos_var is None else pos_var, self.n),
                           float(self.range_noise_frac), float(self.bearing_noise),
                           0.5 * self.res, ang, gain, sig_a, sig_c)
        _fuse_detections(self.log_odds, self.v, self.shapes, self.res, b, pos[:, 0], pos[:, 1],
                         np.cos(ang), np.sin(ang), sig_a, sig_c, gain, self.lo, self.hi)
        if self._suppressed:
            self._apply_suppression(set(b.tolist()))

    def observe_empty(self, est_poses: np.ndarray, rows: np.ndarray, modality: int,
                      radius: float, fov: float = 2 * np.pi,
                      fp_scale: np.ndarray | float = 1.0,
                      scan: tuple[np.ndarray, np.ndarray] | None = None,
                      occluded_tp: float = 0.0) -> None:
        """Weak negative evidence: ``modality`` decided and saw nothing (ours).

        Cells within ``radius`` and ``fov`` of each pose in ``rows`` get the no-detection
        ratio (1 - TP) / (1 - FP) raised to NEGATIVE_WEIGHT. With ``scan`` only the cells the
        robot could see get it: those no farther than the range of the LiDAR ray nearest
        their bearing (plus one cell); a cell behind an obstacle or outside the scan's field
        of view gets the ratio with ``occluded_tp`` times TP instead (0: no evidence; the
        acoustic sensor, which hears through walls at a fraction of its rate, passes that
        fraction). Call it before :meth:`update` of the same step.

        Args:
            scan: optional (R,) ray angles in the robot frame (evenly spaced, increasing) and
                (B, R) ranges in m (a ray without a return reads its max range).
            occluded_tp: factor on TP for cells the scan does not show.
        """
        self.observe_empty_footprints(est_poses, [(rows, modality, radius, fov, fp_scale,
                                                   occluded_tp)], scan=scan)

    def observe_empty_footprints(self, est_poses: np.ndarray,
                                 footprints: Sequence[tuple[np.ndarray, int, float, float,
                                                            np.ndarray | float, float]],
                                 scan: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """:meth:`observe_empty` for each ``(rows, modality, radius, fov, fp_scale,
        occluded_tp)`` of ``footprints`` in turn, with one ``scan``, in one pass over the
        cells: the same log odds and v as the calls one after the other. ``fp_scale`` is one
        for all of ``rows`` or one per row: each episode gets the evidence at its own FP
        rate, whatever the other episodes of the batch."""
        n_m = len(footprints)
        counts = np.zeros((n_m, self.n), dtype=np.int64)
        radius, half_fov = np.zeros(n_m), np.zeros(n_m)
        delta, delta_occ = np.zeros((n_m, self.n)), np.zeros((n_m, self.n))
        for m, (rows, modality, rad, fov, fp_scale, occluded_tp) in enumerate(footprints):
            rows = np.asarray(rows, dtype=np.int64).reshape(-1)
            if rows.size == 0:
                continue
            scale = np.broadcast_to(np.asarray(fp_scale, dtype=np.float64), rows.shape)
            steps = {}
            for b, sc in zip(rows.tolist(), scale.tolist(), strict=True):
                if steps.setdefault(b, sc) != sc:
                    raise ValueError(f"row {b} is listed twice with different fp_scale")
            self._fill_steps(modality, occluded_tp, steps, scan is not None, delta[m],
                             delta_occ[m])
            np.add.at(counts[m], rows, 1)  # a row listed twice gets the evidence twice
            radius[m], half_fov[m] = float(rad), 0.5 * fov
        if counts.any():
            self._observe_counts(est_poses, counts, radius, half_fov, delta, delta_occ, scan)

    def observe_empty_decided(self, est_poses: np.ndarray, decided: np.ndarray,
                              detections: np.ndarray,
                              footprints: Sequence[tuple[int, float, float, float]],
                              fp_scale: np.ndarray,
                              scan: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """:meth:`observe_empty_footprints` for the ``decided`` (B,) episodes: footprint
        ``(modality, radius, fov, occluded_tp)`` for each of them in which ``modality`` has
        no row in ``detections`` (this step's), each episode at its own ``fp_scale`` (B,)."""
        n_m = len(footprints)
        det = np.asarray(detections, dtype=np.float64).reshape(-1, DET_COLUMNS)
        counts = np.empty((n_m, self.n), dtype=np.int64)
        modalities = np.array([f[0] for f in footprints], dtype=np.int64)
        scale = per_episode(fp_scale, self.n)
        if not _footprint_counts(np.ascontiguousarray(decided, dtype=np.bool_),
                                 det[:, DET_MODALITY].astype(np.int64),
                                 det[:, DET_BATCH].astype(np.int64), modalities, counts):
            return
        radius, half_fov = np.zeros(n_m), np.zeros(n_m)
        delta, delta_occ = np.zeros((n_m, self.n)), np.zeros((n_m, self.n))
        for m, (modality, rad, fov, occluded_tp) in enumerate(footprints):
            rows = np.flatnonzero(counts[m]).tolist()
            if not rows:
                continue
            self._fill_steps(modality, occluded_tp, {b: float(scale[b]) for b in rows},
                             scan is not None, delta[m], delta_occ[m])
            radius[m], half_fov[m] = float(rad), 0.5 * fov
        self._observe_counts(est_poses, counts, radius, half_fov, delta, delta_occ, scan)

    def _fill_steps(self, modality: int, occluded_tp: float, scales: dict[int, float],
                    with_scan: bool, delta: np.ndarray, delta_occ: np.ndarray) -> None:
        """``delta[b]``, ``delta_occ[b]``: the log-odds steps of a no-detection of
        ``modality`` in episode b, at that episode's FP rate ``fp * scales[b]``."""
        fp = float(self.fp[modality])
        for b, sc in scales.items():
            delta[b], delta_occ[b] = self._empty_steps(modality, fp * sc, occluded_tp,
                                                       with_scan)

    def _empty_steps(self, modality: int, fp: float, occluded_tp: float,
                     with_scan: bool) -> tuple[float, float]:
        """The log-odds steps of a no-detection of ``modality`` at FP rate ``fp``: in view,
        and (with a scan) where the scan does not show the cell."""
        key = (modality, fp, occluded_tp, with_scan, float(self.tp[modality]))
        got = self._steps.get(key)
        if got is not None:
            return got
        fp = min(max(fp, 0.0), 0.99)  # np.clip of one float (a NaN stays NaN)

        def step(tp: float, fp: float = fp) -> float:
            ratio = (1.0 - tp) / (1.0 - fp)
            return NEGATIVE_WEIGHT * float(np.log(min(max(ratio, 1e-6), 1.0)))

        d = step(self.tp[modality])
        if not with_scan:
            d_occ = d
        else:
            d_occ = step(self.tp[modality] * occluded_tp) if occluded_tp > 0 else 0.0
        if len(self._steps) >= STEPS_KEPT:
            self._steps.clear()
        self._steps[key] = (d, d_occ)
        return d, d_occ

    def _observe_counts(self, est_poses: np.ndarray, counts: np.ndarray, radius: np.ndarray,
                        half_fov: np.ndarray, delta: np.ndarray, delta_occ: np.ndarray,
                        scan: tuple[np.ndarray, np.ndarray] | None) -> None:
        if scan is None:
            ranges, a0, da = np.zeros((0, 0)), 0.0, 1.0
        else:
            angles = np.asarray(scan[0], dtype=np.float64)
            ranges = np.ascontiguousarray(scan[1], dtype=np.float64)
            if ranges.shape != (self.n, angles.size) or angles.size < 2:
                raise ValueError(f"scan ranges must be ({self.n}, R) for R >= 2 angles")
            a0, da = float(angles[0]), float(angles[1] - angles[0])
        _observe_empty(self.log_odds, self.v, self.shapes, self.res, counts,
                       np.asarray(est_poses, dtype=np.float64), radius, half_fov, delta,
                       delta_occ, ranges, a0, da, self.res, self.lo, self.hi)

    def local_stats(self, positions: np.ndarray, radius: float | None = None,
                    rows: np.ndarray | None = None,
                    out: np.ndarray | None = None) -> np.ndarray:
        """(B, 4) v_max, local mean, peak x, peak y within ``radius`` (default local_radius).

        With ``rows`` (indices) only those episodes are computed, into ``out`` (B, 4) float64,
        whose other rows are kept."""
        radius = self.local_radius if radius is None else radius
        n = positions.shape[0]
        which, out = selected_rows(n, rows, out, (n, 4), np.float64, "local_stats")
        _local_stats(self.v, self.shapes, self.res,
                     np.ascontiguousarray(positions, dtype=np.float64),  # reads x, y only
                     float(radius), self.prior, which, out)
        return out

    def v_max(self, positions: np.ndarray, radius: float = 3.0) -> np.ndarray:
        """(B,) v_t^max = max of v_i within ``radius`` of each position (Sec. 4.4)."""
        return self.local_stats(positions, radius)[:, 0]

    def local_mean(self, positions: np.ndarray, radius: float | None = None) -> np.ndarray:
        """(B,) mean v_i in the local window (Sec. 5.1 victim features)."""
        return self.local_stats(positions, radius)[:, 1]

    def peak_direction(self, est_poses: np.ndarray, radius: float | None = None) -> np.ndarray:
        """(B, 2) sin, cos of the robot-frame bearing to the local peak; zeros if flat."""
        return self.features(est_poses, radius)[:, 2:]

    def features(self, est_poses: np.ndarray, radius: float | None = None) -> np.ndarray:
        """(B, 4) the o_t victim block: v_max, local mean, sin and cos of the peak bearing.

        The direction is zero while no cell in the window rises above the prior.
        """
        stats = self.local_stats(est_poses, radius)
        bearing = np.arctan2(stats[:, 3] - est_poses[:, 1], stats[:, 2] - est_poses[:, 0])
        bearing -= est_poses[:, 2]
        flat = stats[:, 0] <= self.prior * (1 + 1e-9)
        out = np.stack([stats[:, 0], stats[:, 1], np.sin(bearing), np.cos(bearing)], axis=1)
        out[flat, 2:] = 0.0
        return out


class VictimConfirmation:
    """The confirmation rule of Sec. 5.2.2 over recent detections, per episode.

    A place is confirmed when at least ``confirm_detections`` detections from at least
    ``confirm_modalities`` distinct modalities lie within ``confirm_radius`` of the newest of
    them inside ``confirm_window`` s. Detections used are consumed; a cluster that falls within
    ``confirm_radius`` of a place already confirmed is consumed without a new confirmation.
    """

    def __init__(self, n: int, cfg: QualityConfig) -> None:
        if cfg.confirm_detections < 1 or cfg.confirm_modalities > cfg.confirm_detections:
            raise ValueError("quality.confirm_modalities must be <= confirm_detections (>= 1)")
        self.n, self.cfg = n, cfg
        self._recent: list[list[tuple[float, float, int, float]]] = [[] for _ in range(n)]
        self.confirmed: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
        """Per episode, every confirmed place (x, y, t)."""

    def reset_rows(self, rows: np.ndarray) -> None:
        """Forget the detections and confirmed places of episodes ``rows``."""
        for b in np.asarray(rows, dtype=np.int64).tolist():
            self._recent[b] = []
            self.confirmed[b] = []

    def update(self, est_poses: np.ndarray, detections: np.ndarray,
               t: float | np.ndarray, positions: np.ndarray | None = None
               ) -> list[tuple[int, float, float, float]]:
        """Add one step's detections at time ``t`` (one for all or (B,) per episode clock);
        return the places newly confirmed as (b, x, y, t). ``positions``: the (N, 2)
        ``detection_positions(est_poses, detections)``, if the caller has them already."""
        if len(detections) == 0:
            return []
        clock = np.asarray(t, dtype=np.float64)
        clock = clock.tolist() if clock.shape == (self.n,) else [float(clock)] * self.n
        det = np.asarray(detections, dtype=np.float64)
        pos = detection_positions(est_poses, det) if positions is None else positions
        cfg, r2 = self.cfg, self.cfg.confirm_radius ** 2
        new = []
        for (x, y), b, m in zip(pos.tolist(), det[:, DET_BATCH].astype(int).tolist(),
                                det[:, DET_MODALITY].astype(int).tolist(), strict=True):
            t = clock[b]
            recent = [d for d in self._recent[b] if t - d[3] <= cfg.confirm_window]
            recent.append((x, y, m, t))
            near = [d for d in recent if (d[0] - x) ** 2 + (d[1] - y) ** 2 <= r2]
            if (len(near) >= cfg.confirm_detections
                    and len({d[2] for d in near}) >= cfg.confirm_modalities):
                cx = float(np.mean([d[0] for d in near]))
                cy = float(np.mean([d[1] for d in near]))
                recent = [d for d in recent if d not in near]
                if all((px - cx) ** 2 + (py - cy) ** 2 > r2 for px, py, _ in self.confirmed[b]):
                    self.confirmed[b].append((cx, cy, t))
                    new.append((b, cx, cy, t))
            self._recent[b] = recent
        return new


def relocate(confirmed: Sequence[tuple[int, float, float, float]], est_poses: np.ndarray,
             true_poses: np.ndarray) -> list[tuple[int, float, float, float]]:
    """Confirmed places moved from the robot's map to the world, for scoring only.

    A place is kept where the robot's sensors put it relative to the robot: its offset from
    the estimated pose it was confirmed at, in that pose's frame, is applied to the true pose
    of the same step. The robot's map error then does not turn the confirmation of a real
    victim into a false one (the error shows in the pose trace and the maps instead).

    Args:
        confirmed: (b, x, y, t) places in the map frame, confirmed at this step.
        est_poses: (B, 3) estimated poses of this step.
        true_poses: (B, 3) true poses of this step.
    """
    out = []
    for b, x, y, t in confirmed:
        ex, ey, eth = est_poses[b]
        tx, ty, tth = true_poses[b]
        c, s = np.cos(tth - eth), np.sin(tth - eth)
        dx, dy = x - ex, y - ey
        out.append((b, float(tx + c * dx - s * dy), float(ty + s * dx + c * dy), t))
    return out


@dataclass
class ConfirmationMatch:
    """Ground-truth scoring of confirmed places (metrics and Q only)."""

    found_time: list[np.ndarray]
    """Per episode, (V_b,) confirmation time t_j of each true victim; NaN if never found."""
    n_false: np.ndarray
    """(B,) confirmations with no true victim within the radius."""
    n_duplicate: np.ndarray
    """(B,) confirmations near true victims that were all found already."""


def match_confirmations(confirmed: Sequence[tuple[int, float, float, float]],
                        true_victims: Sequence[np.ndarray], radius: float) -> ConfirmationMatch:
    """Match confirmed places to true victims in time order.

    A confirmation counts for the nearest unfound victim of its episode within ``radius``;
    if every victim within ``radius`` is already found it is a duplicate, and if none is
    within ``radius`` it is a false confirmation.

    Args:
        confirmed: (b, x, y, t) tuples, as returned by :meth:`VictimConfirmation.update` (the
            metrics pass them through :func:`relocate` first).
        true_victims: per episode, the (V_b, 2) true victim positions (``World.victims``).
        radius: match radius in m.
    """
    n = len(true_victims)
    found = [np.full(len(v), np.nan) for v in true_victims]
    n_false = np.zeros(n, dtype=np.int64)
    n_dup = np.zeros(n, dtype=np.int64)
    for b, x, y, t in sorted(confirmed, key=lambda c: c[3]):
        vic = np.asarray(true_victims[b], dtype=np.float64).reshape(-1, 2)
        dist = np.hypot(vic[:, 0] - x, vic[:, 1] - y)
        near = dist <= radius
        if not near.any():
            n_false[b] += 1
            continue
        free = near & np.isnan(found[b])
        if not free.any():
            n_dup[b] += 1
            continue
        found[b][np.flatnonzero(free)[np.argmin(dist[free])]] = t
    return ConfirmationMatch(found, n_false, n_dup)
