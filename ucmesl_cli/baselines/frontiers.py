"""Occupancy-grid frontiers and a grid path planner for the Frontier+PID baseline (Sec. 7.4).

Classical frontier exploration (Yamauchi 1997, the paper's [12]) on the robot's own belief map:

* :func:`classify` splits a log-odds grid into free, occupied and unknown cells with the
  map's known thresholds (``MapConfig.known_lo`` / ``known_hi``), after filling small unknown
  holes (the gaps between sparse LiDAR rays far from the robot, not unexplored space);
* :func:`frontier_cells` gives the free cells 8-adjacent to unknown cells, clustered
  (``scipy.ndimage.label``, 8-connected) with clusters under a minimum size dropped;
* :func:`cost_grid` inflates the occupied cells by the robot's half width plus a margin
  (``scipy.ndimage.distance_transform_edt``) and adds a soft cost near obstacles, so paths
  keep to the middle of corridors and doorways;
* :func:`dijkstra` is an 8-connected Dijkstra over that grid that stops at the first target
  cell it settles: the nearest frontier by path length, and the path to it.

The Dijkstra is a small numba kernel rather than ``scipy.sparse.csgraph.dijkstra``: csgraph
needs the grid rebuilt as a sparse graph (about 8 edges per cell, rebuilt at every replan as
the map changes) and has no "stop at the first of these targets" mode, so it would settle
the whole map every time; the kernel settles only the cells nearer than the goal.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from scipy import ndimage

from ucmesl_cli._jit import njit

EIGHT = np.ones((3, 3), dtype=bool)
"""8-connectivity structuring element."""

HOLE_CELLS = 12
"""Unknown components (8-connected) smaller than this many cells are gaps between LiDAR rays,
not unexplored space (ours)."""

INFLATION_PENALTY = 25.0
"""Extra cost per cell inside the inflated margin (passable only where nothing else is) (ours)."""

ESCAPE_RADIUS = 0.6
"""Around the start, every non-occupied cell is passable (at the inflation penalty), so a
robot that drifted into the margin or next to unknown space can still plan out, in m (ours)."""


def dilate8(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one cell in the 8 directions (a 3 x 3 binary dilation)."""
    out = mask.copy()
    out[:-1] |= mask[1:]
    out[1:] |= mask[:-1]
    grown = out.copy()
    grown[:, :-1] |= out[:, 1:]
    grown[:, 1:] |= out[:, :-1]
    return grown


def classify(logodds: np.ndarray, l_lo: float, l_hi: float, *,
             hole_cells: int = HOLE_CELLS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(free, occupied, unknown) bool masks of one (ny, nx) log-odds grid.

    Unknown components (8-connected) of fewer than ``hole_cells`` cells count as free: in
    open space they are gaps between rays that crossed free space around them; a pocket
    inside clutter lies within the robot's half width of occupied cells, so the planner's
    clearance rule keeps it impassable all the same.
    """
    occupied = logodds > l_hi
    free = logodds < l_lo
    unknown = ~(occupied | free)
    if hole_cells > 1 and unknown.any():
        labels, n = ndimage.label(unknown, structure=EIGHT)
        if n:
            sizes = np.bincount(labels.ravel(), minlength=n + 1)
            hole = sizes < hole_cells
            hole[0] = False
            filled = hole[labels]
            free = free | filled
            unknown = unknown & ~filled
    return free, occupied, unknown


def frontier_cells(free: np.ndarray, unknown: np.ndarray, *,
                   min_cluster: int) -> tuple[np.ndarray, np.ndarray]:
    """Frontier cells of one grid and their cluster labels.

    Args:
        free, unknown: (ny, nx) bool masks (:func:`classify`).
        min_cluster: clusters (8-connected) with fewer cells are dropped.

    Returns:
        (ny, nx) bool mask of the kept frontier cells and (ny, nx) int cluster labels
        (0 = not a kept frontier cell, clusters renumbered 1..K).
    """
    raw = free & dilate8(unknown)
    labels, n = ndimage.label(raw, structure=EIGHT)
    if not n:
        return np.zeros_like(raw), labels
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    keep = sizes >= min_cluster
    keep[0] = False
    new_id = np.zeros(n + 1, dtype=labels.dtype)
    new_id[keep] = np.arange(1, int(keep.sum()) + 1)
    labels = new_id[labels]
    return labels > 0, labels


@njit(cache=True)
def _near_kernel(mask, radius, out):
    ny, nx = mask.shape
    r = int(math.floor(radius))
    r2 = radius * radius
    for y in range(ny):
        for x in range(nx):
            if not mask[y, x]:
                continue
            # The nearest cell of the mask to any cell outside it is on the mask's border.
            if (0 < y < ny - 1 and 0 < x < nx - 1 and mask[y - 1, x] and mask[y + 1, x]
                    and mask[y, x - 1] and mask[y, x + 1]):
                continue
            for dy in range(-r, r + 1):
                yy = y + dy
                if yy < 0 or yy >= ny:
                    continue
                for dx in range(-r, r + 1):
                    xx = x + dx
                    if xx < 0 or xx >= nx:
                        continue
                    d2 = dy * dy + dx * dx
                    if d2 <= r2 and d2 < out[yy, xx]:
                        out[yy, xx] = d2


def distance_within(mask: np.ndarray, radius: float) -> np.ndarray:
    """(ny, nx) Euclidean distance in cells to the nearest ``mask`` cell, inf beyond ``radius``.

    Equal to ``scipy.ndimage.distance_transform_edt(~mask)`` where that is <= ``radius``; a
    numba stamp of each border cell's disc, several times faster than the full transform for
    the short radii the planner needs (the inflation and approach discs).
    """
    out = np.full(mask.shape, np.inf)
    if mask.any():
        _near_kernel(np.ascontiguousarray(mask, dtype=np.bool_), float(radius), out)
        out[mask] = 0.0
    return np.sqrt(out)


def clearance(occupied: np.ndarray, res: float, max_dist: float = np.inf) -> np.ndarray:
    """(ny, nx) distance in m from each cell centre to the nearest occupied cell's edge.

    Exact up to ``max_dist`` (m); beyond it ``inf`` when ``max_dist`` is finite.
    """
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    if np.isfinite(max_dist):
        return distance_within(occupied, max_dist / res + 0.5) * res - res / 2.0
    return ndimage.distance_transform_edt(~occupied) * res - res / 2.0


def cost_grid(free: np.ndarray, occupied: np.ndarray, unknown: np.ndarray, res: float, *,
              hard_radius: float, penalty_radius: float, soft_radius: float,
              soft_weight: float, start: tuple[int, int] | None = None) -> np.ndarray:
    """(ny, nx) per-cell traversal cost for :func:`dijkstra`; ``inf`` = impassable.

    Occupied and unknown cells, and free cells whose clearance (:func:`clearance`) is under
    ``hard_radius``, are impassable. Free cells with a clearance under ``penalty_radius``
    cost an extra ``INFLATION_PENALTY`` (used only where nothing else gets through); beyond
    it a soft term falls linearly from ``soft_weight`` to 0 at ``soft_radius``. When the
    ``start`` cell (iy, ix) is itself impassable, the free cells within ``ESCAPE_RADIUS``
    of it that are no closer to an obstacle than the start are made passable, so a robot
    that drifted into the margin can plan its way out but not through a tighter gap.
    """
    clear = clearance(occupied, res, soft_radius)
    span = max(soft_radius - penalty_radius, 1e-9)
    cost = 1.0 + soft_weight * np.clip((soft_radius - clear) / span, 0.0, 1.0)
    cost[clear < penalty_radius] += INFLATION_PENALTY
    passable = free & (clear >= hard_radius)
    if start is not None and not passable[start]:
        iy, ix = np.ogrid[:free.shape[0], :free.shape[1]]
        near = (iy - start[0]) ** 2 + (ix - start[1]) ** 2 <= (ESCAPE_RADIUS / res) ** 2
        passable |= near & (free | unknown) & (clear >= min(clear[start], hard_radius) - res)
        passable[start] = True
    return np.where(passable, cost, np.inf)


@njit(cache=True)
def _dijkstra_kernel(cost, start, targets, dist, parent):
    ny, nx = cost.shape
    dist[start] = 0.0
    heap = [(0.0, start)]
    dys = (-1, 1, 0, 0, -1, -1, 1, 1)
    dxs = (0, 0, -1, 1, -1, 1, -1, 1)
    diag = math.sqrt(2.0)
    while len(heap) > 0:
        d, i = heapq.heappop(heap)
        if d > dist[i]:
            continue
        if targets[i]:
            return i
        iy = i // nx
        ix = i - iy * nx
        for k in range(8):
            jy = iy + dys[k]
            jx = ix + dxs[k]
            if jy < 0 or jx < 0 or jy >= ny or jx >= nx:
                continue
            c = cost[jy, jx]
            if not c < np.inf:
                continue
            step = 1.0
            if k >= 4:
                # No corner cutting: both cells beside a diagonal move must be passable.
                if not (cost[iy, jx] < np.inf and cost[jy, ix] < np.inf):
                    continue
                step = diag
            j = jy * nx + jx
            nd = d + step * c
            if nd < dist[j]:
                dist[j] = nd
                parent[j] = i
                heapq.heappush(heap, (nd, j))
    return -1


def dijkstra(cost: np.ndarray, start: tuple[int, int],
             targets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """8-connected Dijkstra from ``start`` (iy, ix) over ``cost`` (:func:`cost_grid`).

    A move costs its length in cells times the cost of the cell it enters; diagonal moves
    past an impassable cell are not allowed. With ``targets`` (ny, nx bool) the search stops
    at the first target settled (the nearest by path cost).

    Returns:
        (ny*nx,) path costs (``inf`` = not settled), (ny*nx,) parent flat index (-1 = none)
        and the flat index of the target reached (-1 = none reachable, or no targets).
    """
    ny, nx = cost.shape
    dist = np.full(ny * nx, np.inf)
    parent = np.full(ny * nx, -1, dtype=np.int64)
    tgt = (np.zeros(ny * nx, dtype=bool) if targets is None
           else np.ascontiguousarray(targets, dtype=bool).ravel())
    s = int(start[0]) * nx + int(start[1])
    found = _dijkstra_kernel(np.ascontiguousarray(cost, dtype=np.float64), s, tgt, dist, parent)
    return dist, parent, int(found)


def extract_path(parent: np.ndarray, goal: int, nx: int) -> np.ndarray:
    """(P, 2) cells (iy, ix) from the start to flat index ``goal`` along ``parent``."""
    cells = []
    i = int(goal)
    while i >= 0:
        cells.append(i)
        i = int(parent[i])
    flat = np.array(cells[::-1], dtype=np.int64)
    return np.column_stack([flat // nx, flat % nx])


def plan_path(cost: np.ndarray, start: tuple[int, int],
              goal: tuple[int, int]) -> np.ndarray | None:
    """(P, 2) cells of the cheapest path from ``start`` to ``goal`` (iy, ix), or None."""
    targets = np.zeros(cost.shape, dtype=bool)
    targets[goal] = True
    _, parent, found = dijkstra(cost, start, targets)
    return None if found < 0 else extract_path(parent, found, cost.shape[1])


def disc(shape: tuple[int, int], centres: np.ndarray, radius: float) -> np.ndarray:
    """(ny, nx) bool: cells within ``radius`` cells of any of the (K, 2) centres (iy, ix)."""
    out = np.zeros(shape, dtype=bool)
    r = int(math.ceil(radius))
    for cy, cx in np.asarray(centres, dtype=np.int64).reshape(-1, 2):
        y0, y1 = max(cy - r, 0), min(cy + r + 1, shape[0])
        x0, x1 = max(cx - r, 0), min(cx + r + 1, shape[1])
        if y0 >= y1 or x0 >= x1:
            continue
        yy, xx = np.ogrid[y0:y1, x0:x1]
        out[y0:y1, x0:x1] |= (yy - cy) ** 2 + (xx - cx) ** 2 <= radius ** 2
    return out


__all__ = ["classify", "clearance", "cost_grid", "dijkstra", "dilate8", "disc",
           "distance_within", "extract_path", "frontier_cells", "plan_path"]
