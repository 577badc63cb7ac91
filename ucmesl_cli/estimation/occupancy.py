"""Batched occupancy log-odds grid built from LiDAR at the estimated pose (Sec. 4.1, 4.2).

One :class:`OccupancyGrid` holds the belief maps of B episodes in lockstep, padded to a
common (B, NY, NX) array; episode b uses the cells ``[0, ny_b) x [0, nx_b)``. Cell (iy, ix)
covers ``[ix*r_c, (ix+1)*r_c) x [iy*r_c, (iy+1)*r_c)`` in the world frame of
``ucmesl_cli.sim.world`` (origin at the arena's lower-left corner), the same grid as
``World.free_mask``. Log-odds 0 means p = 0.5 (unknown).

The scan update is a ray-wise inverse sensor model: cells a ray crosses before its return get
logit(p_free), the return cell gets logit(p_occ) when the return is short of the maximum
range, dropped rays update nothing. Two refinements (ours, ``docs/deviations.md``):

* every cell is updated at most once per scan, and a return beats a crossing ray, so the
  cells next to the robot (crossed by every ray) are not over-counted and a wall cell grazed
  by a neighbouring ray keeps its occupied evidence;
* log-odds are clamped to ``[-LOGODDS_CLAMP, LOGODDS_CLAMP]`` so the map can still follow
  moved debris and undo drift-smeared cells.

The kernel keeps, per episode, the sum of cell entropies, the number of known cells and the
number of known ground-truth free cells up to date from each touched cell's before/after
values, so Eq. 14 and the coverage of Sec. 5.2.2 never rescan the grid. Cell entropies come
from a 16385-point table over the clamped log-odds range (error < 1e-7 bit) and are stored
per cell for Eq. 13; 4 x 4 blocks keep the summed expected information gain and their count
of occupied cells for the viewpoint scoring of ``infogain``.

Cost (B = 64, rubble, one core): about 2.9 ms per full 180-ray scan and 1.3 ms at
``RAY_STRIDE`` = 3; integrating every 5 control steps (``MapConfig.map_update_every``; 0.5 s,
at most 0.25 m of travel at v_max) with stride 3 keeps mapping near 0.3 ms per step.
"""

from __future__ import annotations

import math

import numpy as np

from ucmesl_cli._jit import njit, prange
from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation.entropy import (
    entropy_table,
    expected_gain_table,
    logodds,
    lookup_linear,
    prob,
)
from ucmesl_cli.numerics import pairwise_leaf
from ucmesl_cli.rowsel import per_episode, selected_rows
from ucmesl_cli.sim.raster import dda_start

LOGODDS_CLAMP = 4.0
"""Bound on |log-odds| (p in [0.018, 0.982]); three opposite updates flip a saturated cell (ours)."""

GAIN_BLOCK = 4
"""Occupancy cells per side of the blocks whose expected information gain is kept (ours)."""

LEAF = 128
"""numpy's pairwise summation adds at most this many terms directly (its leaves)."""

RAY_STRIDE = 3
"""Recommended ray stride: integrate every 3rd LiDAR ray, rotating the offset per scan (ours)."""

EXACT_LOW = 2.0 ** -10
"""Cell entropies of 0 or in [EXACT_LOW, 1] are float32 multiples of 2^-33, so any sum of
fewer than 2^20 of them is exact in float64 whatever its order: numpy's pairwise H_global
sum and a running total of per-cell changes are then the same float (the table's least
entropy, at the log-odds clamp, is 0.13)."""
EXACT_CELLS = 2 ** 20
"""... for fewer observable cells than this per episode."""

SEG = 8
"""Cells per row segment whose entropy sum the grid keeps for H_local's disc sums (ours)."""


@njit(cache=True, inline="always")
def _exact_entropy(h):  # pragma: no cover
    return h == 0.0 or (h >= EXACT_LOW and h <= 1.0)



@njit(cache=True, inline="always")
def _clamped(l_old, delta, clamp):  # pragma: no cover
    """The log odds ``l_old + delta`` rounded to float32 and clamped to [-clamp, clamp]."""
    l_new = np.float32(l_old + delta)
    if l_new > clamp:
        l_new = np.float32(clamp)
    elif l_new < -clamp:
        l_new = np.float32(-clamp)
    return l_new


@njit(cache=True, inline="always")
def _touch(logodds_, cell_h, free, block_gain, block_occ, b, iy, ix, l_old, l_new, l_hi, l_lo,
           h_table, g_table, lo, scale, h_new):  # pragma: no cover
    """Write one cell's new log odds ``l_new`` (from ``l_old``) and entropy ``h_new``; return
    the entropy, known and known-free deltas."""
    h_old = cell_h[b, iy, ix]
    logodds_[b, iy, ix] = l_new
    cell_h[b, iy, ix] = h_new
    by = iy // GAIN_BLOCK
    bx = ix // GAIN_BLOCK
    block_gain[b, by, bx] += np.float32(lookup_linear(g_table, lo, scale, l_new)
                                        - lookup_linear(g_table, lo, scale, l_old))
    block_occ[b, by, bx] += (1 if l_new > l_hi else 0) - (1 if l_old > l_hi else 0)
    k_old = 1 if (l_old > l_hi or l_old < l_lo) else 0
    k_new = 1 if (l_new > l_hi or l_new < l_lo) else 0
    dk = k_new - k_old
    dkf = dk if free[b, iy, ix] else 0
    return np.float64(h_new) - np.float64(h_old), dk, dkf


@njit(cache=True, inline="always")
def _observe_cell(logodds_, cell_h, free, block_gain, block_occ, lines, seg_h, observable,
                  has_obs, b, iy, ix, nxp, delta, clamp, l_hi, l_lo, h_table, g_table, lo,
                  scale, dh, dho, dk, dkf):  # pragma: no cover
    """Add ``delta`` to one (stamped) cell of row b unless it is saturated; return the row's
    entropy, observable-entropy, known and known-free totals with its changes added."""
    l_old = logodds_[b, iy, ix]
    l_new = _clamped(l_old, delta, clamp)
    h_new = np.float32(lookup_linear(h_table, lo, scale, l_new))
    if l_new == l_old and cell_h[b, iy, ix] == h_new:
        return dh, dho, dk, dkf  # saturated: every delta is 0 (see _integrate_kernel)
    lines[b, (iy * nxp + ix) // LEAF] = True
    h, k, kf = _touch(logodds_, cell_h, free, block_gain, block_occ, b, iy, ix, l_old, l_new,
                      l_hi, l_lo, h_table, g_table, lo, scale, h_new)
    dh += h
    seg_h[b, iy, ix // SEG] += h
    if has_obs and observable[b, iy, ix]:
        dho += h
    return dh, dho, dk + k, dkf + kf


@njit(cache=True, parallel=True)
def _integrate_kernel(logodds_, cell_h, stamp, free, block_gain, block_occ, shapes, poses,
                      angles, ranges, missing, max_range, active, stride, scan_id, res, l_occ,
                      l_free, clamp, l_hi, l_lo, h_table, g_table, lo, scale, h_sum, n_known,
                      n_known_free, lines, observable, obs_sum, seg_h):
    """Integrate one scan per active episode; flags in ``lines`` (B, NY * NX / LEAF) the
    LEAF-cell runs of the flattened grid whose entropies it changed, adds the entropy change
    of the ``observable`` cells to ``obs_sum`` (an empty ``observable``: none) and of every
    cell to its row segment's sum in ``seg_h``.

    Most touched cells are saturated (log odds at the clamp, pushed further out): their new
    log odds and entropy are their old ones, so every delta is +0.0, which leaves each sum
    and block as it is (none of them is -0.0: they start at +0.0 and a rounded sum is -0.0
    only when both terms are), and their leaf's sum does not change. Such a cell only gets
    its stamp; the others are written and flagged."""
    n_b = poses.shape[0]
    n_r = angles.shape[0]
    nxp = cell_h.shape[2]
    has_obs = observable.shape[0] > 0
    for b in prange(n_b):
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
            dh, dho, dk, dkf = _observe_cell(
                logodds_, cell_h, free, block_gain, block_occ, lines, seg_h, observable,
                has_obs, b, iy, ix, nxp, l_occ, clamp, l_hi, l_lo, h_table, g_table, lo, scale,
                dh, dho, dk, dkf)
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
                    dh, dho, dk, dkf = _observe_cell(
                        logodds_, cell_h, free, block_gain, block_occ, lines, seg_h,
                        observable, has_obs, b, iy, ix, nxp, l_free, clamp, l_hi, l_lo,
                        h_table, g_table, lo, scale, dh, dho, dk, dkf)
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


@njit(cache=True)
def _cached_pairwise(flat_v, flat_m, base, n, lines, line0, leaves, full, buf, stack_lo,
                     stack_n, stack_stage, stack_left):  # pragma: no cover
    """numpy's pairwise sum of the masked cells ``[base, base + n)`` (as float64, 0 off the mask)
    with each leaf's sum kept in ``leaves`` (in traversal order): a leaf is summed again only
    if ``full`` or one of its LEAF-cell runs is flagged in ``lines`` (the episode's flags; run
    ``g`` covers its cells ``[g LEAF, (g + 1) LEAF)``, and ``base`` is its cell ``line0``)."""
    sp = 0
    stack_lo[0], stack_n[0], stack_stage[0] = 0, n, 0
    ret = 0.0
    leaf = 0
    while True:
        lo, m = stack_lo[sp], stack_n[sp]
        if m > 128:  # descend into the left half
            h = m // 2
            h -= h % 8
            stack_stage[sp] = 1
            sp += 1
            stack_lo[sp], stack_n[sp], stack_stage[sp] = lo, h, 0
            continue
        dirty = full
        if not dirty:
            for g in range((line0 + lo) // LEAF, (line0 + lo + m - 1) // LEAF + 1):
                if lines[g]:
                    dirty = True
                    break
        if dirty:
            for i in range(m):
                k = base + lo + i
                buf[i] = np.float64(flat_v[k]) if flat_m[k] else 0.0
            leaves[leaf] = pairwise_leaf(buf, 0, m)
        ret = leaves[leaf]
        leaf += 1
        if n <= 128:
            return ret
        sp -= 1
        while sp >= 0:
            if stack_stage[sp] == 1:  # left half done: keep it, descend into the right
                stack_left[sp] = ret
                stack_stage[sp] = 2
                h = stack_n[sp] // 2
                h -= h % 8
                lo, m = stack_lo[sp] + h, stack_n[sp] - h
                sp += 1
                stack_lo[sp], stack_n[sp], stack_stage[sp] = lo, m, 0
                break
            ret = stack_left[sp] + ret  # both halves done
            sp -= 1
        if sp < 0:
            return ret


@njit(cache=True)
def _chunk_sums(values, mask, bufsize, leaves, counts, lines, full, totals,
                totals_count):  # pragma: no cover
    """Per episode b: the float64 sum of ``values[b]`` over ``mask[b]`` and the mask's count,
    the sum that ``np.where(mask, values, 0.0).sum(axis=(1, 2), dtype=np.float64)`` gives,
    bit for bit: numpy casts each row in buffers of ``bufsize`` elements and adds each
    buffer's pairwise sum (``pairwise_sum`` in its loops: above 128 terms the sum of the two
    halves, the first a multiple of 8 long) to the row's total. Each pairwise leaf's sum is
    kept in ``leaves`` (B, chunks, leaves) and each buffer's mask count in ``counts``
    (B, chunks): unless ``full``, only the leaves holding a cell flagged in ``lines``
    (B, cells / LEAF) are summed again, the tree above them is re-added in numpy's order, and
    the flags are cleared; an episode with no flag keeps its ``totals`` and ``totals_count``
    of the last call (re-adding the same leaves would give them again). Both arrays must be
    C-contiguous; the recursion runs on explicit stacks (numba's cache does not keep recursive
    functions reliably).
    """
    nb, ny, nx = values.shape
    m = ny * nx
    flat_v = values.reshape(nb * m)
    flat_m = mask.reshape(nb * m)
    buf = np.empty(LEAF)
    depth = 64
    stack_lo, stack_n = np.empty(depth, np.int64), np.empty(depth, np.int64)
    stack_stage, stack_left = np.empty(depth, np.int64), np.empty(depth)
    n_chunks = counts.shape[1]
    for b in range(nb):
        if not full:
            flagged = False
            for g in range(lines.shape[1]):
                if lines[b, g]:
                    flagged = True
                    break
            if not flagged:
                continue
        acc = 0.0
        cnt = 0
        for c in range(n_chunks):
            c0 = c * bufsize
            n = min(bufsize, m - c0)
            if full:
                k = 0
                for i in range(b * m + c0, b * m + c0 + n):
                    k += flat_m[i]
                counts[b, c] = k
            acc += _cached_pairwise(flat_v, flat_m, b * m + c0, n, lines[b], c0, leaves[b, c],
                                    full, buf, stack_lo, stack_n, stack_stage, stack_left)
            cnt += counts[b, c]
        totals[b] = acc
        totals_count[b] = cnt
        lines[b, :] = False


_NO_MASK = np.zeros((0, 1, 1), dtype=bool)
"""The integration kernel's ``observable`` when the grid has none."""


@njit(cache=True)
def _exact_cells(values, mask, counts):  # pragma: no cover
    """Whether every episode's masked sum is exact in any order: fewer than EXACT_CELLS
    masked cells (``counts``), each 0 or in [EXACT_LOW, 1]."""
    for b in range(values.shape[0]):
        if counts[b] >= EXACT_CELLS:
            return False
        for iy in range(values.shape[1]):
            for ix in range(values.shape[2]):
                if mask[b, iy, ix] and not _exact_entropy(values[b, iy, ix]):
                    return False
    return True


@njit(cache=True, inline="always")
def _disc_rows(cy, rc, ny):  # pragma: no cover
    """First and last grid row of the disc of radius ``rc`` cells around row coordinate cy."""
    return max(0, int(math.floor(cy - rc))), min(ny - 1, int(math.floor(cy + rc)))


@njit(cache=True, inline="always")
def _disc_span(iy, cx, cy, rc, nx):  # pragma: no cover
    """First and last cell of row ``iy`` whose centre (ix + 0.5) lies in the disc (last <
    first when none does)."""
    dy = iy + 0.5 - cy
    w2 = rc * rc - dy * dy
    if w2 < 0.0:
        return 0, -1
    w = math.sqrt(w2)
    return max(0, int(math.ceil(cx - w - 0.5))), min(nx - 1, int(math.floor(cx + w - 0.5)))


@njit(cache=True, parallel=True)
def _disc_mean_kernel(grid, seg_h, shapes, positions, res, radius, segments, rows,
                      out):  # pragma: no cover
    """Mean of ``grid`` over each row's disc of ``radius`` m, cell by cell, or with
    ``segments`` each row run's whole SEG-cell segments added as their kept sums ``seg_h``:
    with every entropy in the exact set each sum is exact, in any order, so the total is the
    cell-by-cell one."""
    rc = radius / res
    for i in prange(rows.size):
        b = rows[i]
        nx = shapes[b, 1]
        cx = positions[b, 0] / res
        cy = positions[b, 1] / res
        total = 0.0
        count = 0
        iy0, iy1 = _disc_rows(cy, rc, shapes[b, 0])
        for iy in range(iy0, iy1 + 1):
            ix0, ix1 = _disc_span(iy, cx, cy, rc, nx)
            if ix1 < ix0:
                continue
            count += ix1 - ix0 + 1
            s0 = (ix0 + SEG - 1) // SEG  # the first whole segment
            s1 = (ix1 + 1) // SEG  # one past the last
            if not segments or s0 >= s1:
                for ix in range(ix0, ix1 + 1):
                    total += grid[b, iy, ix]
                continue
            for ix in range(ix0, s0 * SEG):
                total += grid[b, iy, ix]
            for sg in range(s0, s1):
                total += seg_h[b, iy, sg]
            for ix in range(s1 * SEG, ix1 + 1):
                total += grid[b, iy, ix]
        out[b] = total / count if count > 0 else 1.0


class OccupancyGrid:
    """Occupancy log-odds maps of B episodes with incremental entropy bookkeeping.

    Args:
        n: number of episodes B.
        shapes: B grid shapes (ny, nx) at ``cfg.resolution`` (``World.free_mask.shape``).
        cfg: the map settings (resolution, inverse sensor model, known thresholds).
        free_masks: optional B ground-truth free masks (``World.free_mask``); when given, the
            number of known free cells is kept incrementally for :func:`coverage`.

    Attributes:
        logodds: (B, NY, NX) float32 log-odds, 0 = unknown; padding stays 0.
        shapes: (B, 2) int64 valid extents.
        h_sum: (B,) float64 sum of cell entropies over each episode's cells, in bits.
        n_known: (B,) int64 cells with p > known_hi or p < known_lo.
        n_known_free: (B,) int64 known cells that are ground-truth free (0 without masks).
        n_free: (B,) int64 ground-truth free cells (0 without masks).
        stamp: (B, NY, NX) int32 id of the last scan that touched each cell.
        block_gain: (B, NY/4, NX/4) float32 sum over each GAIN_BLOCK^2 block of the expected
            entropy reduction of one observation (Sec. 5.4.4), for ``information_gain``.
        block_occ: (B, NY/4, NX/4) int16 believed-occupied cells (p > known_hi) per block.
        scan_id: (B,) int32 id of each episode's last integrated scan (0 = none yet).
    """

    def __init__(self, n: int, shapes: list[tuple[int, int]], cfg: MapConfig, *,
                 free_masks: list[np.ndarray] | None = None,
                 observable: list[np.ndarray] | None = None) -> None:
        if len(shapes) != n:
            raise ValueError(f"got {len(shapes)} shapes for n={n} episodes; pass one per episode")
        if free_masks is not None and len(free_masks) != n:
            raise ValueError(f"got {len(free_masks)} free masks for n={n} episodes")
        self.n = n
        self.res = float(cfg.resolution)
        self.l_occ = float(logodds(cfg.p_occ))
        self.l_free = float(logodds(cfg.p_free))
        self.l_hi = float(logodds(cfg.known_hi))
        self.l_lo = float(logodds(cfg.known_lo))
        self.clamp = LOGODDS_CLAMP
        self.shapes = np.array(shapes, dtype=np.int64).reshape(n, 2)
        if (self.shapes < 1).any():
            raise ValueError("every grid shape must be at least (1, 1)")
        ny, nx = self.shapes.max(axis=0)
        self.logodds = np.zeros((n, ny, nx), dtype=np.float32)
        self.cell_h = np.zeros((n, ny, nx), dtype=np.float32)
        self.stamp = np.zeros((n, ny, nx), dtype=np.int32)
        self.free = np.zeros((n, ny, nx), dtype=bool)
        by, bx = -(-ny // GAIN_BLOCK), -(-nx // GAIN_BLOCK)
        self.block_gain = np.zeros((n, by, bx), dtype=np.float32)
        self.block_occ = np.zeros((n, by, bx), dtype=np.int16)
        self._h_table, lo, scale = entropy_table(self.clamp)
        # Both tables share the log-odds grid, hence lo and scale.
        self._g_table = expected_gain_table(self.l_occ, self.l_free, self.clamp,
                                            n=self._h_table.shape[0])[0]
        self._lo, self._scale = lo, scale
        self.scan_id = np.zeros(n, dtype=np.int32)
        self.h_sum = np.zeros(n, dtype=np.float64)
        self.n_known = np.zeros(n, dtype=np.int64)
        self.n_known_free = np.zeros(n, dtype=np.int64)
        self.n_free = np.zeros(n, dtype=np.int64)
        self.has_free_masks = free_masks is not None
        self._mask_ids: list[int | None] = [None] * n
        self.seg_h = np.zeros((n, ny, -(-nx // SEG)))
        """(B, NY, NX / SEG) float64 sum of the cell entropies of each SEG-cell row segment."""
        # The scan update writes entropies interpolated between two neighbours of the table:
        # with all of it in [2 EXACT_LOW, 1] every one lies in the exact set.
        table = self._h_table.astype(np.float32)
        table_exact = bool(table.min() >= 2 * EXACT_LOW and table.max() <= 1.0)
        self._inexact = np.array([True, not table_exact])
        """Some entropy may lie outside the exact set (:data:`EXACT_LOW`): [0] since the last
        full H_global sum (then H_global takes the pairwise leaves instead of ``_obs_sum``),
        [1] ever (then H_local sums cell by cell instead of by ``seg_h``). Only ``recompute``
        (a loaded map) and a table that reaches below it (a wider log-odds clamp) set them."""
        self._fresh_rows: dict[tuple[int, ...], tuple] = {}
        """What :meth:`recompute` gives an all-zero grid, per grid and padded shape."""
        for b in range(n):
            self.reset(b, free_mask=None if free_masks is None else free_masks[b])
        self.observable: np.ndarray | None = None
        """(B, NY, NX) bool cells that H_global averages over (all cells when None)."""
        self._h_cache: tuple[bytes, np.ndarray] | None = None
        self._chunks: tuple[int, tuple[int, ...], np.ndarray, np.ndarray, np.ndarray,
                            np.ndarray] | None = None
        """Pairwise-leaf sums behind H_global: (bufsize, grid shape, leaf sums, counts, and
        each episode's masked total and count)."""
        self._lines = np.zeros((n, -(-(self.cell_h.shape[1] * self.cell_h.shape[2]) // LEAF)),
                               dtype=bool)
        """(B, NY * NX / LEAF) runs of cells whose entropy a scan changed since H_global."""
        self._obs_sum = np.zeros(n)
        """(B,) running total of the observable cells' entropies (exact: see EXACT_LOW)."""

        if observable is not None:
            if len(observable) != n:
                raise ValueError(f"got {len(observable)} observable masks for n={n} episodes")
            self.observable = np.zeros(self.logodds.shape, dtype=bool)
            for b, m in enumerate(observable):
                ny, nx = (int(v) for v in self.shapes[b])
                if m.shape != (ny, nx):
                    raise ValueError(f"observable mask {b} has shape {m.shape}, grid is "
                                     f"{(ny, nx)}")
                self.observable[b, :ny, :nx] = m

    def reset(self, b: int, shape: tuple[int, int] | None = None,
              free_mask: np.ndarray | None = None) -> None:
        """Forget episode ``b``'s map, optionally for a new world of grid ``shape``.

        The padded arrays grow if the new shape is larger than every current one.
        """
        if shape is not None:
            self.shapes[b] = shape
        ny, nx = (int(v) for v in self.shapes[b])
        if ny > self.logodds.shape[1] or nx > self.logodds.shape[2]:
            self._grow(max(ny, self.logodds.shape[1]), max(nx, self.logodds.shape[2]))
        self.logodds[b] = 0.0
        self.cell_h[b] = 0.0
        self.stamp[b] = 0
        self.scan_id[b] = 0
        self.free[b] = False
        self._mask_ids[b] = None
        if free_mask is not None:
            if free_mask.shape != (ny, nx):
                raise ValueError(f"free mask of episode {b} has shape {free_mask.shape}, grid "
                                 f"is {(ny, nx)}; build the grid from World.free_mask.shape")
            self.free[b, :ny, :nx] = free_mask
            self._mask_ids[b] = id(free_mask)
        self.n_free[b] = int(self.free[b].sum())
        self._h_cache = None
        self._chunks = None
        self._recompute_fresh(b)

    def _recompute_fresh(self, b: int) -> None:
        """:meth:`recompute` of episode ``b``'s all-zero log odds (a reset), whose result
        depends on its grid shape alone: computed once per shape, then copied (every episode
        of a world resets to the same rows; a ``quick`` chunk resets 32 grids of 2 worlds).
        Called by :meth:`reset` only, which has dropped the H_global caches already."""
        key = (*(int(v) for v in self.shapes[b]), *self.cell_h.shape[1:],
               *self.seg_h.shape[2:], *self.block_gain.shape[1:])
        rows = self._fresh_rows.get(key)
        if rows is None:
            inexact = self._inexact.copy()
            self._inexact[:] = False
            self.recompute(b)
            rows = (self.cell_h[b].copy(), self.seg_h[b].copy(), float(self.h_sum[b]),
                    self.block_gain[b].copy(), self._inexact.copy())
            self._inexact |= inexact
            self._fresh_rows[key] = rows
            return
        cell_h, seg_h, h_sum, block_gain, inexact = rows
        self.cell_h[b] = cell_h
        self.seg_h[b] = seg_h
        self.h_sum[b] = h_sum
        self.block_gain[b] = block_gain
        self.block_occ[b] = 0
        self.n_known[b] = 0
        self.n_known_free[b] = 0
        self._inexact |= inexact

    def set_free_mask(self, b: int, free_mask: np.ndarray) -> None:
        """Keep the scoring counter ``n_known_free`` of episode ``b`` against ``free_mask``
        (ground truth for coverage, never read by the map itself); recounted from now on."""
        ny, nx = (int(v) for v in self.shapes[b])
        if free_mask.shape != (ny, nx):
            raise ValueError(f"free mask of episode {b} has shape {free_mask.shape}, grid is "
                             f"{(ny, nx)}")
        self.free[b] = False
        self.free[b, :ny, :nx] = free_mask
        self._mask_ids[b] = id(free_mask)
        self.n_free[b] = int(self.free[b].sum())
        self.n_known_free[b] = int((self.known_mask(b) & free_mask).sum())
        self.has_free_masks = all(i is not None for i in self._mask_ids)

    def set_observable(self, b: int, mask: np.ndarray) -> None:
        """The cells of episode ``b`` that H_global averages over (its grid's shape)."""
        ny, nx = (int(v) for v in self.shapes[b])
        if mask.shape != (ny, nx):
            raise ValueError(f"observable mask {b} has shape {mask.shape}, grid is {(ny, nx)}")
        if self.observable is None:
            self.observable = np.ones(self.logodds.shape, dtype=bool)
            for k in range(self.n):
                ky, kx = (int(v) for v in self.shapes[k])
                self.observable[k, ky:, :] = False
                self.observable[k, :, kx:] = False
        self.observable[b] = False
        self.observable[b, :ny, :nx] = mask
        self._h_cache = None
        self._chunks = None

    def _grow(self, ny: int, nx: int) -> None:
        def pad(a: np.ndarray) -> np.ndarray:
            out = np.zeros((a.shape[0], ny, nx), dtype=a.dtype)
            out[:, :a.shape[1], :a.shape[2]] = a
            return out
        self.logodds, self.cell_h = pad(self.logodds), pad(self.cell_h)
        seg = np.zeros((self.n, ny, -(-nx // SEG)))
        seg[:, :self.seg_h.shape[1], :self.seg_h.shape[2]] = self.seg_h
        self.seg_h = seg
        self.stamp, self.free = pad(self.stamp), pad(self.free)
        if getattr(self, "observable", None) is not None:
            self.observable = pad(self.observable)
        by, bx = -(-ny // GAIN_BLOCK), -(-nx // GAIN_BLOCK)
        gain = np.zeros((self.n, by, bx), dtype=np.float32)
        occ = np.zeros((self.n, by, bx), dtype=np.int16)
        gain[:, :self.block_gain.shape[1], :self.block_gain.shape[2]] = self.block_gain
        occ[:, :self.block_occ.shape[1], :self.block_occ.shape[2]] = self.block_occ
        self.block_gain, self.block_occ = gain, occ

    def integrate(self, poses: np.ndarray, angles: np.ndarray, ranges: np.ndarray,
                  missing: np.ndarray, max_range: np.ndarray, active: np.ndarray | None = None,
                  ray_stride: int = RAY_STRIDE) -> None:
        """Integrate one LiDAR scan per active episode at its estimated pose (Sec. 4.1).

        Args:
            poses: (B, 3) estimated x, y, theta of the robot (SLAM output).
            angles: (R,) ray angles relative to the heading (``SensorFrame.lidar_angles``).
            ranges: (B, R) measured ranges in m; a range >= max_range is a ray without return.
            missing: (B, R) bool dropped rays; they update nothing.
            max_range: (B,) maximum LiDAR range of each episode in m.
            active: (B,) bool; inactive episodes are left untouched (default: all).
            ray_stride: use every ``ray_stride``-th ray, starting at ``scan_id % ray_stride`` so
                successive scans use interleaved rays.
        """
        if ray_stride < 1:
            raise ValueError(f"ray_stride must be >= 1, got {ray_stride}")
        n = self.n
        active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        np.add(self.scan_id, active, out=self.scan_id)  # scan_id[active] += 1
        lines = (n, -(-(self.cell_h.shape[1] * self.cell_h.shape[2]) // LEAF))
        if self._lines.shape != lines:  # the grids grew: H_global is summed anew
            self._lines = np.zeros(lines, dtype=bool)
            self._chunks = None
        _integrate_kernel(
            self.logodds, self.cell_h, self.stamp, self.free, self.block_gain, self.block_occ,
            self.shapes,
            np.ascontiguousarray(poses, dtype=np.float64),
            np.ascontiguousarray(angles, dtype=np.float64),
            np.ascontiguousarray(ranges, dtype=np.float64),
            np.ascontiguousarray(missing, dtype=bool),
            per_episode(max_range, n),
            active, int(ray_stride), self.scan_id, self.res, self.l_occ, self.l_free,
            self.clamp, self.l_hi, self.l_lo, self._h_table, self._g_table, self._lo,
            self._scale, self.h_sum, self.n_known, self.n_known_free, self._lines,
            _NO_MASK if self.observable is None else self.observable, self._obs_sum,
            self.seg_h)

    def recompute(self, b: int) -> None:
        """Rebuild episode ``b``'s entropies, counters and blocks from ``logodds`` by a full scan.

        The slow reference for the incremental bookkeeping, and the way to load a map: write
        ``logodds[b]`` (clamped to the bound), then call this.
        """
        ny, nx = (int(v) for v in self.shapes[b])
        lv = np.clip(self.logodds[b, :ny, :nx], -self.clamp, self.clamp)
        self.logodds[b, :ny, :nx] = lv
        grid = self._lo + np.arange(self._h_table.shape[0]) / self._scale
        h = np.interp(lv, grid, self._h_table).astype(np.float32)
        self.cell_h[b, :ny, :nx] = h
        if not ((h == 0.0) | ((h >= EXACT_LOW) & (h <= 1.0))).all():
            self._inexact[:] = True
        segs = np.zeros((ny, self.seg_h.shape[2] * SEG))
        segs[:, :nx] = h
        self.seg_h[b] = 0.0
        self.seg_h[b, :ny] = segs.reshape(ny, -1, SEG).sum(axis=2)
        self._chunks = None
        self.h_sum[b] = float(h.sum(dtype=np.float64))
        known = (lv > self.l_hi) | (lv < self.l_lo)
        self.n_known[b] = int(known.sum())
        self.n_known_free[b] = int((known & self.free[b, :ny, :nx]).sum())
        by, bx = self.block_gain.shape[1:]
        gain = np.zeros((by * GAIN_BLOCK, bx * GAIN_BLOCK), dtype=np.float64)
        gain[:ny, :nx] = np.interp(lv, grid, self._g_table)
        occ = np.zeros(gain.shape, dtype=np.int64)
        occ[:ny, :nx] = lv > self.l_hi
        self.block_gain[b] = gain.reshape(by, GAIN_BLOCK, bx, GAIN_BLOCK).sum(axis=(1, 3))
        self.block_occ[b] = occ.reshape(by, GAIN_BLOCK, bx, GAIN_BLOCK).sum(axis=(1, 3))

    def probability(self) -> np.ndarray:
        """(B, NY, NX) float32 occupancy probabilities p_i (Eq. 11); padding reads 0.5."""
        return prob(self.logodds).astype(np.float32)

    def entropy_global(self) -> np.ndarray:
        """(B,) mean cell entropy over each episode's map, in bits (Eq. 14).

        With ``observable`` masks the mean runs over those cells only: solid rock that no
        sensor can ever see would keep H_global high however well the robot explores.
        """
        if self.observable is None:
            return self.h_sum / (self.shapes[:, 0] * self.shapes[:, 1])
        key = self.scan_id.tobytes()
        if self._h_cache is None or self._h_cache[0] != key:
            # Only the pairwise leaves holding a cell that a scan changed since the last call
            # are summed again (``integrate`` flags them); the totals are numpy's masked sums.
            shape, chunks = self.cell_h.shape, self._chunks
            # numpy's buffer size shapes only the pairwise leaves: while every entropy is in
            # the exact set the running totals stand for any of them (a full sum of exact
            # cells gives the same totals and stays exact), so it is read only for those.
            bufsize = (np.getbufsize() if chunks is None or self._inexact[0]
                       else chunks[0])
            full = (chunks is None or chunks[0] != bufsize or chunks[1] != shape
                    or self._lines.shape != (self.n, -(-(shape[1] * shape[2]) // LEAF)))
            if full:
                n_chunks = -(-(shape[1] * shape[2]) // bufsize)
                # A node of more than 128 terms splits into two of at least 64.
                chunks = (bufsize, shape, np.zeros((self.n, n_chunks, max(bufsize // 64, 1))),
                          np.zeros((self.n, n_chunks), dtype=np.int64),
                          np.zeros(self.n), np.zeros(self.n, dtype=np.int64))
                self._chunks = chunks
                self._lines = np.zeros((self.n, -(-(shape[1] * shape[2]) // LEAF)), dtype=bool)
            total, count = chunks[4], chunks[5]
            if full or self._inexact[0]:
                _chunk_sums(np.ascontiguousarray(self.cell_h),
                            np.ascontiguousarray(self.observable), bufsize, chunks[2],
                            chunks[3], self._lines, full, total, count)
                if full:
                    # Exact: numpy's sum, so the running total of changes continues it.
                    self._inexact[0] = (self._inexact[1]
                                        or not _exact_cells(self.cell_h, self.observable, count))
                    self._obs_sum[:] = total
            else:
                # Every sum of these entropies is exact: the running total is numpy's sum
                # (the flagged leaves wait for a pairwise sum should one be needed).
                total = self._obs_sum
            self._h_cache = (key, total / np.maximum(count, 1))
        return self._h_cache[1].copy()

    def entropy_local(self, positions: np.ndarray, radius: float,
                      rows: np.ndarray | None = None,
                      out: np.ndarray | None = None) -> np.ndarray:
        """(B,) mean cell entropy over the map cells whose centre is within ``radius`` (Eq. 13).

        Args:
            positions: (B, 2) or (B, 3) robot positions (estimated), in m.
            radius: disc radius in m (``MapConfig.local_radius``).
            rows: optional episode indices: only those are computed, into ``out`` (B,)
                float64, whose other entries are kept.
            out: see ``rows``.

        Returns:
            (B,) mean entropy in bits; 1 where no map cell lies in the disc.
        """
        which, out = selected_rows(self.n, rows, out, (self.n,), np.float64, "entropy_local")
        # The kernel reads columns 0 and 1 only: a (B, 3) pose array is taken as it is.
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        # Off the exact set (``_inexact``) only the cell-by-cell sum is numpy's.
        _disc_mean_kernel(self.cell_h, self.seg_h, self.shapes, pos, self.res, float(radius),
                          not self._inexact[1], which, out)
        return out

    def known_mask(self, b: int) -> np.ndarray:
        """(ny, nx) bool of episode ``b``: p > known_hi or p < known_lo (Sec. 5.2.2)."""
        ny, nx = self.shapes[b]
        lv = self.logodds[b, :ny, :nx]
        return (lv > self.l_hi) | (lv < self.l_lo)

    def occupied_mask(self, b: int) -> np.ndarray:
        """(ny, nx) bool of episode ``b``: believed occupied, p > known_hi."""
        ny, nx = self.shapes[b]
        return self.logodds[b, :ny, :nx] > self.l_hi

    def masks_match(self, free_masks: list[np.ndarray]) -> bool:
        """Whether ``free_masks`` are the very arrays the grid was built or reset with."""
        return (self.has_free_masks and len(free_masks) == self.n
                and all(id(m) == i for m, i in zip(free_masks, self._mask_ids, strict=True)))
