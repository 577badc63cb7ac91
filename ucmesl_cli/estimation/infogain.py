"""Expected information gain of candidate viewpoints and the o_t goal direction (Sec. 5.1, 5.4.4).

``information_gain`` scores a 5 x 5 world-aligned grid of candidate viewpoints centred on the
robot, ``IG_SPACING`` apart. From each candidate, ``IG_RAYS`` rays are cast on the belief map
up to the sensor range. Each cell i a ray sees adds

    H(p_i) - E[H(p'_i)],  E[H(p'_i)] = p_i H(l_i + l_occ) + (1 - p_i) H(l_i + l_free)   (Sec. 5.4.4)

(the expected entropy after one observation with the occupancy filter's own inverse sensor
model). Only candidates on believed-free cells (p < known_lo) score: a viewpoint must be one
the robot can stand on, so unknown rock behind a wall never draws it (ours); the others score
-inf, and a robot with no scoring candidate falls back to the nearest frontier.

For speed the rays walk the 4 x 4-cell blocks whose summed gain the occupancy kernel keeps up
to date (``OccupancyGrid.block_gain``): a block crossed adds a quarter of its sum (a ray
crosses about 4 of its 16 cells), and a ray stops after the first block holding a believed-
occupied cell (other than the candidate's own block) or at the map edge. This takes 4x fewer
steps than a cell walk, at the price of stopping rays up to 0.4 m early beside obstacles.
Cells crossed by several rays of one candidate count once per ray; every candidate is
biased alike. About 0.8 ms for B = 64 on two threads, so callers refresh the scores every
``IG_EVERY`` control steps and re-aim at the cached target every step with
:func:`direction_to` (or pass the cached ``ig`` to :func:`goal_direction`).

``goal_direction`` gives the robot-frame unit vector of o_t along a grid path
(:mod:`ucmesl_cli.estimation.goalpath`): to a look-ahead waypoint on the path to the
argmax-IG candidate among those reachable from the robot in search mode (Sec. 5.4.4; the
unreachable ones score -inf), otherwise, or when no candidate is reachable, on the path to the
nearest reachable frontier (Sec. 5.1); zeros when there is none. A straight line to the target
would run through walls. :func:`nearest_frontier` and :func:`best_candidate` are the
straight-line searches (no reachability), kept for inspection.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ucmesl_cli._jit import njit, prange
from ucmesl_cli.estimation.goalpath import GoalPlanner
from ucmesl_cli.estimation.occupancy import GAIN_BLOCK, OccupancyGrid
from ucmesl_cli.numerics import and_rows
from ucmesl_cli.rowsel import per_episode
from ucmesl_cli.sim.raster import dda_start

IG_GRID = 5
"""Candidates per side of the viewpoint grid (Sec. 5.4.4: 5 x 5)."""
IG_SPACING = 1.5
"""Spacing of the candidate viewpoints in m (ours)."""
IG_RAYS = 16
"""Rays cast from each candidate over 360 deg (ours)."""
IG_EVERY = 20
"""Recommended refresh period of the IG targets in control steps, 2 s (ours)."""
FRONTIER_RADIUS = 10.0
"""Nearest-frontier search radius in m (ours)."""
FRONTIER_MIN_DISTANCE = 0.3
"""Frontier cells and candidates closer than this to the robot are ignored (ours)."""


@njit(cache=True, parallel=True)
def _ig_kernel(logodds, block_gain, block_occ, shapes, cand, max_range, active, n_rays, res,
               block, l_lo, out):
    """IG of each active row's candidates; -inf for a candidate off the map or not on a
    believed-free cell (log odds >= l_lo, both float32)."""
    n_b, n_k = cand.shape[0], cand.shape[1]
    res_b = res * block
    for job in prange(n_b * n_k):
        b = job // n_k
        k = job - b * n_k
        if not active[b]:
            out[b, k] = -np.inf
            continue
        ny, nx = shapes[b, 0], shapes[b, 1]
        fx = int(math.floor(cand[b, k, 0] / res))
        fy = int(math.floor(cand[b, k, 1] / res))
        if fx < 0 or fy < 0 or fx >= nx or fy >= ny or logodds[b, fy, fx] >= l_lo:
            out[b, k] = -np.inf
            continue
        nby = (ny + block - 1) // block
        nbx = (nx + block - 1) // block
        px = cand[b, k, 0] / res_b
        py = cand[b, k, 1] / res_b
        t_end = max_range[b] / res_b
        total = 0.0
        for r in range(n_rays):
            a = 2.0 * math.pi * r / n_rays
            cx = math.cos(a)
            cy = math.sin(a)
            ix = int(math.floor(px))
            iy = int(math.floor(py))
            sx, tx, dtx, sy, ty, dty = dda_start(px, py, cx, cy)
            t_enter = 0.0
            first = True
            while 0 <= ix < nbx and 0 <= iy < nby and t_enter < t_end:
                # A ray crosses about `block` of the block's block^2 cells.
                total += block_gain[b, iy, ix] / block
                if block_occ[b, iy, ix] > 0 and not first:
                    break
                first = False
                if tx < ty:
                    t_enter = tx
                    ix += sx
                    tx += dtx
                else:
                    t_enter = ty
                    iy += sy
                    ty += dty
        out[b, k] = total


@njit(cache=True, inline="always")
def _is_frontier(logodds, b, iy, ix, ny, nx, l_hi, l_lo):
    if not logodds[b, iy, ix] < l_lo:
        return False
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        jy, jx = iy + dy, ix + dx
        if 0 <= jy < ny and 0 <= jx < nx:
            lv = logodds[b, jy, jx]
            if l_lo <= lv <= l_hi:
                return True
    return False


@njit(cache=True, parallel=True)
def _frontier_kernel(logodds, shapes, positions, active, res, l_hi, l_lo, max_ring, min_d,
                     out, found):
    n_b = positions.shape[0]
    for b in prange(n_b):
        found[b] = False
        if not active[b]:
            continue
        ny, nx = shapes[b, 0], shapes[b, 1]
        px = positions[b, 0] / res
        py = positions[b, 1] / res
        cx = int(math.floor(px))
        cy = int(math.floor(py))
        best = np.inf
        min_d2 = min_d * min_d
        for ring in range(max_ring + 1):
            # Every cell of this ring is at least ring - 1 cells from the robot.
            if found[b] and (ring - 1) * (ring - 1) > best:
                break
            for t in range(-ring, ring + 1):
                for side in range(4):
                    if side == 0:
                        iy, ix = cy - ring, cx + t
                    elif side == 1:
                        iy, ix = cy + ring, cx + t
                    elif side == 2:
                        iy, ix = cy + t, cx - ring
                    else:
                        iy, ix = cy + t, cx + ring
                    if (side >= 2 and (t == -ring or t == ring)) or (ring == 0 and side > 0):
                        continue
                    if iy < 0 or ix < 0 or iy >= ny or ix >= nx:
                        continue
                    dx = ix + 0.5 - px
                    dy = iy + 0.5 - py
                    d2 = dx * dx + dy * dy
                    if d2 < min_d2 or d2 >= best:
                        continue
                    if _is_frontier(logodds, b, iy, ix, ny, nx, l_hi, l_lo):
                        best = d2
                        found[b] = True
                        out[b, 0] = (ix + 0.5) * res
                        out[b, 1] = (iy + 0.5) * res


@functools.lru_cache(maxsize=8)
def _grid_offsets(spacing: float, size: int) -> np.ndarray:
    """(size^2, 2) read-only offsets of the candidate grid, row-major."""
    offs = (np.arange(size) - (size - 1) / 2.0) * spacing
    oy, ox = np.meshgrid(offs, offs, indexing="ij")
    grid = np.stack([ox.ravel(), oy.ravel()], axis=1)
    grid.flags.writeable = False
    return grid


def candidate_grid(poses: np.ndarray, spacing: float = IG_SPACING,
                   size: int = IG_GRID) -> np.ndarray:
    """(B, size^2, 2) world-aligned candidate viewpoints centred on each robot, row-major."""
    grid = _grid_offsets(float(spacing), int(size))
    poses = np.asarray(poses, dtype=np.float64)
    out = np.empty((poses.shape[0], grid.shape[0], 2))
    _candidate_kernel(poses, grid, out)
    return out


@njit(cache=True)
def _candidate_kernel(poses, grid, out):  # pragma: no cover
    """out[b, k] = poses[b, :2] + grid[k]: the broadcast sum, float for float."""
    for b in range(poses.shape[0]):
        for k in range(grid.shape[0]):
            out[b, k, 0] = poses[b, 0] + grid[k, 0]
            out[b, k, 1] = poses[b, 1] + grid[k, 1]


def information_gain(occ: OccupancyGrid, poses: np.ndarray, max_range: np.ndarray | float, *,
                     spacing: float = IG_SPACING, n_rays: int = IG_RAYS,
                     active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Expected information gain IG(f) of the 5 x 5 candidate viewpoints (Sec. 5.4.4).

    Args:
        occ: the belief maps.
        poses: (B, 3) estimated poses; the grid is centred on each robot.
        max_range: (B,) or scalar ray length in m (the LiDAR max range).
        spacing: candidate spacing in m.
        n_rays: rays per candidate over 360 deg.
        active: (B,) bool episodes to score; others get -inf.

    Returns:
        ig: (B, 25) expected entropy reduction in bits; -inf for invalid candidates.
        candidates: (B, 25, 2) world positions of the candidates.
    """
    n = occ.n
    cand = candidate_grid(poses, spacing)
    ig = np.empty(cand.shape[:2], dtype=np.float64)
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    rng_b = per_episode(max_range, n)
    # A viewpoint must lie in believed-free space: the kernel scores no other. The float32
    # log odds are compared with the float32 threshold, as numpy compares them with l_lo.
    _ig_kernel(occ.logodds, occ.block_gain, occ.block_occ, occ.shapes, cand, rng_b, active,
               int(n_rays), occ.res, GAIN_BLOCK, np.float32(occ.l_lo), ig)
    return ig, cand


def nearest_frontier(occ: OccupancyGrid, positions: np.ndarray, *,
                     radius: float = FRONTIER_RADIUS,
                     active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest frontier cell centre of each robot (Sec. 5.1 goal direction).

    Args:
        occ: the belief maps.
        positions: (B, 2) or (B, 3) estimated robot positions.
        radius: search radius in m.
        active: (B,) bool episodes to search.

    Returns:
        targets: (B, 2) world positions (meaningless where not found).
        found: (B,) bool.
    """
    n = occ.n
    pos = np.ascontiguousarray(np.asarray(positions, dtype=np.float64)[:, :2])
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    out = np.zeros((n, 2), dtype=np.float64)
    found = np.zeros(n, dtype=bool)
    _frontier_kernel(occ.logodds, occ.shapes, pos, active, occ.res, occ.l_hi, occ.l_lo,
                     int(math.ceil(radius / occ.res)), FRONTIER_MIN_DISTANCE / occ.res, out,
                     found)
    return out, found


def direction_to(poses: np.ndarray, targets: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, 2) robot-frame unit vectors from each pose to its target; zeros where not valid."""
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    out = np.empty((poses.shape[0], 2))
    _direction_kernel(poses, np.ascontiguousarray(targets, dtype=np.float64),
                      np.ascontiguousarray(valid, dtype=np.bool_), np.cos(poses[:, 2]),
                      np.sin(poses[:, 2]), out)
    return out


@njit(cache=True)
def _direction_kernel(poses, targets, valid, cos_th, sin_th, out):  # pragma: no cover
    """:func:`direction_to` after numpy's cos and sin of the headings: the rotation, the
    2-norm (sqrt of the two squares' sum) and the masked division, float for float."""
    for b in range(poses.shape[0]):
        dx = targets[b, 0] - poses[b, 0]
        dy = targets[b, 1] - poses[b, 1]
        c, s = cos_th[b], sin_th[b]
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        norm = np.sqrt(lx * lx + ly * ly)
        if valid[b] and norm > 1e-9:
            out[b, 0] = lx / norm
            out[b, 1] = ly / norm
        else:
            out[b, 0] = 0.0
            out[b, 1] = 0.0


@njit(cache=True)
def _best_kernel(ig, candidates, poses, rows, min_d, targets, found):  # pragma: no cover
    """For each row b with ``rows[b]``: the candidate of greatest IG among those at least
    ``min_d`` from the pose (np.argmax: the first maximum, or the first NaN), into
    ``targets[b]``, and whether its score is finite into ``found[b]``."""
    for b in range(ig.shape[0]):
        if not rows[b]:
            continue
        best, k = -np.inf, 0
        for j in range(ig.shape[1]):
            dx = candidates[b, j, 0] - poses[b, 0]
            dy = candidates[b, j, 1] - poses[b, 1]
            score = ig[b, j] if np.sqrt(dx * dx + dy * dy) >= min_d else -np.inf
            if j == 0:
                best = score
            elif not score <= best:  # numpy's argmax: a NaN wins and ends the search
                best, k = score, j
            if np.isnan(best):
                break
        targets[b, 0] = candidates[b, k, 0]
        targets[b, 1] = candidates[b, k, 1]
        found[b] = np.isfinite(best)


def best_candidate(ig: np.ndarray, candidates: np.ndarray,
                   poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """argmax-IG candidate of each robot, ignoring the one under the robot.

    Returns:
        targets: (B, 2) world positions; found: (B,) bool (False if every score is -inf).
    """
    n = ig.shape[0]
    targets = np.empty((n, 2))
    found = np.empty(n, dtype=bool)
    _best_kernel(np.ascontiguousarray(ig, dtype=np.float64),
                 np.ascontiguousarray(candidates, dtype=np.float64),
                 np.ascontiguousarray(poses, dtype=np.float64), np.ones(n, dtype=bool),
                 FRONTIER_MIN_DISTANCE, targets, found)
    return targets, found


def goal_direction(occ: OccupancyGrid, poses: np.ndarray, search_mode: np.ndarray, *,
                   max_range: np.ndarray | float | None = None,
                   ig: np.ndarray | None = None, candidates: np.ndarray | None = None,
                   active: np.ndarray | None = None) -> np.ndarray:
    """(B, 2) robot-frame unit vector of o_t's goal direction (Sec. 5.1, 5.4.4).

    It points at the look-ahead waypoint of a grid path (:class:`GoalPlanner`) to the best
    reachable IG candidate (search mode) or to the nearest reachable frontier.

    Args:
        occ: the belief maps.
        poses: (B, 3) estimated poses.
        search_mode: (B,) bool, H_global >= h_search: aim at the argmax-IG candidate.
        max_range: sensor range for the IG rays; needed unless ``ig`` is given.
        ig: optional (B, 25) precomputed scores (from a lower-rate refresh).
        candidates: their (B, 25, 2) positions, with ``ig``.
        active: (B,) bool episodes to aim (default all); the others get zeros.

    Returns:
        (B, 2) unit vectors, zeros where there is no reachable target.
    """
    n = occ.n
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    search = np.empty(n, dtype=bool)
    any_search = and_rows(np.asarray(search_mode, dtype=bool), active, search) > 0
    if ig is not None and candidates is None:
        raise ValueError("pass the candidates returned with ig")
    if any_search and ig is None:
        if max_range is None:
            raise ValueError("goal_direction needs max_range (or a precomputed ig) in "
                             "search mode")
        ig, candidates = information_gain(occ, poses, max_range, active=search)
    planner = GoalPlanner(n, occ.res)
    planner.plan(occ, poses, active, search, ig, candidates)
    waypoints, found = planner.aim(occ, poses, active)
    return direction_to(poses, waypoints, found)
