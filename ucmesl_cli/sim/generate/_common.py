"""Shared pieces of the world generators (Sec. 7.1, App. A.6).

Floor plans by binary space partition with doorways on shared walls, wall boxes with
doorway gaps, convex rubble polygons, rejection placement with keep-out circles, the room
graph used to keep victims reachable, hazard sources, smooth random fields, and the raster
reachability check (Sec. 5.2.2's free set F) every generated world must pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ucmesl_cli.config import FamilyConfig, HazardConfig
from ucmesl_cli.sim.raster import rasterize_polygons
from ucmesl_cli.sim.world import DYN_DOOR, DynamicObstacle, World, box, transform

WALL_THICKNESS = 0.15
"""Thickness of wall boxes in m (ours)."""
DOOR_WIDTH = (1.0, 1.4)
"""Doorway gap width range in m; >= 0.9 m lets the 0.4 x 0.6 m robot pass (ours)."""
DOOR_MARGIN = 0.35
"""Least distance from a doorway gap to the end of its wall segment in m (ours)."""
DOOR_KEEPOUT = 0.7
"""Clutter stays this far beyond a doorway's half width from its centre, in m (ours)."""
DOOR_KEEPOUT_RELAXED = 0.25
"""The same when a room's least pile count cannot be met otherwise, in m (ours)."""
EXTRA_DOOR_PROB = 0.4
"""Probability of a doorway on a shared wall outside the spanning tree (ours)."""
RUBBLE_RADIUS = (0.3, 0.8)
"""Circumradius range of a rubble pile in m (ours)."""
RUBBLE_VERTICES = (5, 8)
"""Vertex count range of a rubble pile (ours)."""
START_CLEARANCE = 0.6
"""Least distance from the start position to any obstacle in m (ours)."""
VICTIM_CLEARANCE = 0.7
"""Clutter stays this far from a victim in m (ours)."""
VICTIM_SIGNATURE = (0.3, 1.0)
"""Range of a victim's thermal, acoustic and CO2 signature strengths (ours)."""
FIELD_RES = 0.25
"""Cell size of the water, terrain and smoke grids in m (ours)."""
PLUME_RELEASE = (0.0, 60.0)
"""Release time range of a toxic plume source in s (ours)."""
HAZARD_START_GAP = 1.0
"""A heat pocket or unstable zone centre lies this far beyond its radius from the start (ours)."""
PLUME_START_GAP = 3.0
"""A plume source lies at least this far from the start in m (ours)."""
INFLATE_MARGIN = 0.05
"""Added to the robot half-width when inflating obstacles for reachability, in m (ours)."""
VICTIM_REACH = 1.0
"""A victim is reachable if the robot centre can get this close, in m (ours)."""
PLACE_TRIES = 48
"""Candidates drawn at once by rejection placement (ours)."""


# --- geometry -------------------------------------------------------------------------------

def polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """Area centroid of a simple (n, 2) polygon."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return poly.mean(axis=0)
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of (n, 2) points (monotone chain, no collinear points)."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) < 3:
        return pts

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 1e-12:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def random_convex_polygon(rng: np.random.Generator, n_vertices: tuple[int, int],
                          radius: tuple[float, float]) -> np.ndarray:
    """A random strictly convex CCW polygon around the origin.

    Vertices lie on a randomly rotated ellipse at jittered, increasing angles, so the
    polygon is convex by construction; its circumradius is at most the drawn radius.

    Returns:
        (n, 2) vertices.
    """
    n = int(rng.integers(n_vertices[0], n_vertices[1] + 1))
    r = rng.uniform(*radius)
    aspect = rng.uniform(0.6, 1.0)
    spacing = 2.0 * np.pi / n
    ang = np.arange(n) * spacing + rng.uniform(-0.35, 0.35, n) * spacing
    local = np.column_stack([r * np.cos(ang), aspect * r * np.sin(ang)])
    return transform(local, np.array([0.0, 0.0, rng.uniform(0.0, 2.0 * np.pi)]))


def clearance(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Distance from each point to the nearest polygon (0 inside one).

    Args:
        points: (N, 2).
        polygons: convex CCW polygons.

    Returns:
        (N,) distances in m.
    """
    points = np.atleast_2d(points)
    if not polygons:
        return np.full(len(points), np.inf)
    a = np.vstack(polygons)
    b = np.vstack([np.roll(p, -1, axis=0) for p in polygons])
    starts = np.cumsum([0] + [len(p) for p in polygons[:-1]])
    ab = b - a
    ap = points[:, None, :] - a[None]
    u = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
    d = np.hypot(ap[..., 0] - u * ab[:, 0], ap[..., 1] - u * ab[:, 1]).min(axis=1)
    left = ab[:, 0] * ap[..., 1] - ab[:, 1] * ap[..., 0] >= 0.0
    inside = np.logical_and.reduceat(left, starts, axis=1).any(axis=1)
    return np.where(inside, 0.0, d)


def swept_polygons(dynamic: list[DynamicObstacle]) -> list[np.ndarray]:
    """Convex polygons covering everywhere each dynamic obstacle ever is.

    A door sweeps a sector around its hinge (the pose at rest and at full swing are its
    sides); settling debris sweeps the hull of its start and rest positions.
    """
    out = []
    for obs in dynamic:
        x, y, th = obs.anchor
        if obs.kind == DYN_DOOR:
            reach = np.hypot(obs.vertices[:, 0], obs.vertices[:, 1]).max()
            ang = th + np.linspace(0.0, obs.amplitude, 9)
            arc = np.column_stack([x + reach * np.cos(ang), y + reach * np.sin(ang)])
            pts = np.vstack([[x, y], arc,
                             transform(obs.vertices, obs.anchor),
                             transform(obs.vertices, np.array([x, y, th + obs.amplitude]))])
        else:
            d = obs.amplitude * np.array([np.cos(obs.direction), np.sin(obs.direction)])
            at_rest = transform(obs.vertices, obs.anchor)
            pts = np.vstack([at_rest, at_rest + d])
        out.append(convex_hull(pts))
    return out


# --- floor plans ----------------------------------------------------------------------------

def bsp_partition(rng: np.random.Generator, bounds: tuple[float, float, float, float], n: int,
                  min_side: float) -> np.ndarray | None:
    """Split ``bounds`` into exactly ``n`` boxes by recursive axis-aligned cuts.

    The leaf to cut is drawn with probability proportional to its area; the cut runs across
    its longer side at 30-70% of it, leaving both halves at least ``min_side`` wide.

    Returns:
        (n, 4) boxes x0, y0, x1, y1, or None when no leaf can be cut any more.
    """
    leaves = [tuple(float(v) for v in bounds)]
    while len(leaves) < n:
        sides = np.array([[b[2] - b[0], b[3] - b[1]] for b in leaves])
        area = sides.prod(axis=1) * (sides.max(axis=1) >= 2.0 * min_side)
        if area.sum() <= 0.0:
            return None
        x0, y0, x1, y1 = leaves.pop(int(rng.choice(len(leaves), p=area / area.sum())))
        w, h = x1 - x0, y1 - y0
        if abs(w - h) > 0.2 * max(w, h):
            cut_x = w > h
        else:
            cut_x = bool(rng.random() < 0.5)
        if cut_x and w < 2.0 * min_side or not cut_x and h < 2.0 * min_side:
            cut_x = not cut_x
        length, origin = (w, x0) if cut_x else (h, y0)
        keep = max(min_side, 0.3 * length)
        c = origin + rng.uniform(keep, length - keep)
        leaves += [(x0, y0, c, y1), (c, y0, x1, y1)] if cut_x else [(x0, y0, x1, c), (x0, c, x1, y1)]
    return np.array(leaves)


@dataclass
class Doorway:
    """A gap in a wall segment; ``nodes`` are the two rooms it joins (-1: outside)."""

    x: float
    y: float
    width: float
    along: int
    """0 if the wall runs along x, 1 if along y."""
    segment: int
    nodes: tuple[int, int]
    blocked: bool = False

    @property
    def theta(self) -> float:
        """Direction of passage through the doorway (normal to the wall)."""
        return np.pi / 2.0 if self.along == 0 else 0.0

    def jambs(self) -> np.ndarray:
        """(2, 2) the two ends of the gap."""
        h = self.width / 2.0
        if self.along == 0:
            return np.array([[self.x - h, self.y], [self.x + h, self.y]])
        return np.array([[self.x, self.y - h], [self.x, self.y + h]])


@dataclass
class Floorplan:
    """Rooms of one building, its wall segments and the doorways chosen on them."""

    rooms: np.ndarray
    """(R, 4) boxes."""
    segments: list[tuple[int, float, float, float]]
    """Wall lines (along, coord, lo, hi): along 0 means y = coord, x in [lo, hi]."""
    doorways: list[Doorway]


def _shared_edge(a: np.ndarray, b: np.ndarray) -> tuple[int, float, float, float] | None:
    """The wall line (along, coord, lo, hi) two touching boxes share, or None."""
    for along, (k_c, k_lo) in ((1, (0, 1)), (0, (1, 0))):
        for c_a, c_b in ((a[k_c + 2], b[k_c]), (a[k_c], b[k_c + 2])):
            if abs(c_a - c_b) < 1e-6:
                lo, hi = max(a[k_lo], b[k_lo]), min(a[k_lo + 2], b[k_lo + 2])
                if hi - lo > 1e-6:
                    return along, float(c_a), float(lo), float(hi)
    return None


def _perimeter_edges(room: np.ndarray, bld: np.ndarray) -> list[tuple[int, int, float, float]]:
    """(side, along, lo, hi) of the room's edges lying on the building's outline."""
    out = []
    for side, (along, k, c) in enumerate(((0, 1, bld[1]), (0, 3, bld[3]),
                                          (1, 0, bld[0]), (1, 2, bld[2]))):
        if abs(room[k] - c) < 1e-6:
            lo, hi = (room[0], room[2]) if along == 0 else (room[1], room[3])
            out.append((side, along, float(lo), float(hi)))
    return out


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def floorplan(rng: np.random.Generator, bounds: tuple[float, float, float, float], n_rooms: int,
              min_side: float, *, exterior: bool) -> Floorplan | None:
    """A building: BSP rooms joined by doorways on a spanning tree of shared walls plus extras.

    Args:
        rng: random generator.
        bounds: building outline x0, y0, x1, y1 (wall centre lines).
        n_rooms: number of rooms.
        min_side: least room side in m.
        exterior: whether outline walls may hold doorways to the outside (node -1); the
            spanning tree then also joins the building to the outside.

    Returns:
        The floor plan, or None if the partition left some room without a wide enough wall.
    """
    rooms = bsp_partition(rng, bounds, n_rooms, min_side)
    if rooms is None:
        return None
    bld = np.asarray(bounds, dtype=np.float64)
    segments: list[tuple[int, float, float, float]] = [
        (0, bld[1], bld[0], bld[2]), (0, bld[3], bld[0], bld[2]),
        (1, bld[0], bld[1], bld[3]), (1, bld[2], bld[1], bld[3])]
    need = 2.0 * DOOR_MARGIN + DOOR_WIDTH[0]
    cands: list[tuple[int, int, int, float, float]] = []  # (a, b, segment, lo, hi)
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            edge = _shared_edge(rooms[i], rooms[j])
            if edge is None:
                continue
            segments.append(edge)
            if edge[3] - edge[2] >= need:
                cands.append((i, j, len(segments) - 1, edge[2], edge[3]))
        if exterior:
            for side, _, lo, hi in _perimeter_edges(rooms[i], bld):
                if hi - lo >= need:
                    cands.append((i, -1, side, lo, hi))
    n_nodes = len(rooms) + (1 if exterior else 0)
    parent = list(range(n_nodes))
    in_tree = np.zeros(len(cands), dtype=bool)
    for k in rng.permutation(len(cands)):
        a, b = _find(parent, cands[k][0]), _find(parent, cands[k][1] % n_nodes)
        if a != b:
            parent[a] = b
            in_tree[k] = True
    if len({_find(parent, i) for i in range(n_nodes)}) > 1:
        return None
    chosen = in_tree | (rng.random(len(cands)) < EXTRA_DOOR_PROB)
    doorways = []
    for k in np.flatnonzero(chosen):
        a, b, seg, lo, hi = cands[k]
        along, coord = segments[seg][0], segments[seg][1]
        w = min(rng.uniform(*DOOR_WIDTH), hi - lo - 2.0 * DOOR_MARGIN)
        c = lo + DOOR_MARGIN + w / 2.0 + rng.random() * max(hi - lo - 2.0 * DOOR_MARGIN - w, 0.0)
        x, y = (c, coord) if along == 0 else (coord, c)
        doorways.append(Doorway(float(x), float(y), float(w), along, seg, (a, b)))
    return Floorplan(rooms=rooms, segments=segments, doorways=doorways)


def wall_polygons(plan: Floorplan, thickness: float = WALL_THICKNESS) -> list[np.ndarray]:
    """Wall boxes along every segment of ``plan``, with a gap at each doorway.

    Segments are extended by half a thickness at their ends so corners and T-junctions close.
    """
    gaps: dict[int, list[tuple[float, float]]] = {}
    for d in plan.doorways:
        c = d.x if d.along == 0 else d.y
        gaps.setdefault(d.segment, []).append((c - d.width / 2.0, c + d.width / 2.0))
    h = thickness / 2.0
    out = []
    for k, (along, coord, lo, hi) in enumerate(plan.segments):
        pieces, cur = [], lo - h
        for g0, g1 in sorted(gaps.get(k, [])):
            pieces.append((cur, g0))
            cur = g1
        pieces.append((cur, hi + h))
        for a, b in pieces:
            if b - a > 1e-6:
                out.append(box(a, coord - h, b, coord + h) if along == 0
                           else box(coord - h, a, coord + h, b))
    return out


def blocked_door_polygon(rng: np.random.Generator, door: Doorway,
                         thickness: float = WALL_THICKNESS) -> np.ndarray:
    """A convex rubble heap sealing a doorway gap, bulging out on both sides of the wall."""
    a = door.width / 2.0 + 0.05
    h = thickness / 2.0
    b0, b1 = rng.uniform(0.25, 0.45, 2)
    q = door.width / 4.0
    local = np.array([[-a, -h], [-q, -b0], [q, -b0], [a, -h], [a, h], [q, b1], [-q, b1], [-a, h]])
    theta = 0.0 if door.along == 0 else np.pi / 2.0
    return transform(local, np.array([door.x, door.y, theta]))


# --- room graph -----------------------------------------------------------------------------

def graph_reachable(n_nodes: int, edges: list[tuple[int, int]], start: int) -> np.ndarray:
    """(n_nodes,) bool: nodes reachable from ``start`` along ``edges`` (node -1 is the last)."""
    adj: list[list[int]] = [[] for _ in range(n_nodes)]
    for a, b in edges:
        adj[a % n_nodes].append(b % n_nodes)
        adj[b % n_nodes].append(a % n_nodes)
    seen = np.zeros(n_nodes, dtype=bool)
    stack = [start % n_nodes]
    seen[stack[0]] = True
    while stack:
        for nb in adj[stack.pop()]:
            if not seen[nb]:
                seen[nb] = True
                stack.append(nb)
    return seen


def graph_components(n_nodes: int, edges: list[tuple[int, int]]) -> np.ndarray:
    """(n_nodes,) int: a connected-component label per node."""
    parent = list(range(n_nodes))
    for a, b in edges:
        ra, rb = _find(parent, a % n_nodes), _find(parent, b % n_nodes)
        if ra != rb:
            parent[ra] = rb
    roots = [_find(parent, i) for i in range(n_nodes)]
    return np.unique(roots, return_inverse=True)[1]


def choose_closable(rng: np.random.Generator, n_nodes: int, edges: list[tuple[int, int]],
                    is_open: np.ndarray, k: int, start: int, targets: list[int],
                    selectable: np.ndarray | None = None) -> list[int]:
    """Up to ``k`` open edges that can all be closed with every target still reachable.

    Edges (among ``selectable`` ones, default all) are tried in random order and kept closed
    only if the targets stay connected to ``start`` through the remaining open ones.
    """
    is_open = is_open.copy()
    pick = is_open if selectable is None else is_open & selectable
    closed: list[int] = []
    for e in rng.permutation(len(edges)):
        if len(closed) >= k:
            break
        if not pick[e]:
            continue
        is_open[e] = False
        seen = graph_reachable(n_nodes, [edges[i] for i in np.flatnonzero(is_open)], start)
        if all(seen[t % n_nodes] for t in targets):
            closed.append(int(e))
        else:
            is_open[e] = True
    return closed


def stochastic_round(rng: np.random.Generator, x: float) -> int:
    """floor(x) or ceil(x), with E[result] = x."""
    base = int(np.floor(x))
    return base + int(rng.random() < x - base)


# --- placement ------------------------------------------------------------------------------

class KeepOut:
    """Circles that later placements must stay clear of.

    Each circle has a radius and a smaller relaxed radius, used only when a placement that
    the config demands (a room's least number of rubble piles) finds no room otherwise.
    """

    def __init__(self) -> None:
        self.centres = np.zeros((0, 2))
        self.radii = np.zeros(0)
        self.relaxed = np.zeros(0)

    def add(self, xy: np.ndarray, radius: float, relaxed: float | None = None) -> None:
        """Reserve a circle of ``radius`` (``relaxed`` when relaxed) around ``xy``."""
        self.centres = np.vstack([self.centres, np.asarray(xy, dtype=np.float64)[None, :2]])
        self.radii = np.append(self.radii, radius)
        self.relaxed = np.append(self.relaxed, radius if relaxed is None else relaxed)

    def ok(self, points: np.ndarray, radius: float, relax: bool = False) -> np.ndarray:
        """(N,) bool: a circle of ``radius`` at each point clears every reserved circle."""
        if not len(self.radii):
            return np.ones(len(points), dtype=bool)
        d = np.linalg.norm(points[:, None, :] - self.centres[None], axis=-1)
        return (d >= radius + (self.relaxed if relax else self.radii)[None]).all(axis=1)


def sample_in_box(rng: np.random.Generator, bx: np.ndarray, n: int, inset: float) -> np.ndarray:
    """(n, 2) uniform points in ``bx`` shrunk by ``inset`` ((0, 2) if nothing is left)."""
    x0, y0, x1, y1 = bx[0] + inset, bx[1] + inset, bx[2] - inset, bx[3] - inset
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 2))
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])


def place(rng: np.random.Generator, bx: np.ndarray, radius: float, keepout: KeepOut,
          inset: float | None = None, relax: bool = False) -> np.ndarray | None:
    """A point in ``bx`` whose ``radius`` circle clears ``keepout``, or None after a batch."""
    pts = sample_in_box(rng, bx, PLACE_TRIES, radius if inset is None else inset)
    good = np.flatnonzero(keepout.ok(pts, radius, relax)) if len(pts) else []
    return pts[good[0]] if len(good) else None


def place_clutter(rng: np.random.Generator, bx: np.ndarray, n: int, keepout: KeepOut,
                  radius: tuple[float, float], vertices: tuple[int, int], inset: float,
                  gap: float = 0.0, n_min: int = 0) -> list[np.ndarray]:
    """Up to ``n`` convex piles inside ``bx``, each then reserved in ``keepout``.

    Each pile reserves ``gap`` beyond its circumradius, so two piles stay at least ``2 gap``
    apart. A pile that finds no room is retried smaller, down to the lower radius bound; the
    first ``n_min`` piles are finally retried against the relaxed keep-out radii.
    """
    out = []
    for j in range(n):
        local = random_convex_polygon(rng, vertices, radius)
        for attempt in range(8 if j < n_min else 4):
            r = float(np.hypot(local[:, 0], local[:, 1]).max())
            xy = place(rng, bx, r + gap, keepout, inset + r, relax=attempt >= 4)
            if xy is not None:
                out.append(local + xy)
                keepout.add(xy, r + gap)
                break
            local = local * max(0.75, radius[0] / max(r, 1e-9))
    return out


# --- hazards and fields ---------------------------------------------------------------------

def hazard_counts(rng: np.random.Generator, fam: FamilyConfig) -> tuple[int, int, int]:
    """Numbers of heat pockets, unstable zones and plume sources, total within ``n_hazards``."""
    ranges = [fam.heat_pockets, fam.unstable_zones, fam.plume_sources]
    counts = [int(rng.integers(lo, hi + 1)) for lo, hi in ranges]
    lo_t, hi_t = fam.n_hazards
    for _ in range(sum(hi for _, hi in ranges)):
        total = sum(counts)
        if total > hi_t:
            pick = [i for i, (lo, _) in enumerate(ranges) if counts[i] > lo]
            delta = -1
        elif total < lo_t:
            pick = [i for i, (_, hi) in enumerate(ranges) if counts[i] < hi]
            delta = 1
        else:
            break
        if not pick:
            break
        counts[int(rng.choice(pick))] += delta
    return counts[0], counts[1], counts[2]


def place_hazards(rng: np.random.Generator, fam: FamilyConfig, hz: HazardConfig,
                  sampler, start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heat pockets, unstable zones and plume sources away from the start.

    Args:
        sampler: ``sampler(rng, n) -> (n, 2)`` candidate positions in free space.
        start: (2,) start position.

    Returns:
        heat (P, 4) x, y, radius, peak; unstable (U, 4) x, y, radius, intensity;
        plumes (G, 4) x, y, peak, release time.
    """
    n_heat, n_unstable, n_plume = hazard_counts(rng, fam)

    def spot(gap: float) -> np.ndarray:
        pts = sampler(rng, PLACE_TRIES)
        d = np.linalg.norm(pts - start[:2], axis=1)
        ok = np.flatnonzero(d >= gap)
        return pts[ok[0]] if len(ok) else pts[int(np.argmax(d))]

    heat, unstable, plumes = [], [], []
    for _ in range(n_heat):
        r = rng.uniform(*fam.heat_radius)
        heat.append([*spot(r + HAZARD_START_GAP), r, rng.uniform(*fam.heat_intensity)])
    for _ in range(n_unstable):
        r = rng.uniform(*hz.unstable_radius)
        unstable.append([*spot(r + HAZARD_START_GAP), r, hz.unstable_intensity])
    for _ in range(n_plume):
        plumes.append([*spot(PLUME_START_GAP), rng.uniform(*hz.gas_peak),
                       rng.uniform(*PLUME_RELEASE)])
    return (np.array(heat).reshape(-1, 4), np.array(unstable).reshape(-1, 4),
            np.array(plumes).reshape(-1, 4))


def grid_shape(size: tuple[float, float], res: float) -> tuple[int, int]:
    """(ny, nx) of a grid of cell size ``res`` covering the arena."""
    return int(np.ceil(size[1] / res - 1e-9)), int(np.ceil(size[0] / res - 1e-9))


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> np.ndarray:
    """Zero-mean, unit-std Gaussian random field with correlation length ``sigma_cells``."""
    f = ndimage.gaussian_filter(rng.standard_normal(shape), sigma_cells, mode="wrap")
    return (f - f.mean()) / max(f.std(), 1e-12)


def blob_field(shape: tuple[int, int], res: float, blobs: np.ndarray) -> np.ndarray:
    """Sum of Gaussian blobs on a grid.

    Args:
        blobs: (K, 4) x, y, sigma, amplitude.

    Returns:
        (ny, nx) field.
    """
    out = np.zeros(shape)
    xs = (np.arange(shape[1]) + 0.5) * res
    ys = (np.arange(shape[0]) + 0.5) * res
    for x, y, s, amp in blobs:
        out += amp * np.outer(np.exp(-0.5 * ((ys - y) / s) ** 2), np.exp(-0.5 * ((xs - x) / s) ** 2))
    return out


def hazard_smoke_blobs(heat: np.ndarray, unstable: np.ndarray, plumes: np.ndarray) -> np.ndarray:
    """(K, 4) smoke/dust blobs around heat pockets, unstable zones and plume sources (ours)."""
    blobs = [np.column_stack([heat[:, :2], 1.5 * heat[:, 2], heat[:, 3]]),
             np.column_stack([unstable[:, :2], unstable[:, 2], np.full(len(unstable), 0.3)]),
             np.column_stack([plumes[:, :2], np.full(len(plumes), 2.0), 0.8 * plumes[:, 2]])]
    return np.vstack(blobs)


# --- reachability ---------------------------------------------------------------------------

@dataclass
class Reachability:
    """Result of the raster reachability check of one world."""

    free_mask: np.ndarray
    """(ny, nx) bool: un-inflated free cells connected to the start (the set F)."""
    victim_ok: np.ndarray
    """(V,) bool: the robot centre can get within VICTIM_REACH of the victim."""
    start_ok: bool
    """The start has START_CLEARANCE from every obstacle and swept region."""

    @property
    def ok(self) -> bool:
        """Whether the world is usable."""
        return bool(self.start_ok and self.victim_ok.all())


def check_reachability(world: World, res: float, half_width: float) -> Reachability:
    """Rasterise, inflate by the robot half-width and flood-fill from the start.

    Dynamic obstacles count with their whole swept region, so no door swing or debris
    slide can ever cut a victim off. ``free_mask`` uses the static obstacles only.
    """
    shape = grid_shape(world.size, res)
    occ = rasterize_polygons(world.obstacles, shape, res)
    swept = swept_polygons(world.dynamic)
    blocked = rasterize_polygons(swept, shape, res, out=occ.copy()) if swept else occ
    ix, iy = (world.start_pose[:2] / res).astype(int)
    start_ok = bool(clearance(world.start_pose[:2], world.obstacles + swept)[0] >= START_CLEARANCE)
    free_lab, _ = ndimage.label(~occ)
    free_mask = free_lab == free_lab[iy, ix] if not occ[iy, ix] else np.zeros(shape, dtype=bool)
    inflated = ndimage.distance_transform_edt(~blocked) * res > half_width + INFLATE_MARGIN
    lab, _ = ndimage.label(inflated)
    if not inflated[iy, ix]:
        return Reachability(free_mask, np.zeros(world.n_victims, dtype=bool), False)
    comp = lab == lab[iy, ix]
    k = int(np.ceil(VICTIM_REACH / res))
    ok = np.zeros(world.n_victims, dtype=bool)
    for v, (x, y) in enumerate(world.victims):
        cx, cy = int(x / res), int(y / res)
        x0, x1 = max(cx - k, 0), min(cx + k + 1, shape[1])
        y0, y1 = max(cy - k, 0), min(cy + k + 1, shape[0])
        gx = (np.arange(x0, x1) + 0.5) * res - x
        gy = (np.arange(y0, y1) + 0.5) * res - y
        near = gx[None, :] ** 2 + gy[:, None] ** 2 <= VICTIM_REACH ** 2
        ok[v] = bool((comp[y0:y1, x0:x1] & near).any())
    return Reachability(free_mask, ok, start_ok)


TERRAIN_CORRELATION = 1.0
"""Correlation length of the irregular-terrain field in m (ours)."""


def terrain_field(rng: np.random.Generator, shape: tuple[int, int], roughness: float) -> np.ndarray:
    """Speed factor 1 - |n| of a smooth field n with std ``roughness``, clipped to [0.5, 1]."""
    if roughness <= 0.0:
        return np.ones(shape)
    n = roughness * smooth_noise(rng, shape, TERRAIN_CORRELATION / FIELD_RES)
    return np.clip(1.0 - np.abs(n), 0.5, 1.0)


def water_depth_field(rng: np.random.Generator, shape: tuple[int, int], boxes: np.ndarray,
                      depth: tuple[float, float], correlation: float) -> np.ndarray:
    """(ny, nx) water depth over ``boxes`` on the FIELD_RES grid, a smooth field rescaled to
    span ``depth`` inside them; zero elsewhere."""
    wet = rasterize_polygons([box(*b) for b in boxes], shape, FIELD_RES)
    u = smooth_noise(rng, shape, correlation / FIELD_RES)
    if not wet.any():
        return np.zeros(shape)
    lo, hi = u[wet].min(), u[wet].max()
    return np.where(wet, depth[0] + (depth[1] - depth[0]) * (u - lo) / max(hi - lo, 1e-12), 0.0)


def box_sampler(boxes: np.ndarray, inset: float):
    """``sampler(rng, n) -> (n, 2)`` uniform over ``boxes`` shrunk by ``inset``, by area."""
    lo = boxes[:, :2] + inset
    hi = np.maximum(boxes[:, 2:] - inset, lo + 1e-6)
    area = (hi - lo).prod(axis=1)
    p = area / area.sum()

    def sampler(rng: np.random.Generator, n: int) -> np.ndarray:
        k = rng.choice(len(boxes), n, p=p)
        return lo[k] + rng.random((n, 2)) * (hi[k] - lo[k])

    return sampler


def doorway_array(doorways: list[Doorway]) -> np.ndarray:
    """(D, 4) x, y, theta, blocked."""
    return np.array([[d.x, d.y, d.theta, float(d.blocked)] for d in doorways]).reshape(-1, 4)


def victim_signatures(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) thermal, acoustic, CO2 strengths."""
    return rng.uniform(*VICTIM_SIGNATURE, (n, 3))


DISTRACTOR_SEPARATION = 4.0
"""Least distance in m between distractors of different modalities, so that two of them rarely
make a two-modality cluster within the confirmation radius (ours; Sec. 5.2.2)."""
DISTRACTOR_VICTIM_GAP = 3.0
"""Least distance in m from a distractor to a victim (ours)."""
DISTRACTOR_START_GAP = 2.0
"""Least distance in m from a distractor to the start (ours)."""


def place_distractors(rng: np.random.Generator, world: World,
                      per_modality: tuple[int, int]) -> np.ndarray:
    """Clutter that fools one victim detector each, on the world's free cells (Sec. 4.4).

    Each modality gets ``per_modality`` (inclusive range) distractors: warm debris (thermal),
    settling rubble (acoustic), human-shaped clutter (visual), decaying matter (CO2). A
    distractor keeps ``DISTRACTOR_SEPARATION`` from those of other modalities, and its gaps to
    the victims and the start; one that finds no such cell is dropped.

    Returns:
        (K, 3) x, y, modality.
    """
    free = np.argwhere(world.free_mask)
    if free.size == 0:
        return np.zeros((0, 3))
    res = world.free_res
    out: list[list[float]] = []
    victims = world.victims.reshape(-1, 2)
    for modality in range(4):
        n = int(rng.integers(per_modality[0], per_modality[1] + 1))
        for _ in range(n):
            cells = free[rng.integers(0, len(free), size=PLACE_TRIES)]
            pts = (cells[:, ::-1] + rng.random((PLACE_TRIES, 2))) * res
            ok = np.linalg.norm(pts - world.start_pose[:2], axis=1) >= DISTRACTOR_START_GAP
            if len(victims):
                d = np.linalg.norm(pts[:, None] - victims[None], axis=-1).min(axis=1)
                ok &= d >= DISTRACTOR_VICTIM_GAP
            other = np.array([p[:2] for p in out if p[2] != modality]).reshape(-1, 2)
            if len(other):
                d = np.linalg.norm(pts[:, None] - other[None], axis=-1).min(axis=1)
                ok &= d >= DISTRACTOR_SEPARATION
            pick = np.flatnonzero(ok)
            if len(pick):
                out.append([*pts[pick[0]], float(modality)])
    return np.array(out).reshape(-1, 3)
