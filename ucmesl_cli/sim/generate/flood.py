"""Flooded tunnels and subway corridors (Sec. 7.1 (2), App. A.6).

A main tunnel along x with side branches (some ending in an L-shaped leg, some with an
alcove), cut out of solid rock. The rock is the complement of the tunnel boxes, merged into
a few large boxes and cut into pieces of at most ``ROCK_PIECE_MAX`` so that a fraction of
the tunnel-facing pieces can be reflective. Water depth is a smooth random field inside the
tunnels; victims lie in branch dead-ends and alcoves; hazard sources are toxic plumes.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli.config import Config, FamilyConfig
from ucmesl_cli.sim.generate._common import (
    FIELD_RES,
    WALL_THICKNESS,
    blob_field,
    box_sampler,
    grid_shape,
    hazard_smoke_blobs,
    place_hazards,
    smooth_noise,
    stochastic_round,
    terrain_field,
    victim_signatures,
)
from ucmesl_cli.sim.raster import rasterize_polygons
from ucmesl_cli.sim.world import WALL, World, box

MAIN_WIDTH = (2.0, 3.0)
"""Width range of the main tunnel in m (ours)."""
BRANCH_WIDTH = (1.4, 2.0)
"""Width range of side tunnels and legs in m (ours)."""
LEG_PROB = 0.5
"""Probability that a branch turns into a leg along x at its far end (ours)."""
LEG_LENGTH = 1.5
"""Least length of a leg beyond its stem in m (ours)."""
ALCOVE_PROB = 0.5
"""Probability that a branch has an alcove off its side (ours)."""
ALCOVE_DEPTH = (1.0, 1.4)
"""Alcove depth range in m (ours)."""
ALCOVE_WIDTH = (1.2, 1.6)
"""Alcove width range in m (ours)."""
ROCK_MIN = 0.4
"""Least rock between a tunnel and the boundary wall or a neighbouring slot, in m (ours)."""
END_ROCK = (0.3, 1.5)
"""Rock beyond either end of the main tunnel in m (ours)."""
ROCK_PIECE_MAX = 6.0
"""Longest side of a rock polygon in m, so reflectivity is patchy (ours)."""
WATER_CORRELATION = 1.5
"""Correlation length of the water-depth field in m (ours)."""
DEAD_END_INSET = 0.6
"""Victims lie this far from the end wall of a dead end, in m (ours)."""


def _rock_boxes(inner: np.ndarray, tunnels: np.ndarray) -> list[np.ndarray]:
    """Boxes filling ``inner`` minus the tunnel boxes: greedy rectangles on the compressed grid."""
    xs = np.unique(np.clip(np.concatenate([inner[[0, 2]], tunnels[:, 0], tunnels[:, 2]]),
                           inner[0], inner[2]))
    ys = np.unique(np.clip(np.concatenate([inner[[1, 3]], tunnels[:, 1], tunnels[:, 3]]),
                           inner[1], inner[3]))
    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    free = np.zeros((len(cy), len(cx)), dtype=bool)
    for x0, y0, x1, y1 in tunnels:
        free |= np.outer((cy > y0) & (cy < y1), (cx > x0) & (cx < x1))
    todo = ~free
    out = []
    for j in range(len(cy)):
        for i in range(len(cx)):
            if not todo[j, i]:
                continue
            i2 = i + 1
            while i2 < len(cx) and todo[j, i2]:
                i2 += 1
            j2 = j + 1
            while j2 < len(cy) and todo[j2, i:i2].all():
                j2 += 1
            todo[j:j2, i:i2] = False
            x0, y0, x1, y1 = xs[i], ys[j], xs[i2], ys[j2]
            n = int(np.ceil(max(x1 - x0, y1 - y0) / ROCK_PIECE_MAX))
            if x1 - x0 >= y1 - y0:
                cuts = np.linspace(x0, x1, n + 1)
                out += [box(a, y0, b, y1) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
            else:
                cuts = np.linspace(y0, y1, n + 1)
                out += [box(x0, a, x1, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    return out


def _borders(rock: np.ndarray, tunnels: np.ndarray) -> bool:
    """Whether the rock polygon (a box) shares a stretch of edge with any tunnel box."""
    x0, y0 = rock.min(axis=0)
    x1, y1 = rock.max(axis=0)
    ox = np.minimum(x1, tunnels[:, 2]) - np.maximum(x0, tunnels[:, 0])
    oy = np.minimum(y1, tunnels[:, 3]) - np.maximum(y0, tunnels[:, 1])
    return bool((((ox > 1e-6) & (np.abs(oy) < 1e-6)) | ((oy > 1e-6) & (np.abs(ox) < 1e-6))).any())


def generate(rng: np.random.Generator, seed: int, fam: FamilyConfig, cfg: Config) -> World:
    """One flood world (before the reachability check); arguments as ``rubble.generate``."""
    width, height = fam.size
    t = WALL_THICKNESS
    inner = np.array([t, t, width - t, height - t])
    wm = rng.uniform(*MAIN_WIDTH)
    yc = rng.uniform(height / 2 - 1.5, height / 2 + 1.5)
    main = np.array([t + rng.uniform(*END_ROCK), yc - wm / 2,
                     width - t - rng.uniform(*END_ROCK), yc + wm / 2])
    n_branches = int(rng.integers(fam.n_rooms[0], fam.n_rooms[1] + 1))
    edges = np.linspace(main[0], main[2], n_branches + 1)
    stems, legs, alcoves, spots, corners = [], [], [], [], []
    for sx0, sx1 in zip(edges[:-1], edges[1:], strict=True):
        wb = rng.uniform(*BRANCH_WIDTH)
        room_up = inner[3] - ROCK_MIN - main[3]
        room_down = main[1] - inner[1] - ROCK_MIN
        up = bool(rng.random() < 0.5) if min(room_up, room_down) >= 2.0 else room_up > room_down
        sign = 1.0 if up else -1.0
        base = main[3] if up else main[1]
        length = rng.uniform(0.6, 1.0) * (room_up if up else room_down)
        end = base + sign * length
        cx = rng.uniform(sx0 + wb / 2 + 0.6, sx1 - wb / 2 - 0.6)
        stem = np.array([cx - wb / 2, min(base, end), cx + wb / 2, max(base, end)])
        stems.append(stem)
        corners += [[stem[0], base], [stem[2], base]]
        # A leg along x at the far end, on the side with more of the slot left.
        wl = rng.uniform(*BRANCH_WIDTH)
        side = 1.0 if sx1 - cx > cx - sx0 else -1.0
        reach = (sx1 - ROCK_MIN) - (cx + wb / 2) if side > 0 else (cx - wb / 2) - (sx0 + ROCK_MIN)
        leg_side = 0.0
        if rng.random() < LEG_PROB and reach >= LEG_LENGTH and length >= wl + 0.5:
            tip = cx + side * (wb / 2 + rng.uniform(LEG_LENGTH, reach))
            ly0, ly1 = sorted((end, end - sign * wl))
            legs.append(np.array([min(cx, tip), ly0, max(cx, tip), ly1]))
            spots.append([tip - side * DEAD_END_INSET, (ly0 + ly1) / 2])
            corners.append([cx + side * wb / 2, end - sign * wl])
            leg_side = side
        else:
            spots.append([cx, end - sign * DEAD_END_INSET])
        aw, ad = rng.uniform(*ALCOVE_WIDTH), rng.uniform(*ALCOVE_DEPTH)
        lo_y = 0.5 + aw / 2
        hi_y = length - aw / 2 - (wl + 0.2 if leg_side else 0.2)
        a_side = -leg_side if leg_side else (1.0 if rng.random() < 0.5 else -1.0)
        wall_x = cx + a_side * wb / 2
        fits = sx0 + 0.3 <= wall_x + a_side * ad <= sx1 - 0.3
        if rng.random() < ALCOVE_PROB and hi_y > lo_y and fits:
            ay = base + sign * rng.uniform(lo_y, hi_y)
            ax0, ax1 = sorted((wall_x, wall_x + a_side * ad))
            alcoves.append(np.array([ax0, ay - aw / 2, ax1, ay + aw / 2]))
            spots.append([(ax0 + ax1) / 2, ay])
            corners += [[wall_x, ay - aw / 2], [wall_x, ay + aw / 2]]
    tunnels = np.array([main] + stems + legs + alcoves)

    rock = _rock_boxes(inner, tunnels)
    border = np.flatnonzero([_borders(r, tunnels) for r in rock])
    k = stochastic_round(rng, fam.reflective_fraction * len(border))
    boundary = [box(0, 0, width, t), box(0, height - t, width, height),
                box(0, t, t, height - t), box(width - t, t, width, height - t)]
    obstacles = boundary + rock
    reflective = np.zeros(len(obstacles), dtype=bool)
    reflective[len(boundary) + rng.choice(border, size=k, replace=False)] = True

    start = np.array([rng.uniform(main[0] + 0.75, main[2] - 0.75),
                      rng.uniform(main[1] + 0.7, main[3] - 0.7), rng.uniform(-np.pi, np.pi)])
    spots = np.array(spots)
    n_victims = int(rng.integers(fam.n_victims[0], min(fam.n_victims[1], len(spots)) + 1))
    victims = spots[rng.choice(len(spots), size=n_victims, replace=False)]
    victims = victims + rng.uniform(-0.15, 0.15, victims.shape)
    heat, unstable, plumes = place_hazards(rng, fam, cfg.hazards, box_sampler(tunnels, 0.3), start)

    shape = grid_shape(fam.size, FIELD_RES)
    wet = rasterize_polygons([box(*b) for b in tunnels], shape, FIELD_RES)
    u = smooth_noise(rng, shape, WATER_CORRELATION / FIELD_RES)
    lo, hi = u[wet].min(), u[wet].max()
    depth_lo, depth_hi = fam.water_depth
    depth = np.where(wet, depth_lo + (depth_hi - depth_lo) * (u - lo) / max(hi - lo, 1e-12), 0.0)
    smoke = blob_field(shape, FIELD_RES, hazard_smoke_blobs(heat, unstable, plumes))
    return World(
        family=fam.name, seed=seed, size=(width, height), obstacles=obstacles,
        obstacle_kind=np.full(len(obstacles), WALL, dtype=np.int64), obstacle_reflective=reflective,
        start_pose=start, victims=victims, victim_signature=victim_signatures(rng, n_victims),
        rooms=tunnels, doorways=np.zeros((0, 4)), heat_pockets=heat, unstable_zones=unstable,
        plumes=plumes, water_res=FIELD_RES, water_depth=depth,
        terrain=terrain_field(rng, shape, fam.terrain_roughness), smoke=np.clip(smoke, 0.0, 1.0),
        landmarks=np.array(corners).reshape(-1, 2), free_res=cfg.maps.resolution)
