"""The per-step estimation kernels give bit for bit what a plain numpy formulation gives.

Each reference below is written from the docstring's definition, cell by cell in numpy, not
with the kernel; the kernels are then free to skip work (bounding boxes, cheap pre-tests) but
not to change a single bit of the result.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ucmesl_cli.estimation import hazard_map as hm
from ucmesl_cli.estimation import negative_evidence as ne


def _centres(ny: int, nx: int, res: float) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.meshgrid((np.arange(ny) + 0.5) * res, (np.arange(nx) + 0.5) * res,
                         indexing="ij")
    return xs, ys


def _sector(shape, pose, res, radius, half_fov):
    """Squared distance and bearing of every cell centre from the robot, and the cells in
    the definition's bounding box (index in [x - r, x + r] / res), radius and FOV."""
    ny, nx = shape
    x, y, th = pose
    xs, ys = _centres(ny, nx, res)
    dx, dy = xs - x, ys - y
    ix = np.arange(nx)[None, :]
    iy = np.arange(ny)[:, None]
    box = ((ix >= max(int((x - radius) / res), 0)) & (ix <= min(int((x + radius) / res),
                                                                   nx - 1))
           & (iy >= max(int((y - radius) / res), 0))
           & (iy <= min(int((y + radius) / res), ny - 1)))
    d_sq = dx * dx + dy * dy
    rel = (np.arctan2(dy, dx) - th + np.pi) % (2.0 * np.pi) - np.pi
    return d_sq, rel, box & (d_sq <= radius * radius) & (np.abs(rel) <= half_fov)


def _observe_empty_rows(log_odds, v, shapes, res, rows, poses, radius, half_fov, delta,
                        delta_occ, ranges, a0, da, margin, lo, hi):
    """The kernel with one footprint over ``rows``, as ``VictimLikelihood.observe_empty``
    calls it."""
    counts = np.zeros((1, log_odds.shape[0]), dtype=np.int64)
    np.add.at(counts[0], rows, 1)
    n = log_odds.shape[0]
    ne._observe_empty(log_odds, v, shapes, res, counts, poses, np.array([radius]),
                      np.array([half_fov]), np.full((1, n), delta), np.full((1, n), delta_occ),
                      ranges, a0, da, margin, lo, hi)


def _observe_empty_reference(log_odds, v, shapes, res, rows, poses, radius, half_fov, delta,
                             lo, hi):
    for b in rows:
        ny, nx = shapes[b]
        _, _, sel = _sector(shapes[b], poses[b], res, radius, half_fov)
        lv = np.minimum(np.maximum(log_odds[b, :ny, :nx] + delta, lo), hi)
        log_odds[b, :ny, :nx] = np.where(sel, lv, log_odds[b, :ny, :nx])
        # libm's exp, as the compiled kernel calls it (numpy's own exp may differ in the last
        # bit).
        for iy_, ix_ in zip(*np.nonzero(sel), strict=True):
            v[b, iy_, ix_] = 1.0 / (1.0 + math.exp(-lv[iy_, ix_]))


@pytest.mark.parametrize("fov", [2 * np.pi, np.deg2rad(60.0), np.deg2rad(90.0), np.pi,
                                 np.deg2rad(1.0)])
def test_observe_empty_matches_the_cellwise_definition(fov):
    rng = np.random.default_rng(7)
    n, ny, nx, res = 12, 60, 50, 0.25
    shapes = np.array([[ny, nx]] * (n - 2) + [[40, 30], [ny, 20]], dtype=np.int64)
    lo, hi = -6.0, 6.0
    log_odds = rng.uniform(-3, 3, (n, ny, nx))
    v = 1.0 / (1.0 + np.exp(-log_odds))
    poses = np.column_stack([rng.uniform(0, nx * res, n), rng.uniform(0, ny * res, n),
                             rng.uniform(-20, 20, n)])
    # Poses exactly on a cell centre and headings exactly along a grid axis or diagonal
    # put cells on the FOV edge and at distance 0, where the two tests must still agree.
    poses[0] = [(10 + 0.5) * res, (12 + 0.5) * res, 0.0]
    poses[1] = [(20 + 0.5) * res, (30 + 0.5) * res, np.pi / 4]
    poses[2] = [(5 + 0.5) * res, (5 + 0.5) * res, fov / 2]
    rows = np.array([0, 1, 2, 3, 5, 6, 8, 10, 11], dtype=np.int64)
    args = (shapes, res, rows, poses, 4.0, 0.5 * fov, -0.7, lo, hi)
    lo_k, v_k = log_odds.copy(), v.copy()
    lo_r, v_r = log_odds.copy(), v.copy()
    # No scan (an empty ``ranges``): every cell in radius and FOV gets ``delta``.
    no_scan = (0.0, np.zeros((0, 0)), 0.0, 1.0, 0.0)
    _observe_empty_rows(lo_k, v_k, *args[:7], *no_scan, lo, hi)
    _observe_empty_reference(lo_r, v_r, *args)
    assert (lo_k != log_odds).any()
    assert lo_k.tobytes() == lo_r.tobytes()
    assert v_k.tobytes() == v_r.tobytes()


def _observe_empty_scan_reference(log_odds, v, shapes, res, rows, poses, radius, half_fov,
                                  delta, delta_occ, ranges, a0, da, margin, lo, hi):
    """The scan-gated definition, cell by cell in numpy: the ray nearest a cell's bearing."""
    n_rays = ranges.shape[1]
    for b in rows:
        ny, nx = shapes[b]
        d_sq, rel, inside = _sector(shapes[b], poses[b], res, radius, half_fov)
        ray = np.floor((rel - a0) / da + 0.5).astype(np.int64)
        valid = (ray >= 0) & (ray < n_rays)
        reach = ranges[b][np.clip(ray, 0, n_rays - 1)] + margin
        seen = valid & ~(np.sqrt(d_sq) > reach)
        step = np.where(seen, delta, delta_occ)
        sel = inside & (step != 0.0)
        lv = np.minimum(np.maximum(log_odds[b, :ny, :nx] + step, lo), hi)
        log_odds[b, :ny, :nx] = np.where(sel, lv, log_odds[b, :ny, :nx])
        for iy_, ix_ in zip(*np.nonzero(sel), strict=True):
            v[b, iy_, ix_] = 1.0 / (1.0 + math.exp(-lv[iy_, ix_]))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("fov,delta_occ", [(2 * np.pi, -0.07), (2 * np.pi, 0.0),
                                           (np.deg2rad(60.0), 0.0), (np.deg2rad(90.0), -0.05),
                                           (np.pi, 0.0)])
def test_observe_empty_with_a_scan_matches_the_cellwise_definition(seed, fov, delta_occ):
    rng = np.random.default_rng(100 + seed)
    n, ny, nx, res = 10, 70, 64, 0.25
    shapes = np.array([[ny, nx]] * (n - 1) + [[40, 30]], dtype=np.int64)
    lo, hi = -6.0, 6.0
    log_odds = rng.uniform(-3, 3, (n, ny, nx))
    v = 1.0 / (1.0 + np.exp(-log_odds))
    poses = np.column_stack([rng.uniform(0, nx * res, n), rng.uniform(0, ny * res, n),
                             rng.uniform(-20, 20, n)])
    n_rays = 180
    angles = np.deg2rad(np.arange(n_rays) * 2.0 - 179.0)
    ranges = rng.uniform(0.3, 7.0, (n, n_rays))
    ranges[rng.random((n, n_rays)) < 0.2] = 8.0  # rays without a return read the max range
    ranges[3] = 1.5  # every ray short: most of the disc is beyond the scan
    ranges[4, ::7] = np.inf
    # Cells on a cell centre, on the FOV edge and on ray boundaries (headings along the grid
    # axes and diagonals, at half a ray spacing).
    poses[0] = [(10 + 0.5) * res, (12 + 0.5) * res, 0.0]
    poses[1] = [(20 + 0.5) * res, (30 + 0.5) * res, np.pi / 4]
    poses[2] = [(5 + 0.5) * res, (5 + 0.5) * res, fov / 2]
    poses[5] = [(30 + 0.5) * res, (33 + 0.5) * res, np.deg2rad(1.0)]
    poses[6] = [16 * res, 20 * res, -np.pi]
    rows = np.array([0, 1, 2, 3, 4, 5, 6, 7, 9], dtype=np.int64)
    a0, da = float(angles[0]), float(angles[1] - angles[0])
    args = (shapes, res, rows, poses, 8.0, 0.5 * fov, -0.7, delta_occ, ranges, a0, da, res,
            lo, hi)
    lo_k, v_k = log_odds.copy(), v.copy()
    lo_r, v_r = log_odds.copy(), v.copy()
    _observe_empty_rows(lo_k, v_k, *args)
    _observe_empty_scan_reference(lo_r, v_r, *args)
    assert (lo_k != log_odds).any()
    assert lo_k.tobytes() == lo_r.tobytes()
    assert v_k.tobytes() == v_r.tobytes()


def test_mod_2pi_is_python_modulo():
    rng = np.random.default_rng(4)
    w = 2.0 * np.pi
    xs = np.concatenate([rng.uniform(-3 * w, 5 * w, 100_000), [0.0, -0.0, w, -w, 2 * w, -2 * w,
                         np.nextafter(w, 0), np.nextafter(-w, 0), np.nextafter(2 * w, 0),
                         1e-300, -1e-300, np.inf, -np.inf, np.nan, 1e9, -1e9]])
    got = np.array([ne._mod_2pi(float(x)) for x in xs])
    want = np.array([float(x) % w for x in xs])
    assert got.tobytes() == want.tobytes()


def test_fast_bearing_is_within_its_bound_of_arctan2():
    rng = np.random.default_rng(3)
    ys, xs = rng.normal(size=(2, 200_000)) * rng.choice([1e-6, 1.0, 1e3], (2, 200_000))
    xs[:100], ys[100:200] = 0.0, 0.0
    got = np.array([ne._fast_atan2.py_func(y, x) for y, x in zip(ys, xs, strict=True)])
    want = np.arctan2(ys, xs)
    err = np.abs((got - want + np.pi) % (2 * np.pi) - np.pi)
    assert err.max() < 0.05 * ne.BEARING_GUARD


def _plain_local_hazard(hmap, pos):
    """h_t of every row by its definition: the noisy-or of the three layers, summed left to
    right, row-major, over the observed cells whose centre lies within the radius."""
    res, radius, w = hmap.res, hmap.hazard_radius, hmap.water_weight
    want = np.zeros(hmap.n)
    for b in range(hmap.n):
        sy, sx = hmap.shapes[b]
        xs, ys = _centres(sy, sx, res)
        sel = (((xs - pos[b, 0]) ** 2 + (ys - pos[b, 1]) ** 2 <= radius * radius)
               & ((hmap._thermal_n[b, :sy, :sx] > 0) | (hmap._water_n[b, :sy, :sx] > 0)
                  | hmap._gas_seen[b, :sy, :sx]))
        h = 1.0 - ((1.0 - hmap.thermal[b, :sy, :sx]) * (1.0 - hmap.gas[b, :sy, :sx])
                   * (1.0 - w * hmap.water[b, :sy, :sx]))
        total = 0.0
        for val in h[sel]:  # the kernel's left-to-right, row-major sum
            total += val
        want[b] = total / sel.sum() if sel.any() else 0.0
    return want


def _kept_composite_is_the_definition(hmap):
    """The composite the map keeps is the noisy-or of its layers where observed, -inf
    elsewhere, bit for bit, inside every row's grid."""
    want = np.where(hmap.observed(), hmap.composite(), -np.inf)
    for b in range(hmap.n):
        sy, sx = hmap.shapes[b]
        assert hmap._haz[b, :sy, :sx].tobytes() == want[b, :sy, :sx].tobytes()


def test_local_hazard_matches_the_cellwise_definition():
    from ucmesl_cli.config import Config

    rng = np.random.default_rng(3)
    n = 7
    cfg = Config()
    sizes = np.array([[7.5, 10.0]] * (n - 1) + [[6.25, 5.0]])
    hmap = hm.HazardMap(n, sizes, cfg)
    shape = hmap.thermal.shape
    hmap.thermal[:], hmap.gas[:], hmap.water[:] = (rng.uniform(0, 1, shape) for _ in range(3))
    hmap._thermal_n[:] = rng.integers(0, 2, shape) * rng.integers(0, 3, shape)
    hmap._water_n[:] = rng.uniform(size=shape) < 0.2
    hmap._gas_seen[:] = rng.uniform(size=shape) < 0.3
    hmap.thermal[1, 20, 12] = np.nan               # a NaN layer value is summed, as before
    hmap._thermal_n[1, 20, 12] = 1
    hmap._thermal_n[2], hmap._water_n[2], hmap._gas_seen[2] = 0, 0, False   # nothing observed
    ties = np.array([0.25, 0.5, 0.5, 0.25, 1.0])   # equal values and exact 0 / 1 composites
    hmap.thermal[3, 10:15, 10], hmap.gas[3, 10:15, 10], hmap.water[3, 10:15, 10] = ties, 0, 0
    hmap.refresh()
    _kept_composite_is_the_definition(hmap)
    pos = np.column_stack([rng.uniform(-1, 8.5, n), rng.uniform(-1, 11, n)])
    pos[0] = [3.5 * hmap.res, 4.5 * hmap.res]      # on a cell centre: ties with the radius
    pos[1] = [3.0, 5.0]                            # the NaN cell is within the radius
    pos[3] = [2.6, 3.1]
    pos[4] = [0.0, 0.0]                            # on the map's corner
    pos[5] = [7.4, 9.9]                            # at the far border
    got = hmap.local_hazard(pos)
    want = _plain_local_hazard(hmap, pos)
    assert got.tobytes() == want.tobytes()
    assert np.isnan(got[1]) and got[2] == 0.0 and (got > 0).sum() >= n - 3
    # B = 1, and only some rows computed (the others are kept).
    one = hm.HazardMap(1, sizes[:1], cfg)
    one.update(np.array([[2.0, 2.0, 0.3]]), np.array([[[1.0, 0.2, 0.7]]]), np.zeros(1),
               np.zeros(1), 0.0)
    assert one.local_hazard(np.array([[2.0, 2.0]])).tobytes() == \
        _plain_local_hazard(one, np.array([[2.0, 2.0]])).tobytes()
    out = np.full(n, 5.0)
    hmap.local_hazard(pos, rows=np.array([0, 4]), out=out)
    assert out[[0, 4]].tobytes() == want[[0, 4]].tobytes() and (np.delete(out, [0, 4]) == 5).all()


def test_kept_composite_follows_every_update():
    """Thermal points, water readings, kriged gas windows and row resets with a larger arena:
    after each step the kept composite is the definition, and h_t the cell-by-cell mean."""
    from ucmesl_cli.config import Config

    rng = np.random.default_rng(11)
    cfg = Config()
    n = 4
    hmap = hm.HazardMap(n, np.array([[8.0, 6.0]] * n), cfg)
    pose = np.column_stack([rng.uniform(1, 7, n), rng.uniform(1, 5, n), rng.uniform(-3, 3, n)])
    active = np.array([True, True, True, False])
    for step in range(160):
        pose[:, :2] += rng.normal(0, 0.15, (n, 2))
        pose[:, 2] += rng.normal(0, 0.3, n)
        pts = np.full((n, 12, 3), np.nan)
        k = rng.integers(0, 13, n)
        for b in range(n):
            # Half of them next to the robot, on the cells its water readings reach.
            pts[b, :k[b], 0] = rng.uniform(0, 4, k[b]) * rng.choice([0.05, 1.0], k[b])
            pts[b, :k[b], 1] = rng.uniform(-2, 2, k[b]) * rng.choice([0.05, 1.0], k[b])
            # Mostly exact zeros (no heat), some repeated values, some in (0, 1].
            pts[b, :k[b], 2] = rng.choice([0.0, 0.0, 0.0, 0.5, 1.0, rng.uniform()], k[b])
        # Row 1 stays dry and free of gas; row 0 wades in and out of water, without gas; row
        # 2 meets gas.
        water = np.array([rng.choice([0.0, 0.1, 0.3]), 0.0, 0.0, 0.2])
        gas = np.array([0.0, 0.0, rng.uniform(0, 0.6), 0.0])
        hmap.update(pose, pts, gas, water, 0.5 * step, active)
        if step == 80:
            hmap.reset_rows(np.array([2]), np.array([[10.0, 9.0]]))  # grows the grids
            pose[2, :2] = (5.0, 4.5)
        if step % 20 == 19:
            _kept_composite_is_the_definition(hmap)
            pos = pose[:, :2].copy()
            assert hmap.local_hazard(pos).tobytes() == _plain_local_hazard(hmap, pos).tobytes()
    assert hmap.krige_calls > 0 and hmap.water[0].any() and hmap.thermal[1].any()
    assert not hmap.water[1].any() and not hmap.gas[1].any() and hmap._bare[1]
    assert not hmap._bare[0] and not hmap.thermal[3].any()


@pytest.mark.parametrize("shape", [(64, 200, 150), (3, 7, 5), (4, 91, 97), (2, 300, 400),
                                   (1, 8192, 1), (3, 1, 20_001)])
def test_entropy_global_sums_as_numpy_does(shape):
    from ucmesl_cli.estimation.occupancy import LEAF, _chunk_sums

    rng = np.random.default_rng(sum(shape))
    values = rng.random(shape, dtype=np.float32)
    mask = rng.random(shape) < 0.8
    mask[0, 0] = False
    totals, counts = np.empty(shape[0]), np.empty(shape[0], dtype=np.int64)
    nb, cells, bufsize = shape[0], shape[1] * shape[2], np.getbufsize()
    n_chunks = -(-cells // bufsize)
    leaves = np.zeros((nb, n_chunks, max(bufsize // 64, 1)))
    lines = np.zeros((nb, -(-cells // LEAF)), dtype=bool)
    _chunk_sums(values, mask, bufsize, leaves, np.zeros((nb, n_chunks), dtype=np.int64), lines,
                True, totals, counts)
    want = np.where(mask, values, 0.0).sum(axis=(1, 2), dtype=np.float64)
    assert totals.tobytes() == want.tobytes()
    assert counts.tolist() == mask.sum(axis=(1, 2)).tolist()


def test_entropy_global_is_the_observable_mean_of_cell_entropy():
    from ucmesl_cli.config import MapConfig
    from ucmesl_cli.estimation.occupancy import OccupancyGrid

    rng = np.random.default_rng(5)
    shapes = [(120, 90), (80, 100)]
    free = [rng.random(s) < 0.7 for s in shapes]
    observable = [rng.random(s) < 0.9 for s in shapes]
    grid = OccupancyGrid(2, shapes, MapConfig(), free_masks=free, observable=observable)
    poses = np.array([[4.0, 5.0, 0.3], [3.0, 2.0, -1.0]])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 180)
    ranges = rng.uniform(0.5, 6.0, (2, 180))
    grid.integrate(poses, angles, ranges, np.zeros((2, 180), dtype=bool), np.array([8.0, 8.0]),
                   np.ones(2, dtype=bool))
    got = grid.entropy_global()
    for b, (ny, nx) in enumerate(shapes):
        h = grid.cell_h[b, :ny, :nx]
        want = np.where(observable[b], h, 0.0).sum(dtype=np.float64) / observable[b].sum()
        assert got[b] == pytest.approx(want, rel=1e-12)
    assert (got < 1.0).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_entropy_global_after_many_scans_is_the_full_masked_sum(seed):
    """H_global re-sums only the pairwise leaves that scans touched: after every scan, slot
    reset and grid growth it must equal numpy's masked sum over the whole grid, bit for bit."""
    from ucmesl_cli.config import MapConfig
    from ucmesl_cli.estimation.occupancy import OccupancyGrid

    rng = np.random.default_rng(seed)
    shapes = [(300, 290), (200, 150), (100, 500)]
    observable = [rng.random(s) < 0.85 for s in shapes]
    grid = OccupancyGrid(3, shapes, MapConfig(), observable=observable)
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)

    def check():
        got = grid.entropy_global()
        for b in range(3):
            ny, nx = grid.shapes[b]
            mask = grid.observable[b]
            total = np.where(mask, grid.cell_h[b], 0.0).sum(dtype=np.float64)
            want = total / max(int(mask.sum()), 1)
            assert got[b].tobytes() == np.float64(want).tobytes(), (b, ny, nx)
        return got

    before = check()
    for step in range(14):
        sizes = grid.shapes[:, ::-1] * grid.res
        poses = np.column_stack([rng.uniform(0, 1, 3) * sizes[:, 0],
                                 rng.uniform(0, 1, 3) * sizes[:, 1], rng.uniform(-4, 4, 3)])
        ranges = rng.uniform(0.2, 9.0, (3, 180))
        active = rng.random(3) < 0.8
        active[step % 3] = step % 2 == 0  # each episode sits out some scans (its sum is kept)
        grid.integrate(poses, angles, ranges, rng.random((3, 180)) < 0.1,
                       np.array([10.0, 8.0, 4.0]), active, ray_stride=1 + step % 3)
        if step % 3 == 0 or not active.all():
            check()
        if step == 6:
            grid.reset(1, shape=(320, 310))  # grows the padded grids
            grid.set_observable(1, rng.random((320, 310)) < 0.85)
        if step == 9:
            grid.reset(2)
    assert (check() < before).all()
    assert not grid._inexact[0]  # the running totals gave these: every sum was exact


def test_entropy_global_off_the_exact_set_takes_the_pairwise_sum():
    """Cell entropies that a sum in another order could round differently (below
    EXACT_LOW) make H_global fall back to numpy's pairwise order, bit for bit."""
    from ucmesl_cli.config import MapConfig
    from ucmesl_cli.estimation.occupancy import EXACT_LOW, OccupancyGrid

    rng = np.random.default_rng(11)
    shapes = [(150, 120), (90, 200)]
    observable = [rng.random(s) < 0.85 for s in shapes]
    grid = OccupancyGrid(2, shapes, MapConfig(), observable=observable)
    ny, nx = shapes[0]
    grid.cell_h[0, :ny, :nx] = rng.random((ny, nx), dtype=np.float32) * 1e-3 + 1e-7
    grid.set_observable(0, observable[0])  # the masks changed: the next sum is a full one
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)

    def check():
        got = grid.entropy_global()
        for b in range(2):
            mask = grid.observable[b]
            want = np.where(mask, grid.cell_h[b], 0.0).sum(dtype=np.float64)
            want = want / max(int(mask.sum()), 1)
            assert got[b].tobytes() == np.float64(want).tobytes()

    check()
    assert grid._inexact[0] and grid.cell_h[0, :ny, :nx].min() < EXACT_LOW
    for _ in range(4):
        poses = np.column_stack([rng.uniform(2, 8, 2), rng.uniform(2, 8, 2),
                                 rng.uniform(-4, 4, 2)])
        grid.integrate(poses, angles, rng.uniform(0.2, 9.0, (2, 180)),
                       rng.random((2, 180)) < 0.1, np.array([10.0, 10.0]))
        check()


def _plain_disc_mean(cell_h, shape, pos, res, radius):
    """H_local cell by cell in row-major order, as the grid's disc has always summed it."""
    import math

    ny, nx = shape
    rc = radius / res
    cx, cy = pos[0] / res, pos[1] / res
    total, count = 0.0, 0
    for iy in range(max(0, math.floor(cy - rc)), min(ny - 1, math.floor(cy + rc)) + 1):
        dy = iy + 0.5 - cy
        w2 = rc * rc - dy * dy
        if w2 < 0.0:
            continue
        w = math.sqrt(w2)
        for ix in range(max(0, math.ceil(cx - w - 0.5)), min(nx - 1, math.floor(cx + w - 0.5)) + 1):
            total += float(cell_h[iy, ix])
            count += 1
    return total / count if count else 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_entropy_local_by_segments_is_the_cell_by_cell_mean(seed):
    """H_local adds whole row segments as their kept sums: after scans, resets and grid
    growth it equals the cell-by-cell sum bit for bit, and falls back to it when an entropy
    leaves the exact set."""
    from ucmesl_cli.config import MapConfig
    from ucmesl_cli.estimation.occupancy import OccupancyGrid

    rng = np.random.default_rng(seed)
    shapes = [(120, 97), (64, 150), (30, 30)]
    grid = OccupancyGrid(3, shapes, MapConfig())
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)

    def check(positions):
        got = grid.entropy_local(positions, 3.0)
        for b in range(3):
            want = _plain_disc_mean(grid.cell_h[b], grid.shapes[b], positions[b], grid.res, 3.0)
            assert got[b].tobytes() == np.float64(want).tobytes(), b

    for step in range(10):
        sizes = grid.shapes[:, ::-1] * grid.res
        poses = np.column_stack([rng.uniform(0, 1, 3) * sizes[:, 0],
                                 rng.uniform(0, 1, 3) * sizes[:, 1], rng.uniform(-4, 4, 3)])
        grid.integrate(poses, angles, rng.uniform(0.2, 9.0, (3, 180)),
                       rng.random((3, 180)) < 0.1, np.array([10.0, 8.0, 4.0]),
                       rng.random(3) < 0.9, ray_stride=1 + step % 3)
        near = poses[:, :2] + rng.normal(0, 1.5, (3, 2))
        near[2] = [-0.4, 0.05]  # the disc's edge outside the map
        check(near)
        if step == 4:
            grid.reset(1, shape=(80, 170))  # grows the padded grids
        if step == 7:
            grid.reset(2)
    assert not grid._inexact[1]
    grid.logodds[1, 10:20, 10:20] = np.float32(np.nan)  # an entropy off the exact set
    grid.recompute(1)
    assert grid._inexact[1]
    check(np.array([[1.0, 1.2], [1.5, 1.5], [2.0, 2.0]]))


def test_a_table_below_the_exact_set_keeps_the_cell_by_cell_sums(monkeypatch):
    """With a log-odds clamp wide enough for entropies below EXACT_LOW, H_global and H_local
    never take the running totals: both stay numpy's / the cell-by-cell sums."""
    from ucmesl_cli.config import MapConfig
    from ucmesl_cli.estimation import occupancy

    monkeypatch.setattr(occupancy, "LOGODDS_CLAMP", 30.0)
    rng = np.random.default_rng(4)
    shapes = [(90, 80), (70, 100)]
    observable = [rng.random(s) < 0.9 for s in shapes]
    grid = occupancy.OccupancyGrid(2, shapes, MapConfig(), observable=observable)
    assert grid._inexact.all()
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)
    for _ in range(12):  # enough hits to push cells past the old clamp
        grid.integrate(np.array([[4.0, 4.0, 0.0], [5.0, 3.0, 1.0]]), angles,
                       rng.uniform(1.0, 3.0, (2, 180)), np.zeros((2, 180), dtype=bool),
                       np.array([8.0, 8.0]))
    assert grid.cell_h[grid.cell_h > 0].min() < occupancy.EXACT_LOW
    got = grid.entropy_global()
    pos = np.array([[4.2, 3.9], [5.1, 3.3]])
    local = grid.entropy_local(pos, 3.0)
    for b in range(2):
        mask = grid.observable[b]
        want = np.where(mask, grid.cell_h[b], 0.0).sum(dtype=np.float64) / mask.sum()
        assert got[b].tobytes() == np.float64(want).tobytes()
        want_l = _plain_disc_mean(grid.cell_h[b], grid.shapes[b], pos[b], grid.res, 3.0)
        assert local[b].tobytes() == np.float64(want_l).tobytes()
    assert grid._inexact.all()
