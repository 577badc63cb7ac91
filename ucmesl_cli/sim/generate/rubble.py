"""Collapsed rubble structures (Sec. 7.1 (1), App. A.6).

A multi-room floor plan by binary space partition of the arena; rooms joined by doorways on
a random spanning tree of shared walls plus a few extra; a fraction of the doorways sealed
by rubble, never cutting off a room that holds a victim; rubble piles in every room; victims
in distinct rooms, away from the start; heat pockets and an unstable zone.
"""

from __future__ import annotations

import numpy as np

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
    KeepOut,
    blob_field,
    blocked_door_polygon,
    box_sampler,
    doorway_array,
    floorplan,
    graph_components,
    grid_shape,
    hazard_smoke_blobs,
    place,
    place_clutter,
    place_hazards,
    polygon_centroid,
    stochastic_round,
    terrain_field,
    victim_signatures,
    wall_polygons,
    water_depth_field,
)
from ucmesl_cli.sim.world import BLOCKED_DOOR, RUBBLE, WALL, World

ROOM_MIN_SIDE = 3.0
"""Least room side in m (ours)."""
VICTIM_WALL_GAP = 0.4
"""Least distance from a victim to the walls of its room in m (ours)."""
RUBBLE_DUST = (1.0, 0.15)
"""Sigma in m and amplitude of the dust blob around each rubble pile (ours)."""
PLAN_TRIES = 50
"""Partitions drawn before giving up on a room count (ours)."""
VICTIM_START_GAP = 6.0
"""Least straight-line distance in m from the start to a victim, while rooms allow (ours: the
robot enters the structure; a victim is not the next thing in view)."""
WATER_CORRELATION = 2.0
"""Correlation length in m of standing water, when the family has any (ours; training worlds
of Sec. 5.3 add 0-0.3 m)."""


def generate(rng: np.random.Generator, seed: int, fam: FamilyConfig, cfg: Config) -> World:
    """One rubble world (before the reachability check).

    Args:
        rng: the generator of this attempt.
        seed: the scenario seed (recorded in the world).
        fam: the family config (``cfg.scenarios.rubble`` unless overridden).
        cfg: the whole config (hazard ranges).
    """
    width, height = fam.size
    t = WALL_THICKNESS
    n_rooms = int(rng.integers(fam.n_rooms[0], fam.n_rooms[1] + 1))
    plan = None
    for _ in range(PLAN_TRIES):
        plan = floorplan(rng, (t / 2, t / 2, width - t / 2, height - t / 2), n_rooms,
                         ROOM_MIN_SIDE, exterior=False)
        if plan is not None:
            break
    if plan is None:
        raise RuntimeError(f"cannot partition a {width} x {height} m arena into {n_rooms} rooms "
                           f"of side >= {ROOM_MIN_SIDE} m; lower scenarios.{fam.name}.n_rooms")
    rooms, doors = plan.rooms, plan.doorways
    n_rooms = len(rooms)

    keepout = KeepOut()
    for d in doors:
        keepout.add([d.x, d.y], d.width / 2.0 + DOOR_KEEPOUT,
                    relaxed=d.width / 2.0 + DOOR_KEEPOUT_RELAXED)

    # Sec. 7.1: a fraction of the doorways sealed by rubble, drawn first: doorways are tried in
    # random order and sealed only while some connected part of the plan can still hold every
    # victim in a room of its own, apart from the start room; the start goes in such a part.
    n_victims = int(rng.integers(fam.n_victims[0], min(fam.n_victims[1], n_rooms) + 1))
    need = min(n_victims + 1, n_rooms)
    k = stochastic_round(rng, fam.doorway_block_fraction * len(doors))
    is_open = np.ones(len(doors), dtype=bool)
    part = np.zeros(n_rooms, dtype=np.int64)
    for i in rng.permutation(len(doors))[:len(doors) if k else 0]:
        is_open[i] = False
        trial = graph_components(n_rooms, [d.nodes for d, o in zip(doors, is_open, strict=True)
                                           if o])
        if np.bincount(trial).max() >= need:
            doors[i].blocked, part, k = True, trial, k - 1
            if k == 0:
                break
        else:
            is_open[i] = True
    eligible = np.flatnonzero(np.bincount(part)[part] >= need)

    start_room, start_xy = -1, None
    for r in np.concatenate([rng.permutation(eligible), rng.permutation(n_rooms)]):
        start_xy = place(rng, rooms[r], START_CLEARANCE + 0.05, keepout,
                         inset=t / 2 + START_CLEARANCE + 0.05)
        if start_xy is not None:
            start_room = int(r)
            break
    if start_xy is None:
        raise RuntimeError("no room has space for the start pose")
    keepout.add(start_xy, START_CLEARANCE + 0.05)
    reachable = np.flatnonzero(part == part[start_room])

    # Victims in distinct reachable rooms, the start room only when no other is left.
    others = [int(r) for r in reachable if r != start_room]
    pool = others if len(others) >= n_victims else [int(r) for r in reachable]
    # Places far enough from the start first; nearer ones only in rooms that have none.
    victims, used = [], set()
    for gap in (VICTIM_START_GAP, 0.0):
        for r in rng.permutation(pool):
            if len(victims) == n_victims:
                break
            if int(r) in used:
                continue
            keep = keepout
            if gap > 0:
                keep = KeepOut()
                keep.centres = np.vstack([keepout.centres, start_xy[None]])
                keep.radii = np.append(keepout.radii, gap)
                keep.relaxed = np.append(keepout.relaxed, gap)
            xy = place(rng, rooms[r], 0.2, keep, inset=t / 2 + VICTIM_WALL_GAP)
            if xy is not None:
                victims.append(xy)
                used.add(int(r))
                keepout.add(xy, VICTIM_CLEARANCE)

    piles: list[np.ndarray] = []
    lo, hi = fam.rubble_per_room
    for r in range(n_rooms):
        n = int(rng.integers(lo, hi + 1))
        piles += place_clutter(rng, rooms[r], n, keepout, RUBBLE_RADIUS, RUBBLE_VERTICES, t / 2,
                               n_min=fam.rubble_per_room[0])

    start = np.array([*start_xy, rng.uniform(-np.pi, np.pi)])
    heat, unstable, plumes = place_hazards(rng, fam, cfg.hazards, box_sampler(rooms, t / 2 + 0.3),
                                           start)

    walls = wall_polygons(plan)
    sealed = [blocked_door_polygon(rng, d) for d in doors if d.blocked]
    obstacles = walls + sealed + piles
    kinds = np.array([WALL] * len(walls) + [BLOCKED_DOOR] * len(sealed) + [RUBBLE] * len(piles),
                     dtype=np.int64)
    centroids = np.array([polygon_centroid(p) for p in piles]).reshape(-1, 2)
    jambs = np.vstack([d.jambs() for d in doors]).reshape(-1, 2)

    shape = grid_shape(fam.size, FIELD_RES)
    dust = np.column_stack([centroids, np.full((len(piles), 2), RUBBLE_DUST)])
    smoke = blob_field(shape, FIELD_RES, np.vstack([hazard_smoke_blobs(heat, unstable, plumes),
                                                    dust]))
    terrain = terrain_field(rng, shape, fam.terrain_roughness)
    # Drawn last, and only with water configured, so that dry layouts stay as they were.
    water = (water_depth_field(rng, shape, rooms, fam.water_depth, WATER_CORRELATION)
             if fam.water_depth[1] > 0 else np.zeros(shape))
    return World(
        family=fam.name, seed=seed, size=(width, height), obstacles=obstacles,
        obstacle_kind=kinds, obstacle_reflective=np.zeros(len(obstacles), dtype=bool),
        start_pose=start, victims=np.array(victims).reshape(-1, 2),
        victim_signature=victim_signatures(rng, len(victims)), rooms=rooms,
        doorways=doorway_array(doors), heat_pockets=heat, unstable_zones=unstable, plumes=plumes,
        water_res=FIELD_RES, water_depth=water,
        terrain=terrain, smoke=np.clip(smoke, 0.0, 1.0),
        landmarks=np.vstack([jambs, centroids]), free_res=cfg.maps.resolution)
