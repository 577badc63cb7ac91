"""Procedural rescue worlds for the three environment families (Sec. 3.1, 7.1, App. A.6).

:func:`generate_world` is the only entry point. Each family module draws one candidate world
from a generator; the candidate must pass the raster reachability check (obstacles
rasterised at the map resolution, inflated by the robot half-width, flood-filled from the
start: every victim reachable, the start clear). A failing candidate is redrawn from the next
child of the seed's ``SeedSequence``; after ``MAX_REDRAWS`` failures the last candidate is
repaired by removing clutter, dynamic obstacles and finally rubble seals near the victims it
cuts off. The result is a deterministic function of (family, seed, config).

Doorways are stored as (x, y, theta, blocked) with theta the direction of passage, normal to
the wall: 0 for a gap in a wall running along y, pi/2 for one in a wall running along x.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli.config import FAMILIES, Config, ConfigError
from ucmesl_cli.sim.generate import flood, rubble, urban
from ucmesl_cli.sim.generate._common import (
    check_reachability,
    place_distractors,
    polygon_centroid,
    swept_polygons,
)
from ucmesl_cli.sim.world import BLOCKED_DOOR, DEBRIS, RUBBLE, World

MAX_REDRAWS = 20
"""Candidate worlds drawn before the last one is repaired (ours)."""
DISTRACTOR_STREAM = 0xD15
"""Seed stream of the distractor placement, apart from the layout's (ours)."""

_GENERATORS = {"rubble": rubble.generate, "flood": flood.generate, "urban": urban.generate}

__all__ = ["MAX_REDRAWS", "generate_world", "swept_polygons"]


def generate_world(family: str, seed: int, cfg: Config) -> World:
    """The world of ``family`` for scenario ``seed``.

    Args:
        family: "rubble", "flood" or "urban".
        seed: non-negative scenario seed; the same seed and config give the same world.
        cfg: the resolved config (``cfg.scenarios``, ``cfg.hazards``, ``cfg.robot``,
            ``cfg.maps.resolution`` and ``cfg.episode.t_max`` are read).

    Returns:
        A world whose victims are all reachable from the start, with ``free_mask`` set.

    Raises:
        ConfigError: unknown family, or a negative seed.
    """
    if family not in _GENERATORS:
        raise ConfigError(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)}")
    if int(seed) < 0:
        raise ConfigError(f"scenario seed must be >= 0, got {seed}")
    fam = cfg.scenarios.family(family)
    res, half_width = cfg.maps.resolution, cfg.robot.width / 2.0
    world = None
    for child in np.random.SeedSequence(int(seed)).spawn(MAX_REDRAWS):
        world = _GENERATORS[family](np.random.default_rng(child), int(seed), fam, cfg)
        world.family = family
        reach = check_reachability(world, res, half_width)
        if reach.ok:
            world.free_mask, world.free_res = reach.free_mask, res
            break
    else:
        world = _repair(world, res, half_width)
    # Distractors go on the final free space, from a stream of their own.
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), DISTRACTOR_STREAM]))
    world.distractors = place_distractors(rng, world, fam.distractors)
    return world


def _remove_obstacles(world: World, drop: np.ndarray) -> None:
    """Delete the obstacles flagged in ``drop`` (and landmarks at their centroids)."""
    gone = [polygon_centroid(world.obstacles[i]) for i in np.flatnonzero(drop)]
    if gone and len(world.landmarks):
        d = np.linalg.norm(world.landmarks[:, None] - np.array(gone)[None], axis=-1)
        world.landmarks = world.landmarks[d.min(axis=1) > 1e-9]
    world.obstacles = [p for p, x in zip(world.obstacles, drop, strict=True) if not x]
    world.obstacle_kind = world.obstacle_kind[~drop]
    world.obstacle_reflective = world.obstacle_reflective[~drop]


def _repair(world: World, res: float, half_width: float) -> World:
    """Make a world reachable by removing what cuts victims off, nearest first."""
    for _ in range(64):
        reach = check_reachability(world, res, half_width)
        if reach.ok:
            world.free_mask, world.free_res = reach.free_mask, res
            return world
        lost = world.victims[~reach.victim_ok] if reach.start_ok else world.start_pose[None, :2]
        kinds = world.obstacle_kind
        clutter = np.flatnonzero(np.isin(kinds, (RUBBLE, DEBRIS)))
        if len(clutter):
            centres = np.array([polygon_centroid(world.obstacles[i]) for i in clutter])
            dist = np.linalg.norm(centres[:, None] - lost[None], axis=-1).min(axis=1)
            drop = np.zeros(len(kinds), dtype=bool)
            drop[clutter[np.argsort(dist)[:max(1, len(clutter) // 4)]]] = True
            _remove_obstacles(world, drop)
        elif world.dynamic:
            world.dynamic = []
        elif (kinds == BLOCKED_DOOR).any():
            # Reopen every sealed doorway: nothing else is left between the victims and the start.
            _remove_obstacles(world, kinds == BLOCKED_DOOR)
            world.doorways[:, 3] = 0.0
        else:
            break
    raise RuntimeError(f"{world.family} world for seed {world.seed} has an unreachable victim "
                       "even without clutter; this is a generator bug")
