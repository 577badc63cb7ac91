"""Grid paths to the o_t goal: reachable targets and a look-ahead waypoint (Sec. 5.1, 5.4.4).

The goal direction of o_t points at a target (the argmax-IG viewpoint in search mode, else the
nearest frontier). A straight line to it runs through walls, so a robot that turns toward it
drives into them. Here every target must be reachable over the belief map, and the direction
points along a grid path to it (ours):

* **A coarse window.** Around each robot, a square of ``2 * PLAN_WINDOW`` m (the 6 m candidate
  grid of ``infogain`` and a margin) is cut from the 0.1 m belief into cells of
  ``PLAN_CELLS`` x ``PLAN_CELLS`` fine cells (0.2 m), aligned to the map. A coarse cell is
  *hard* if any fine cell in it is believed occupied (p > known_hi) or it lies off the map,
  *unknown* if none of its fine cells is known, else free. Free cells within
  :func:`dilation_cells` (Chebyshev) of a hard cell are *soft*: a robot centred on a free
  cell is at least ``PLAN_CLEARANCE`` m from every believed-occupied fine cell.
* **One search per robot.** An 8-connected Dijkstra from the robot's cell (moves cost 1 and
  sqrt 2, no corner cutting) over free cells gives path lengths to every cell, so one search
  serves all 25 candidates and the frontier fallback. The robot's own cell is always
  passable, and soft cells within ``PLAN_ESCAPE`` cells of it too, so a robot beside a wall
  can still plan its way out.
* **Targets.** A candidate viewpoint scores its IG only if its coarse cell was reached
  (others -inf); the search-mode target is the best of them at least
  ``FRONTIER_MIN_DISTANCE`` from the robot. Otherwise (not in search mode, or no candidate
  reachable) the target is the nearest reachable frontier by path length: a reached cell
  4-adjacent to an unknown cell of the window. No target: no goal.
* **The waypoint.** The path (coarse cell centres from the robot, ending at the target) is
  kept, and between refreshes the goal is re-aimed at the point ``LOOKAHEAD`` m along it
  from the path point nearest the robot (searched from the last one onward, so the robot
  never aims backwards along a path that folds back), or at the last point before that the
  robot sees with a margin (``LINE_MARGIN``), so the look-ahead does not cut a corner.

The kernels loop over robots in parallel; the coarse-grid, Dijkstra and frontier helpers are
checked against pure-Python references in ``tests/estimation/test_goalpath.py``.
"""

from __future__ import annotations

import math

import numpy as np

from ucmesl_cli._jit import njit, prange

PLAN_CELLS = 2
"""Fine cells per side of a planning cell: 0.2 m cells on the 0.1 m belief (ours)."""
PLAN_WINDOW = 6.0
"""Half-width in m of the planning window around the robot: the 3 m half-width of the
candidate grid plus 3 m (ours)."""
PLAN_CLEARANCE = 0.25
"""Least distance in m from a path cell centre to a believed-occupied fine cell, about the
footprint's half width plus a margin (ours)."""
PLAN_ESCAPE = 2
"""Soft cells within this many planning cells (Chebyshev) of the robot are passable (ours)."""
LOOKAHEAD = 0.8
"""The goal points at the path point this far along the path, in m (ours)."""
LINE_MARGIN = 1
"""The line from the robot to its waypoint keeps this many fine cells (Chebyshev) from every
believed-occupied cell: the waypoint is the last path point within ``LOOKAHEAD`` before the
first one out of such sight, so the look-ahead never cuts a corner (ours)."""
PATH_POINTS = 96
"""Path points kept per robot (about 19 m at 0.2 m cells); longer paths keep their start."""
MIN_TARGET_DISTANCE = 0.3
"""Targets (candidates, frontier cells) nearer to the robot than this are ignored, in m
(``infogain.FRONTIER_MIN_DISTANCE``)."""

FREE, SOFT, HARD, UNKNOWN = 0, 1, 2, 3
"""Planning-cell states."""

_DIAG = math.sqrt(2.0)


def dilation_cells(res: float, cells: int = PLAN_CELLS,
                   clearance: float = PLAN_CLEARANCE) -> int:
    """Chebyshev dilation k (planning cells) with (k + 1/2) * cell size >= ``clearance``."""
    c = res * cells
    return max(0, int(math.ceil(clearance / c - 0.5 - 1e-9)))


@njit(cache=True)
def _window_states(logodds, b, ny, nx, ox, oy, f, l_hi, l_lo, k, states):  # pragma: no cover
    """Fill ``states`` (w, w) uint8 with the planning-cell states of row ``b``'s window whose
    corner cell is the coarse cell (oy, ox) of the map (see the module docstring)."""
    w = states.shape[0]
    for wy in range(w):
        for wx in range(w):
            y0 = (oy + wy) * f
            x0 = (ox + wx) * f
            n_in = 0
            n_occ = 0
            n_free = 0
            for fy in range(y0, y0 + f):
                if fy < 0 or fy >= ny:
                    continue
                for fx in range(x0, x0 + f):
                    if fx < 0 or fx >= nx:
                        continue
                    n_in += 1
                    lv = logodds[b, fy, fx]
                    if lv > l_hi:
                        n_occ += 1
                    elif lv < l_lo:
                        n_free += 1
            if n_in == 0 or n_occ > 0:
                states[wy, wx] = HARD
            elif n_free == 0:
                states[wy, wx] = UNKNOWN
            else:
                states[wy, wx] = FREE
    if k <= 0:
        return
    for wy in range(w):
        for wx in range(w):
            if states[wy, wx] != FREE:
                continue
            near = False
            for jy in range(max(wy - k, 0), min(wy + k + 1, w)):
                for jx in range(max(wx - k, 0), min(wx + k + 1, w)):
                    if states[jy, jx] == HARD:
                        near = True
            if near:
                states[wy, wx] = SOFT


@njit(cache=True, inline="always")
def _passable(states, sy, sx, y, x, escape):  # pragma: no cover
    s = states[y, x]
    if s == FREE or (y == sy and x == sx):
        return True
    return s == SOFT and abs(y - sy) <= escape and abs(x - sx) <= escape


@njit(cache=True)
def _heap_push(hk, hv, n, key, val):  # pragma: no cover
    i = n
    hk[i] = key
    hv[i] = val
    while i > 0:
        p = (i - 1) // 2
        if hk[p] < hk[i] or (hk[p] == hk[i] and hv[p] <= hv[i]):
            break
        hk[p], hk[i] = hk[i], hk[p]
        hv[p], hv[i] = hv[i], hv[p]
        i = p
    return n + 1


@njit(cache=True)
def _heap_pop(hk, hv, n):  # pragma: no cover
    """Remove the least (key, val) of the n-entry heap; returns the new size."""
    n -= 1
    hk[0] = hk[n]
    hv[0] = hv[n]
    i = 0
    while True:
        a = 2 * i + 1
        if a >= n:
            break
        c = a
        bb = a + 1
        if bb < n and (hk[bb] < hk[a] or (hk[bb] == hk[a] and hv[bb] < hv[a])):
            c = bb
        if hk[i] < hk[c] or (hk[i] == hk[c] and hv[i] <= hv[c]):
            break
        hk[c], hk[i] = hk[i], hk[c]
        hv[c], hv[i] = hv[i], hv[c]
        i = c
    return n


@njit(cache=True)
def _dijkstra(states, sy, sx, escape, dist, parent):  # pragma: no cover
    """8-connected Dijkstra over the passable cells of ``states`` (w, w) from (sy, sx):
    ``dist`` (w*w,) path lengths in cells (inf: not reached), ``parent`` (w*w,) flat index
    (-1: none). A diagonal move needs both cells beside it passable."""
    w = states.shape[0]
    n_cells = w * w
    for i in range(n_cells):
        dist[i] = np.inf
        parent[i] = -1
    # Lazy deletion: a cell enters the heap at most once per improvement (<= 8 times).
    cap = 8 * n_cells + 1
    hk = np.empty(cap, dtype=np.float64)
    hv = np.empty(cap, dtype=np.int64)
    s = sy * w + sx
    dist[s] = 0.0
    n = _heap_push(hk, hv, 0, 0.0, s)
    dys = (-1, 1, 0, 0, -1, -1, 1, 1)
    dxs = (0, 0, -1, 1, -1, 1, -1, 1)
    while n > 0:
        d = hk[0]
        i = hv[0]
        n = _heap_pop(hk, hv, n)
        if d > dist[i]:
            continue
        iy = i // w
        ix = i - iy * w
        for m in range(8):
            jy = iy + dys[m]
            jx = ix + dxs[m]
            if jy < 0 or jx < 0 or jy >= w or jx >= w:
                continue
            if not _passable(states, sy, sx, jy, jx, escape):
                continue
            step = 1.0
            if m >= 4:
                if not (_passable(states, sy, sx, iy, jx, escape)
                        and _passable(states, sy, sx, jy, ix, escape)):
                    continue
                step = _DIAG
            j = jy * w + jx
            nd = d + step
            if nd < dist[j]:
                dist[j] = nd
                parent[j] = i
                n = _heap_push(hk, hv, n, nd, j)


@njit(cache=True)
def _nearest_frontier(states, dist, sy, sx, py, px, min_d):  # pragma: no cover
    """Flat index of the reached cell 4-adjacent to an unknown cell with the least path
    length (ties: the lowest index) among those at least ``min_d`` cells (Euclidean, from the
    robot's position (py, px) in window cells to the cell centre) away; -1 if none."""
    w = states.shape[0]
    best = np.inf
    k = -1
    for i in range(w * w):
        if not dist[i] < best:
            continue
        iy = i // w
        ix = i - iy * w
        dy = iy + 0.5 - py
        dx = ix + 0.5 - px
        if dx * dx + dy * dy < min_d * min_d:
            continue
        edge = False
        if iy > 0 and states[iy - 1, ix] == UNKNOWN:
            edge = True
        elif iy < w - 1 and states[iy + 1, ix] == UNKNOWN:
            edge = True
        elif ix > 0 and states[iy, ix - 1] == UNKNOWN:
            edge = True
        elif ix < w - 1 and states[iy, ix + 1] == UNKNOWN:
            edge = True
        if edge:
            best = dist[i]
            k = i
    return k


@njit(cache=True, parallel=True)
def _plan_kernel(logodds, shapes, poses, rows, search, ig, cand, res, f, half, k, escape,
                 l_hi, l_lo, min_d, score, target, valid, path, plen):  # pragma: no cover
    n_b = poses.shape[0]
    n_k = cand.shape[1]
    w = 2 * half + 1
    c = res * f
    p_max = path.shape[1]
    for b in prange(n_b):
        if not rows[b]:
            continue
        ny, nx = shapes[b, 0], shapes[b, 1]
        gx = int(math.floor(math.floor(poses[b, 0] / res) / f))
        gy = int(math.floor(math.floor(poses[b, 1] / res) / f))
        ox = gx - half
        oy = gy - half
        states = np.empty((w, w), dtype=np.uint8)
        _window_states(logodds, b, ny, nx, ox, oy, f, l_hi, l_lo, k, states)
        dist = np.empty(w * w, dtype=np.float64)
        parent = np.empty(w * w, dtype=np.int64)
        _dijkstra(states, half, half, escape, dist, parent)
        # The robot's position in window cells.
        px = poses[b, 0] / c - ox
        py = poses[b, 1] / c - oy
        goal = -1
        tx = 0.0
        ty = 0.0
        best = -np.inf
        for j in range(n_k):
            score[b, j] = -np.inf
            cx = int(math.floor(math.floor(cand[b, j, 0] / res) / f)) - ox
            cy = int(math.floor(math.floor(cand[b, j, 1] / res) / f)) - oy
            if cx < 0 or cy < 0 or cx >= w or cy >= w:
                continue
            if not dist[cy * w + cx] < np.inf:
                continue
            score[b, j] = ig[b, j]
            if not search[b]:
                continue
            ddx = cand[b, j, 0] - poses[b, 0]
            ddy = cand[b, j, 1] - poses[b, 1]
            if math.sqrt(ddx * ddx + ddy * ddy) < min_d * c:
                continue
            if ig[b, j] > best:
                best = ig[b, j]
                goal = cy * w + cx
                tx = cand[b, j, 0]
                ty = cand[b, j, 1]
        if goal < 0:
            goal = _nearest_frontier(states, dist, half, half, py, px, min_d)
            if goal >= 0:
                tx = (ox + goal % w + 0.5) * c
                ty = (oy + goal // w + 0.5) * c
        valid[b] = goal >= 0
        target[b, 0] = tx
        target[b, 1] = ty
        plen[b] = 0
        if goal < 0:
            continue
        # The cells from the goal back to the robot, then the first p_max of them forward.
        back = np.empty(w * w, dtype=np.int64)
        m = 0
        i = goal
        while i >= 0:
            back[m] = i
            m += 1
            i = parent[i]
        keep = min(m, p_max)
        for q in range(keep):
            cell = back[m - 1 - q]
            path[b, q, 0] = (ox + cell % w + 0.5) * c
            path[b, q, 1] = (oy + cell // w + 0.5) * c
        if keep == m:
            path[b, keep - 1, 0] = tx
            path[b, keep - 1, 1] = ty
        plen[b] = keep


@njit(cache=True)
def _clear_line(logodds, b, ny, nx, ax, ay, bx, by, res, l_hi, margin):  # pragma: no cover
    """Whether the segment (ax, ay) -> (bx, by) keeps ``margin`` fine cells (Chebyshev) from
    every believed-occupied fine cell, sampled every half cell; off-map counts as occupied."""
    dx = bx - ax
    dy = by - ay
    n = int(math.ceil(2.0 * math.sqrt(dx * dx + dy * dy) / res)) + 1
    for s in range(n + 1):
        t = s / n
        ix = int(math.floor((ax + t * dx) / res))
        iy = int(math.floor((ay + t * dy) / res))
        for jy in range(iy - margin, iy + margin + 1):
            for jx in range(ix - margin, ix + margin + 1):
                if jy < 0 or jx < 0 or jy >= ny or jx >= nx:
                    return False
                if logodds[b, jy, jx] > l_hi:
                    return False
    return True


@njit(cache=True)
def _aim_kernel(logodds, shapes, poses, path, plen, progress, rows, lookahead, res, l_hi,
                margin, out, found):  # pragma: no cover
    """For each row b with ``rows[b]``: the path point nearest the robot at or after
    ``progress[b]`` (ties: the first), which becomes the new progress; then, walking on along
    the path, the last point before the first one out of sight (:func:`_clear_line`) and
    within ``lookahead`` m of path length (at least the next point), into ``out[b]``;
    ``found[b]`` whether the row has a path."""
    for b in range(poses.shape[0]):
        if not rows[b]:
            continue
        n = plen[b]
        found[b] = n > 0
        if n == 0:
            continue
        best = np.inf
        k = progress[b]
        for q in range(progress[b], n):
            dx = path[b, q, 0] - poses[b, 0]
            dy = path[b, q, 1] - poses[b, 1]
            d = dx * dx + dy * dy
            if d < best:
                best = d
                k = q
        progress[b] = k
        ny, nx = shapes[b, 0], shapes[b, 1]
        along = 0.0
        q = k
        while q < n - 1 and along < lookahead - 1e-9:
            if q > k and not _clear_line(logodds, b, ny, nx, poses[b, 0], poses[b, 1],
                                         path[b, q + 1, 0], path[b, q + 1, 1], res, l_hi,
                                         margin):
                break
            dx = path[b, q + 1, 0] - path[b, q, 0]
            dy = path[b, q + 1, 1] - path[b, q, 1]
            along += math.sqrt(dx * dx + dy * dy)
            q += 1
        out[b, 0] = path[b, q, 0]
        out[b, 1] = path[b, q, 1]


class GoalPlanner:
    """Grid-path goals of B robots: :meth:`plan` on a refresh, :meth:`aim` in between.

    Args:
        n: episodes.
        res: belief-map cell size in m.
    """

    def __init__(self, n: int, res: float, *, cells: int = PLAN_CELLS,
                 window: float = PLAN_WINDOW, clearance: float = PLAN_CLEARANCE,
                 escape: int = PLAN_ESCAPE, lookahead: float = LOOKAHEAD,
                 path_points: int = PATH_POINTS):
        self.n = int(n)
        self.res = float(res)
        self.cells = int(cells)
        self.cell = self.res * self.cells
        self.half = int(math.ceil(window / self.cell))
        self.dilation = dilation_cells(self.res, self.cells, clearance)
        self.escape = int(escape)
        self.lookahead = float(lookahead)
        self.target = np.zeros((self.n, 2))
        """(B, 2) world position of each robot's target."""
        self.valid = np.zeros(self.n, dtype=bool)
        """(B,) whether the robot has a reachable target."""
        self.path = np.zeros((self.n, int(path_points), 2))
        """(B, P, 2) world positions along the path, from the robot's cell to the target."""
        self.plen = np.zeros(self.n, dtype=np.int64)
        """(B,) points of each path (0: none)."""
        self.progress = np.zeros(self.n, dtype=np.int64)
        """(B,) the path point the robot was last nearest."""
        self.score: np.ndarray | None = None
        """(B, K) the candidates' IG where reachable, -inf elsewhere (last plan's rows)."""

    def reset(self, rows: np.ndarray) -> None:
        """Forget the targets and paths of ``rows`` (indices or a (B,) bool mask)."""
        self.valid[rows] = False
        self.plen[rows] = 0
        self.progress[rows] = 0

    def plan(self, occ, poses: np.ndarray, rows: np.ndarray, search: np.ndarray,
             ig: np.ndarray | None = None, candidates: np.ndarray | None = None) -> None:
        """New targets and paths for the (B,) bool ``rows``.

        Args:
            occ: the belief maps (``OccupancyGrid``).
            poses: (B, 3) estimated poses.
            rows: (B,) bool rows to plan.
            search: (B,) bool, search mode: aim at the best reachable candidate of ``ig``.
            ig: (B, K) candidate scores (-inf: not a viewpoint); None: no candidates.
            candidates: (B, K, 2) their world positions.
        """
        n = self.n
        if ig is None:
            ig = np.full((n, 0), -np.inf)
            candidates = np.zeros((n, 0, 2))
        ig = np.ascontiguousarray(ig, dtype=np.float64)
        if self.score is None or self.score.shape != ig.shape:
            self.score = np.full(ig.shape, -np.inf)
        rows = np.ascontiguousarray(rows, dtype=np.bool_)
        _plan_kernel(occ.logodds, occ.shapes, np.ascontiguousarray(poses, dtype=np.float64),
                     rows, np.ascontiguousarray(search, dtype=np.bool_), ig,
                     np.ascontiguousarray(candidates, dtype=np.float64), self.res, self.cells,
                     self.half, self.dilation, self.escape, np.float32(occ.l_hi),
                     np.float32(occ.l_lo), MIN_TARGET_DISTANCE / self.cell, self.score,
                     self.target, self.valid, self.path, self.plen)
        self.progress[rows] = 0

    def aim(self, occ, poses: np.ndarray,
            rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 2) look-ahead waypoints of the (B,) bool ``rows`` on the belief maps ``occ``
        and (B,) whether each has one (False for the other rows)."""
        out = np.zeros((self.n, 2))
        found = np.zeros(self.n, dtype=bool)
        _aim_kernel(occ.logodds, occ.shapes, np.ascontiguousarray(poses, dtype=np.float64),
                    self.path, self.plen, self.progress,
                    np.ascontiguousarray(rows, dtype=np.bool_), self.lookahead, self.res,
                    np.float32(occ.l_hi), LINE_MARGIN, out, found)
        return out, found


def window_states(occ, b: int, pose: np.ndarray, *, cells: int = PLAN_CELLS,
                  window: float = PLAN_WINDOW,
                  clearance: float = PLAN_CLEARANCE) -> tuple[np.ndarray, tuple[int, int]]:
    """(w, w) planning-cell states of row ``b``'s window around ``pose`` and the map's coarse
    (iy, ix) of its corner cell (for tests and plots)."""
    cell = occ.res * cells
    half = int(math.ceil(window / cell))
    gx = int(math.floor(math.floor(pose[0] / occ.res) / cells))
    gy = int(math.floor(math.floor(pose[1] / occ.res) / cells))
    states = np.empty((2 * half + 1, 2 * half + 1), dtype=np.uint8)
    ny, nx = (int(v) for v in occ.shapes[b])
    _window_states(occ.logodds, int(b), ny, nx, gx - half, gy - half, int(cells),
                   np.float32(occ.l_hi), np.float32(occ.l_lo),
                   dilation_cells(occ.res, cells, clearance), states)
    return states, (gy - half, gx - half)


def grid_dijkstra(states: np.ndarray, start: tuple[int, int],
                  escape: int = PLAN_ESCAPE) -> tuple[np.ndarray, np.ndarray]:
    """(w, w) path lengths in cells and (w, w) parents (flat, -1: none) from ``start``."""
    w = states.shape[0]
    dist = np.empty(w * w)
    parent = np.empty(w * w, dtype=np.int64)
    _dijkstra(np.ascontiguousarray(states, dtype=np.uint8), int(start[0]), int(start[1]),
              int(escape), dist, parent)
    return dist.reshape(w, w), parent.reshape(w, w)


__all__ = ["FREE", "GoalPlanner", "HARD", "LOOKAHEAD", "PLAN_CELLS", "PLAN_CLEARANCE",
           "PLAN_ESCAPE", "PLAN_WINDOW", "SOFT", "UNKNOWN", "dilation_cells", "grid_dijkstra",
           "window_states"]
