"""Rigid-body physics of B robots, one pymunk space per episode.

Each episode's world lives in a ``pymunk.Space`` of its own, in the world's own frame, so an
episode's physics is exactly that of a batch of one: it does not depend on which slot ran it,
on the batch size, or on the other worlds (worlds side by side in one shared space used to
carry the rounding of their offsets, and a slot that took a new world a different place).
A step advances the spaces of the running episodes only; a finished episode's robot stands
where its episode ended. The robot is a velocity-controlled dynamic box with the paper's
0.6 x 0.4 m footprint; walls, rubble and debris are static polygons; swinging doors and
settling debris are kinematic bodies moved along their schedules. A contact that begins while
the robot touched nothing is one collision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymunk
from pymunk._chipmunk_cffi import lib as _chipmunk

from ucmesl_cli._jit import njit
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


@njit(cache=True)
def _drive_kernel(angle: np.ndarray, rows: np.ndarray, v: np.ndarray, omega: np.ndarray,
                  dt: float) -> np.ndarray:  # pragma: no cover
    """(k, 3) velocity (vx, vy) and yaw rate of the robots ``rows`` for one control step.

    The velocity is along the chord of the arc driven in ``dt``, not the heading at its
    start.
    """
    out = np.empty((rows.size, 3))
    for i in range(rows.size):
        b = rows[i]
        w = omega[b]
        a = angle[b] + 0.5 * w * dt
        out[i, 0] = v[b] * math.cos(a)
        out[i, 1] = v[b] * math.sin(a)
        out[i, 2] = w
    return out


class BatchPhysics:
    """Differential-drive robots in their worlds, one space per episode.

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
        n = self.n
        self.spaces: list[pymunk.Space] = [None] * n  # type: ignore[list-item]
        """Episode b's space, in its world's own frame."""
        self.bodies: list[pymunk.Body] = [None] * n  # type: ignore[list-item]
        self._dyn: list[list[tuple[object, pymunk.Body]]] = [[] for _ in range(n)]
        self.contacts = np.zeros(n, dtype=np.int64)
        self._began = np.zeros(n, dtype=bool)
        self._pose = np.zeros((n, 3))
        self._c_space: list[object] = [None] * n
        self._c_body: list[object] = [None] * n
        for b in range(n):
            self._build(b)
        self._pack_dynamic()

    # ----------------------------------------------------------------- construction
    def _build(self, b: int) -> None:
        """A fresh space for episode b: its world's obstacles and its robot at the start."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 0.005
        world = self.worlds[b]
        shapes = []
        for poly in world.obstacles:
            s = pymunk.Poly(space.static_body, [tuple(v) for v in poly])
            s.collision_type = OBSTACLE_CT
            s.filter = OBSTACLE_FILTER
            s.friction = 0.6
            shapes.append(s)
        if shapes:
            space.add(*shapes)
        dyn = []
        for obs in world.dynamic:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            pose = dynamic_pose(obs, 0.0)
            body.position = (float(pose[0]), float(pose[1]))
            body.angle = float(pose[2])
            s = pymunk.Poly(body, [tuple(v) for v in obs.vertices])
            s.collision_type = OBSTACLE_CT
            s.filter = OBSTACLE_FILTER
            space.add(body, s)
            dyn.append((obs, body))
        self._dyn[b] = dyn
        r = self.robot_cfg
        hl, hw = r.length / 2.0, r.width / 2.0
        verts = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
        body = pymunk.Body(r.mass, pymunk.moment_for_poly(r.mass, verts))
        body.position = (float(world.start_pose[0]), float(world.start_pose[1]))
        body.angle = float(world.start_pose[2])
        s = pymunk.Poly(body, verts)
        s.collision_type = ROBOT_CT
        s.filter = ROBOT_FILTER
        s.friction = 0.6
        space.add(body, s)
        space.on_collision(ROBOT_CT, OBSTACLE_CT, begin=self._on_begin,
                           separate=self._on_separate, data=b)
        self.spaces[b] = space
        self.bodies[b] = body
        # Chipmunk's own handles, for the per-step calls (see ``step``).
        self._c_space[b] = space._space
        self._c_body[b] = body._body
        self.contacts[b] = 0
        self._began[b] = False
        self._pose[b] = (body.position.x, body.position.y, body.angle)

    def _pack_dynamic(self) -> None:
        """Flat schedule parameters of every dynamic obstacle, episode by episode."""
        obstacles = [(b, o, body) for b in range(self.n) for o, body in self._dyn[b]]
        self._dyn_bodies = [body for _, _, body in obstacles]
        self._c_dyn = [body._body for body in self._dyn_bodies]
        self._dyn_params = (
            np.array([o.kind == DYN_DOOR for _, o, _ in obstacles], dtype=bool),
            np.array([o.anchor for _, o, _ in obstacles], dtype=np.float64).reshape(-1, 3),
            *(np.array([getattr(o, k) for _, o, _ in obstacles], dtype=np.float64)
              for k in ("amplitude", "period", "phase", "direction")))
        self._dyn_owner = np.array([b for b, _, _ in obstacles], dtype=np.int64)
        # What step() last wrote to each body (x, y, angle, vx, vy, omega); NaN: not yet.
        self._dyn_state = np.full((len(obstacles), 6), np.nan)

    def reset_rows(self, rows: Sequence[int], worlds: Sequence[World]) -> None:
        """Replace the worlds of episodes ``rows`` by ``worlds`` (one per row): each gets a
        fresh space with its robot at the new start pose, at rest; the other episodes are
        untouched."""
        for b, world in zip((int(r) for r in rows), worlds, strict=True):
            self.worlds[b] = world
            self._build(b)
        self._pack_dynamic()

    # ----------------------------------------------------------------- callbacks
    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, b: int) -> None:
        if self.contacts[b] == 0:
            self._began[b] = True
        self.contacts[b] += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, b: int) -> None:
        self.contacts[b] = max(0, self.contacts[b] - 1)

    # ----------------------------------------------------------------- stepping
    def poses(self) -> np.ndarray:
        """(B, 3) robot poses (x, y, theta) in each world's frame."""
        return self._pose.copy()

    def step(self, v: np.ndarray, omega: np.ndarray, t: float | np.ndarray, dt: float,
             rows: np.ndarray | None = None) -> np.ndarray:
        """Drive the robots with (v, omega) for ``dt`` seconds starting at time ``t``.

        Args:
            v: (B,) effective forward speed in m/s (after water drag and terrain).
            omega: (B,) yaw rate in rad/s.
            t: time at the start of the step, one for all or (B,) per episode clock.
            dt: control period.
            rows: (B,) bool, the episodes to advance (None: all); the others' spaces are
                not stepped, and their robots stay where they are.

        Returns:
            (B,) bool: a collision began during this step.
        """
        n = self.n
        run = (np.arange(n) if rows is None
               else np.flatnonzero(np.asarray(rows, dtype=bool).reshape(n)))
        self._began[:] = False
        if run.size == 0:
            return self._began.copy()
        if self._dyn_bodies:
            clock = np.broadcast_to(np.asarray(t, dtype=np.float64), (n,))[self._dyn_owner]
            p0 = dynamic_poses(*self._dyn_params, clock)
            rate = (dynamic_poses(*self._dyn_params, clock + dt) - p0) / dt
            # A kinematic body at rest stays where it was put (nothing pushes it): only
            # bodies whose pose or rates differ from what was last written are touched.
            state = np.concatenate([p0, rate], axis=1)
            stepped = np.zeros(n, dtype=bool)
            stepped[run] = True
            moved = np.flatnonzero(~(state == self._dyn_state).all(axis=1)
                                   & stepped[self._dyn_owner])
            if moved.size:
                # What the Body.position, angle, velocity and angular_velocity setters call,
                # without their Python attribute checks (the same calls, values and order).
                c_dyn = self._c_dyn
                set_position, set_angle = _chipmunk.cpBodySetPosition, _chipmunk.cpBodySetAngle
                set_velocity, set_omega = (_chipmunk.cpBodySetVelocity,
                                           _chipmunk.cpBodySetAngularVelocity)
                new = state[moved]
                for k, (x, y, a, vx, vy, w) in zip(moved.tolist(), new.tolist(), strict=True):
                    body = c_dyn[k]
                    set_position(body, (x, y))
                    set_angle(body, a)
                    set_velocity(body, (vx, vy))
                    set_omega(body, w)
                self._dyn_state[moved] = new
        drive = _drive_kernel(self._pose[:, 2], run, np.ascontiguousarray(v, dtype=np.float64),
                              np.ascontiguousarray(omega, dtype=np.float64), float(dt))
        # Chipmunk's functions are called directly: they are what pymunk's ``Body.velocity``,
        # ``Body.angular_velocity``, ``Space.step``, ``Body.position`` and ``Body.angle`` call,
        # without their Python bookkeeping (deferred adds and removes, post-step callbacks:
        # none are used here), which with a space per episode would cost more than the
        # physics (tests/sim/test_physics.py checks the bits against the public calls).
        h = dt / self.substeps
        substeps = range(self.substeps)
        c_space, c_body = self._c_space, self._c_body
        set_velocity, set_omega = _chipmunk.cpBodySetVelocity, _chipmunk.cpBodySetAngularVelocity
        space_step = _chipmunk.cpSpaceStep
        get_position, get_angle = _chipmunk.cpBodyGetPosition, _chipmunk.cpBodyGetAngle
        out = []
        for b, (vx, vy, w) in zip(run.tolist(), drive.tolist(), strict=True):
            body = c_body[b]
            set_velocity(body, (vx, vy))
            set_omega(body, w)
            space = c_space[b]
            for _ in substeps:
                space_step(space, h)
            p = get_position(body)
            out.append((p.x, p.y, get_angle(body)))
        self._pose[run] = out
        return self._began.copy()
