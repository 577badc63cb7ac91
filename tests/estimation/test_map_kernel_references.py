"""The occupancy integration and negative victim evidence kernels give, bit for bit, what
their straightforward forms gave before they learnt to skip work.

The references are those forms verbatim (every cell of a ray's walk updated through all its
arrays; every cell of a disc's bounding box tested): the kernels now leave saturated cells
alone and visit only the cells of a disc's rows, cone and octants that can be updated, and
must still update the same cells to the same bits, with every running sum in its order.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation import negative_evidence as ne
from ucmesl_cli.estimation import occupancy
from ucmesl_cli.estimation import victims as vm
from ucmesl_cli.estimation.entropy import lookup_linear
from ucmesl_cli.sim.raster import dda_start


@njit(inline="always")
def _touch_before(logodds_, cell_h, free, block_gain, block_occ, b, iy, ix, delta, clamp, l_hi, l_lo,
           h_table, g_table, lo, scale):
    l_old = logodds_[b, iy, ix]
    l_new = np.float32(l_old + delta)
    if l_new > clamp:
        l_new = np.float32(clamp)
    elif l_new < -clamp:
        l_new = np.float32(-clamp)
    h_old = cell_h[b, iy, ix]
    h_new = np.float32(lookup_linear(h_table, lo, scale, l_new))
    logodds_[b, iy, ix] = l_new
    cell_h[b, iy, ix] = h_new
    by = iy // occupancy.GAIN_BLOCK
    bx = ix // occupancy.GAIN_BLOCK
    block_gain[b, by, bx] += np.float32(lookup_linear(g_table, lo, scale, l_new)
                                        - lookup_linear(g_table, lo, scale, l_old))
    block_occ[b, by, bx] += (1 if l_new > l_hi else 0) - (1 if l_old > l_hi else 0)
    k_old = 1 if (l_old > l_hi or l_old < l_lo) else 0
    k_new = 1 if (l_new > l_hi or l_new < l_lo) else 0
    dk = k_new - k_old
    dkf = dk if free[b, iy, ix] else 0
    return np.float64(h_new) - np.float64(h_old), dk, dkf


@njit
def _integrate_before(logodds_, cell_h, stamp, free, block_gain, block_occ, shapes, poses,
                      angles, ranges, missing, max_range, active, stride, scan_id, res, l_occ,
                      l_free, clamp, l_hi, l_lo, h_table, g_table, lo, scale, h_sum, n_known,
                      n_known_free, lines, observable, obs_sum, seg_h):
    n_b = poses.shape[0]
    n_r = angles.shape[0]
    nxp = cell_h.shape[2]
    has_obs = observable.shape[0] > 0
    for b in range(n_b):
        if not active[b]:
            continue
        ny = shapes[b, 0]
        nx = shapes[b, 1]
        sid = scan_id[b]
        offset = sid % stride
        px = poses[b, 0] / res
        py = poses[b, 1] / res
        r_max = max_range[b]
        dh = 0.0
        dho = 0.0
        dk = 0
        dkf = 0
        # Pass 1: returns, so that pass 2 cannot clear a cell that a return marks this scan.
        for r in range(offset, n_r, stride):
            d = ranges[b, r]
            if missing[b, r] or not d < r_max:
                continue
            if d < 0.0:
                d = 0.0
            a = poses[b, 2] + angles[r]
            ix = int(math.floor(px + d * math.cos(a) / res))
            iy = int(math.floor(py + d * math.sin(a) / res))
            if ix < 0 or iy < 0 or ix >= nx or iy >= ny or stamp[b, iy, ix] == sid:
                continue
            stamp[b, iy, ix] = sid
            lines[b, (iy * nxp + ix) // occupancy.LEAF] = True
            h, k, kf = _touch_before(logodds_, cell_h, free, block_gain, block_occ, b, iy, ix, l_occ,
                              clamp, l_hi, l_lo, h_table, g_table, lo, scale)
            dh += h
            seg_h[b, iy, ix // occupancy.SEG] += h
            if has_obs and observable[b, iy, ix]:
                dho += h
            dk += k
            dkf += kf
        # Pass 2: free space along each ray (Amanatides-Woo grid walk, t in cell units).
        for r in range(offset, n_r, stride):
            d = ranges[b, r]
            if missing[b, r] or d != d:
                continue
            hit = d < r_max
            if not hit:
                d = r_max
            if d < 0.0:
                d = 0.0
            t_end = d / res
            a = poses[b, 2] + angles[r]
            cx = math.cos(a)
            cy = math.sin(a)
            ix = int(math.floor(px))
            iy = int(math.floor(py))
            sx, tx, dtx, sy, ty, dty = dda_start(px, py, cx, cy)
            while 0 <= ix < nx and 0 <= iy < ny:
                last = min(tx, ty) >= t_end
                if last and hit:
                    break
                if stamp[b, iy, ix] != sid:
                    stamp[b, iy, ix] = sid
                    lines[b, (iy * nxp + ix) // occupancy.LEAF] = True
                    h, k, kf = _touch_before(logodds_, cell_h, free, block_gain, block_occ, b, iy,
                                      ix, l_free, clamp, l_hi, l_lo, h_table, g_table, lo,
                                      scale)
                    dh += h
                    seg_h[b, iy, ix // occupancy.SEG] += h
                    if has_obs and observable[b, iy, ix]:
                        dho += h
                    dk += k
                    dkf += kf
                if last:
                    break
                if tx < ty:
                    ix += sx
                    tx += dtx
                else:
                    iy += sy
                    ty += dty
        h_sum[b] += dh
        obs_sum[b] += dho
        n_known[b] += dk
        n_known_free[b] += dkf


@njit
def _observe_empty_before(log_odds, v, shapes, res, rows, poses, radius, half_fov, delta, delta_occ,
                   ranges, a0, da, margin, lo, hi):
    n_rays = ranges.shape[1]
    use_scan = n_rays > 0 and ranges.shape[0] > 0
    full_circle = half_fov >= np.pi
    guard = ne.BEARING_GUARD
    cos_edge = np.cos(half_fov) - guard
    inv_da = 1.0 / da
    last_lv, last_v = np.nan, np.nan
    for k in range(rows.shape[0]):
        b = rows[k]
        ny, nx = shapes[b, 0], shapes[b, 1]
        x, y, th = poses[b, 0], poses[b, 1], poses[b, 2]
        hx, hy = np.cos(th), np.sin(th)
        x0, x1 = max(int((x - radius) / res), 0), min(int((x + radius) / res), nx - 1)
        y0, y1 = max(int((y - radius) / res), 0), min(int((y + radius) / res), ny - 1)
        # Beyond every ray's range + margin no cell can get delta: with delta_occ = 0, skip.
        reach_sq = np.inf
        if use_scan and delta_occ == 0.0:
            r_top = -np.inf
            for j in range(n_rays):
                r = ranges[b, j]
                if r != r:
                    r_top = np.inf
                    break
                r_top = max(r_top, r)
            reach = r_top + margin
            if reach < 0.0:
                reach_sq = -1.0
            elif reach < np.inf:
                # d > reach exactly when sqrt(d_sq) > reach, up to rounding: keep a margin.
                reach_sq = (reach * (1.0 + 1e-9) + 1e-9) ** 2
        for iy in range(y0, y1 + 1):
            dy = (iy + 0.5) * res - y
            for ix in range(x0, x1 + 1):
                dx = (ix + 0.5) * res - x
                d_sq = dx * dx + dy * dy
                if d_sq > radius * radius or d_sq > reach_sq:
                    continue
                if not full_circle and dx * hx + dy * hy < cos_edge * np.sqrt(d_sq):
                    continue  # clearly outside the FOV
                rel = ne._mod_2pi(ne._fast_atan2(dy, dx) - th + np.pi) - np.pi
                exact = not (np.pi - abs(rel) > guard)  # NaN or near the wrap
                if not exact and not full_circle and abs(abs(rel) - half_fov) <= guard:
                    exact = True
                t = 0.0
                if not exact and use_scan:
                    t = (rel - a0) * inv_da + 0.5  # within the guard of the exact quotient
                    if abs(t - np.floor(t + 0.5)) * abs(da) <= guard:
                        exact = True
                if exact:
                    rel = ne._mod_2pi(np.arctan2(dy, dx) - th + np.pi) - np.pi
                    t = (rel - a0) / da + 0.5
                if not full_circle and abs(rel) > half_fov:
                    continue
                step = delta
                if use_scan:
                    ray = int(np.floor(t))
                    if ray < 0 or ray >= n_rays or np.sqrt(d_sq) > ranges[b, ray] + margin:
                        step = delta_occ
                if step == 0.0:
                    continue
                lv = min(max(log_odds[b, iy, ix] + step, lo), hi)
                log_odds[b, iy, ix] = lv
                if lv != last_lv:
                    last_lv, last_v = lv, 1.0 / (1.0 + np.exp(-lv))
                v[b, iy, ix] = last_v


# ---------------------------------------------------------------------- occupancy integration
_STATE = ("logodds", "cell_h", "stamp", "block_gain", "block_occ", "h_sum", "n_known",
          "n_known_free", "_obs_sum", "seg_h")


def _grid(rng, shapes, observable):
    cfg = MapConfig()
    free = [rng.random(s) < 0.6 for s in shapes]
    obs = [rng.random(s) < 0.8 for s in shapes] if observable else None
    grid = occupancy.OccupancyGrid(len(shapes), shapes, cfg, free_masks=free, observable=obs)
    # A loaded map: saturated cells at both clamps and arbitrary log odds, then recomputed.
    for b, (ny, nx) in enumerate(shapes):
        lv = rng.uniform(-6.0, 6.0, (ny, nx)).astype(np.float32)
        lv[rng.random((ny, nx)) < 0.3] = 0.0
        grid.logodds[b, :ny, :nx] = lv
        grid.recompute(b)
    return grid


def _scan(rng, grid, n_rays, max_range):
    n = grid.n
    ny, nx = grid.shapes.max(axis=0)
    poses = np.column_stack([rng.uniform(-0.3, nx * grid.res + 0.3, n),
                             rng.uniform(-0.3, ny * grid.res + 0.3, n),
                             rng.uniform(-4.0, 4.0, n)])
    poses[0, :2] = [0.0, 0.0]  # a corner
    if n > 1:
        poses[1] = [(nx - 0.5) * grid.res, 2.5 * grid.res, 0.0]  # border, along an axis
    angles = np.linspace(-np.pi / 2, np.pi / 2, n_rays)
    ranges = rng.uniform(-0.2, max_range * 1.3, (n, n_rays))
    ranges[rng.random(ranges.shape) < 0.05] = np.inf
    ranges[rng.random(ranges.shape) < 0.05] = np.nan
    ranges[rng.random(ranges.shape) < 0.05] = 0.0
    missing = rng.random(ranges.shape) < 0.1
    return poses, angles, ranges, missing


def _integrate_plain(grid, poses, angles, ranges, missing, max_range, active, stride):
    g = grid
    lines = np.zeros(g._lines.shape, dtype=bool)
    g.scan_id[active] += 1
    _integrate_before(
        g.logodds, g.cell_h, g.stamp, g.free, g.block_gain, g.block_occ, g.shapes, poses,
        angles, ranges, missing, np.full(g.n, max_range), active, stride, g.scan_id, g.res,
        g.l_occ, g.l_free, g.clamp, g.l_hi, g.l_lo, g._h_table, g._g_table, g._lo, g._scale,
        g.h_sum, g.n_known, g.n_known_free, lines,
        occupancy._NO_MASK if g.observable is None else g.observable, g._obs_sum, g.seg_h)
    return lines


@pytest.mark.parametrize("seed,shapes,observable,stride", [
    (0, [(60, 50), (40, 70), (60, 50)], True, 3),
    (1, [(33, 41)], False, 1),
    (2, [(50, 50), (20, 35), (64, 48), (50, 50)], False, 3),
    (3, [(45, 60), (45, 60)], True, 2),
])
def test_integration_matches_the_full_update_of_every_walked_cell(seed, shapes, observable,
                                                                   stride):
    rng = np.random.default_rng(seed)
    grid = _grid(rng, shapes, observable)
    plain = _grid(np.random.default_rng(seed), shapes, observable)
    # An entropy that disagrees with its log odds (written behind the grid's back): the
    # kernel must still rewrite it, as the full update did.
    grid.cell_h[0, 3, :] += np.float32(0.01)
    plain.cell_h[0, 3, :] += np.float32(0.01)
    max_range = 3.0
    n_changed = n_saturated = 0
    for _ in range(12):
        poses, angles, ranges, missing = _scan(rng, grid, 41, max_range)
        if rng.random() < 0.5:  # the same place again: most cells are now saturated
            poses[:, :2] = np.clip(poses[:, :2], 1.0, 2.0)
        active = rng.random(grid.n) < 0.8
        active[0] = True
        before = grid.logodds.copy()
        old_lines = plain._lines | _integrate_plain(plain, poses, angles, ranges, missing,
                                                    max_range, active, stride)
        grid.integrate(poses, angles, ranges, missing, max_range, active=active,
                       ray_stride=stride)
        for name in _STATE:
            np.testing.assert_array_equal(getattr(grid, name), getattr(plain, name),
                                          err_msg=name, strict=True)
            assert getattr(grid, name).tobytes() == getattr(plain, name).tobytes(), name
        # Flags only where an entropy changed, and every such place still flagged.
        assert not (grid._lines & ~old_lines).any()
        flat_old = before.reshape(grid.n, -1)
        flat_new = grid.logodds.reshape(grid.n, -1)
        touched = (grid.stamp == grid.scan_id[:, None, None]).reshape(grid.n, -1)
        changed = flat_new != flat_old
        for b in range(grid.n):
            runs = np.unique(np.flatnonzero(changed[b]) // occupancy.LEAF)
            assert grid._lines[b, runs].all()
        n_changed += int(changed[active].sum())
        n_saturated += int((touched & ~changed)[active].sum())
        plain._lines[:] = grid._lines  # both start the next scan from the same flags
    assert n_changed > 0 and n_saturated > 0


def test_integration_of_one_episode_with_no_usable_ray_changes_nothing():
    grid = _grid(np.random.default_rng(5), [(20, 20)], True)
    state = {name: getattr(grid, name).copy() for name in _STATE}
    ranges = np.array([[np.nan, np.nan, np.nan]])
    grid.integrate(np.array([[1.0, 1.0, 0.0]]), np.array([-0.1, 0.0, 0.1]), ranges,
                   np.array([[False, True, False]]), 2.0, ray_stride=1)
    for name in _STATE:
        np.testing.assert_array_equal(getattr(grid, name), state[name], strict=True)
    assert not grid._lines.any()


# ------------------------------------------------------------ negative victim evidence
def _victim_case(rng, n, ny, nx, res):
    shapes = np.array([[ny, nx]] * n, dtype=np.int64)
    shapes[-1] = [max(ny // 2, 1), max(nx - 7, 1)]
    log_odds = rng.uniform(-4, 4, (n, ny, nx))
    log_odds[rng.random(log_odds.shape) < 0.3] = -3.9  # runs of the lower clip
    v = 1.0 / (1.0 + np.exp(-log_odds))
    poses = np.column_stack([rng.uniform(-1.0, nx * res + 1.0, n),
                             rng.uniform(-1.0, ny * res + 1.0, n),
                             rng.uniform(-10, 10, n)])
    # On cell centres and corners, at the border, with headings along the axes, diagonals
    # and octant edges.
    special = [((10 + 0.5) * res, (12 + 0.5) * res, 0.0), (20 * res, 30 * res, np.pi / 4),
               (0.0, 0.0, np.pi / 2), ((nx - 0.5) * res, (ny - 0.5) * res, -np.pi),
               (5 * res, (ny - 2) * res, np.pi), ((nx // 2) * res, 0.5 * res, -np.pi / 2),
               (3.3, 4.1, 3 * np.pi / 4), (2.0, 2.0, -np.pi / 4), (1.0, 7.0, 1e-12)]
    for i, p in enumerate(special[:n]):
        poses[i] = p
    return shapes, log_odds, v, poses


def _observe_empty_rows(log_odds, v, shapes, res, rows, poses, radius, half_fov, delta,
                        delta_occ, ranges, a0, da, margin, lo, hi):
    """The kernel with one footprint over ``rows``, as ``VictimLikelihood.observe_empty``
    calls it."""
    _observe_empty_many(log_odds, v, shapes, res, [(rows, radius, half_fov, delta, delta_occ)],
                        poses, ranges, a0, da, margin, lo, hi)


def _observe_empty_many(log_odds, v, shapes, res, footprints, poses, ranges, a0, da, margin,
                        lo, hi):
    counts = np.zeros((len(footprints), log_odds.shape[0]), dtype=np.int64)
    for m, fp in enumerate(footprints):
        np.add.at(counts[m], fp[0], 1)
    radius, half_fov, delta, delta_occ = (np.array([fp[i] for fp in footprints], dtype=float)
                                          for i in range(1, 5))
    n = log_odds.shape[0]
    delta, delta_occ = (np.repeat(d[:, None], n, axis=1) for d in (delta, delta_occ))
    ne._observe_empty(log_odds, v, shapes, res, counts, poses, radius, half_fov, delta,
                      delta_occ, ranges, a0, da, margin, lo, hi)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("fov,delta_occ", [
    (2 * np.pi, 0.0), (2 * np.pi, -0.02), (np.deg2rad(60.0), 0.0), (np.deg2rad(90.0), 0.0),
    (np.deg2rad(90.0), -0.05), (np.deg2rad(1.0), 0.0), (np.deg2rad(178.0), 0.0),
    (np.pi, 0.0), (np.deg2rad(200.0), 0.0),
])
def test_observe_empty_matches_the_bounding_box_kernel(seed, fov, delta_occ):
    rng = np.random.default_rng(300 + seed)
    n, ny, nx, res = 12, 70, 64, 0.25
    shapes, log_odds, v, poses = _victim_case(rng, n, ny, nx, res)
    n_rays = 180
    angles = np.deg2rad(np.arange(n_rays) - 89.5)
    if seed == 2:
        angles = angles[::-1].copy()  # decreasing ray angles: a negative spacing
    ranges = rng.uniform(0.0, 7.0, (n, n_rays))
    ranges[rng.random((n, n_rays)) < 0.2] = 8.0
    ranges[2] = 1.0  # every ray short
    ranges[3, ::9] = np.inf
    ranges[4, 17] = np.nan
    ranges[5, :90] = 0.0  # blind on one side
    ranges[6] = -0.5  # negative ranges: no cell is in reach
    rows = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11], dtype=np.int64)
    a0, da = float(angles[0]), float(angles[1] - angles[0])
    for radius in (8.0, 2.92, 0.1):
        args = (shapes, res, rows, poses, radius, 0.5 * fov, -0.3, delta_occ, ranges, a0, da,
                res, -3.9, 3.9)
        lo_k, v_k = log_odds.copy(), v.copy()
        lo_r, v_r = log_odds.copy(), v.copy()
        _observe_empty_rows(lo_k, v_k, *args)
        _observe_empty_before(lo_r, v_r, *args)
        if radius > 1.0:
            assert (lo_k != log_odds).any()
        assert lo_k.tobytes() == lo_r.tobytes()
        assert v_k.tobytes() == v_r.tobytes()


@pytest.mark.parametrize("fov", [2 * np.pi, np.deg2rad(60.0), np.deg2rad(1.0)])
def test_observe_empty_without_a_scan_matches_the_bounding_box_kernel(fov):
    rng = np.random.default_rng(11)
    shapes, log_odds, v, poses = _victim_case(rng, 9, 50, 40, 0.25)
    for rows in (np.arange(9), np.array([4]), np.zeros(0, dtype=np.int64)):
        args = (shapes, 0.25, rows, poses, 5.0, 0.5 * fov, -0.4, -0.4, np.zeros((0, 0)), 0.0,
                1.0, 0.25, -3.9, 3.9)
        lo_k, v_k = log_odds.copy(), v.copy()
        lo_r, v_r = log_odds.copy(), v.copy()
        _observe_empty_rows(lo_k, v_k, *args)
        _observe_empty_before(lo_r, v_r, *args)
        assert lo_k.tobytes() == lo_r.tobytes()
        assert v_k.tobytes() == v_r.tobytes()


def test_octants_are_the_directions_arcs():
    rng = np.random.default_rng(2)
    d = rng.normal(size=(20000, 2))
    d[:50] = [[1.0, 1.0], [-1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [-1.0, 0.0], [0.0, -1.0],
              [1.0, -1.0], [-1.0, -1.0], [0.0, 0.0], [3.0, -3.0]] * 5
    for dx, dy in d:
        k = ne._octant(dx, dy)
        a = math.atan2(dy, dx) % (2 * np.pi)
        assert k * np.pi / 4 - 1e-12 <= a <= (k + 1) * np.pi / 4 + 1e-12


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_footprints_in_one_pass_match_the_bounding_box_kernel_in_turn(seed):
    # The robot's four footprints (thermal, acoustic with and without occluded evidence,
    # visual, CO2) over different rows, one row listed twice, as four former passes.
    rng = np.random.default_rng(500 + seed)
    n, ny, nx, res = 12, 70, 64, 0.25
    shapes, log_odds, v, poses = _victim_case(rng, n, ny, nx, res)
    n_rays = 180
    angles = np.deg2rad(np.arange(n_rays) - 89.5)
    ranges = rng.uniform(0.0, 7.0, (n, n_rays))
    ranges[rng.random((n, n_rays)) < 0.2] = 8.0
    ranges[3, ::9] = np.inf
    ranges[4, 17] = np.nan
    ranges[6] = -0.5
    a0, da = float(angles[0]), float(angles[1] - angles[0])
    all_rows = np.arange(n)
    footprints = [
        (rng.permutation(all_rows)[:9], 6.0, np.deg2rad(30.0), -0.18, 0.0),
        (all_rows[rng.random(n) < 0.7], 8.0, np.pi, -0.11, -0.02 if seed % 2 else 0.0),
        (np.array([1, 1, 4, 5, 9]), 5.0, np.deg2rad(45.0), -0.15, 0.0),
        (all_rows[rng.random(n) < 0.8], 2.92, np.pi, -0.09, 0.0),
        (np.zeros(0, dtype=np.int64), 3.0, np.pi, -0.5, 0.0),
    ]
    lo_k, v_k = log_odds.copy(), v.copy()
    lo_r, v_r = log_odds.copy(), v.copy()
    _observe_empty_many(lo_k, v_k, shapes, res, footprints, poses, ranges, a0, da, res, -3.9,
                        3.9)
    for rows, radius, half_fov, delta, delta_occ in footprints:
        _observe_empty_before(lo_r, v_r, shapes, res, rows, poses, radius, half_fov, delta,
                              delta_occ, ranges, a0, da, res, -3.9, 3.9)
    assert (lo_k != log_odds).any()
    assert lo_k.tobytes() == lo_r.tobytes()
    assert v_k.tobytes() == v_r.tobytes()


def test_observe_empty_footprints_is_observe_empty_in_turn():
    from ucmesl_cli.config import load_config

    cfg = load_config("lab")
    rng = np.random.default_rng(9)
    n = 6
    one, many = (vm.VictimLikelihood(n, (15.0, 20.0), cfg) for _ in range(2))
    lv = rng.uniform(-3.0, 0.0, one.log_odds.shape)
    for vl in (one, many):
        vl.log_odds[:] = lv
    poses = np.column_stack([rng.uniform(0, 15, n), rng.uniform(0, 20, n),
                             rng.uniform(-4, 4, n)])
    angles = np.deg2rad(np.arange(180) - 89.5)
    scan = (angles, rng.uniform(0.5, 8.0, (n, 180)))
    scale = rng.uniform(0.5, 2.0, n)
    footprints = [(np.array([0, 2, 3]), 0, 6.0, np.pi / 2, scale[[0, 2, 3]], 0.0),
                  (np.arange(n), 1, 8.0, 2 * np.pi, scale, 0.5),
                  (np.array([5]), 2, 5.0, np.pi / 2, scale[[5]], 0.0),
                  (np.zeros(0, dtype=np.int64), 3, 2.9, 2 * np.pi, 1.0, 0.0)]
    many.observe_empty_footprints(poses, footprints, scan=scan)
    for rows, modality, radius, fov, fp_scale, occluded in footprints:
        one.observe_empty(poses, rows, modality, radius, fov, fp_scale=fp_scale, scan=scan,
                          occluded_tp=occluded)
    assert (one.log_odds != lv).any()
    assert one.log_odds.tobytes() == many.log_odds.tobytes()
    assert one.v.tobytes() == many.v.tobytes()
