"""Semantic class layer: per-cell Dirichlet posteriors over the class set C (Sec. 4.1, 4.2).

Each semantic cell holds pseudo-counts over C = (free, rubble, water, fire/heat, doorway,
victim) on top of a symmetric Dirichlet prior ``SEM_PRIOR``. A semantic cell is a block of
``SEM_FACTOR x SEM_FACTOR`` occupancy cells (0.2 m at r_c = 0.1 m): the detector stack of
Sec. 4.1 labels image regions, not 10 cm cells, and the coarser grid keeps the layer at a
quarter of the memory and update cost (ours, ``docs/deviations.md``).

The detector is simulated, not rendered: at each map update, every semantic cell within the
camera's range and field of view that the LiDAR reached on the same scan (crossed or hit)
receives one label drawn from the row of :func:`confusion_matrix` for the cell's true class
(:func:`semantic_truth`). "Free" doubles as the background class, so wall cells read "free"
semantically and are left to the occupancy layer.

Counts are uint16 and entropies come from look-up tables of (a log2 a), so the per-episode sum
of cell entropies is kept incrementally inside the update kernel, like the occupancy layer.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ucmesl_cli._jit import njit, prange
from ucmesl_cli.config import DetectorConfig, MapConfig
from ucmesl_cli.estimation.occupancy import OccupancyGrid
from ucmesl_cli.rowsel import selected_rows
from ucmesl_cli.sim.raster import rasterize_polygons
from ucmesl_cli.sim.world import BLOCKED_DOOR, DEBRIS, RUBBLE, World
from ucmesl_cli.streams import RowStreams, as_streams

SEM_FREE, SEM_RUBBLE, SEM_WATER, SEM_FIRE, SEM_DOORWAY, SEM_VICTIM = range(6)
"""Class indices, in the order of ``MapConfig.semantic_classes`` (Sec. 4.1)."""

SEM_FACTOR = 2
"""Occupancy cells per semantic cell along each axis: 0.2 m semantic cells (ours)."""
SEM_PRIOR = 0.5
"""Symmetric Dirichlet prior per class (ours: one clean label already dominates the mean)."""
SEM_MAX_COUNT = 65535
"""A cell stops accumulating after this many labels (uint16 storage; ours)."""
CONFUSION_GAIN = 2.0
"""k in the detector's diagonal 1 - k * fp (ours: 0.9 clean, 0.4 at high degradation)."""
CAMERA_FOV = math.pi / 2
"""Horizontal field of view of the camera stack, centred on the heading, in rad (ours)."""
WATER_MIN_DEPTH = 0.05
"""Water deeper than this labels a cell "water" (ours)."""
HEAT_MIN_INTENSITY = 0.3
"""A heat pocket labels "fire/heat" where its Gaussian intensity exceeds this, within its radius (ours)."""
FEATURE_RADIUS = 0.5
"""Doorway and victim labels cover cells within this many metres of the centre (ours)."""
TRAVERSAL_COST = {"free": 0.0, "rubble": 1.0, "water": 0.5, "fire_heat": 1.0, "doorway": 0.0,
                  "victim": 0.5}
"""Per-class cost that the o_t semantic patch aggregates (ours; off-map reads 1)."""
PATCH_ROWS, PATCH_COLS = 6, 7
"""The 6 x 7 semantic patch of o_t (Sec. 5.1): rows along the heading, columns across it."""
PATCH_SUBSAMPLES = 3
"""Sample points per patch cell along each axis (ours)."""


def semantic_truth(world: World, res: float) -> np.ndarray:
    """(ny, nx) int8 ground-truth class raster of ``world`` at cell size ``res``.

    Later classes override earlier ones where they overlap: water, doorway, rubble
    (RUBBLE, BLOCKED_DOOR and DEBRIS polygons, so a blocked doorway reads rubble), fire/heat,
    victim. Cell (iy, ix) has centre ((ix + 0.5) res, (iy + 0.5) res).
    """
    w, h = world.size
    ny, nx = int(math.ceil(h / res - 1e-9)), int(math.ceil(w / res - 1e-9))
    cx = (np.arange(nx) + 0.5) * res
    cy = (np.arange(ny) + 0.5) * res
    px, py = np.meshgrid(cx, cy)
    truth = np.zeros((ny, nx), dtype=np.int8)
    if world.water_depth.size > 1 or world.water_depth.any():
        pts = np.stack([px.ravel(), py.ravel()], axis=1)
        depth = world.grid_value(world.water_depth, pts).reshape(ny, nx)
        truth[depth > WATER_MIN_DEPTH] = SEM_WATER
    for x, y, *_ in world.doorways:
        truth[(px - x) ** 2 + (py - y) ** 2 <= FEATURE_RADIUS ** 2] = SEM_DOORWAY
    kinds = np.asarray(world.obstacle_kind)
    debris = [poly for poly, k in zip(world.obstacles, kinds, strict=True)
              if k in (RUBBLE, BLOCKED_DOOR, DEBRIS)]
    truth[rasterize_polygons(debris, (ny, nx), res)] = SEM_RUBBLE
    for x, y, radius, peak in world.heat_pockets:
        d2 = (px - x) ** 2 + (py - y) ** 2
        hot = (d2 <= radius ** 2) & (peak * np.exp(-0.5 * d2 / radius ** 2) > HEAT_MIN_INTENSITY)
        truth[hot] = SEM_FIRE
    for x, y in world.victims:
        truth[(px - x) ** 2 + (py - y) ** 2 <= FEATURE_RADIUS ** 2] = SEM_VICTIM
    return truth


def confusion_matrix(level_fp: float, n_classes: int = 6,
                     gain: float = CONFUSION_GAIN) -> np.ndarray:
    """(C, C) row-stochastic detector confusion: row = true class, column = label.

    The diagonal is 1 - gain * level_fp, the rest of the row is spread evenly, so confusion
    grows with the degradation level's victim-detector FP rate (Sec. 7.2).

    Raises:
        ValueError: if the diagonal would fall below chance (1 / C).
    """
    diag = 1.0 - gain * float(level_fp)
    if not 1.0 / n_classes <= diag <= 1.0:
        raise ValueError(f"level_fp={level_fp} with gain={gain} gives a detector diagonal of "
                         f"{diag:.3f}, outside [1/C, 1]; lower the gain or the FP rate")
    off = (1.0 - diag) / (n_classes - 1)
    m = np.full((n_classes, n_classes), off)
    np.fill_diagonal(m, diag)
    return m


@njit(cache=True, inline="always")
def _uniform(seed, counter):
    """Counter-based uniform in [0, 1) (splitmix64), deterministic under any threading."""
    z = seed + np.uint64(counter) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, parallel=True)
def _observe_kernel(counts, cost_grid, truth, cshapes, stamp, fshapes, scan_id, factor, res_c,
                    poses, true_poses, cum_conf, seeds, active, vision_range, half_fov, f_lut,
                    s_lut, prior, inv_log2c, max_count, cost, h_sum):
    n_b = poses.shape[0]
    n_c = counts.shape[3]
    prior_total = prior * n_c
    rc = vision_range / res_c
    cos_half_fov = math.cos(half_fov)
    c2 = cos_half_fov * cos_half_fov
    for b in prange(n_b):
        sid = scan_id[b]
        if not active[b] or sid == 0:
            continue
        ny, nx = cshapes[b, 0], cshapes[b, 1]
        fny, fnx = fshapes[b, 0], fshapes[b, 1]
        cx = poses[b, 0] / res_c
        cy = poses[b, 1] / res_c
        hx = math.cos(poses[b, 2])
        hy = math.sin(poses[b, 2])
        # The detector labels what is really there: a cell seen at a robot-frame offset from
        # the estimated pose lies at that offset from the true pose.
        dth = true_poses[b, 2] - poses[b, 2]
        rc_, rs_ = math.cos(dth), math.sin(dth)
        tcx = true_poses[b, 0] / res_c
        tcy = true_poses[b, 1] / res_c
        dh = 0.0
        # Bounding box of the view sector: apex, both edge ends, and the axis extremes
        # that fall inside the FOV.
        x_lo = x_hi = cx
        y_lo = y_hi = cy
        for q in range(6):
            if q < 2:
                ang = poses[b, 2] + (half_fov if q == 0 else -half_fov)
            else:
                ang = 0.5 * math.pi * (q - 2)
                off = ang - poses[b, 2]
                if abs(math.atan2(math.sin(off), math.cos(off))) > half_fov:
                    continue
            ex = cx + rc * math.cos(ang)
            ey = cy + rc * math.sin(ang)
            x_lo, x_hi = min(x_lo, ex), max(x_hi, ex)
            y_lo, y_hi = min(y_lo, ey), max(y_hi, ey)
        for jy in range(max(0, int(math.floor(y_lo))), min(ny, int(math.floor(y_hi)) + 1)):
            for jx in range(max(0, int(math.floor(x_lo))), min(nx, int(math.floor(x_hi)) + 1)):
                dx = jx + 0.5 - cx
                dy = jy + 0.5 - cy
                d2 = dx * dx + dy * dy
                if d2 > rc * rc:
                    continue
                # Inside the FOV cone: angle to the heading <= half FOV, without atan2.
                dot = dx * hx + dy * hy
                if cos_half_fov >= 0.0:
                    if dot < 0.0 or dot * dot < c2 * d2:
                        continue
                elif dot < 0.0 and dot * dot > c2 * d2:
                    continue
                seen = False
                for fy in range(jy * factor, min(jy * factor + factor, fny)):
                    for fx in range(jx * factor, min(jx * factor + factor, fnx)):
                        if stamp[b, fy, fx] == sid:
                            seen = True
                if not seen:
                    continue
                n = 0
                t = 0.0
                e = 0.0
                for c in range(n_c):
                    k = counts[b, jy, jx, c]
                    n += k
                    t += f_lut[k]
                    e += (prior + k) * cost[c]
                if n >= max_count:
                    continue
                tx = int(math.floor(tcx + rc_ * dx - rs_ * dy))
                ty = int(math.floor(tcy + rs_ * dx + rc_ * dy))
                if tx < 0 or ty < 0 or tx >= nx or ty >= ny:
                    continue
                u = _uniform(seeds[b], jy * nx + jx)
                row = truth[b, ty, tx]
                label = n_c - 1
                for c in range(n_c):
                    if u < cum_conf[b, row, c]:
                        label = c
                        break
                # H = log2 S - sum_c a_c log2 a_c / S; one count changes one term (Sec. 4.2).
                k = counts[b, jy, jx, label]
                counts[b, jy, jx, label] = k + 1
                t_new = t - f_lut[k] + f_lut[k + 1]
                s_old = prior_total + n
                dh += ((s_lut[n + 1] - t_new / (s_old + 1.0))
                       - (s_lut[n] - t / s_old)) * inv_log2c
                cost_grid[b, jy, jx] = (e + cost[label]) / (s_old + 1.0)
        h_sum[b] += dh


@njit(cache=True, parallel=True)
def _patch_kernel(cost_grid, cshapes, res_c, poses, half, rows, cols, sub, which, threads,
                  out):
    """The patch of each episode in ``which``: sample point (u, v) of a robot-centred,
    heading-aligned frame lies at ``(x + u cos - v sin, y + u sin + v cos)``, summed in that
    order; the along- and across-heading offsets of the points, each column of points'
    ``v sin``, ``v cos`` and each row of points' ``x + u cos``, ``y + u sin`` are computed
    once, not once per point.

    Each patch first reads the cost of all its points (1 off the map), point row by point
    row, then sums each patch cell's points in the order (sub-row, sub-column): the reads
    of a patch are independent of one another, not interleaved with the sums. The rows of
    ``which`` run in ``threads`` parallel chunks, each with its own scratch."""
    du = 2.0 * half / rows
    dv = 2.0 * half / cols
    n_u, n_v = rows * sub, cols * sub
    us = np.empty(n_u)
    vs = np.empty(n_v)
    for r in range(rows):
        for su in range(sub):
            # Row 0 is the front edge, column 0 the left edge (heading points up).
            us[r * sub + su] = half - (r + (su + 0.5) / sub) * du
    for c in range(cols):
        for sv in range(sub):
            vs[c * sub + sv] = half - (c + (sv + 0.5) / sub) * dv
    n_chunks = max(min(threads, which.size), 1)
    vals = np.empty((n_chunks, n_u, n_v))
    vsin = np.empty((n_chunks, n_v))
    vcos = np.empty((n_chunks, n_v))
    for t in prange(n_chunks):
        for i in range(t * which.size // n_chunks, (t + 1) * which.size // n_chunks):
            b = which[i]
            ny, nx = cshapes[b, 0], cshapes[b, 1]
            hx = math.cos(poses[b, 2])
            hy = math.sin(poses[b, 2])
            px, py = poses[b, 0], poses[b, 1]
            for k in range(n_v):
                vsin[t, k] = vs[k] * hy
                vcos[t, k] = vs[k] * hx
            for iu in range(n_u):
                u = us[iu]
                ax = px + u * hx
                ay = py + u * hy
                for k in range(n_v):
                    jx = int(math.floor((ax - vsin[t, k]) / res_c))
                    jy = int(math.floor((ay + vcos[t, k]) / res_c))
                    if jx < 0 or jy < 0 or jx >= nx or jy >= ny:
                        vals[t, iu, k] = 1.0
                    else:
                        vals[t, iu, k] = cost_grid[b, jy, jx]
            for r in range(rows):
                for c in range(cols):
                    acc = 0.0
                    for su in range(sub):
                        for sv in range(sub):
                            acc += vals[t, r * sub + su, c * sub + sv]
                    out[b, r * cols + c] = acc / (sub * sub)


class SemanticMap:
    """Dirichlet class posteriors of B episodes on a grid coarser by ``SEM_FACTOR``.

    Args:
        n: number of episodes B.
        shapes: B occupancy grid shapes (ny, nx) at ``cfg.resolution``; the semantic grid of
            episode b is (ceil(ny / SEM_FACTOR), ceil(nx / SEM_FACTOR)).
        cfg: the map settings (resolution, class set, local radius).
        truths: B ground-truth class rasters from ``semantic_truth(world, cfg.resolution *
            SEM_FACTOR)``; cropped or zero-padded to the semantic grid. None: all "free".
        vision_range: camera range in m (``DetectorConfig.visual_range``).
        fov: camera field of view in rad.

    Attributes:
        counts: (B, NY, NX, C) uint16 label counts (the prior is added on read).
        truth: (B, NY, NX) int8 true classes used by the simulated detector.
        class_cost: (C,) traversal cost per class (``TRAVERSAL_COST``).
        cost_grid: (B, NY, NX) float32 expected traversal cost sum_c pi_c class_cost_c of
            each cell, kept up to date by ``observe``.
        h_sum: (B,) sum of normalised cell entropies, in [0, cells].
    """

    def __init__(self, n: int, shapes: list[tuple[int, int]], cfg: MapConfig, *,
                 truths: list[np.ndarray] | None = None,
                 vision_range: float = DetectorConfig.visual_range,
                 fov: float = CAMERA_FOV) -> None:
        if len(shapes) != n:
            raise ValueError(f"got {len(shapes)} shapes for n={n} episodes; pass one per episode")
        if truths is not None and len(truths) != n:
            raise ValueError(f"got {len(truths)} truth rasters for n={n} episodes")
        self.n = n
        self.classes = tuple(cfg.semantic_classes)
        n_c = len(self.classes)
        if n_c != SEM_VICTIM + 1:
            raise ValueError(f"the semantic layer expects the {SEM_VICTIM + 1} classes of Sec. "
                             f"4.1 in order, got {self.classes}")
        self.factor = SEM_FACTOR
        self.res = float(cfg.resolution) * SEM_FACTOR
        self.local_radius = float(cfg.local_radius)
        self.vision_range = float(vision_range)
        self.fov = float(fov)
        self.prior = SEM_PRIOR
        self.fine_shapes = np.array(shapes, dtype=np.int64).reshape(n, 2)
        self.shapes = (self.fine_shapes + SEM_FACTOR - 1) // SEM_FACTOR
        ny, nx = self.shapes.max(axis=0)
        self.counts = np.zeros((n, ny, nx, n_c), dtype=np.uint16)
        self.truth = np.zeros((n, ny, nx), dtype=np.int8)
        self.cost_grid = np.zeros((n, ny, nx), dtype=np.float32)
        self.h_sum = np.zeros(n, dtype=np.float64)
        k = np.arange(SEM_MAX_COUNT + 1, dtype=np.float64)
        self._f_lut = (SEM_PRIOR + k) * np.log2(SEM_PRIOR + k)
        self._s_lut = np.log2(n_c * SEM_PRIOR + k)
        self.class_cost = np.array([TRAVERSAL_COST.get(c, 1.0) for c in self.classes])
        self._cum: tuple[tuple, np.ndarray] | None = None
        for b in range(n):
            self.reset(b, truth=None if truths is None else truths[b])

    def reset(self, b: int, shape: tuple[int, int] | None = None,
              truth: np.ndarray | None = None) -> None:
        """Forget episode ``b``'s labels; optionally a new occupancy ``shape`` and ``truth``."""
        if shape is not None:
            self.fine_shapes[b] = shape
            self.shapes[b] = (np.asarray(shape) + SEM_FACTOR - 1) // SEM_FACTOR
        ny, nx = (int(v) for v in self.shapes[b])
        if ny > self.counts.shape[1] or nx > self.counts.shape[2]:
            gy, gx = max(ny, self.counts.shape[1]), max(nx, self.counts.shape[2])
            counts = np.zeros((self.n, gy, gx, self.counts.shape[3]), dtype=np.uint16)
            counts[:, :self.counts.shape[1], :self.counts.shape[2]] = self.counts
            tr = np.zeros((self.n, gy, gx), dtype=np.int8)
            tr[:, :self.truth.shape[1], :self.truth.shape[2]] = self.truth
            cg = np.zeros((self.n, gy, gx), dtype=np.float32)
            cg[:, :self.cost_grid.shape[1], :self.cost_grid.shape[2]] = self.cost_grid
            self.counts, self.truth, self.cost_grid = counts, tr, cg
        self.counts[b] = 0
        self.cost_grid[b] = float(self.class_cost.mean())
        self.truth[b] = 0
        if truth is not None:
            ty, tx = min(ny, truth.shape[0]), min(nx, truth.shape[1])
            self.truth[b, :ty, :tx] = truth[:ty, :tx]
        self.h_sum[b] = float(ny * nx)

    def observe(self, poses: np.ndarray, occ: OccupancyGrid, confusion: np.ndarray,
                rng: RowStreams | np.random.Generator, active: np.ndarray | None = None,
                true_poses: np.ndarray | None = None) -> None:
        """Add one simulated detector label to every cell seen on the latest scan (Sec. 4.1).

        Call right after ``occ.integrate`` with the same ``active``: "seen" means a LiDAR ray of
        that scan crossed or hit one of the cell's occupancy cells, the cell centre is within
        ``vision_range`` and inside the camera FOV around the estimated heading.

        Args:
            poses: (B, 3) estimated poses.
            occ: the occupancy grid of the same episodes, at ``res / SEM_FACTOR``.
            confusion: (C, C) or (B, C, C) row-stochastic confusion (:func:`confusion_matrix`).
            rng: the episodes' streams: one seed per updated episode; the labels follow.
            active: (B,) bool episodes to update (default: all).
            true_poses: (B, 3) true poses: the label of a cell seen at some offset from the
                estimated pose is the true class at that offset from the true pose (the
                detector sees the world, the map is drawn where the robot believes it is).
                Default: the estimated poses (no drift).
        """
        if occ.n != self.n or abs(occ.res * self.factor - self.res) > 1e-12:
            raise ValueError("occ must hold the same episodes at resolution res / SEM_FACTOR")
        n_c = self.counts.shape[3]
        cum = self._cumulative(confusion)
        active = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, bool)
        # One seed per updated episode, from its own stream.
        rng = as_streams(rng, self.n)
        seeds = np.zeros(self.n, dtype=np.uint64)
        seeds[active] = rng.bits(rows=np.flatnonzero(active))
        _observe_kernel(self.counts, self.cost_grid, self.truth, self.shapes, occ.stamp,
                        occ.shapes, occ.scan_id, self.factor, self.res,
                        np.ascontiguousarray(poses, dtype=np.float64),
                        np.ascontiguousarray(poses if true_poses is None else true_poses,
                                             dtype=np.float64), cum, seeds, active,
                        self.vision_range, 0.5 * self.fov, self._f_lut, self._s_lut,
                        self.prior, 1.0 / math.log2(n_c), SEM_MAX_COUNT, self.class_cost,
                        self.h_sum)

    def _cumulative(self, confusion: np.ndarray) -> np.ndarray:
        """(B, C, C) row-wise cumulative confusion, the last column 1; kept while the
        confusion's values stay the same (they change only when an episode starts)."""
        conf = np.asarray(confusion, dtype=np.float64)
        key = (conf.shape, conf.tobytes())
        if self._cum is None or self._cum[0] != key:
            n_c = self.counts.shape[3]
            cum = np.cumsum(np.broadcast_to(conf, (self.n, n_c, n_c)), axis=2)
            cum[:, :, -1] = 1.0
            self._cum = (key, cum)
        return self._cum[1]

    def alpha(self, b: int) -> np.ndarray:
        """(ny, nx, C) Dirichlet parameters (prior + counts) of episode ``b``."""
        ny, nx = self.shapes[b]
        return self.prior + self.counts[b, :ny, :nx].astype(np.float64)

    def posterior(self, b: int) -> np.ndarray:
        """(ny, nx, C) mean class posterior pi_i of episode ``b`` (Eq. 12)."""
        a = self.alpha(b)
        return a / a.sum(axis=-1, keepdims=True)

    def entropy_global(self) -> np.ndarray:
        """(B,) mean normalised class-posterior entropy over each episode's cells (Sec. 4.2)."""
        return self.h_sum / (self.shapes[:, 0] * self.shapes[:, 1])

    def patch(self, poses: np.ndarray, rows: np.ndarray | None = None,
              out: np.ndarray | None = None) -> np.ndarray:
        """(B, 42) float32 robot-centred, heading-aligned 6 x 7 patch of o_t (Sec. 5.1).

        The patch spans [-r, r] x [-r, r] with r = ``MapConfig.local_radius``; 6 rows along the
        heading (row 0 in front), 7 columns across it (column 0 on the left), flattened row
        by row. Each value is the expected traversal cost sum_c pi_c cost_c (``TRAVERSAL_COST``)
        averaged over 3 x 3 sample points; points off the map count as cost 1.

        With ``rows`` (indices) only those episodes' patches are computed, into ``out``
        (B, 42) float32, whose other rows are kept.
        """
        which, out = selected_rows(self.n, rows, out, (self.n, PATCH_ROWS * PATCH_COLS),
                                   np.float32, "patch")
        _patch_kernel(self.cost_grid, self.shapes, self.res,
                      np.ascontiguousarray(poses, dtype=np.float64), self.local_radius,
                      PATCH_ROWS, PATCH_COLS, PATCH_SUBSAMPLES, which, numba.get_num_threads(),
                      out)
        return out
