"""Rigid-body physics of B robots in one pymunk space.

All B episodes share a single ``pymunk.Space``: episode b's world is translated by
``offsets[b]`` so that worlds never touch. One ``space.step`` then advances every robot, and
Python does per-batch work only: the robots' headings, velocities and poses are read and
written through ``pymunk.batch`` (one call per field set for every body of the space, in
pymunk's own body order and record layout), not one attribute at a time. The robot is a
velocity-controlled dynamic box with the paper's 0.6 x 0.4 m footprint; walls, rubble and debris are static polygons; swinging doors and
settling debris are kinematic bodies moved along their schedules. A contact that begins while
the robot touched nothing is one collision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np
import pymunk
import pymunk.batch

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
_FIELDS = pymunk.batch.BodyFields
_MOTION = _FIELDS.ANGLE | _FIELDS.VELOCITY | _FIELDS.ANGULAR_VELOCITY
_DRIVE = _FIELDS.VELOCITY | _FIELDS.ANGULAR_VELOCITY
_POSE = _FIELDS.ANGLE | _FIELDS.POSITION
_STATE = _POSE | _MOTION


def _columns(fields: pymunk.batch.BodyFields) -> tuple[int, dict[str, int]]:
    """Float record width of ``fields`` and each field's first column, as pymunk packs them."""
    layout = pymunk.batch.get_body_layout(fields)
    return layout.float_stride, {f.name: off for f, (off, _) in layout.fields.items()}


@numba.njit(cache=True)
def _drive_kernel(motion: np.ndarray, drive: np.ndarray, drive_from: np.ndarray,
                  rows: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float, c_angle: int,
                  c_vel: int, c_omega: int) -> None:  # pragma: no cover
    """The drive records of every body (``drive[k, j] = motion[k, drive_from[j]]``), with
    each robot's drive written in (``rows[b]`` is robot b's record; columns ``c_*`` of the
    motion record).

    The velocity is along the chord of the arc driven in ``dt``, not the heading at its
    start.
    """
    for k in range(drive.shape[0]):
        for j in range(drive_from.size):
            drive[k, j] = motion[k, drive_from[j]]
    for b in range(rows.size):
        k = rows[b]
        w = omega[b]
        a = motion[k, c_angle] + 0.5 * w * dt
        vx = v[b] * math.cos(a)
        vy = v[b] * math.sin(a)
        for j in range(drive_from.size):
            src = drive_from[j]
            if src == c_vel:
                drive[k, j] = vx
            elif src == c_vel + 1:
                drive[k, j] = vy
            elif src == c_omega:
                drive[k, j] = w


@numba.njit(cache=True)
def _pose_kernel(rec: np.ndarray, rows: np.ndarray, c_xy: int, c_angle: int,
                 offsets: np.ndarray) -> np.ndarray:  # pragma: no cover
    """(B, 3) robot poses from the pose records (robot b's at ``rows[b]``), in each world's
    own frame."""
    out = np.empty((rows.size, 3))
    for b in range(rows.size):
        k = rows[b]
        out[b, 0] = rec[k, c_xy] - offsets[b, 0]
        out[b, 1] = rec[k, c_xy + 1] - offsets[b, 1]
        out[b, 2] = rec[k, c_angle]
    return out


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
        n = self.n
        self._cell = np.array([max(wd.size[0] for wd in worlds),
                               max(wd.size[1] for wd in worlds)], dtype=np.float64)
        self._spill_x = 0.0
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.collision_slop = 0.005
        self._static_shapes: list[list[pymunk.Shape]] = [[] for _ in range(n)]
        self._dyn: list[tuple[int, object, pymunk.Body]] = []
        self.bodies: list[pymunk.Body] = [None] * n  # type: ignore[list-item]
        self._shape_episode: dict[pymunk.Shape, int] = {}
        for b in range(n):
            self._build_static(b)
        for b in range(n):
            self._build_dynamic(b)
        self._pack_dynamic()
        for b in range(n):
            self._build_robot(b)
        self.contacts = np.zeros(n, dtype=np.int64)
        self._began = np.zeros(n, dtype=bool)
        self._batch = pymunk.batch.Buffer()
        self._motion_w, self._motion_c = _columns(_MOTION)
        self._drive_w, drive_c = _columns(_DRIVE)
        # The motion columns in the order the drive record packs them.
        self._drive_from = np.array([self._motion_c["VELOCITY"], self._motion_c["VELOCITY"] + 1,
                                     self._motion_c["ANGULAR_VELOCITY"]])[
            np.argsort([drive_c["VELOCITY"], drive_c["VELOCITY"] + 1,
                        drive_c["ANGULAR_VELOCITY"]])]
        self._pose_w, self._pose_c = _columns(_POSE)
        self._state_w, self._state_c = _columns(_STATE)
        self._drive_from_state = np.array([self._state_c["VELOCITY"],
                                           self._state_c["VELOCITY"] + 1,
                                           self._state_c["ANGULAR_VELOCITY"]])[
            np.argsort([drive_c["VELOCITY"], drive_c["VELOCITY"] + 1,
                        drive_c["ANGULAR_VELOCITY"]])]
        self._dyn_written = False
        self._state_buf = pymunk.batch.Buffer()
        self._state: np.ndarray | None = None
        """Every body's pose and motion as :meth:`poses` last read them, while no body has
        been written since (the next :meth:`step` then reads its motion from them)."""
        self._index_records()
        self.space.on_collision(ROBOT_CT, OBSTACLE_CT, begin=self._on_begin,
                                separate=self._on_separate)

    # ----------------------------------------------------------------- construction
    def _build_static(self, b: int) -> None:
        body = self.space.static_body
        shapes = []
        off = self.offsets[b]
        for poly in self.worlds[b].obstacles:
            s = pymunk.Poly(body, [tuple(v) for v in poly + off])
            s.collision_type = OBSTACLE_CT
            s.filter = OBSTACLE_FILTER
            s.friction = 0.6
            shapes.append(s)
        if shapes:
            self.space.add(*shapes)
        self._static_shapes[b] = shapes

    def _build_dynamic(self, b: int) -> None:
        for obs in self.worlds[b].dynamic:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            pose = dynamic_pose(obs, 0.0)
            body.position = tuple(pose[:2] + self.offsets[b])
            body.angle = float(pose[2])
            s = pymunk.Poly(body, [tuple(v) for v in obs.vertices])
            s.collision_type = OBSTACLE_CT
            s.filter = OBSTACLE_FILTER
            self.space.add(body, s)
            self._dyn.append((b, obs, body))

    def _pack_dynamic(self) -> None:
        """Flat schedule parameters of every dynamic obstacle, in ``_dyn`` order."""
        obstacles = [(b, o) for b, o, _ in self._dyn]
        self._dyn_params = (
            np.array([o.kind == DYN_DOOR for _, o in obstacles], dtype=bool),
            np.array([o.anchor for _, o in obstacles], dtype=np.float64).reshape(-1, 3),
            *(np.array([getattr(o, k) for _, o in obstacles], dtype=np.float64)
              for k in ("amplitude", "period", "phase", "direction")))
        self._dyn_owner = np.array([b for b, _ in obstacles], dtype=np.int64)
        # What step() last wrote to each body (x, y, angle, vx, vy, omega); NaN: not yet.
        self._dyn_state = np.full((len(obstacles), 6), np.nan)

    def _build_robot(self, b: int) -> None:
        r = self.robot_cfg
        hl, hw = r.length / 2.0, r.width / 2.0
        verts = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
        moment = pymunk.moment_for_poly(r.mass, verts)
        world = self.worlds[b]
        body = pymunk.Body(r.mass, moment)
        body.position = tuple(world.start_pose[:2] + self.offsets[b])
        body.angle = float(world.start_pose[2])
        s = pymunk.Poly(body, verts)
        s.collision_type = ROBOT_CT
        s.filter = ROBOT_FILTER
        s.friction = 0.6
        self.space.add(body, s)
        self.bodies[b] = body
        self._shape_episode[s] = b

    def reset_rows(self, rows: Sequence[int], worlds: Sequence[World]) -> None:
        """Replace the worlds of episodes ``rows`` by ``worlds`` (one per row) and put their
        robots at the new start poses, at rest; the other episodes are untouched.

        A new world keeps its episode's place in the shared space if it fits there, else it
        goes to a free place below the grid of the others.
        """
        for b, world in zip((int(r) for r in rows), worlds, strict=True):
            robot = self.bodies[b]
            shapes = list(robot.shapes)
            self.space.remove(robot, *shapes)
            for s in shapes:
                self._shape_episode.pop(s, None)
            if self._static_shapes[b]:
                self.space.remove(*self._static_shapes[b])
            for _, _, body in [d for d in self._dyn if d[0] == b]:
                self.space.remove(body, *body.shapes)
            self._dyn = [d for d in self._dyn if d[0] != b]
            size = np.asarray(world.size, dtype=np.float64)
            if np.any(size > self._cell):
                self.offsets[b] = (self._spill_x, -(size[1] + _GAP))
                self._spill_x += size[0] + _GAP
            self.worlds[b] = world
            self._build_static(b)
            self._build_dynamic(b)
            self._build_robot(b)
            self.contacts[b] = 0
            self._began[b] = False
        self._pack_dynamic()
        self._index_records()

    def _index_records(self) -> None:
        """Which ``pymunk.batch`` record is each robot's (pymunk's body order changes when
        bodies are added or removed)."""
        self._state = None
        buf = self._batch
        buf.clear()
        pymunk.batch.get_space_bodies(self.space, pymunk.batch.BodyFields.BODY_ID, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
        record = {int(i): k for k, i in enumerate(ids.tolist())}
        self._records = len(record)
        self._robot_rec = np.array([record[body.id] for body in self.bodies], dtype=np.int64)
        # The write buffer wraps this array for good; reads use their own buffer.
        self._drive = np.empty((self._records, self._drive_w))
        self._write = pymunk.batch.Buffer()
        self._write.set_float_buf(self._drive)

    def _read(self, fields: pymunk.batch.BodyFields, width: int) -> np.ndarray:
        """(records, width) copy of ``fields`` of every body of the space."""
        buf = self._batch
        buf.clear()
        pymunk.batch.get_space_bodies(self.space, fields, buf)
        return np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(self._records, width)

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
        # Pose and motion in one read: the next step's drive starts from this motion.
        buf = self._state_buf
        buf.clear()
        pymunk.batch.get_space_bodies(self.space, _STATE, buf)
        state = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(self._records,
                                                                          self._state_w)
        self._state = state
        return _pose_kernel(state, self._robot_rec, self._state_c["POSITION"],
                            self._state_c["ANGLE"], self.offsets)

    def step(self, v: np.ndarray, omega: np.ndarray, t: float | np.ndarray,
             dt: float) -> np.ndarray:
        """Drive every robot with (v, omega) for ``dt`` seconds starting at time ``t``.

        Args:
            v: (B,) effective forward speed in m/s (after water drag and terrain).
            omega: (B,) yaw rate in rad/s.
            t: time at the start of the step, one for all or (B,) per episode clock.
            dt: control period.

        Returns:
            (B,) bool: a collision began during this step.
        """
        if self._dyn:
            clock = np.asarray(t, dtype=np.float64)
            if clock.ndim:
                clock = clock.reshape(self.n)[self._dyn_owner]
            p0 = dynamic_poses(*self._dyn_params, clock)
            rate = (dynamic_poses(*self._dyn_params, clock + dt) - p0) / dt
            p0[:, :2] += self.offsets[self._dyn_owner]
            # A kinematic body at rest stays where it was put (nothing pushes it): only
            # bodies whose pose or rates differ from what was last written are touched.
            state = np.concatenate([p0, rate], axis=1)
            moved = np.flatnonzero(~(state == self._dyn_state).all(axis=1)).tolist()
            self._dyn_written = bool(moved)
            for k in moved:
                body = self._dyn[k][2]
                body.position = (p0[k, 0], p0[k, 1])
                body.angle = p0[k, 2]
                body.velocity = (rate[k, 0], rate[k, 1])
                body.angular_velocity = rate[k, 2]
            self._dyn_state = state
            if self._dyn_written:
                self._state = None
        # Every body's record is written back: the other bodies' velocities as read (or as
        # the last read of the poses found them, when no body was written since).
        if self._state is None:
            motion, c, drive_from = (self._read(_MOTION, self._motion_w), self._motion_c,
                                     self._drive_from)
        else:
            motion, c, drive_from = self._state, self._state_c, self._drive_from_state
        self._state = None
        _drive_kernel(motion, self._drive, drive_from,
                      self._robot_rec, np.ascontiguousarray(v, dtype=np.float64),
                      np.ascontiguousarray(omega, dtype=np.float64), float(dt), c["ANGLE"],
                      c["VELOCITY"], c["ANGULAR_VELOCITY"])
        pymunk.batch.set_space_bodies(self.space, _DRIVE, self._write)
        self._began[:] = False
        h = dt / self.substeps
        for _ in range(self.substeps):
            self.space.step(h)
        return self._began.copy()
