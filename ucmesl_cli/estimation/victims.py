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
from numba import njit

from ucmesl_cli.config import Config, QualityConfig
from ucmesl_cli.rowsel import selected_rows
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    DET_BEARING,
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
    return np.stack([est_poses[b, 0] + r * np.cos(ang), est_poses[b, 1] + r * np.sin(ang)], axis=1)


def per_episode(value: np.ndarray | float, n: int) -> np.ndarray:
    """(n,) C-contiguous float64: ``value`` itself if it is one already (read only, never
    written), else one per episode as ``np.broadcast_to(value, (n,))`` gives them."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (n,) and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(np.broadcast_to(a, (n,)))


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


BEARING_GUARD = 1e-6
"""Margin in rad within which :func:`_observe_empty` decides a cell with the exact arctan2
(the fast bearing is within 2e-8 rad of it)."""


@njit(cache=True, inline="always")
def _fast_atan2(y, x):  # pragma: no cover
    """atan2(y, x) to within 2e-8 rad (Abramowitz & Stegun 4.4.49 on [0, 1], then the octant);
    NaN at the origin, where the caller takes the exact path."""
    ax, ay = abs(x), abs(y)
    if ax == 0.0 and ay == 0.0:
        return np.nan
    swap = ay > ax
    t = ax / ay if swap else ay / ax
    t2 = t * t
    p = 0.0028662257
    p = p * t2 - 0.0161657367
    p = p * t2 + 0.0429096138
    p = p * t2 - 0.0752896400
    p = p * t2 + 0.1065626393
    p = p * t2 - 0.1420889944
    p = p * t2 + 0.1999355085
    p = p * t2 - 0.3333314528
    a = t * (1.0 + p * t2)
    if swap:
        a = 0.5 * np.pi - a
    if x < 0.0:
        a = np.pi - a
    return -a if y < 0.0 else a


@njit(cache=True, inline="always")
def _mod_2pi(x):  # pragma: no cover
    """``x % (2 pi)`` as Python (and numba) compute it, bit for bit, without ``fmod`` for
    x in (-2 pi, 4 pi): there the remainder is x, x + 2 pi (rounded, as Python adds it) or
    x - 2 pi (exact, Sterbenz)."""
    w = 2.0 * np.pi
    if x == 0.0:
        return 0.0
    if 0.0 < x < w:
        return x
    if w <= x < 2.0 * w:
        return x - w
    if -w < x < 0.0:
        return x + w
    return x % w


WEDGE_MARGIN = 1e-4
"""Angle in rad by which the cone whose cells :func:`_observe_empty` visits row by row exceeds
the one its cosine pre-test passes (so no rounding can drop a cell it would pass)."""


@njit(cache=True, inline="always")
def _cell_span(x, lo_dx, hi_dx, res, first, last):  # pragma: no cover
    """First and last cell whose centre offset from ``x`` may lie in [lo_dx, hi_dx] (one cell
    more on each side), within [first, last]; finite bounds only."""
    return (max(first, int(np.floor((x + lo_dx) / res - 0.5)) - 1),
            min(last, int(np.floor((x + hi_dx) / res - 0.5)) + 1))


@njit(cache=True, inline="always")
def _octant(dx, dy):  # pragma: no cover
    """Octant k of the direction (dx, dy): its angle lies in [k pi/4, (k + 1) pi/4] (mod 2 pi;
    the origin in 0). dx and dy are never -0.0 (differences of a cell centre and a pose)."""
    wide = abs(dx) >= abs(dy)
    if dy >= 0.0:
        if dx >= 0.0:
            return 0 if wide else 1
        return 3 if wide else 2
    if dx >= 0.0:
        return 7 if wide else 6
    return 4 if wide else 5


@njit(cache=True)
def _octant_reach(ranges, b, th, a0, da, margin, out):  # pragma: no cover
    """``out[k]``: the squared reach (see :func:`_observe_empty`) over the rays that a cell in
    octant k can pick (its bearing's arc, 1e-5 rad and one ray wider), -1 when none can."""
    n_rays = ranges.shape[1]
    w = 2.0 * np.pi
    pad = 1e-5
    for k in range(8):
        base = _mod_2pi(k * 0.25 * np.pi - th + np.pi) - np.pi
        top = -np.inf
        for shift in (-w, 0.0, w):
            lo_r = max(base + shift - pad, -np.pi - pad)
            hi_r = min(base + 0.25 * np.pi + shift + pad, np.pi + pad)
            if not lo_r <= hi_r:
                continue
            t0 = np.floor((lo_r - a0) / da + 0.5)
            t1 = np.floor((hi_r - a0) / da + 0.5)
            j0 = max(int(min(t0, t1)) - 1, 0)
            j1 = min(int(max(t0, t1)) + 1, n_rays - 1)
            for j in range(j0, j1 + 1):
                r = ranges[b, j]
                if r != r:
                    top = np.inf
                    break
                top = max(top, r)
        out[k] = _reach_sq(top, margin)


@njit(cache=True, inline="always")
def _reach_sq(r_top, margin):  # pragma: no cover
    """A squared distance beyond which no cell is within ``margin`` of a ray of range at most
    ``r_top`` (-1: none is, inf: no bound)."""
    reach = r_top + margin
    if reach < 0.0:
        return -1.0
    if reach < np.inf:
        # d > reach exactly when sqrt(d_sq) > reach, up to rounding: keep a margin.
        return (reach * (1.0 + 1e-9) + 1e-9) ** 2
    return np.inf


@njit(cache=True, inline="always")
def _octant_spans(x, dy, w, res, c0, c1, oct_sq, spans):  # pragma: no cover
    """The cells of [c0, c1] on the row at ``dy`` that may lie within the reach of their
    octant (``oct_sq``), as at most four increasing, disjoint spans in ``spans``; returns how
    many. The row crosses the octants at dx = -|dy|, 0 and |dy|; in each piece a cell within
    reach has dx^2 <= oct_sq - dy^2 (one cell more on each side)."""
    ady = abs(dy)
    dy2 = dy * dy
    n = 0
    first = c0
    for p in range(4):
        if dy >= 0.0:
            k = 3 - p
        else:
            k = 4 + p
        q = oct_sq[k] - dy2
        if not q >= 0.0:
            continue  # d_sq >= dy^2 > the octant's reach for every cell of the piece
        wk = np.sqrt(q) * (1.0 + 1e-9) + 1e-9
        lo_dx = -w if p == 0 else (-ady if p == 1 else (0.0 if p == 2 else ady))
        hi_dx = -ady if p == 0 else (0.0 if p == 1 else (ady if p == 2 else w))
        lo_dx = max(lo_dx, -wk)
        hi_dx = min(hi_dx, wk)
        if not lo_dx <= hi_dx:
            continue
        a, z = _cell_span(x, lo_dx, hi_dx, res, first, c1)
        if a > z:
            continue
        spans[n, 0], spans[n, 1] = a, z
        n += 1
        first = z + 1
    return n


@njit(cache=True)
def _observe_empty(log_odds, v, shapes, res, counts, poses, radius, half_fov, delta, delta_occ,
                   ranges, a0, da, margin, lo, hi):  # pragma: no cover
    """Negative evidence of M modalities in turn (footprint m: ``radius[m]``, ``half_fov[m]``,
    ``delta[m]`` < 0 and ``delta_occ[m]``), episode b getting footprint m ``counts[m, b]``
    times: what M passes over the cells, one per footprint and episode, would give.

    Footprint m adds ``delta[m]`` to the log odds of the cells within its radius and FOV of
    the pose. With a scan (``ranges`` of shape (B, R), rays at ``a0 + k da`` in the robot
    frame), a cell gets ``delta[m]`` only if it lies within ``margin`` beyond the range of
    the ray nearest its bearing, else ``delta_occ[m]`` (0: no evidence where nothing could
    be seen); with an empty ``ranges`` every cell gets ``delta[m]``.

    A cell's bearing ``rel = (arctan2(dy, dx) - th + pi) mod 2 pi - pi`` decides its FOV
    tests and its ray. The kernel takes it from :func:`_fast_atan2` and runs ``arctan2``
    only where that lies within ``BEARING_GUARD`` of a decision's edge (a FOV edge, a ray
    boundary, the wrap at +-pi), so every decision is the one the exact bearing gives.
    Before any bearing, a cell whose direction's cosine to the heading lies more than
    ``BEARING_GUARD`` below cos(half_fov[m]) is outside footprint m's FOV, and with
    ``delta_occ[m]`` = 0 a cell beyond the longest ray (plus margin) of its direction's
    octant gets nothing from m whatever its bearing. A full-circle FOV (>= pi) passes every
    cell.

    Every cell is visited once per episode: its bearing and ray are found once and its
    footprints applied in order (each cell's log odds depend on its own updates only, so
    this is the order of M separate passes). Each row of the grid is visited only over the
    cells that may lie in some footprint's disc (within reach) and, when every footprint is
    narrower than a half plane, in the cone ``WEDGE_MARGIN`` wider than the widest cosine
    test (one cell more on each side); every test above still runs on each visited cell.
    Equal log odds give equal v, so v is computed once per run of equal values.
    """
    n_m = counts.shape[0]
    n_rays = ranges.shape[1]
    use_scan = n_rays > 0 and ranges.shape[0] > 0
    guard = BEARING_GUARD
    inv_da = 1.0 / da
    full = np.empty(n_m, dtype=np.bool_)
    cos_edge = np.empty(n_m)
    hw = np.empty(n_m)  # the half width of the cone visited for m (pi: no cone)
    by_octant = np.empty(n_m, dtype=np.bool_)
    for m in range(n_m):
        full[m] = half_fov[m] >= np.pi
        cos_edge[m] = np.cos(half_fov[m]) - guard
        hw[m] = np.pi
        if not full[m] and cos_edge[m] > -1.0:
            hw[m] = np.arccos(cos_edge[m]) + WEDGE_MARGIN
        by_octant[m] = use_scan and delta_occ[m] == 0.0
    oct_sq = np.empty(8)
    oct_any = np.empty(8)
    lim_sq = np.empty(n_m)
    ok = np.empty(n_m, dtype=np.bool_)
    spans = np.empty((4, 2), dtype=np.int64)
    last_lv, last_v = np.nan, np.nan
    for b in range(counts.shape[1]):
        chosen = False
        for m in range(n_m):
            chosen = chosen or counts[m, b] > 0
        if not chosen:
            continue
        ny, nx = shapes[b, 0], shapes[b, 1]
        x, y, th = poses[b, 0], poses[b, 1], poses[b, 2]
        hx, hy = np.cos(th), np.sin(th)
        # Beyond every ray's range + margin no cell can get delta: with delta_occ = 0, skip.
        reach_sq = np.inf
        if use_scan:
            r_top = -np.inf
            for j in range(n_rays):
                r = ranges[b, j]
                if r != r:
                    r_top = np.inf
                    break
                r_top = max(r_top, r)
            reach_sq = _reach_sq(r_top, margin)
            _octant_reach(ranges, b, th, a0, da, margin, oct_sq)
        # The union of the footprints' boxes, discs (within reach) and cones.
        x0, x1, y0, y1 = nx, -1, ny, -1
        r_sq = -1.0
        cone = 0.0
        oct_any[:] = -1.0
        for m in range(n_m):
            if counts[m, b] == 0:
                continue
            rad = radius[m]
            x0 = min(x0, max(int((x - rad) / res), 0))
            x1 = max(x1, min(int((x + rad) / res), nx - 1))
            y0 = min(y0, max(int((y - rad) / res), 0))
            y1 = max(y1, min(int((y + rad) / res), ny - 1))
            lim_sq[m] = min(rad * rad, reach_sq) if by_octant[m] else rad * rad
            r_sq = max(r_sq, lim_sq[m])
            cone = max(cone, hw[m])
            for k in range(8):
                oct_any[k] = max(oct_any[k], min(lim_sq[m], oct_sq[k]) if by_octant[m]
                                 else lim_sq[m])
        if not r_sq >= 0.0:
            continue  # every cell is beyond
        wedge = cone < 0.5 * np.pi - 1e-3  # a convex cone: two half planes
        e1x, e1y = np.cos(th - cone), np.sin(th - cone)
        e2x, e2y = np.cos(th + cone), np.sin(th + cone)
        for iy in range(y0, y1 + 1):
            dy = (iy + 0.5) * res - y
            w2 = r_sq - dy * dy
            if w2 < 0.0:
                continue  # d_sq >= dy * dy > r_sq for every cell of the row
            w = np.sqrt(w2) * (1.0 + 1e-9) + 1e-9
            c0, c1 = _cell_span(x, -w, w, res, x0, x1)
            if wedge:
                # The cone between the edges e1 (clockwise) and e2: cross(e1, d) >= 0 and
                # cross(d, e2) >= 0, each a half line of dx on this row.
                lo_dx, hi_dx = -w, w
                if e1y > 0.0:
                    hi_dx = min(hi_dx, e1x * dy / e1y)
                elif e1y < 0.0:
                    lo_dx = max(lo_dx, e1x * dy / e1y)
                elif e1x * dy < 0.0:
                    continue
                if e2y > 0.0:
                    lo_dx = max(lo_dx, e2x * dy / e2y)
                elif e2y < 0.0:
                    hi_dx = min(hi_dx, e2x * dy / e2y)
                elif e2x * dy > 0.0:
                    continue
                if not lo_dx <= hi_dx:
                    continue
                c0, c1 = _cell_span(x, lo_dx, hi_dx, res, c0, c1)
            n_sp = _octant_spans(x, dy, w, res, c0, c1, oct_any, spans)
            for sp in range(n_sp):
                for ix in range(spans[sp, 0], spans[sp, 1] + 1):
                    dx = (ix + 0.5) * res - x
                    d_sq = dx * dx + dy * dy
                    dist = np.sqrt(d_sq)
                    along = dx * hx + dy * hy
                    octant = _octant(dx, dy)
                    some = False
                    for m in range(n_m):
                        ok[m] = (counts[m, b] > 0 and not d_sq > radius[m] * radius[m]
                                 and not (by_octant[m] and (d_sq > reach_sq
                                                            or d_sq > oct_sq[octant]))
                                 and (full[m] or not along < cos_edge[m] * dist))
                        some = some or ok[m]
                    if not some:
                        continue
                    rel = _mod_2pi(_fast_atan2(dy, dx) - th + np.pi) - np.pi
                    exact = not (np.pi - abs(rel) > guard)  # NaN or near the wrap
                    for m in range(n_m):
                        if (not exact and ok[m] and not full[m]
                                and abs(abs(rel) - half_fov[m]) <= guard):
                            exact = True
                    t = 0.0
                    if not exact and use_scan:
                        t = (rel - a0) * inv_da + 0.5  # within the guard of the exact quotient
                        if abs(t - np.floor(t + 0.5)) * abs(da) <= guard:
                            exact = True
                    if exact:
                        rel = _mod_2pi(np.arctan2(dy, dx) - th + np.pi) - np.pi
                        t = (rel - a0) / da + 0.5
                    seen = True
                    if use_scan:
                        ray = int(np.floor(t))
                        seen = not (ray < 0 or ray >= n_rays or dist > ranges[b, ray] + margin)
                    lv = log_odds[b, iy, ix]
                    changed = False
                    for m in range(n_m):
                        if not ok[m] or (not full[m] and abs(rel) > half_fov[m]):
                            continue
                        step = delta[m] if seen else delta_occ[m]
                        if step == 0.0:
                            continue
                        for _ in range(counts[m, b]):
                            lv = min(max(lv + step, lo), hi)
                        changed = True
                    if not changed:
                        continue
                    log_odds[b, iy, ix] = lv
                    if lv != last_lv:
                        last_lv, last_v = lv, 1.0 / (1.0 + np.exp(-lv))
                    v[b, iy, ix] = last_v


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

    def likelihood_ratio(self, modality: np.ndarray, tp: np.ndarray,
                         fp_scale: np.ndarray | float = 1.0) -> np.ndarray:
        """Peak likelihood ratio TP / FP of detections of ``modality``; at least 1.

        A detection whose scaled FP rate reaches its TP rate carries no evidence.
        """
        fp = np.clip(self.fp[modality] * fp_scale, 1e-6, 1.0)
        return np.maximum(np.asarray(tp) / fp, 1.0)

    def update(self, est_poses: np.ndarray, detections: np.ndarray,
               fp_scale: np.ndarray | None = None, pos_var: np.ndarray | None = None) -> None:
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
        """
        if len(detections) == 0:
            return
        det = np.asarray(detections, dtype=np.float64)
        b = det[:, DET_BATCH].astype(np.int64)
        mod = det[:, DET_MODALITY].astype(np.int64)
        scale = 1.0 if fp_scale is None else np.asarray(fp_scale, dtype=np.float64)[b]
        tp = np.clip(det[:, DET_CONFIDENCE], 0.0, 1.0)
        gain = self.likelihood_ratio(mod, tp, scale) - 1.0
        pos = detection_positions(est_poses, det)
        ang = est_poses[b, 2] + det[:, DET_BEARING]
        r = np.abs(det[:, DET_RANGE])
        extra = 0.0 if pos_var is None else np.asarray(pos_var, dtype=np.float64)[b]
        floor = 0.5 * self.res
        sig_a = np.sqrt(np.maximum(self.range_noise_frac * r, floor) ** 2 + extra)
        sig_c = np.sqrt(np.maximum(self.bearing_noise * r, floor) ** 2 + extra)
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
        cells: the same log odds and v as the calls one after the other."""
        n_m = len(footprints)
        counts = np.zeros((n_m, self.n), dtype=np.int64)
        radius, half_fov = np.zeros(n_m), np.zeros(n_m)
        delta, delta_occ = np.zeros(n_m), np.zeros(n_m)
        for m, (rows, modality, rad, fov, fp_scale, occluded_tp) in enumerate(footprints):
            rows = np.asarray(rows, dtype=np.int64)
            if rows.size == 0:
                continue
            fp = float(self.fp[modality] * np.mean(fp_scale))
            fp = min(max(fp, 0.0), 0.99)  # np.clip of one float (a NaN stays NaN)

            def step(tp: float, fp: float = fp) -> float:
                ratio = (1.0 - tp) / (1.0 - fp)
                return NEGATIVE_WEIGHT * float(np.log(min(max(ratio, 1e-6), 1.0)))

            delta[m] = step(self.tp[modality])
            if scan is None:
                delta_occ[m] = delta[m]
            else:
                delta_occ[m] = (step(self.tp[modality] * occluded_tp) if occluded_tp > 0
                                else 0.0)
            np.add.at(counts[m], rows, 1)  # a row listed twice gets the evidence twice
            radius[m], half_fov[m] = float(rad), 0.5 * fov
        if not counts.any():
            return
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
                     np.ascontiguousarray(positions[:, :2], dtype=np.float64),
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
               t: float | np.ndarray) -> list[tuple[int, float, float, float]]:
        """Add one step's detections at time ``t`` (one for all or (B,) per episode clock);
        return the places newly confirmed as (b, x, y, t)."""
        if len(detections) == 0:
            return []
        clock = np.broadcast_to(np.asarray(t, dtype=np.float64), (self.n,)).tolist()
        det = np.asarray(detections, dtype=np.float64)
        pos = detection_positions(est_poses, det)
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
