"""Rasterising convex polygons onto grids (ground-truth free space, semantic truth)."""

from __future__ import annotations

import numpy as np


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
