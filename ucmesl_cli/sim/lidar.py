"""Batched 2-D LiDAR ray casting and line of sight (App. A.7, Sec. 7.1-7.2).

The simulator casts R rays for each of B episodes every control step, so the hot path is one
compiled kernel over all B * R rays. Each world's static edges are indexed once per episode
in a uniform grid (:class:`LidarScene`); a ray walks the grid with a 2-D DDA (Amanatides and
Woo) and tests only the edges listed in the cells it visits. Dynamic edges (doors, settling
debris) are few, so every ray tests all of its own episode's dynamic edges directly.

Intersections are exact float64: a ray hits an edge at the smallest ``t >= 0`` with
``p + t d = a + u (b - a)`` and ``0 <= u <= 1``; a ray lying along an edge hits it where the
overlap begins. Noise, dropout and reflective false returns are applied by the caller.

Two slow references check the kernel: :func:`cast_rays_reference` (every ray against every
edge, numpy) and :func:`cast_rays_pymunk` (pymunk segment queries, the path of
``ucmesl bench sim --reference pymunk-rays``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ucmesl_cli._jit import njit, prange
from ucmesl_cli.rowsel import per_episode, selected_rows
from ucmesl_cli.sim.world import DYN_DOOR, DynamicObstacle, World, dynamic_poses

if TYPE_CHECKING:
    import pymunk

LIDAR_CELL_SIZE = 1.0
"""Cell size in m of the per-world ray-casting grid (ours; the fastest on a rubble scene)."""

INDEX_EPS = 1e-9
"""An edge is listed in every cell its extent comes within this many metres of (ours).

The margin makes the index conservative against rounding, so a hit point computed on a cell
border is always found in a cell that lists its edge.
"""


@dataclass
class LidarScene:
    """Static geometry of B worlds, packed for the kernel (a uniform-grid index per world).

    World b's grid has ``grid_shape[b] = (nx, ny)`` square cells of ``cell_size`` with its
    lower-left corner at ``grid_origin[b]``; it covers the arena and every static edge. Cell
    ``(ix, iy)`` of world b is ``cell_base[b] + iy * nx + ix``, and its edges are
    ``cell_seg[cell_start[c]:cell_start[c + 1]]``.
    """

    seg: np.ndarray
    """(S, 4) float64 x0, y0, x1, y1 of all worlds, world b at seg_start[b]:seg_start[b+1]."""
    seg_reflective: np.ndarray
    """(S,) bool."""
    seg_start: np.ndarray
    """(B+1,) int64."""
    cell_size: float
    """Grid cell size in m."""
    grid_shape: np.ndarray
    """(B, 2) int64 nx, ny of each world's index."""
    cell_base: np.ndarray
    """(B,) int64 first cell of world b in cell_start."""
    cell_start: np.ndarray
    """(n_cells_total + 1,) int64 CSR offsets into cell_seg."""
    cell_seg: np.ndarray
    """(M,) int64 global segment indices."""
    grid_origin: np.ndarray
    """(B, 2) float64 lower-left corner of each world's grid (at or below (0, 0))."""
    cell_geom: np.ndarray
    """(M, 4) float64 x0, y0, x1 - x0, y1 - y0 of ``seg[cell_seg]``, read contiguously per cell."""
    cell_refl: np.ndarray
    """(M,) bool ``seg_reflective[cell_seg]``."""

    @property
    def n_worlds(self) -> int:
        """Number of worlds B."""
        return int(self.seg_start.shape[0] - 1)

    @classmethod
    def from_worlds(cls, worlds: Sequence[World], cell_size: float = LIDAR_CELL_SIZE
                    ) -> LidarScene:
        """Index the static edges of each world.

        Args:
            worlds: B worlds.
            cell_size: grid cell size in m.

        Returns:
            The packed scene.
        """
        if cell_size <= 0.0:
            raise ValueError(f"cell_size must be > 0, got {cell_size}")
        segs, refls = zip(*(w.segments() for w in worlds), strict=True) if worlds else ((), ())
        counts = np.array([len(s) for s in segs], dtype=np.int64)
        seg_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        seg = np.ascontiguousarray(np.vstack(segs) if worlds else np.zeros((0, 4)),
                                   dtype=np.float64)
        seg_reflective = (np.concatenate(refls) if worlds else np.zeros(0)).astype(bool)
        origin = np.zeros((len(worlds), 2))
        shape = np.ones((len(worlds), 2), dtype=np.int64)
        for b, (w, s) in enumerate(zip(worlds, segs, strict=True)):
            lo = np.zeros(2)
            hi = np.asarray(w.size, dtype=np.float64)
            if len(s):
                pts = s.reshape(-1, 2)
                lo = np.minimum(lo, pts.min(axis=0))
                hi = np.maximum(hi, pts.max(axis=0))
            # Grid lines stay on multiples of cell_size so arena-aligned walls sit on them;
            # the + 1 keeps the upper extent inside the last cell rather than on its far side.
            origin[b] = np.floor(lo / cell_size) * cell_size
            shape[b] = np.floor((hi - origin[b]) / cell_size).astype(np.int64) + 1
        n_cells = shape[:, 0] * shape[:, 1]
        cell_base = (np.cumsum(n_cells) - n_cells).astype(np.int64)
        cell_start, cell_seg = _build_index(seg, seg_start, origin, shape, cell_base,
                                            int(n_cells.sum()), float(cell_size), INDEX_EPS)
        return cls(seg=seg, seg_reflective=seg_reflective, seg_start=seg_start,
                   cell_size=float(cell_size), grid_shape=shape, cell_base=cell_base,
                   cell_start=cell_start, cell_seg=cell_seg, grid_origin=origin,
                   cell_geom=_edge_form(seg[cell_seg]),
                   cell_refl=np.ascontiguousarray(seg_reflective[cell_seg]))


def _edge_form(seg: np.ndarray) -> np.ndarray:
    """(S, 4) x0, y0, x1, y1 -> contiguous (S, 4) x0, y0, ex, ey."""
    if len(seg) == 0:
        return _NO_EDGES
    out = np.array(seg, dtype=np.float64, order="C", copy=True)
    out[:, 2:] -= out[:, :2]
    return out


_NO_EDGES = np.zeros((0, 4))
"""The edge form of no edges (shared; nothing writes it)."""


@dataclass
class _DynamicPack:
    """The dynamic obstacles of B worlds as flat arrays (J obstacles, V vertices in all)."""

    obstacles: tuple[DynamicObstacle, ...]
    """Kept so the cache key (their ids) cannot be reused while the pack lives."""
    is_door: np.ndarray
    """(J,) bool."""
    anchor: np.ndarray
    """(J, 3) rest pose."""
    amplitude: np.ndarray
    period: np.ndarray
    phase: np.ndarray
    direction: np.ndarray
    verts: np.ndarray
    """(V, 2) local vertices."""
    owner: np.ndarray
    """(V,) obstacle of each vertex."""
    nxt: np.ndarray
    """(V,) index of the next vertex of the same polygon."""
    dstart: np.ndarray
    """(B+1,) edge offsets per world."""
    world: np.ndarray
    """(J,) world of each obstacle."""


_DYNAMIC_CACHE: dict[tuple, _DynamicPack] = {}
_DYNAMIC_CACHE_SIZE = 8


def _pack_dynamic(worlds: Sequence[World]) -> _DynamicPack:
    obstacles = tuple(o for w in worlds for o in w.dynamic)
    key = (tuple(len(w.dynamic) for w in worlds), tuple(id(o) for o in obstacles))
    pack = _DYNAMIC_CACHE.get(key)
    if pack is not None:
        return pack
    n_verts = np.array([len(o.vertices) for o in obstacles], dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(n_verts)]).astype(np.int64)
    owner = np.repeat(np.arange(len(obstacles)), n_verts)
    local = np.arange(len(owner)) - first[owner]
    per_world = [sum(len(o.vertices) for o in w.dynamic) for w in worlds]

    def col(name: str) -> np.ndarray:
        return np.array([float(getattr(o, name)) for o in obstacles])

    pack = _DynamicPack(
        obstacles=obstacles, is_door=np.array([o.kind == DYN_DOOR for o in obstacles], bool),
        anchor=np.array([o.anchor for o in obstacles], dtype=np.float64).reshape(-1, 3),
        amplitude=col("amplitude"), period=col("period"), phase=col("phase"),
        direction=col("direction"),
        verts=(np.vstack([o.vertices for o in obstacles]) if obstacles
               else np.zeros((0, 2))).astype(np.float64),
        owner=owner, nxt=first[owner] + (local + 1) % np.maximum(n_verts[owner], 1),
        dstart=np.concatenate([[0], np.cumsum(per_world)]).astype(np.int64),
        world=np.repeat(np.arange(len(worlds)), [len(w.dynamic) for w in worlds]))
    if len(_DYNAMIC_CACHE) >= _DYNAMIC_CACHE_SIZE:
        _DYNAMIC_CACHE.pop(next(iter(_DYNAMIC_CACHE)))
    _DYNAMIC_CACHE[key] = pack
    return pack


def dynamic_segments(worlds: Sequence[World],
                     t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame edges of all dynamic obstacles at time ``t`` (each world's own clock).

    Poses follow :func:`ucmesl_cli.sim.world.dynamic_pose`, vectorised over all obstacles;
    the packed obstacle tables are cached per set of obstacle objects, which are treated as
    immutable once a simulation uses them.

    Args:
        worlds: B worlds.
        t: time in s, one for all or (B,) per world.

    Returns:
        dseg: (Sd, 4) x0, y0, x1, y1, world b at dstart[b]:dstart[b+1].
        dstart: (B+1,) int64 offsets.
    """
    pk = _pack_dynamic(worlds)
    if len(pk.obstacles) == 0:
        return np.zeros((0, 4)), pk.dstart
    clock = np.asarray(t, dtype=np.float64)
    if clock.ndim:
        clock = clock.reshape(len(worlds))[pk.world]
    pose = dynamic_poses(pk.is_door, pk.anchor, pk.amplitude, pk.period, pk.phase,
                         pk.direction, clock)
    x, y, th = pose[:, 0], pose[:, 1], pose[:, 2]
    c, s = np.cos(th)[pk.owner], np.sin(th)[pk.owner]
    vx, vy = pk.verts[:, 0], pk.verts[:, 1]
    wx = c * vx - s * vy + x[pk.owner]
    wy = s * vx + c * vy + y[pk.owner]
    dseg = np.empty((len(vx), 4))
    dseg[:, 0], dseg[:, 1] = wx, wy
    dseg[:, 2], dseg[:, 3] = wx[pk.nxt], wy[pk.nxt]
    return dseg, pk.dstart


def ray_angles(n_rays: int, fov: float) -> np.ndarray:
    """Ray angles relative to the heading, evenly spaced and centred on it.

    Rays sit at the centres of ``n_rays`` equal sectors of the field of view, so 180 rays over
    pi are 1 deg apart from -89.5 to +89.5 deg, and a full circle has no duplicate ray.

    Returns:
        (R,) angles in rad.
    """
    return (np.arange(n_rays) + 0.5) * (fov / n_rays) - fov / 2.0


def _check_batch(scene: LidarScene, n: int, dstart: np.ndarray) -> None:
    # The kernels do not bounds-check, so a mismatched batch would read other memory.
    if n != scene.n_worlds or len(dstart) != n + 1:
        raise ValueError(f"batch of {n} poses, {len(dstart) - 1} dynamic-edge groups and "
                         f"{scene.n_worlds} indexed worlds must agree; build the scene and "
                         "dynamic_segments from the same worlds")


def cast_rays(scene: LidarScene, poses: np.ndarray, angles: np.ndarray,
              max_range: np.ndarray, dseg: np.ndarray, dstart: np.ndarray, *,
              rows: np.ndarray | None = None,
              out: tuple[np.ndarray, np.ndarray] | None = None,
              heading_trig: tuple[np.ndarray, np.ndarray] | None = None,
              angle_trig: tuple[np.ndarray, np.ndarray] | None = None,
              ) -> tuple[np.ndarray, np.ndarray]:
    """Noiseless ranges of R rays from each of B robot centres.

    Args:
        scene: static geometry of the B worlds.
        poses: (B, 3) x, y, theta.
        angles: (R,) ray angles relative to the heading.
        max_range: (B,) maximum range in m.
        dseg: (Sd, 4) dynamic edges (:func:`dynamic_segments`).
        dstart: (B+1,) offsets of each world's dynamic edges.
        rows: cast from these robots only (default: all); the other rows of the result are
            ``out``'s.
        out: (B, R) ranges and reflective flags to write into (needed with ``rows``).
        heading_trig: ``np.cos`` and ``np.sin`` of ``poses[:, 2]``, if the caller has them
            (default: computed here).
        angle_trig: ``np.cos`` and ``np.sin`` of ``angles``, likewise.

    Returns:
        ranges: (B, R) float64, ``max_range`` where nothing is hit within range (NaN for
            a non-finite pose).
        hit_reflective: (B, R) bool, the first hit is a reflective static edge.
    """
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    n = poses.shape[0]
    _check_batch(scene, n, dstart)
    max_range = per_episode(max_range, n)
    shape = (n, angles.shape[0])
    sel, ranges = selected_rows(n, rows, None if out is None else out[0], shape, np.float64,
                                "cast_rays")
    _, refl = selected_rows(n, rows, None if out is None else out[1], shape, np.bool_,
                            "cast_rays")
    cos_h, sin_h = ((np.cos(poses[:, 2]), np.sin(poses[:, 2])) if heading_trig is None
                    else heading_trig)
    cos_a, sin_a = (np.cos(angles), np.sin(angles)) if angle_trig is None else angle_trig
    _cast_kernel(scene.cell_size, scene.grid_shape, scene.grid_origin, scene.cell_base,
                 scene.cell_start, scene.cell_geom.reshape(-1), scene.cell_refl, poses,
                 cos_h, sin_h, cos_a, sin_a, max_range, _edge_form(dseg).reshape(-1), dstart,
                 sel, ranges, refl)
    return ranges, refl


def line_of_sight(scene: LidarScene, origins: np.ndarray, targets: np.ndarray,
                  dseg: np.ndarray, dstart: np.ndarray, *, reach: float = np.inf,
                  rows: np.ndarray | None = None) -> np.ndarray:
    """Whether each target is visible from its episode's origin.

    Args:
        scene: static geometry of the B worlds.
        origins: (B, 2) viewpoints.
        targets: (B, V, 2) points; rows containing NaN are padding.
        dseg: (Sd, 4) dynamic edges.
        dstart: (B+1,) offsets of each world's dynamic edges.
        reach: a target farther than this from its origin (``np.hypot`` of the offsets) is
            not seen and not traced (default: no limit).
        rows: trace from these episodes only (default: all); the other rows are False.

    Returns:
        (B, V) bool: within ``reach`` and no static or dynamic edge meets the open segment
        between origin and target (False for padding rows).
    """
    origins = np.ascontiguousarray(origins, dtype=np.float64)
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    n = origins.shape[0]
    _check_batch(scene, n, dstart)
    if targets.ndim != 3 or targets.shape[0] != n or targets.shape[2] != 2:
        raise ValueError(f"targets must be (B, V, 2) with B = {n}, got {targets.shape}")
    if rows is None:
        sel, out = np.arange(n, dtype=np.int64), np.empty(targets.shape[:2], dtype=np.bool_)
    else:
        sel = np.ascontiguousarray(rows, dtype=np.int64).reshape(-1)
        if not _rows_within(sel, n):
            raise ValueError(f"rows must lie in [0, {n})")
        out = np.zeros(targets.shape[:2], dtype=np.bool_)
    _los_kernel(scene.cell_size, scene.grid_shape, scene.grid_origin, scene.cell_base,
                scene.cell_start, scene.cell_geom.reshape(-1), origins, targets,
                _edge_form(dseg).reshape(-1), dstart, float(reach), sel, out)
    return out


@njit(cache=True)
def _rows_within(rows: np.ndarray, n: int) -> bool:  # pragma: no cover
    """Every entry of ``rows`` lies in [0, n)."""
    for i in range(rows.size):
        if rows[i] < 0 or rows[i] >= n:
            return False
    return True


# --- slow references --------------------------------------------------------------------


def _reference_segments(world: World, t: float) -> np.ndarray:
    dseg, _ = dynamic_segments([world], t)
    return np.vstack([world.segments()[0], dseg])


def _hit_t_numpy(px: float, py: float, dx: np.ndarray, dy: np.ndarray,
                 seg: np.ndarray) -> np.ndarray:
    """(R, S) parameter t of rays (R,) against edges (S, 4); inf for a miss (as _first_hit)."""
    dx, dy = dx[:, None], dy[:, None]
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    wx, wy = seg[:, 0] - px, seg[:, 1] - py
    den = dx * ey - dy * ex
    wxd = wx * dy - wy * dx
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / den
        u = wxd / den
    hit = (den != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    ta = wx * dx + wy * dy
    tb = (seg[:, 2] - px) * dx + (seg[:, 3] - py) * dy
    coll = (den == 0.0) & (wxd == 0.0) & (np.maximum(ta, tb) >= 0.0)
    out = np.full(den.shape, np.inf)
    out[hit] = t[hit]
    out[coll] = np.maximum(np.minimum(ta, tb), 0.0)[coll]
    return out


def cast_rays_reference(world: World, pose: np.ndarray, angles: np.ndarray,
                        max_range: float, t: float = 0.0) -> np.ndarray:
    """Slow, obvious exact reference: every ray against every edge, plain numpy.

    Args:
        world: one world.
        pose: (3,) x, y, theta.
        angles: (R,) ray angles relative to the heading.
        max_range: maximum range in m.
        t: mission time in s (places the dynamic obstacles).

    Returns:
        (R,) ranges, ``max_range`` where nothing is hit within range.
    """
    seg = _reference_segments(world, t)
    th = pose[2] + np.asarray(angles, dtype=np.float64)
    if len(seg) == 0:
        return np.full(th.shape, float(max_range))
    hits = _hit_t_numpy(pose[0], pose[1], np.cos(th), np.sin(th), seg)
    return np.minimum(hits.min(axis=1), max_range)


def line_of_sight_reference(world: World, origin: np.ndarray, targets: np.ndarray,
                            t: float = 0.0) -> np.ndarray:
    """Slow reference of :func:`line_of_sight` for one world: every edge, plain numpy.

    Args:
        world: one world.
        origin: (2,) viewpoint.
        targets: (V, 2) points, NaN rows are padding.
        t: mission time in s.

    Returns:
        (V,) bool.
    """
    seg = _reference_segments(world, t)
    x0, y0, x1, y1 = seg.T
    out = np.zeros(len(targets), dtype=bool)
    for v, (qx, qy) in enumerate(np.asarray(targets, dtype=np.float64)):
        if np.isnan(qx) or np.isnan(qy):
            continue
        dx, dy = qx - origin[0], qy - origin[1]
        ex, ey = x1 - x0, y1 - y0
        wx, wy = x0 - origin[0], y0 - origin[1]
        den = dx * ey - dy * ex
        wxd = wx * dy - wy * dx
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hit = (wx * ey - wy * ex) / den
            u = wxd / den
        crossing = (den != 0.0) & (t_hit > 0.0) & (t_hit < 1.0) & (u >= 0.0) & (u <= 1.0)
        dd = dx * dx + dy * dy
        along = np.zeros_like(crossing)
        if dd > 0.0:
            # An edge lying on the sight line blocks it if the two overlap inside (0, 1).
            ta = (wx * dx + wy * dy) / dd
            tb = ((x1 - origin[0]) * dx + (y1 - origin[1]) * dy) / dd
            along = ((den == 0.0) & (wxd == 0.0) & (np.maximum(ta, tb) > 0.0)
                     & (np.minimum(ta, tb) < 1.0))
        out[v] = not (crossing | along).any()
    return out


def cast_rays_pymunk(spaces: Sequence[pymunk.Space], poses: np.ndarray, angles: np.ndarray,
                     max_range: np.ndarray, shape_filter: pymunk.ShapeFilter) -> np.ndarray:
    """The same cast done with one pymunk ``Space.segment_query_first`` per ray.

    Episode b's geometry is ``spaces[b]``, in its world's frame; obstacle shapes use category
    0b1 and robots 0b10, so ``shape_filter`` (mask 0b1) skips the robot. Moving obstacles are
    hit where the space last indexed them (after its last step).

    Args:
        spaces: (B,) one ``pymunk.Space`` per episode, holding its obstacles.
        poses: (B, 3) x, y, theta in each episode's own frame.
        angles: (R,) ray angles relative to the heading.
        max_range: (B,) maximum range in m.
        shape_filter: a ``pymunk.ShapeFilter`` for the query.

    Returns:
        (B, R) ranges, ``max_range`` where nothing is hit within range.
    """
    poses = np.asarray(poses, dtype=np.float64)
    max_range = np.broadcast_to(np.asarray(max_range, dtype=np.float64), poses.shape[:1])
    out = np.empty((poses.shape[0], len(angles)))
    for b in range(poses.shape[0]):
        sx, sy = poses[b, 0], poses[b, 1]
        mr = float(max_range[b])
        th = poses[b, 2] + np.asarray(angles, dtype=np.float64)
        ex, ey = sx + mr * np.cos(th), sy + mr * np.sin(th)
        for r in range(len(th)):
            info = spaces[b].segment_query_first((sx, sy), (ex[r], ey[r]), 0.0, shape_filter)
            out[b, r] = mr if info is None else info.alpha * mr
    return out


# --- compiled kernels -------------------------------------------------------------------


@njit(cache=True)
def _segment_touches_box(x0: float, y0: float, x1: float, y1: float, bx0: float, by0: float,
                         bx1: float, by1: float) -> bool:
    """Liang-Barsky: does the closed segment meet the closed box?"""
    lo, hi = 0.0, 1.0
    for axis in range(2):
        p = x1 - x0 if axis == 0 else y1 - y0
        q0 = bx0 - x0 if axis == 0 else by0 - y0
        q1 = bx1 - x0 if axis == 0 else by1 - y0
        if p == 0.0:
            if q0 > 0.0 or q1 < 0.0:
                return False
        else:
            a, b = q0 / p, q1 / p
            if a > b:
                a, b = b, a
            lo, hi = max(lo, a), min(hi, b)
            if lo > hi:
                return False
    return True


@njit(cache=True)
def _segment_cells(s: np.ndarray, ox: float, oy: float, nx: int, ny: int, cs: float,
                   eps: float, out: np.ndarray) -> int:
    """Write the cells (iy * nx + ix) whose eps-grown box meets edge s; return their count."""
    x0, y0, x1, y1 = s[0], s[1], s[2], s[3]
    ix0 = max(int(math.floor((min(x0, x1) - eps - ox) / cs)), 0)
    ix1 = min(int(math.floor((max(x0, x1) + eps - ox) / cs)), nx - 1)
    iy0 = max(int(math.floor((min(y0, y1) - eps - oy) / cs)), 0)
    iy1 = min(int(math.floor((max(y0, y1) + eps - oy) / cs)), ny - 1)
    n = 0
    for iy in range(iy0, iy1 + 1):
        for ix in range(ix0, ix1 + 1):
            bx, by = ox + ix * cs, oy + iy * cs
            if _segment_touches_box(x0, y0, x1, y1, bx - eps, by - eps, bx + cs + eps,
                                    by + cs + eps):
                out[n] = iy * nx + ix
                n += 1
    return n


@njit(cache=True)
def _build_index(seg, seg_start, origin, shape, cell_base, n_cells, cs, eps):
    """CSR cell -> edge lists of all worlds (two passes: count, then fill)."""
    counts = np.zeros(n_cells + 1, dtype=np.int64)
    max_cells = 1
    for b in range(shape.shape[0]):
        max_cells = max(max_cells, shape[b, 0] * shape[b, 1])
    buf = np.empty(max_cells, dtype=np.int64)
    for b in range(shape.shape[0]):
        for s in range(seg_start[b], seg_start[b + 1]):
            n = _segment_cells(seg[s], origin[b, 0], origin[b, 1], shape[b, 0], shape[b, 1],
                               cs, eps, buf)
            for k in range(n):
                counts[cell_base[b] + buf[k] + 1] += 1
    cell_start = np.cumsum(counts)
    fill = cell_start[:-1].copy()
    cell_seg = np.empty(cell_start[-1], dtype=np.int64)
    for b in range(shape.shape[0]):
        for s in range(seg_start[b], seg_start[b + 1]):
            n = _segment_cells(seg[s], origin[b, 0], origin[b, 1], shape[b, 0], shape[b, 1],
                               cs, eps, buf)
            for k in range(n):
                c = cell_base[b] + buf[k]
                cell_seg[fill[c]] = s
                fill[c] += 1
    return cell_start, cell_seg




_TINY = 1e-300
"""Direction components below this are treated as zero, so 1 / d stays finite."""

RAY_CHUNK = 32
"""Rays of one episode handled per parallel task (ours; amortises the per-episode set-up)."""


@njit(cache=True, inline="always", error_model="numpy")
def _collinear_hit(wx, wy, ex, ey, dx, dy, best):
    """Grazing: the ray lies along the edge and meets it where the overlap begins."""
    ta = wx * dx + wy * dy
    tb = (wx + ex) * dx + (wy + ey) * dy
    if max(ta, tb) < 0.0:
        return best
    return min(max(min(ta, tb), 0.0), best)


@njit(cache=True, inline="always", error_model="numpy")
def _first_hit(px, py, dx, dy, x0, y0, ex, ey, best):
    """min(best, t) for the smallest t >= 0 with p + t d on the closed edge a + u e, u in [0, 1].

    Cross products give t = (w x e) / (d x e) and u = (w x d) / (d x e) with w = a - p. The
    signs are folded into the numerators so the acceptance test compiles to selects (the
    branches it replaces are unpredictable).
    """
    wx, wy = x0 - px, y0 - py
    den = dx * ey - dy * ex
    nu = wx * dy - wy * dx
    nt = wx * ey - wy * ex
    if den == 0.0:
        if nu != 0.0:
            return best
        return _collinear_hit(wx, wy, ex, ey, dx, dy, best)
    sg = math.copysign(1.0, den)
    ad = abs(den)
    nt *= sg
    nu *= sg
    t = nt / ad
    ok = (nt >= 0.0) & (nu >= 0.0) & (nu <= ad) & (t < best)
    return t if ok else best


@njit(cache=True, inline="always", error_model="numpy")
def _crosses_open(px, py, dx, dy, x0, y0, ex, ey):
    """Does the closed edge a + u e meet p + t d for some 0 < t < 1?"""
    wx, wy = x0 - px, y0 - py
    den = dx * ey - dy * ex
    nu = wx * dy - wy * dx
    if den != 0.0:
        nt = wx * ey - wy * ex
        if den < 0.0:
            den, nt, nu = -den, -nt, -nu
        return nt > 0.0 and nt < den and nu >= 0.0 and nu <= den
    dd = dx * dx + dy * dy
    if nu != 0.0 or dd == 0.0:
        return False
    ta = (wx * dx + wy * dy) / dd
    tb = ((wx + ex) * dx + (wy + ey) * dy) / dd
    return max(ta, tb) > 0.0 and min(ta, tb) < 1.0


@njit(cache=True, inline="always", error_model="numpy")
def _grid_entry(px, py, dx, dy, ox, oy, wx, wy):
    """Slab test of the ray against the grid box [ox, ox+wx] x [oy, oy+wy]: (t_in, t_out)."""
    t_in, t_out = 0.0, np.inf
    if dx != 0.0:
        a, b = (ox - px) / dx, (ox + wx - px) / dx
        t_in, t_out = max(t_in, min(a, b)), min(t_out, max(a, b))
    elif px < ox or px > ox + wx:
        return 1.0, 0.0
    if dy != 0.0:
        a, b = (oy - py) / dy, (oy + wy - py) / dy
        t_in, t_out = max(t_in, min(a, b)), min(t_out, max(a, b))
    elif py < oy or py > oy + wy:
        return 1.0, 0.0
    return t_in, t_out


@njit(cache=True, inline="always", error_model="numpy")
def _cell_of(p, o, cs, n):
    """Index of the cell holding coordinate p along one axis, clamped to the grid."""
    return min(max(int(math.floor((p - o) / cs)), 0), n - 1)


@njit(cache=True, inline="always", error_model="numpy")
def _axis_walk(i, p, d, o, cs):
    """DDA state along one axis from cell i: step, ray parameter at the cell's exit, cell width in t.

    The exit is measured from p itself (not from a grid-entry point), so every t is a ray
    parameter of the original ray.
    """
    if d > _TINY:
        inv = 1.0 / d
        return 1, (o + (i + 1) * cs - p) * inv, cs * inv
    if d < -_TINY:
        inv = 1.0 / d
        return -1, (o + i * cs - p) * inv, -cs * inv
    return 0, np.inf, np.inf


@njit(cache=True, parallel=True, error_model="numpy")
def _cast_kernel(cs, grid_shape, grid_origin, cell_base, cell_start, geom, geom_refl, poses,
                 cos_h, sin_h, cos_a, sin_a, max_range, dgeom, dstart, rows, ranges, refl_out):
    n_r = ranges.shape[1]
    n_chunks = (n_r + RAY_CHUNK - 1) // RAY_CHUNK
    for k in prange(rows.size * n_chunks):
        i = k // n_chunks
        b = rows[i]
        r0 = (k - i * n_chunks) * RAY_CHUNK
        px, py = poses[b, 0], poses[b, 1]
        r1 = min(r0 + RAY_CHUNK, n_r)
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(cos_h[b])):
            ranges[b, r0:r1] = np.nan
            refl_out[b, r0:r1] = False
            continue
        nx, ny = grid_shape[b, 0], grid_shape[b, 1]
        ox, oy = grid_origin[b, 0], grid_origin[b, 1]
        gw, gh = nx * cs, ny * cs
        inside = px >= ox and px <= ox + gw and py >= oy and py <= oy + gh
        ix0, iy0 = _cell_of(px, ox, cs, nx), _cell_of(py, oy, cs, ny)
        for r in range(r0, r1):
            # Rotating the precomputed ray angles by the heading saves two trig calls per ray.
            dx = cos_h[b] * cos_a[r] - sin_h[b] * sin_a[r]
            dy = sin_h[b] * cos_a[r] + cos_h[b] * sin_a[r]
            best = max_range[b]
            for j in range(dstart[b], dstart[b + 1]):
                best = _first_hit(px, py, dx, dy, dgeom[4 * j], dgeom[4 * j + 1],
                                  dgeom[4 * j + 2], dgeom[4 * j + 3], best)
            hit_refl = False
            ix, iy = ix0, iy0
            walk = inside
            if not inside:
                # A robot outside the indexed box (never in a valid episode) enters it later.
                t_in, t_out = _grid_entry(px, py, dx, dy, ox, oy, gw, gh)
                walk = t_in <= t_out and t_in <= best
                ix = _cell_of(px + t_in * dx, ox, cs, nx)
                iy = _cell_of(py + t_in * dy, oy, cs, ny)
            if walk:
                sx, tx, tdx = _axis_walk(ix, px, dx, ox, cs)
                sy, ty, tdy = _axis_walk(iy, py, dy, oy, cs)
                c = cell_base[b] + iy * nx + ix
                while True:
                    for m in range(cell_start[c], cell_start[c + 1]):
                        t = _first_hit(px, py, dx, dy, geom[4 * m], geom[4 * m + 1],
                                       geom[4 * m + 2], geom[4 * m + 3], best)
                        if t < best:
                            best = t
                            hit_refl = geom_refl[m]
                    # Stop only once the best hit lies within the visited cells: a hit beyond
                    # this cell could still be beaten by an edge listed in a later cell.
                    if tx < ty:
                        if best <= tx:
                            break
                        ix += sx
                        if ix < 0 or ix >= nx:
                            break
                        tx += tdx
                        c += sx
                    else:
                        if best <= ty:
                            break
                        iy += sy
                        if iy < 0 or iy >= ny:
                            break
                        ty += tdy
                        c += sy * nx
            ranges[b, r] = best
            refl_out[b, r] = hit_refl


@njit(cache=True, parallel=True, error_model="numpy")
def _los_kernel(cs, grid_shape, grid_origin, cell_base, cell_start, geom, origins, targets,
                dgeom, dstart, reach, rows, out):
    n_v = out.shape[1]
    limited = reach < np.inf
    for k in prange(rows.size * n_v):
        i = k // n_v
        b = rows[i]
        v = k - i * n_v
        px, py = origins[b, 0], origins[b, 1]
        qx, qy = targets[b, v, 0], targets[b, v, 1]
        if math.isnan(qx) or math.isnan(qy) or math.isnan(px) or math.isnan(py):
            out[b, v] = False
            continue
        if limited and not np.hypot(qx - px, qy - py) <= reach:
            out[b, v] = False
            continue
        # The sight line is p + t d for 0 < t < 1.
        dx, dy = qx - px, qy - py
        clear = True
        for j in range(dstart[b], dstart[b + 1]):
            if _crosses_open(px, py, dx, dy, dgeom[4 * j], dgeom[4 * j + 1], dgeom[4 * j + 2],
                             dgeom[4 * j + 3]):
                clear = False
                break
        nx, ny = grid_shape[b, 0], grid_shape[b, 1]
        ox, oy = grid_origin[b, 0], grid_origin[b, 1]
        t_in, t_out = _grid_entry(px, py, dx, dy, ox, oy, nx * cs, ny * cs)
        if clear and t_in <= t_out and t_in < 1.0:
            ix = _cell_of(px + t_in * dx, ox, cs, nx)
            iy = _cell_of(py + t_in * dy, oy, cs, ny)
            sx, tx, tdx = _axis_walk(ix, px, dx, ox, cs)
            sy, ty, tdy = _axis_walk(iy, py, dy, oy, cs)
            c = cell_base[b] + iy * nx + ix
            while clear:
                for m in range(cell_start[c], cell_start[c + 1]):
                    if _crosses_open(px, py, dx, dy, geom[4 * m], geom[4 * m + 1],
                                     geom[4 * m + 2], geom[4 * m + 3]):
                        clear = False
                        break
                if tx < ty:
                    if tx >= 1.0:
                        break
                    ix += sx
                    if ix < 0 or ix >= nx:
                        break
                    tx += tdx
                    c += sx
                else:
                    if ty >= 1.0:
                        break
                    iy += sy
                    if iy < 0 or iy >= ny:
                        break
                    ty += tdy
                    c += sy * nx
        out[b, v] = clear
