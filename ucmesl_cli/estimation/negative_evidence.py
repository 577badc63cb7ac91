"""Negative victim evidence (Sec. 4.4, ours): a modality that decided and detected nothing
lowers v_i over the cells it could have seen.

:func:`_observe_empty` is the kernel behind :meth:`VictimLikelihood.observe_empty` and
:meth:`VictimLikelihood.observe_empty_footprints` (``ucmesl_cli.estimation.victims``): the
cells of a disc and FOV around each robot, gated by the LiDAR scan, for several footprints
in one pass. Its helpers live here with it (a cached kernel compiles in the functions it
calls, and numba's cache notices a change only in the kernel's own module).
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit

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
    and in episode b the steps ``delta[m, b]`` < 0 and ``delta_occ[m, b]``), episode b
    getting footprint m ``counts[m, b]`` times: what M passes over the cells, one per
    footprint and episode, would give.

    Footprint m adds ``delta[m, b]`` to the log odds of the cells within its radius and FOV
    of the pose. With a scan (``ranges`` of shape (B, R), rays at ``a0 + k da`` in the robot
    frame), a cell gets ``delta[m, b]`` only if it lies within ``margin`` beyond the range of
    the ray nearest its bearing, else ``delta_occ[m, b]`` (0: no evidence where nothing
    could be seen); with an empty ``ranges`` every cell gets ``delta[m, b]``.

    A cell's bearing ``rel = (arctan2(dy, dx) - th + pi) mod 2 pi - pi`` decides its FOV
    tests and its ray. The kernel takes it from :func:`_fast_atan2` and runs ``arctan2``
    only where that lies within ``BEARING_GUARD`` of a decision's edge (a FOV edge, a ray
    boundary, the wrap at +-pi), so every decision is the one the exact bearing gives.
    Before any bearing, a cell whose direction's cosine to the heading lies more than
    ``BEARING_GUARD`` below cos(half_fov[m]) is outside footprint m's FOV, and with
    ``delta_occ[m, b]`` = 0 a cell beyond the longest ray (plus margin) of its direction's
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
        for m in range(n_m):
            by_octant[m] = use_scan and delta_occ[m, b] == 0.0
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
                        step = delta[m, b] if seen else delta_occ[m, b]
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
