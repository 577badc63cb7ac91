"""Rigid-body physics of B robots in one pymunk space.

All B episodes share a single ``pymunk.Space``: episode b's world is translated by
``offsets[b]`` so that worlds never touch. One ``space.step`` then advances every robot, and
Python does per-batch work only (plus one velocity write and one pose read per robot, which
pymunk offers no vectorised form of). The robot is a velocity-controlled dynamic box with the
paper's 0.6 x 0.4 m footprint; walls, rubble and debris are static polygons; swinging doors and
settling debris are kinematic bodies moved along their schedules. A contact that begins while
the robot touched nothing is one collision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymunk

from ucmesl_cli.config import RobotConfig
from ucmesl_cli.sim.world import DYN_DOOR, World, dynamic_pose, dynamic_poses

ROBOT_CT = 1
OBSTACLE_CT = 2
OBSTACLE_CATEGORY = 0b01
ROBOT_CATEGORY = 0b10
# Robots only collide with obstacles; LiDAR queries see obstacles only.
OBSTACLE_FILTER = pymunk.ShapeFilter(categories=OBSTACLE_CATEGORY)
ROBOT_FILTER = pymunk.ShapeFilter(categories=ROBOT_CATEGORY, mask=OBSTACLE_CATEGORY)
QUERY_FILTER = pymunk.ShapeFilter(mask=OBSTACLE_CATEGORY)
_GAP = 20.0  # metres between neighbouring worlds in the shared space


def world_offsets(worlds: Sequence[World]) -> np.ndarray:
    """(B, 2) translations that lay the worlds out on a grid without overlap."""
    n = len(worlds)
    cols = max(1, math.ceil(math.sqrt(n)))
    w = max(wd.size[0] for wd in worlds) + _GAP
    h = max(wd.size[1] for wd in worlds) + _GAP
    idx = np.arange(n)
    return np.stack([(idx % cols) * w, (idx // cols) * h], axis=1).astype(np.float64)


class BatchPhysics:
    """Differential-drive robots in their worlds, stepped together.

    Args:
        worlds: the B worlds (ground truth).
        robot: robot limits and footprint.
        substeps: pymunk steps per control step.
    """

    def __init__(self, worlds: Sequence[World], *, robot: RobotConfig, substeps: int = 2) -> None:
        self.n = len(worlds)
        self.worlds = list(worlds)
        self.robot_cfg = robot
        self.substeps = int(substeps)
        self.offsets = world_offsets(worlds)
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.collision_slop = 0.005
        self._build_static()
        self._build_dynamic()
        self._build_robots()
        self.contacts = np.zeros(self.n, dtype=np.int64)
        self._began = np.zeros(self.n, dtype=bool)
        self.space.on_collision(ROBOT_CT, OBSTACLE_CT, begin=self._on_begin,
                                separate=self._on_separate)

    # ----------------------------------------------------------------- construction
    def _build_static(self) -> None:
        body = self.space.static_body
        shapes = []
        for b, world in enumerate(self.worlds):
            off = self.offsets[b]
            for poly in world.obstacles:
                s = pymunk.Poly(body, [tuple(v) for v in poly + off])
                s.collision_type = OBSTACLE_CT
                s.filter = OBSTACLE_FILTER
                s.friction = 0.6
                shapes.append(s)
        self.space.add(*shapes)

    def _build_dynamic(self) -> None:
        self._dyn: list[tuple[int, object, pymunk.Body]] = []
        obstacles = [(b, o) for b, w in enumerate(self.worlds) for o in w.dynamic]
        self._dyn_params = (
            np.array([o.kind == DYN_DOOR for _, o in obstacles], dtype=bool),
            np.array([o.anchor for _, o in obstacles], dtype=np.float64).reshape(-1, 3),
            *(np.array([getattr(o, k) for _, o in obstacles], dtype=np.float64)
              for k in ("amplitude", "period", "phase", "direction")))
        self._dyn_offset = (self.offsets[[b for b, _ in obstacles]] if obstacles
                            else np.zeros((0, 2)))
        for b, world in enumerate(self.worlds):
            for obs in world.dynamic:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                pose = dynamic_pose(obs, 0.0)
                body.position = tuple(pose[:2] + self.offsets[b])
                body.angle = float(pose[2])
                s = pymunk.Poly(body, [tuple(v) for v in obs.vertices])
                s.collision_type = OBSTACLE_CT
                s.filter = OBSTACLE_FILTER
                self.space.add(body, s)
                self._dyn.append((b, obs, body))

    def _build_robots(self) -> None:
        r = self.robot_cfg
        hl, hw = r.length / 2.0, r.width / 2.0
        verts = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
        moment = pymunk.moment_for_poly(r.mass, verts)
        self.bodies: list[pymunk.Body] = []
        self._shape_episode: dict[pymunk.Shape, int] = {}
        for b, world in enumerate(self.worlds):
            body = pymunk.Body(r.mass, moment)
            body.position = tuple(world.start_pose[:2] + self.offsets[b])
            body.angle = float(world.start_pose[2])
            s = pymunk.Poly(body, verts)
            s.collision_type = ROBOT_CT
            s.filter = ROBOT_FILTER
            s.friction = 0.6
            self.space.add(body, s)
            self.bodies.append(body)
            self._shape_episode[s] = b

    # ----------------------------------------------------------------- callbacks
    def _episode_of(self, arbiter: pymunk.Arbiter) -> int:
        a, b = arbiter.shapes
        return self._shape_episode.get(a, self._shape_episode.get(b, -1))

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        b = self._episode_of(arbiter)
        if b >= 0:
            if self.contacts[b] == 0:
                self._began[b] = True
            self.contacts[b] += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        b = self._episode_of(arbiter)
        if b >= 0:
            self.contacts[b] = max(0, self.contacts[b] - 1)

    # ----------------------------------------------------------------- stepping
    def poses(self) -> np.ndarray:
        """(B, 3) robot poses in each world's own frame."""
        out = np.empty((self.n, 3))
        for b, body in enumerate(self.bodies):
            p = body.position
            out[b, 0] = p.x
            out[b, 1] = p.y
            out[b, 2] = body.angle
        out[:, :2] -= self.offsets
        return out

    def step(self, v: np.ndarray, omega: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Drive every robot with (v, omega) for ``dt`` seconds starting at time ``t``.

        Args:
            v: (B,) effective forward speed in m/s (after water drag and terrain).
            omega: (B,) yaw rate in rad/s.
            t: mission time at the start of the step.
            dt: control period.

        Returns:
            (B,) bool: a collision began during this step.
        """
        if self._dyn:
            p0 = dynamic_poses(*self._dyn_params, t)
            rate = (dynamic_poses(*self._dyn_params, t + dt) - p0) / dt
            p0[:, :2] += self._dyn_offset
            for k, (_, _, body) in enumerate(self._dyn):
                body.position = (p0[k, 0], p0[k, 1])
                body.angle = p0[k, 2]
                body.velocity = (rate[k, 0], rate[k, 1])
                body.angular_velocity = rate[k, 2]
        for b, body in enumerate(self.bodies):
            # Along the chord of the arc driven in dt, not the heading at its start.
            a = body.angle + 0.5 * float(omega[b]) * dt
            body.velocity = (v[b] * math.cos(a), v[b] * math.sin(a))
            body.angular_velocity = float(omega[b])
        self._began[:] = False
        h = dt / self.substeps
        for _ in range(self.substeps):
            self.space.step(h)
        return self._began.copy()
