"""War-damaged urban blocks / industrial plants (Sec. 7.1 (3), App. A.6).

One to three buildings on a block, each subdivided by binary space partition and opening
onto the streets through exterior doorways; the robot starts outdoors. Part of one
building's roof has collapsed: a region filled with debris that also slows the robot
(``terrain``), on top of irregular terrain everywhere. Dynamic obstacles are doors swinging
in doorways that are not needed to reach any victim, and debris that settles by a short
slide inside a room; their whole swept regions are kept clear of the start and the victims,
and count as obstacles in the reachability check.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ucmesl_cli.config import Config, FamilyConfig
from ucmesl_cli.sim.generate._common import (
    DOOR_KEEPOUT,
    DOOR_KEEPOUT_RELAXED,
    FIELD_RES,
    RUBBLE_RADIUS,
    RUBBLE_VERTICES,
    START_CLEARANCE,
    VICTIM_CLEARANCE,
    WALL_THICKNESS,
    Floorplan,
    KeepOut,
    blob_field,
    blocked_door_polygon,
    box_sampler,
    bsp_partition,
    choose_closable,
    clearance,
    doorway_array,
    floorplan,
    grid_shape,
    hazard_smoke_blobs,
    place,
    place_clutter,
    place_hazards,
    polygon_centroid,
    random_convex_polygon,
    sample_in_box,
    stochastic_round,
    swept_polygons,
    terrain_field,
    victim_signatures,
    wall_polygons,
)
from ucmesl_cli.sim.world import (
    BLOCKED_DOOR,
    DEBRIS,
    DYN_DEBRIS,
    DYN_DOOR,
    RUBBLE,
    WALL,
    DynamicObstacle,
    World,
    box,
)

MAX_BUILDINGS = 3
"""Most buildings on a block (ours)."""
SLOT_MIN_SIDE = 11.0
"""Least side of the plot a building stands on, in m (ours)."""
STREET_MIN = 1.5
"""Least street between a building and the edge of its plot, in m (ours)."""
BUILDING_FRACTION = (0.55, 0.9)
"""Building width and depth as a fraction of what its plot leaves (ours)."""
ROOM_MIN_SIDE = 2.5
"""Least room side in m (ours)."""
LAYOUT_TRIES = 30
"""Block layouts drawn before giving up (ours)."""
COLLAPSE_TERRAIN = 0.6
"""Extra speed factor under the collapsed roof (ours)."""
COLLAPSE_DUST = 0.6
"""Dust density over the collapsed area before smoothing (ours)."""
DEBRIS_RADIUS = (0.2, 0.45)
"""Circumradius range of a roof-debris piece in m (ours)."""
DEBRIS_VERTICES = (4, 7)
"""Vertex count range of a roof-debris piece (ours)."""
DEBRIS_DENSITY = 0.4
"""Debris pieces per m^2 of collapsed area (ours)."""
DEBRIS_GAP = 0.3
"""Each debris piece reserves this much beyond its radius, keeping passages open (ours)."""
OUTDOOR_RUBBLE = (0, 4)
"""Rubble piles in the streets, inclusive range (ours)."""
DYN_DOOR_PROB = 0.5
"""Probability that a dynamic obstacle is a door rather than settling debris (ours)."""
DOOR_LEAF = 0.05
"""Door leaf thickness in m (ours)."""
DOOR_SWING = (0.35 * np.pi, 0.5 * np.pi)
"""Door swing amplitude range in rad (ours)."""
DOOR_PERIOD = (8.0, 20.0)
"""Door swing period range in s (ours)."""
SLIDE_DISTANCE = (0.5, 1.5)
"""Settling debris slide distance range in m (ours)."""
SLIDE_DURATION = (1.0, 4.0)
"""Settling debris slide duration range in s (ours)."""
SLIDE_START = (0.0, 0.5)
"""Slide start time range as fractions of the mission time T_max (ours)."""
DYN_DEBRIS_RADIUS = (0.3, 0.55)
"""Circumradius range of a settling debris piece in m (ours)."""


def _layout(rng: np.random.Generator, fam: FamilyConfig) -> list[Floorplan] | None:
    """Buildings on plots of the block, rooms shared out by area, each partitioned."""
    width, height = fam.size
    n_rooms = int(rng.integers(fam.n_rooms[0], fam.n_rooms[1] + 1))
    n_b = int(rng.integers(1, max(1, min(MAX_BUILDINGS, n_rooms // 2)) + 1))
    plots = bsp_partition(rng, (0.0, 0.0, width, height), n_b, SLOT_MIN_SIDE)
    if plots is None:
        plots = np.array([[0.0, 0.0, width, height]])
    room = plots[:, 2:] - plots[:, :2] - 2.0 * STREET_MIN
    dims = np.maximum(room * rng.uniform(*BUILDING_FRACTION, room.shape), 2.0 * ROOM_MIN_SIDE)
    corner = plots[:, :2] + STREET_MIN + rng.random(room.shape) * np.maximum(room - dims, 0.0)
    buildings = np.hstack([corner, corner + dims])
    area = np.prod(buildings[:, 2:] - buildings[:, :2], axis=1)
    share = np.zeros(len(buildings), dtype=int)
    for _ in range(n_rooms):  # highest-averages apportionment by floor area
        share[np.argmax(area / (share + 1))] += 1
    plans = []
    for bld, k in zip(buildings, share, strict=True):
        if k == 0:
            continue
        plan = floorplan(rng, tuple(bld), int(k), ROOM_MIN_SIDE, exterior=True)
        if plan is None:
            return None
        plans.append(plan)
    return plans


def _outdoor_sampler(fam: FamilyConfig, plans: list[Floorplan]):
    """``sampler(rng, n, r)``: points in the streets with ``r`` clear of walls and buildings."""
    width, height = fam.size
    outlines = np.array([[p.rooms[:, 0].min(), p.rooms[:, 1].min(), p.rooms[:, 2].max(),
                          p.rooms[:, 3].max()] for p in plans])
    arena = np.array([0.0, 0.0, width, height])

    def sampler(rng: np.random.Generator, n: int, r: float) -> np.ndarray:
        pts = sample_in_box(rng, arena, n, WALL_THICKNESS + r)
        pad = WALL_THICKNESS / 2 + r
        inside = ((pts[:, None, 0] > outlines[None, :, 0] - pad)
                  & (pts[:, None, 0] < outlines[None, :, 2] + pad)
                  & (pts[:, None, 1] > outlines[None, :, 1] - pad)
                  & (pts[:, None, 1] < outlines[None, :, 3] + pad)).any(axis=1)
        return pts[~inside]

    return sampler


def _swinging_door(rng: np.random.Generator, jambs: np.ndarray, width: float) -> DynamicObstacle:
    """A door hinged at one jamb, shut across the gap at rest, swinging into one side."""
    hinge = int(rng.integers(2))
    a, b = jambs[hinge], jambs[1 - hinge]
    theta = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
    length, h = width - 0.02, DOOR_LEAF / 2
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return DynamicObstacle(
        kind=DYN_DOOR, vertices=np.array([[0.0, -h], [length, -h], [length, h], [0.0, h]]),
        anchor=np.array([a[0], a[1], theta]), amplitude=sign * rng.uniform(*DOOR_SWING),
        period=rng.uniform(*DOOR_PERIOD), phase=rng.uniform(0.0, 2.0 * np.pi))


def _settling_debris(rng: np.random.Generator, room: np.ndarray, keepout: KeepOut,
                     t_max: float) -> DynamicObstacle | None:
    """Debris in ``room`` sliding a short way; its whole path clears ``keepout``."""
    local = random_convex_polygon(rng, (4, 6), DYN_DEBRIS_RADIUS)
    local = local - polygon_centroid(local)
    r = float(np.hypot(local[:, 0], local[:, 1]).max())
    inset = WALL_THICKNESS / 2 + r + 0.05
    for _ in range(8):
        xy = place(rng, room, r, keepout, inset)
        if xy is None:
            continue
        dist, ang = rng.uniform(*SLIDE_DISTANCE), rng.uniform(0.0, 2.0 * np.pi)
        path = xy + np.linspace(0.0, 1.0, 6)[:, None] * dist * np.array([np.cos(ang), np.sin(ang)])
        lo, hi = room[:2] + inset, room[2:] - inset
        if (path >= lo).all() and (path <= hi).all() and keepout.ok(path, r).all():
            for p in path:
                keepout.add(p, r)
            return DynamicObstacle(
                kind=DYN_DEBRIS, vertices=local, anchor=np.array([xy[0], xy[1], 0.0]),
                amplitude=dist, period=rng.uniform(*SLIDE_DURATION),
                phase=rng.uniform(*SLIDE_START) * t_max, direction=ang)
    return None


def generate(rng: np.random.Generator, seed: int, fam: FamilyConfig, cfg: Config) -> World:
    """One urban world (before the reachability check); arguments as ``rubble.generate``."""
    width, height = fam.size
    t = WALL_THICKNESS
    plans = None
    for _ in range(LAYOUT_TRIES):
        plans = _layout(rng, fam)
        if plans is not None:
            break
    if plans is None:
        raise RuntimeError(f"cannot lay out {fam.n_rooms} rooms on a {width} x {height} m block")
    # Global room indices; node n_rooms is the outside.
    offsets = np.cumsum([0] + [len(p.rooms) for p in plans])
    rooms = np.vstack([p.rooms for p in plans])
    n_rooms = len(rooms)
    outside = n_rooms
    doors, edges = [], []
    for p, off in zip(plans, offsets, strict=False):
        for d in p.doorways:
            doors.append(d)
            edges.append(tuple(outside if n < 0 else int(n + off) for n in d.nodes))
    keepout = KeepOut()
    for d in doors:
        keepout.add([d.x, d.y], d.width / 2.0 + DOOR_KEEPOUT,
                    relaxed=d.width / 2.0 + DOOR_KEEPOUT_RELAXED)

    streets = _outdoor_sampler(fam, plans)
    pts = streets(rng, 4 * 48, START_CLEARANCE + 0.05)
    pts = pts[keepout.ok(pts, START_CLEARANCE + 0.05)]
    if not len(pts):
        raise RuntimeError("no street space for the start pose")
    start = np.array([*pts[0], rng.uniform(-np.pi, np.pi)])
    keepout.add(start[:2], START_CLEARANCE + 0.05)

    n_victims = int(rng.integers(fam.n_victims[0], fam.n_victims[1] + 1))
    order = np.concatenate([rng.permutation(n_rooms) for _ in range(-(-n_victims // n_rooms))])
    victims, victim_rooms = [], []
    for r in order:
        if len(victims) == n_victims:
            break
        xy = place(rng, rooms[r], 0.2, keepout, inset=t / 2 + 0.4)
        if xy is not None:
            victims.append(xy)
            victim_rooms.append(int(r))
            keepout.add(xy, VICTIM_CLEARANCE)

    is_open = np.ones(len(doors), dtype=bool)
    k = stochastic_round(rng, fam.doorway_block_fraction * len(doors))
    for e in choose_closable(rng, n_rooms + 1, edges, is_open, k, outside, victim_rooms):
        doors[e].blocked = True
        is_open[e] = False
    n_dyn = int(rng.integers(fam.n_dynamic[0], fam.n_dynamic[1] + 1))
    n_swing = int((rng.random(n_dyn) < DYN_DOOR_PROB).sum())
    # A swinging door may only hang where its sweep clears the start and every victim.
    people = np.vstack([start[None, :2], np.array(victims).reshape(-1, 2)])
    hung: dict[int, DynamicObstacle] = {}
    for e in np.flatnonzero(is_open) if n_swing else []:
        door = _swinging_door(rng, doors[e].jambs(), doors[e].width)
        if clearance(people, swept_polygons([door])).min() >= VICTIM_CLEARANCE:
            hung[int(e)] = door
    free_to_swing = np.isin(np.arange(len(doors)), list(hung))
    dynamic = []
    for e in choose_closable(rng, n_rooms + 1, edges, is_open, n_swing, outside, victim_rooms,
                             selectable=free_to_swing):
        dynamic.append(hung[e])
        keepout.add(hung[e].anchor[:2], doors[e].width + 0.1)

    # Partial roof collapse: a box in one building, debris inside, slower terrain below.
    outlines = np.array([[p.rooms[:, 0].min(), p.rooms[:, 1].min(), p.rooms[:, 2].max(),
                          p.rooms[:, 3].max()] for p in plans])
    floor = np.prod(rooms[:, 2:] - rooms[:, :2], axis=1).sum()
    debris: list[np.ndarray] = []
    collapse = None
    if fam.roof_collapse_fraction > 0.0:
        sizes = outlines[:, 2:] - outlines[:, :2]
        b = int(rng.choice(len(outlines), p=sizes.prod(axis=1) / sizes.prod(axis=1).sum()))
        area = fam.roof_collapse_fraction * floor * rng.uniform(0.7, 1.3)
        aspect = rng.uniform(0.6, 1.6)
        cw = min(np.sqrt(area * aspect), sizes[b, 0])
        ch = min(area / cw, sizes[b, 1])
        x0 = outlines[b, 0] + rng.random() * max(sizes[b, 0] - cw, 0.0)
        y0 = outlines[b, 1] + rng.random() * max(sizes[b, 1] - ch, 0.0)
        collapse = np.array([x0, y0, x0 + cw, y0 + ch])
        n_debris = int(round(cw * ch * DEBRIS_DENSITY))
        debris = place_clutter(rng, collapse, n_debris, keepout, DEBRIS_RADIUS, DEBRIS_VERTICES,
                               0.0, gap=DEBRIS_GAP)

    piles: list[np.ndarray] = []
    for r in range(n_rooms):
        n = int(rng.integers(fam.rubble_per_room[0], fam.rubble_per_room[1] + 1))
        piles += place_clutter(rng, rooms[r], n, keepout, RUBBLE_RADIUS, RUBBLE_VERTICES, t / 2,
                               n_min=fam.rubble_per_room[0])
    for _ in range(int(rng.integers(OUTDOOR_RUBBLE[0], OUTDOOR_RUBBLE[1] + 1))):
        local = random_convex_polygon(rng, RUBBLE_VERTICES, RUBBLE_RADIUS)
        r = float(np.hypot(local[:, 0], local[:, 1]).max())
        pts = streets(rng, 48, r)
        pts = pts[keepout.ok(pts, r)]
        if len(pts):
            piles.append(local + pts[0])
            keepout.add(pts[0], r)

    for _ in range(n_dyn - len(dynamic)):
        near = [r for r in range(n_rooms) if collapse is not None
                and rooms[r, 0] < collapse[2] and rooms[r, 2] > collapse[0]
                and rooms[r, 1] < collapse[3] and rooms[r, 3] > collapse[1]]
        room = rooms[int(rng.choice(near))] if near else rooms[int(rng.integers(n_rooms))]
        slide = _settling_debris(rng, room, keepout, cfg.episode.t_max)
        if slide is not None:
            dynamic.append(slide)

    sampler_in = box_sampler(rooms, t / 2 + 0.3)
    sampler_any = box_sampler(np.vstack([rooms, [[t, t, width - t, height - t]]]), 0.3)

    def hazard_sampler(g: np.random.Generator, n: int) -> np.ndarray:
        # Heat pockets burn indoors; plumes may drift from anywhere on the block.
        return np.vstack([sampler_in(g, n // 2), sampler_any(g, n - n // 2)])

    heat, unstable, plumes = place_hazards(rng, fam, cfg.hazards, hazard_sampler, start)

    walls = [box(0, 0, width, t), box(0, height - t, width, height),
             box(0, t, t, height - t), box(width - t, t, width, height - t)]
    for p in plans:
        walls += wall_polygons(p)
    sealed = [blocked_door_polygon(rng, d) for d in doors if d.blocked]
    obstacles = walls + sealed + debris + piles
    kinds = np.array([WALL] * len(walls) + [BLOCKED_DOOR] * len(sealed) + [DEBRIS] * len(debris)
                     + [RUBBLE] * len(piles), dtype=np.int64)

    shape = grid_shape(fam.size, FIELD_RES)
    terrain = terrain_field(rng, shape, fam.terrain_roughness)
    smoke = blob_field(shape, FIELD_RES, hazard_smoke_blobs(heat, unstable, plumes))
    if collapse is not None:
        xs = (np.arange(shape[1]) + 0.5) * FIELD_RES
        ys = (np.arange(shape[0]) + 0.5) * FIELD_RES
        under = np.outer((ys >= collapse[1]) & (ys <= collapse[3]),
                         (xs >= collapse[0]) & (xs <= collapse[2]))
        terrain = np.where(under, terrain * COLLAPSE_TERRAIN, terrain)
        smoke += ndimage.gaussian_filter(COLLAPSE_DUST * under.astype(float), 1.0 / FIELD_RES)
    centroids = np.array([polygon_centroid(p) for p in debris + piles]).reshape(-1, 2)
    jambs = np.vstack([d.jambs() for d in doors]).reshape(-1, 2)
    return World(
        family=fam.name, seed=seed, size=(width, height), obstacles=obstacles,
        obstacle_kind=kinds, obstacle_reflective=np.zeros(len(obstacles), dtype=bool),
        start_pose=start, victims=np.array(victims).reshape(-1, 2),
        victim_signature=victim_signatures(rng, len(victims)), rooms=rooms,
        doorways=doorway_array(doors), heat_pockets=heat, unstable_zones=unstable, plumes=plumes,
        water_res=FIELD_RES, water_depth=np.zeros(shape), terrain=terrain,
        smoke=np.clip(smoke, 0.0, 1.0), dynamic=dynamic, landmarks=np.vstack([jambs, centroids]),
        free_res=cfg.maps.resolution)
