"""Rasterising convex polygons onto grids (ground-truth free space, semantic truth)."""

from __future__ import annotations

import math

import numpy as np

from ucmesl_cli._jit import njit


def rasterize_polygons(polygons: list[np.ndarray], shape: tuple[int, int], res: float,
                       out: np.ndarray | None = None) -> np.ndarray:
    """Mark the cells whose centre lies inside any convex counter-clockwise polygon.

    Args:
        polygons: convex polygons, each (n, 2), counter-clockwise, in metres.
        shape: (ny, nx) of the grid; cell (iy, ix) has centre ((ix+0.5)*res, (iy+0.5)*res).
        res: cell size in m.
        out: optional bool grid to mark into (modified in place).

    Returns:
        (ny, nx) bool grid, True inside a polygon.
    """
    ny, nx = shape
    grid = np.zeros(shape, dtype=bool) if out is None else out
    for poly in polygons:
        lo = np.floor(poly.min(axis=0) / res).astype(int)
        hi = np.ceil(poly.max(axis=0) / res).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], nx), min(hi[1], ny)
        if x0 >= x1 or y0 >= y1:
            continue
        cx = (np.arange(x0, x1) + 0.5) * res
        cy = (np.arange(y0, y1) + 0.5) * res
        px, py = np.meshgrid(cx, cy)
        inside = np.ones(px.shape, dtype=bool)
        nxt = np.roll(poly, -1, axis=0)
        for (ax, ay), (bx, by) in zip(poly, nxt, strict=True):
            # Left of every CCW edge (or on it) means inside.
            inside &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) >= 0.0
        grid[y0:y1, x0:x1] |= inside
    return grid


@njit(cache=True, inline="always")
def dda_start(px: float, py: float, cx: float, cy: float):
    """Amanatides-Woo set-up of a grid walk from (px, py) along (cx, cy), in cell units.

    Returns:
        (sx, tx, dtx, sy, ty, dty): the step per axis (-1, 0, 1), the ray parameter at the
        first cell border crossed on that axis, and the parameter between borders.
    """
    ix = math.floor(px)
    iy = math.floor(py)
    if cx > 0.0:
        sx, tx, dtx = 1, (ix + 1 - px) / cx, 1.0 / cx
    elif cx < 0.0:
        sx, tx, dtx = -1, (px - ix) / -cx, -1.0 / cx
    else:
        sx, tx, dtx = 0, np.inf, np.inf
    if cy > 0.0:
        sy, ty, dty = 1, (iy + 1 - py) / cy, 1.0 / cy
    elif cy < 0.0:
        sy, ty, dty = -1, (py - iy) / -cy, -1.0 / cy
    else:
        sy, ty, dty = 0, np.inf, np.inf
    return sx, tx, dtx, sy, ty, dty
