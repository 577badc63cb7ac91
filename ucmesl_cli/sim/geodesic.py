"""Geodesic distance through connected free space (for scents that spread around walls).

A victim's CO2 plume spreads through the air of the rooms it is in, not through walls: its
concentration at the robot falls with the length of the shortest free path between them, not
with the straight-line distance (Sec. 4.4 CO2 detector; ours). The path length is computed
once per world and source by Dijkstra on an 8-connected grid of free cells, coarsened by
``GEODESIC_FACTOR`` from the free-space raster (a coarse cell is free only if all of its fine
cells are, so that a thin wall stays closed; doorways and passages are wider than a coarse
cell and stay open).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

GEODESIC_FACTOR = 2
"""Coarsening of the free-space raster for geodesic distances (ours: 0.2 m cells)."""


def coarse_free(free: np.ndarray, factor: int = GEODESIC_FACTOR) -> np.ndarray:
    """(ceil(ny/f), ceil(nx/f)) bool: a coarse cell is free if every fine cell in it is."""
    ny, nx = free.shape
    cy, cx = -(-ny // factor), -(-nx // factor)
    pad = np.zeros((cy * factor, cx * factor), dtype=bool)
    pad[:ny, :nx] = free
    return pad.reshape(cy, factor, cx, factor).all(axis=(1, 3))


def geodesic_distance(free: np.ndarray, res: float, sources: np.ndarray,
                      factor: int = GEODESIC_FACTOR) -> tuple[np.ndarray, float]:
    """Free-path distances from each source to every coarse cell.

    Args:
        free: (ny, nx) bool free-space raster (``World.free_mask``).
        res: its cell size in m.
        sources: (S, 2) source positions in m; one outside free space starts from the
            nearest free coarse cell.
        factor: coarsening factor.

    Returns:
        (S, cy, cx) distances in m (inf where no free path exists), and the coarse cell size.
    """
    grid = coarse_free(np.asarray(free, dtype=bool), factor)
    cres = res * factor
    cy, cx = grid.shape
    sources = np.asarray(sources, dtype=np.float64).reshape(-1, 2)
    out = np.full((sources.shape[0], cy, cx), np.inf)
    idx = np.flatnonzero(grid.ravel())
    if idx.size == 0 or sources.shape[0] == 0:
        return out, cres
    node = np.full(grid.size, -1, dtype=np.int64)
    node[idx] = np.arange(idx.size)
    iy, ix = np.divmod(idx, cx)
    rows, cols, w = [], [], []
    for dy, dx, length in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2.0)), (1, -1, np.sqrt(2.0))):
        jy, jx = iy + dy, ix + dx
        ok = (jy < cy) & (jx >= 0) & (jx < cx)
        tgt = np.where(ok, node[np.clip(jy, 0, cy - 1) * cx + np.clip(jx, 0, cx - 1)], -1)
        keep = ok & (tgt >= 0)
        rows.append(node[idx[keep]])
        cols.append(tgt[keep])
        w.append(np.full(int(keep.sum()), length * cres))
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    graph = coo_matrix((v, (r, c)), shape=(idx.size, idx.size)).tocsr()
    centres = np.column_stack([(ix + 0.5) * cres, (iy + 0.5) * cres])
    start = np.argmin(((centres[None] - sources[:, None]) ** 2).sum(axis=2), axis=1)
    offset = np.linalg.norm(centres[start] - sources, axis=1)
    dist = dijkstra(graph, directed=False, indices=start)
    flat = out.reshape(sources.shape[0], -1)
    flat[:, idx] = dist + offset[:, None]
    return out, cres


def lookup(dist: np.ndarray, cres: float, points: np.ndarray) -> np.ndarray:
    """Nearest-coarse-cell values of (S, cy, cx) distances at (N, 2) points -> (N, S)."""
    cy, cx = dist.shape[1:]
    ix = np.clip((points[:, 0] / cres).astype(np.int64), 0, cx - 1)
    iy = np.clip((points[:, 1] / cres).astype(np.int64), 0, cy - 1)
    return dist[:, iy, ix].T
