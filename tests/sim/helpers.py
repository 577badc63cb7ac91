"""Hand-built worlds for simulator tests (independent of the generators)."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.sim.world import WALL, World, box


def walled_room(width: float = 10.0, height: float = 10.0, start=(5.0, 5.0, 0.0),
                inner: list[np.ndarray] | None = None, victims=None,
                family: str = "rubble") -> World:
    """A closed rectangular room with optional inner obstacles and victims."""
    t = 0.15
    obstacles = [box(0, 0, width, t), box(0, height - t, width, height),
                 box(0, 0, t, height), box(width - t, 0, width, height)]
    obstacles += list(inner or [])
    v = np.zeros((0, 2)) if victims is None else np.asarray(victims, dtype=np.float64)
    empty = np.zeros((0, 4))
    res = 0.25
    shape = (int(np.ceil(height / res)), int(np.ceil(width / res)))
    return World(
        family=family, seed=0, size=(width, height), obstacles=obstacles,
        obstacle_kind=np.full(len(obstacles), WALL), obstacle_reflective=np.zeros(len(obstacles),
                                                                                   dtype=bool),
        start_pose=np.asarray(start, dtype=np.float64), victims=v,
        victim_signature=np.full((len(v), 3), 0.8), rooms=np.array([[0, 0, width, height]]),
        doorways=empty, heat_pockets=empty, unstable_zones=empty, plumes=empty,
        water_res=res, water_depth=np.zeros(shape), terrain=np.ones(shape),
        smoke=np.zeros(shape))


def open_loop_actions(steps: int, n: int, seed: int = 0, v: tuple[float, float] = (0.1, 0.5),
                      omega: tuple[float, float] = (-0.6, 0.6)) -> np.ndarray:
    """(steps, n, 2) random (v, omega) commands, uniform in the given ranges."""
    rng = np.random.default_rng(seed)
    a = np.empty((steps, n, 2))
    a[..., 0] = rng.uniform(*v, (steps, n))
    a[..., 1] = rng.uniform(*omega, (steps, n))
    return a
