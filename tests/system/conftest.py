"""Worlds and helpers shared by the system tests."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.config import Config, load_config
from ucmesl_cli.sim.generate._common import check_reachability
from ucmesl_cli.sim.world import WALL, World, box


def mission_config(t_max: float, **overrides) -> Config:
    """The smoke preset with a horizon of ``t_max`` s, the stuck rule off, and ``overrides``."""
    episode = {"t_max": t_max, "stuck_time": t_max + 1.0, **overrides.pop("episode", {})}
    return load_config("smoke", overrides={"episode": episode, **overrides})


def open_room(cfg: Config, *, width: float = 10.0, height: float = 10.0, start=(5.0, 5.0, 0.0),
              victims=None, heat_pockets=None, family: str = "rubble",
              walls=()) -> World:
    """A closed room, empty but for ``walls`` ((x0, y0, x1, y1) boxes), ready for the
    simulator and the onboard estimator."""
    t = 0.15
    obstacles = [box(0, 0, width, t), box(0, height - t, width, height),
                 box(0, 0, t, height), box(width - t, 0, width, height)]
    obstacles += [box(*w) for w in walls]
    v = np.zeros((0, 2)) if victims is None else np.asarray(victims, dtype=np.float64)
    empty = np.zeros((0, 4))
    res = 0.25
    shape = (int(np.ceil(height / res)), int(np.ceil(width / res)))
    world = World(
        family=family, seed=0, size=(width, height), obstacles=obstacles,
        obstacle_kind=np.full(len(obstacles), WALL),
        obstacle_reflective=np.zeros(len(obstacles), dtype=bool),
        start_pose=np.asarray(start, dtype=np.float64), victims=v,
        victim_signature=np.full((len(v), 3), 0.8), rooms=np.array([[0, 0, width, height]]),
        doorways=empty, heat_pockets=empty if heat_pockets is None else np.asarray(heat_pockets),
        unstable_zones=empty, plumes=empty, water_res=res, water_depth=np.zeros(shape),
        terrain=np.ones(shape), smoke=np.zeros(shape))
    reach = check_reachability(world, cfg.maps.resolution, cfg.robot.width / 2)
    world.free_mask, world.free_res = reach.free_mask, cfg.maps.resolution
    return world
