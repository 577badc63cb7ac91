"""Batched stepping of B rescue episodes in lockstep (Sec. 3.1, 5.3, 7.1-7.3).

``BatchSim`` owns the ground truth of B worlds (physics, hazard fields, comms, victims) and
produces one :class:`~ucmesl_cli.sim.frame.SensorFrame` per control step: LiDAR, odometry,
IMU, victim detections, hazard readings, comms, battery, collisions and the Sec. 5.3 early
terminations. Everything is batched: Python touches each robot once per step (pymunk has no
vectorised body API); rays, noise and detectors run as array or numba code over the batch.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config
from ucmesl_cli.numerics import and_rows, clip_actions, clip_scalar
from ucmesl_cli.sim.comms import CommsProcess
from ucmesl_cli.sim.detectors import VictimDetectors, hazard_readings
from ucmesl_cli.sim.frame import DET_COLUMNS, LazyReading, SensorFrame
from ucmesl_cli.sim.hazards import HazardField, PackedGrids
from ucmesl_cli.sim.lidar import (
    LidarScene,
    cast_rays,
    cast_rays_pymunk,
    dynamic_segments,
    line_of_sight,
    ray_angles,
)
from ucmesl_cli.sim.lidar_noise import apply_lidar_degradation, sensing_params
from ucmesl_cli.sim.odometry import Odometry
from ucmesl_cli.sim.physics import QUERY_FILTER, BatchPhysics
from ucmesl_cli.sim.world import World
from ucmesl_cli.streams import RowStreams, as_episode_seeds

# Termination reasons (BatchSim.reason).
RUNNING, TIME_UP, COLLISIONS, STUCK, HAZARD, BATTERY = range(6)
REASON_NAMES = ("running", "time_up", "collisions", "stuck", "hazard_budget", "battery")


@dataclass
class Sensing:
    """Per-episode sensing conditions (Sec. 7.2 level, or Sec. 5.3 training draws)."""

    dropout: np.ndarray
    """(B,) LiDAR dropout probability."""
    noise: np.ndarray
    """(B,) LiDAR range noise sigma in m."""
    max_range: np.ndarray
    """(B,) LiDAR max range in m."""
    fp_scale: np.ndarray
    """(B,) factor on every detector FP rate."""
    outage_rate: np.ndarray | None = None
    """(B,) comms outage rate in 1/s, or None for the Sec. 7.3 defaults."""
    comms_enabled: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(B,) whether outages happen at all."""
    drift: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))
    """(B,) odometry drift model names."""

    def __len__(self) -> int:
        return int(self.dropout.shape[0])

    def take(self, rows: np.ndarray) -> Sensing:
        """The conditions of episodes ``rows`` (in that order)."""
        idx = np.asarray(rows, dtype=np.int64)
        return Sensing(dropout=self.dropout[idx], noise=self.noise[idx],
                       max_range=self.max_range[idx], fp_scale=self.fp_scale[idx],
                       outage_rate=None if self.outage_rate is None else self.outage_rate[idx],
                       comms_enabled=self.comms_enabled[idx], drift=self.drift[idx])

    def put(self, rows: np.ndarray, other: Sensing) -> None:
        """Overwrite episodes ``rows`` with ``other``'s conditions (one per row).

        A per-episode outage rate of NaN means the Sec. 7.3 defaults, so a batch can mix
        episodes with and without rates.
        """
        idx = np.asarray(rows, dtype=np.int64)
        if len(other) != idx.size:
            raise ValueError(f"got sensing for {len(other)} episodes, {idx.size} rows")
        for name in ("dropout", "noise", "max_range", "fp_scale", "comms_enabled", "drift"):
            getattr(self, name)[idx] = getattr(other, name)
        if other.outage_rate is not None or self.outage_rate is not None:
            if self.outage_rate is None:
                self.outage_rate = np.full(len(self), np.nan)
            self.outage_rate[idx] = (np.nan if other.outage_rate is None
                                     else np.asarray(other.outage_rate, dtype=np.float64))

    @classmethod
    def concat(cls, parts: Sequence[Sensing]) -> Sensing:
        """One Sensing of the episodes of ``parts``, in order."""
        if not parts:
            raise ValueError("Sensing.concat needs at least one part")
        sizes = [len(p) for p in parts]
        out = parts[0].take(np.zeros(sum(sizes), dtype=np.int64))
        start = 0
        for part, size in zip(parts, sizes, strict=True):
            out.put(np.arange(start, start + size), part)
            start += size
        return out

    def copy(self) -> Sensing:
        """An independent copy (``put`` then leaves the original alone)."""
        return self.take(np.arange(len(self)))

    @classmethod
    def for_level(cls, cfg: Config, worlds: Sequence[World | str], level: str) -> Sensing:
        """The Sec. 7.2 row ``level`` applied to each episode's family baseline.

        Args:
            cfg: the resolved config.
            worlds: one World (or family name) per episode.
            level: the degradation level (``none``, ``low``, ``medium``, ``high``).
        """
        families = [w if isinstance(w, str) else w.family for w in worlds]
        rows = [sensing_params(cfg, f, level) for f in families]
        return cls(
            dropout=np.array([r["dropout"] for r in rows], dtype=np.float64),
            noise=np.array([r["noise"] for r in rows], dtype=np.float64),
            max_range=np.array([r["max_range"] for r in rows], dtype=np.float64),
            fp_scale=np.array([r["fp_scale"] for r in rows], dtype=np.float64),
            outage_rate=None,
            comms_enabled=np.array([cfg.scenarios.family(f).comms_outages for f in families],
                                   dtype=bool),
            drift=np.array([cfg.scenarios.family(f).odometry_drift for f in families],
                           dtype=object),
        )

    @classmethod
    def from_draws(cls, cfg: Config, family: str, draws: Mapping[str, Any], *,
                   training: bool = True) -> Sensing:
        """The conditions of episodes of ``family`` with drawn LiDAR, detector and comms
        values (the Sec. 5.3 training randomisation, ``sample_training_sensing``).

        Args:
            cfg: the resolved config.
            family: the episodes' environment family (comms outages and odometry drift).
            draws: (n,) arrays (or scalars for one episode) ``dropout``, ``noise``,
                ``max_range``, ``fp_scale`` and optionally ``outage_rate`` (None or missing:
                the Sec. 7.3 defaults).
            training: the episodes are training episodes: outages happen whenever
                ``map_elites.randomize_sensing`` is on, not only in families with outages.
        """
        dropout = np.atleast_1d(np.asarray(draws["dropout"], dtype=np.float64))
        n = len(dropout)
        fam = cfg.scenarios.family(family)
        comms = fam.comms_outages or (training and cfg.map_elites.randomize_sensing)
        rate = draws.get("outage_rate")
        return cls(dropout=dropout,
                   noise=np.atleast_1d(np.asarray(draws["noise"], dtype=np.float64)),
                   max_range=np.atleast_1d(np.asarray(draws["max_range"], dtype=np.float64)),
                   fp_scale=np.atleast_1d(np.asarray(draws["fp_scale"], dtype=np.float64)),
                   outage_rate=(None if rate is None
                                else np.atleast_1d(np.asarray(rate, dtype=np.float64))),
                   comms_enabled=np.full(n, bool(comms)),
                   drift=np.array([fam.odometry_drift] * n, dtype=object))


class BatchSim:
    """B episodes of the rescue world, stepped together.

    Args:
        cfg: the resolved config.
        worlds: one ground-truth World per episode.
        sensing: per-episode sensing conditions.
        seed: the episodes' seeds, (B,) (or one run seed: episode ``b`` then gets
            ``episode_seeds(seed, 0, b, 1)``). Every draw of the sensors and comms of an
            episode comes from its own stream (:mod:`ucmesl_cli.streams`).
        lidar_backend: ``"kernel"`` (the compiled batched cast) or ``"pymunk"`` (one pymunk
            segment query per ray; the reference of ``ucmesl bench sim``).
    """

    def __init__(self, cfg: Config, worlds: Sequence[World], *, sensing: Sensing,
                 seed: int | np.ndarray, lidar_backend: str = "kernel") -> None:
        if lidar_backend not in ("kernel", "pymunk"):
            raise ValueError(f"unknown lidar backend {lidar_backend!r}")
        self.lidar_backend = lidar_backend
        self.cfg = cfg
        self.worlds = list(worlds)
        self.n = len(self.worlds)
        if self.n == 0:
            raise ValueError("BatchSim needs at least one world")
        self.sensing = sensing.copy()
        self.dt = cfg.episode.dt
        self.episode_seeds = as_episode_seeds(seed, self.n)
        """(B,) uint64 seed of each slot's current episode."""
        self.rng = RowStreams(self.episode_seeds, seeds.SIMULATOR)
        self.timings: dict[str, float] = {"world": 0.0, "physics": 0.0, "lidar": 0.0,
                                          "sensors": 0.0}
        self.angles = ray_angles(cfg.lidar.n_rays, cfg.lidar.fov)
        self.physics = BatchPhysics(self.worlds, robot=cfg.robot,
                                    substeps=cfg.episode.physics_substeps)
        self.comms = CommsProcess(self.n, cfg.comms, self.sensing.comms_enabled, self.rng,
                                  outage_rate=self.sensing.outage_rate)
        self.odometry = Odometry(self.n, self.sensing.drift, cfg.odometry, self.rng)
        self.detectors: VictimDetectors | None = None
        self._pack()
        self._rows = np.arange(self.n)
        self._all_rows = np.ones(self.n, dtype=bool)
        self._no_dynamic = (np.zeros((0, 4)), np.zeros(self.n + 1, dtype=np.int64))
        self._angle_trig = (np.cos(self.angles), np.sin(self.angles))
        self._trig: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._xy: tuple[np.ndarray, np.ndarray] | None = None
        self._alloc_state()
        self._state_reset(self._rows)
        self.steps = 0
        self.frame: SensorFrame | None = None
        """The latest frame (None before :meth:`reset`)."""

    def _pack(self) -> None:
        """(Re)build the packed per-world structures from ``self.worlds``."""
        cfg = self.cfg
        self.scene = LidarScene.from_worlds(self.worlds)
        self.hazards = HazardField.from_worlds(self.worlds, cfg.hazards)
        old = self.detectors
        self.detectors = VictimDetectors(self.worlds, cfg.detectors, cfg.hazards,
                                         self.sensing.fp_scale,
                                         cfg.degradation.smoke_visual_loss, self.rng)
        if old is not None:
            self.detectors._next[:] = old._next
        self._targets = self.detectors.targets()
        self._has_dynamic = any(w.dynamic for w in self.worlds)
        self._water = PackedGrids.from_worlds(self.worlds, "water_depth")
        self._terrain = PackedGrids.from_worlds(self.worlds, "terrain")
        n_lm = max(len(w.landmarks) for w in self.worlds)
        self._landmarks = np.full((self.n, n_lm, 2), np.nan)
        for b, w in enumerate(self.worlds):
            self._landmarks[b, :len(w.landmarks)] = w.landmarks

    # ------------------------------------------------------------------ state
    def _alloc_state(self) -> None:
        n = self.n
        self.t = np.zeros(n)
        """(B,) each episode's own time in s since its start."""
        self.slot_steps = np.zeros(n, dtype=np.int64)
        """(B,) control steps of each episode so far."""
        self.pose = np.zeros((n, 3))
        self.energy_used = np.zeros(n)
        self.hazard_integral = np.zeros(n)
        self.collisions = np.zeros(n, dtype=np.int64)
        self._recent_collisions = np.full((n, self.cfg.episode.max_collisions), -np.inf)
        self._anchor = np.zeros((n, 2))
        self._anchor_t = np.zeros(n)
        self.done = np.zeros(n, dtype=bool)
        self.reason = np.zeros(n, dtype=np.int64)
        self.v = np.zeros(n)
        self.omega = np.zeros(n)

    def _state_reset(self, rows: np.ndarray) -> None:
        """Episode state of ``rows`` at t = 0 (the robots at their start poses)."""
        self._trig = self._xy = None
        self.t[rows] = 0.0
        self.slot_steps[rows] = 0
        self.pose[rows] = self.physics.poses()[rows]
        self.energy_used[rows] = 0.0
        self.hazard_integral[rows] = 0.0
        self.collisions[rows] = 0
        self._recent_collisions[rows] = -np.inf
        self._anchor[rows] = self.pose[rows, :2]
        self._anchor_t[rows] = 0.0
        self.done[rows] = False
        self.reason[rows] = RUNNING
        self.v[rows] = 0.0
        self.omega[rows] = 0.0

    def _site(self, grids: PackedGrids, pos: np.ndarray) -> np.ndarray:
        """Nearest-cell value of a per-episode grid at each robot's position."""
        return grids.lookup(self._rows, pos)

    # ------------------------------------------------------------------ API
    def reset(self) -> SensorFrame:
        """The sensor frame at t = 0 (no motion yet); a BatchSim is reset once, then single
        episodes start again with :meth:`reset_slots`."""
        if self.steps or self.frame is not None:
            raise RuntimeError("BatchSim.reset() is the t = 0 frame of the whole batch; use "
                               "reset_slots() to start episodes again")
        everyone = np.ones(self.n, dtype=bool)
        return self._sense(np.zeros(self.n, dtype=bool), np.zeros((self.n, 3)),
                           self._site(self._water, self.pose[:, :2]), everyone)

    def reset_slots(self, rows: Sequence[int] | np.ndarray, worlds: Sequence[World],
                    sensing_rows: Sensing, episode_seeds: np.ndarray) -> SensorFrame:
        """Start new episodes in the slots ``rows``: new worlds and sensing conditions.

        The packed structures are rebuilt, the robots of ``rows`` are put at their new start
        poses at rest, and their clocks, odometry biases, comms state, detector timing,
        battery, collision and termination state start from zero. The other episodes keep
        their state, poses and clocks.

        Args:
            rows: slot indices (distinct).
            worlds: one new World per row.
            sensing_rows: the sensing conditions of the new episodes, one per row.
            episode_seeds: (k,) the new episodes' seeds.

        Returns:
            A full frame: the rows of ``rows`` are their t = 0 readings, every other row is
            the previous frame's.
        """
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        if self.frame is None:
            raise RuntimeError("BatchSim.reset() must come before reset_slots()")
        new_seeds = np.asarray(episode_seeds, dtype=np.uint64).reshape(-1)
        if idx.size != len(worlds) or len(sensing_rows) != idx.size or new_seeds.size != idx.size:
            raise ValueError(f"reset_slots needs one world and one sensing row per slot; got "
                             f"{idx.size} rows, {len(worlds)} worlds, {len(sensing_rows)} "
                             "sensing rows")
        if np.unique(idx).size != idx.size or idx.min(initial=0) < 0 or \
                idx.max(initial=0) >= self.n:
            raise ValueError(f"rows must be distinct slots in [0, {self.n})")
        if idx.size == 0:
            return self.frame
        for b, w in zip(idx.tolist(), worlds, strict=True):
            self.worlds[b] = w
        self.episode_seeds[idx] = new_seeds
        self.rng.seed_rows(idx, new_seeds)
        self.sensing.put(idx, sensing_rows)
        self.physics.reset_rows(idx, worlds)
        self._pack()
        self.detectors.restart(idx)
        self.comms.reset_rows(idx, sensing_rows.comms_enabled,
                              None if sensing_rows.outage_rate is None
                              else self._outage_rows(sensing_rows.outage_rate))
        self.odometry.reset_rows(idx, sensing_rows.drift)
        self._state_reset(idx)
        fresh = np.zeros(self.n, dtype=bool)
        fresh[idx] = True
        # The t = 0 readings are for the new episodes: the others' streams do not advance.
        kept = self.rng.state.copy()
        frame = self._sense(np.zeros(self.n, dtype=bool), np.zeros((self.n, 3)),
                            self._site(self._water, self.pose[:, :2]), fresh)
        self.rng.state[~fresh] = kept[~fresh]
        return frame

    def _outage_rows(self, rate: np.ndarray) -> np.ndarray | None:
        """Per-row outage rates with NaN (Sec. 7.3 defaults) replaced by the config's."""
        rate = np.asarray(rate, dtype=np.float64)
        if np.isnan(rate).any():
            from ucmesl_cli.sim.comms import default_outage_rate
            fill = (self.cfg.comms.outage_rate if self.cfg.comms.outage_rate is not None
                    else default_outage_rate(self.cfg.comms))
            rate = np.where(np.isnan(rate), fill, rate)
        return rate

    def step(self, action: np.ndarray) -> SensorFrame:
        """Advance every episode by one control step.

        Args:
            action: (B, 2) commanded (v, omega); clipped to the robot limits. Finished
                episodes ignore it and stand still.

        Returns:
            The SensorFrame after the step.
        """
        cfg = self.cfg
        r = cfg.robot
        a = np.ascontiguousarray(action, dtype=np.float64).reshape(self.n, 2)
        v, omega = _clip_action(a, self.done, float(r.v_max), float(r.omega_max))

        t0 = time.perf_counter()
        xy = self._position()
        water = self._site(self._water, xy)
        terrain = self._site(self._terrain, xy)
        speed = _drive_speed(v, water, terrain, float(cfg.hazards.water_drag))
        t1 = time.perf_counter()
        # A finished episode's robot stands where it ended: its space is not stepped.
        began = self.physics.step(speed, omega, self.t, self.dt, rows=~self.done)
        new_pose = self.physics.poses()
        t2 = time.perf_counter()
        self.timings["world"] += t1 - t0
        self.timings["physics"] += t2 - t1

        # True motion in the previous robot frame (what the wheels should have measured).
        # The heading's cos and sin are those the last frame's cast computed from this pose.
        c, s = self._heading_trig()
        # np.angle(np.exp(1j * dtheta)), as np.angle computes it.
        turn = np.exp(1j * (new_pose[:, 2] - self.pose[:, 2]))
        dth = np.arctan2(turn.imag, turn.real)
        true_delta = np.empty((self.n, 3))
        collided = np.empty(self.n, dtype=np.bool_)
        # Eq. 6/7: battery drain from the commanded action; the clocks advance.
        _advance_kernel(self.pose, new_pose, c, s, dth, v, omega, self.done, began, self.t,
                        float(self.dt), self.slot_steps, self.energy_used,
                        float(cfg.reward.lambda_v), float(cfg.reward.lambda_omega),
                        float(r.idle_drain), self.collisions, true_delta, collided)
        self.pose = new_pose
        self.v, self.omega = v, omega
        self.steps += 1
        # The wheels slipped in the water they drove through during this step.
        return self._sense(collided, true_delta, water, self._all_rows, stepped=True)

    def _position(self) -> np.ndarray:
        """(B, 2) contiguous copy of the robots' positions, kept with the current poses."""
        kept = self._xy
        if kept is None or kept[0] is not self.pose:
            kept = self._xy = (self.pose, np.ascontiguousarray(self.pose[:, :2]))
        return kept[1]

    def _heading_trig(self) -> tuple[np.ndarray, np.ndarray]:
        """``np.cos`` and ``np.sin`` of the current headings, kept from the latest frame
        (the same numpy calls on the same (B, 3) column, so the same bits)."""
        trig = self._trig
        if trig is None or trig[0] is not self.pose:
            heading = self.pose[:, 2]
            trig = self._trig = (self.pose, np.cos(heading), np.sin(heading))
        return trig[1], trig[2]

    def current_dynamic_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The dynamic obstacle edges and offsets of the latest frame (for line of sight)."""
        return self._dynamic

    # ------------------------------------------------------------------ sensing
    def _sense(self, collided: np.ndarray, true_delta: np.ndarray, water: np.ndarray,
               rows: np.ndarray, *, stepped: bool = False) -> SensorFrame:
        """The frame after a step (``rows`` all True) or after a slot reset (``rows`` the
        fresh slots: only they are sensed and change state; the other rows of the returned
        frame are the previous frame's).

        A finished episode's robot is switched off: its LiDAR scan (true and measured) stays
        the one of its last step, and the casts and noise draws are not made for it.
        ``stepped``: called by :meth:`step` (every row sensed, each past its t = 0)."""
        cfg = self.cfg
        # Before _terminate below, ``done`` marks the episodes that ended at an earlier step.
        scanned = np.empty(self.n, dtype=np.bool_)
        n_scanned = _scanned_kernel(rows, self.done, scanned)
        self._trig = self._xy = None  # the poses may have changed in place (reset_slots)
        scan_rows = (None if n_scanned == self.n or self.frame is None
                     else np.flatnonzero(scanned))
        t0 = time.perf_counter()
        if self._has_dynamic:
            dseg, dstart = dynamic_segments(self.worlds, self.t)
        else:
            dseg, dstart = self._no_dynamic
        self._dynamic = (dseg, dstart)
        xy = self._position()
        hazard, harm = self.hazards.cost_and_harm(xy, self.t)
        t1 = time.perf_counter()
        if self.lidar_backend == "kernel":
            kept = None if scan_rows is None else (self.frame.true_lidar.copy(),
                                                  self._reflective.copy())
            true_ranges, reflective = cast_rays(self.scene, self.pose, self.angles,
                                                self.sensing.max_range, dseg, dstart,
                                                rows=scan_rows, out=kept,
                                                heading_trig=self._heading_trig(),
                                                angle_trig=self._angle_trig)
        else:
            true_ranges = cast_rays_pymunk(self.physics.spaces, self.pose, self.angles,
                                           self.sensing.max_range, QUERY_FILTER)
            reflective = np.zeros(true_ranges.shape, dtype=bool)
            scan_rows = None  # the reference casts every robot, and so degrades every scan
        self._reflective = reflective
        t2 = time.perf_counter()
        ranges, missing = apply_lidar_degradation(
            true_ranges, reflective, self.sensing.max_range, self.sensing.dropout,
            self.sensing.noise, self.rng, cfg.lidar, rows=scan_rows,
            out=None if scan_rows is None else (self.frame.lidar_ranges.copy(),
                                                self.frame.lidar_missing.copy()))
        odom, gyro = self.odometry.measure(true_delta, water, self.dt)
        # An episode's comms advance by a control period except at its own t = 0 frame.
        # (After a step every row is past its t = 0: the same dt for all.)
        comms = self.comms.step(self.dt if stepped else
                                np.where(rows & (self.slot_steps > 0), self.dt, 0.0))
        decided = np.empty(self.n, dtype=np.bool_)
        n_decided = and_rows(self.detectors.due(self.t), scanned, decided)
        if n_decided:
            # Sight lines only from the robots that decide (NaN targets are padding, and the
            # other rows are False).
            los = line_of_sight(self.scene, xy, self._targets, dseg, dstart,
                                rows=None if n_decided == self.n else np.flatnonzero(decided))
            detections = self.detectors.detect(self.pose, self.t, los, ~self.done,
                                               rows=scanned)
        else:
            detections = np.zeros((0, DET_COLUMNS))
        thermal, gas, water_reading = hazard_readings(
            self.hazards, self.pose, self.t, true_ranges, self.angles, cfg.detectors, self.rng,
            rows=scan_rows, out=None if scan_rows is None else (
                self.frame.thermal_points, self.frame.gas, self.frame.water))
        true_pose = self.pose.copy()
        landmarks = LazyReading(partial(_landmark_sight, self.scene, self._landmarks,
                                        true_pose, dseg, dstart,
                                        self.cfg.slam.landmark_range), by_rows=True)
        t3 = time.perf_counter()
        self.timings["world"] += t1 - t0
        self.timings["lidar"] += t2 - t1
        self.timings["sensors"] += t3 - t2

        # The safety budget counts only what harms the robot (water slows, it does not burn).
        battery = self._terminate(collided, rows, harm)
        frame = SensorFrame(
            t=self.t.copy(), lidar_angles=self.angles, lidar_ranges=ranges,
            lidar_missing=missing, lidar_max_range=self.sensing.max_range.copy(),
            odom_delta=odom, gyro=gyro, detections=detections, thermal_points=thermal, gas=gas,
            water=water_reading, comms=comms, battery=battery, collided=collided,
            done=self.done.copy(), true_pose=true_pose, true_hazard=hazard,
            true_lidar=true_ranges, detector_decided=decided, landmark_visible=landmarks)
        if not rows.all():
            frame = _merge_frames(self.frame, frame, rows)
        self.frame = frame
        return frame

    def _terminate(self, collided: np.ndarray, rows: np.ndarray,
                   harm: np.ndarray) -> np.ndarray:
        """The harm of this step joins the hazard integral of the running episodes of
        ``rows``; then the Sec. 5.3 early terminations, plus T_max (Eq. 8) and an empty
        battery (Eq. 7), of the episodes ``rows``, each on its own clock (one compiled pass,
        ``_terminate_kernel``). Returns the (B,) battery fractions."""
        ep = self.cfg.episode
        battery = np.empty(self.n)
        _close_step_kernel(self.t, self.pose, np.asarray(collided, dtype=np.bool_),
                           np.asarray(rows, dtype=np.bool_), self.done, self.reason,
                           self._recent_collisions, self._anchor, self._anchor_t,
                           self.hazard_integral, self.energy_used, float(ep.t_max),
                           float(ep.collision_window), float(ep.stuck_radius),
                           float(ep.stuck_time), float(ep.hazard_budget),
                           float(self.cfg.robot.battery_capacity),
                           np.ascontiguousarray(harm, dtype=np.float64), float(self.dt),
                           battery)
        return battery


def _clip_action(a: np.ndarray, done: np.ndarray, v_max: float,
                 omega_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, omega) of (B, 2) actions clipped to the robot limits, 0 for finished rows.

    For a -0.0 at a zero bound numpy's clip returns -0.0 in arrays shorter than 7 and +0.0
    in longer ones; such actions keep numpy's clip."""
    n = a.shape[0]
    v, omega = np.empty(n), np.empty(n)
    if not clip_actions(a, done, v_max, omega_max, v, omega):
        v = np.clip(a[:, 0], 0.0, v_max)
        omega = np.clip(a[:, 1], -omega_max, omega_max)
        v[done] = 0.0
        omega[done] = 0.0
    return v, omega


@njit(cache=True)
def _scanned_kernel(rows, done, scanned):  # pragma: no cover
    """``scanned = rows & ~done``; returns ``scanned.sum()``."""
    count = 0
    for b in range(done.size):
        hit = rows[b] and not done[b]
        scanned[b] = hit
        count += hit
    return count


@njit(cache=True)
def _drive_speed(v, water, terrain, water_drag):  # pragma: no cover
    """``v * np.clip(1 - water_drag * water, 0.2, 1) * terrain``, row by row."""
    out = np.empty(v.size)
    for b in range(v.size):
        drag = clip_scalar(1.0 - water_drag * water[b], 0.2, 1.0)
        out[b] = v[b] * drag * terrain[b]
    return out


@njit(cache=True)
def _advance_kernel(pose, new_pose, c, s, dth, v, omega, done, began, t, dt, slot_steps,
                    energy_used, lambda_v, lambda_omega, idle_drain, collisions, true_delta,
                    collided):  # pragma: no cover
    """After the physics step, per row: the true motion in the previous robot frame, the
    clocks, the battery drain of the commanded action (none once finished) and the
    collisions that began (the array forms' operations, in their order)."""
    for b in range(t.size):
        d0 = new_pose[b, 0] - pose[b, 0]
        d1 = new_pose[b, 1] - pose[b, 1]
        true_delta[b, 0] = c[b] * d0 + s[b] * d1
        true_delta[b, 1] = -s[b] * d0 + c[b] * d1
        true_delta[b, 2] = dth[b]
        t[b] += dt
        slot_steps[b] += 1
        live = 0.0 if done[b] else 1.0
        energy_used[b] += (lambda_v * v[b] + lambda_omega * abs(omega[b]) + idle_drain) * live
        hit = began[b] and not done[b]
        collided[b] = hit
        collisions[b] += hit


@njit(cache=True)
def _close_step_kernel(t, pose, collided, rows, done, reason, recent, anchor, anchor_t,
                       hazard_integral, energy_used, t_max, window, stuck_radius, stuck_time,
                       hazard_budget, capacity, harm, dt, battery):  # pragma: no cover
    """``hazard_integral += harm * dt * (~done & rows)``, then ``_terminate_kernel``, then
    ``battery = np.clip(1 - energy_used / capacity, 0, 1)`` (1 - x is never -0.0)."""
    for b in range(t.size):
        live = 1.0 if rows[b] and not done[b] else 0.0
        hazard_integral[b] += harm[b] * dt * live
    _terminate_kernel(t, pose, collided, rows, done, reason, recent, anchor, anchor_t,
                      hazard_integral, energy_used, t_max, window, stuck_radius, stuck_time,
                      hazard_budget, capacity)
    for b in range(t.size):
        battery[b] = clip_scalar(1.0 - energy_used[b] / capacity, 0.0, 1.0)


@njit(cache=True)
def _terminate_kernel(t, pose, collided, rows, done, reason, recent, anchor, anchor_t,
                      hazard_integral, energy_used, t_max, window, stuck_radius, stuck_time,
                      hazard_budget, capacity):
    """Per episode, in place: a collision's time joins its window of the last collisions, a
    robot that left its stuck radius re-anchors, and a running episode of ``rows`` ends with
    the first of T_max, too many collisions, stuck, hazard budget, battery that holds."""
    m = recent.shape[1]
    for b in range(t.size):
        if collided[b]:
            for j in range(m - 1):
                recent[b, j] = recent[b, j + 1]
            recent[b, m - 1] = t[b]
        too_many = (t[b] - recent[b, 0]) <= window
        if rows[b] and math.hypot(pose[b, 0] - anchor[b, 0],
                                  pose[b, 1] - anchor[b, 1]) > stuck_radius:
            anchor[b, 0] = pose[b, 0]
            anchor[b, 1] = pose[b, 1]
            anchor_t[b] = t[b]
        if done[b] or not rows[b]:
            continue
        if t[b] >= t_max - 1e-9:
            code = TIME_UP
        elif too_many:
            code = COLLISIONS
        elif (t[b] - anchor_t[b]) > stuck_time:
            code = STUCK
        elif hazard_integral[b] > hazard_budget:
            code = HAZARD
        elif energy_used[b] >= capacity:
            code = BATTERY
        else:
            continue
        reason[b] = code
        done[b] = True

def _landmark_sight(scene: LidarScene, landmarks: np.ndarray, pose: np.ndarray,
                    dseg: np.ndarray, dstart: np.ndarray, reach: float,
                    rows: np.ndarray | None = None) -> np.ndarray:
    """(B, L) landmark detector: each landmark within ``reach`` of the robot and in its line
    of sight (the place-recognition front end SLAM stands in for); only the episodes
    ``rows`` (default: all) are traced, the other rows are False."""
    if landmarks.shape[1] == 0:
        return np.zeros(landmarks.shape[:2], dtype=bool)
    return line_of_sight(scene, pose[:, :2], landmarks, dseg, dstart, reach=reach, rows=rows)


def _merge_sight(a: LazyReading | None, b: LazyReading | None,
                 rows: np.ndarray) -> np.ndarray:
    old = a() if a is not None else np.zeros((len(rows), 0), dtype=bool)
    new = b() if b is not None else np.zeros((len(rows), 0), dtype=bool)
    m = np.zeros((len(rows), max(old.shape[1], new.shape[1])), dtype=bool)
    m[~rows, :old.shape[1]] = old[~rows]
    m[rows, :new.shape[1]] = new[rows]
    return m


def _merge_frames(old: SensorFrame | None, new: SensorFrame, rows: np.ndarray) -> SensorFrame:
    """``new``'s per-episode fields at ``rows`` and ``old``'s elsewhere."""
    if old is None:
        return new
    out = {}
    for f in dataclasses.fields(SensorFrame):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if f.name == "lidar_angles":
            out[f.name] = b
        elif f.name == "detector_decided" and a is None:
            m = np.zeros(len(rows), dtype=bool)
            m[rows] = b[rows]
            out[f.name] = m
        elif f.name == "detections":
            # Only the sensed rows decide (``VictimDetectors.detect(rows=...)``).
            out[f.name] = b
        elif f.name == "landmark_visible":
            out[f.name] = LazyReading(partial(_merge_sight, a, b, rows.copy()))
        else:
            m = np.array(a, copy=True)
            m[rows] = b[rows]
            out[f.name] = m
    return SensorFrame(**out)
