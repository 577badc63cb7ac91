"""Batched stepping of B rescue episodes in lockstep (Sec. 3.1, 5.3, 7.1-7.3).

``BatchSim`` owns the ground truth of B worlds (physics, hazard fields, comms, victims) and
produces one :class:`~ucmesl_cli.sim.frame.SensorFrame` per control step: LiDAR, odometry,
IMU, victim detections, hazard readings, comms, battery, collisions and the Sec. 5.3 early
terminations. Everything is batched: Python touches each robot once per step (pymunk has no
vectorised body API); rays, noise and detectors run as array or numba code over the batch.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.sim.comms import CommsProcess
from ucmesl_cli.sim.detectors import VictimDetectors, hazard_readings
from ucmesl_cli.sim.frame import DET_COLUMNS, SensorFrame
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

    @classmethod
    def for_level(cls, cfg: Config, worlds: Sequence[World], level: str) -> Sensing:
        """The Sec. 7.2 row ``level`` applied to each world's family baseline."""
        rows = [sensing_params(cfg, w.family, level) for w in worlds]
        return cls(
            dropout=np.array([r["dropout"] for r in rows], dtype=np.float64),
            noise=np.array([r["noise"] for r in rows], dtype=np.float64),
            max_range=np.array([r["max_range"] for r in rows], dtype=np.float64),
            fp_scale=np.array([r["fp_scale"] for r in rows], dtype=np.float64),
            outage_rate=None,
            comms_enabled=np.array([cfg.scenarios.family(w.family).comms_outages
                                    for w in worlds]),
            drift=np.array([cfg.scenarios.family(w.family).odometry_drift for w in worlds],
                           dtype=object),
        )


class BatchSim:
    """B episodes of the rescue world, stepped together.

    Args:
        cfg: the resolved config.
        worlds: one ground-truth World per episode.
        sensing: per-episode sensing conditions.
        seed: seed of every random draw of the sensors and comms.
        lidar_backend: ``"kernel"`` (the compiled batched cast) or ``"pymunk"`` (one pymunk
            segment query per ray; the reference of ``ucmesl bench sim``).
    """

    def __init__(self, cfg: Config, worlds: Sequence[World], *, sensing: Sensing,
                 seed: int, lidar_backend: str = "kernel") -> None:
        if lidar_backend not in ("kernel", "pymunk"):
            raise ValueError(f"unknown lidar backend {lidar_backend!r}")
        self.lidar_backend = lidar_backend
        self.cfg = cfg
        self.worlds = list(worlds)
        self.n = len(self.worlds)
        if self.n == 0:
            raise ValueError("BatchSim needs at least one world")
        self.sensing = sensing
        self.dt = cfg.episode.dt
        self.rng = seeds.generator(seed, seeds.SIMULATOR)
        self.timings: dict[str, float] = {"world": 0.0, "physics": 0.0, "lidar": 0.0,
                                          "sensors": 0.0}
        self.angles = ray_angles(cfg.lidar.n_rays, cfg.lidar.fov)
        self.scene = LidarScene.from_worlds(self.worlds)
        self.hazards = HazardField.from_worlds(self.worlds, cfg.hazards)
        self.physics = BatchPhysics(self.worlds, robot=cfg.robot,
                                    substeps=cfg.episode.physics_substeps)
        self.comms = CommsProcess(self.n, cfg.comms, sensing.comms_enabled, self.rng,
                                  outage_rate=sensing.outage_rate)
        self.odometry = Odometry(self.n, sensing.drift, cfg.odometry, self.rng)
        self.detectors = VictimDetectors(self.worlds, cfg.detectors, cfg.hazards,
                                         sensing.fp_scale, cfg.degradation.smoke_visual_loss,
                                         self.rng)
        self._targets = self.detectors.targets()
        self._has_dynamic = any(w.dynamic for w in self.worlds)
        self._water = PackedGrids.from_worlds(self.worlds, "water_depth")
        self._terrain = PackedGrids.from_worlds(self.worlds, "terrain")
        self._rows = np.arange(self.n)
        self._state_reset()

    # ------------------------------------------------------------------ state
    def _state_reset(self) -> None:
        n = self.n
        self.t = 0.0
        self.steps = 0
        self.pose = self.physics.poses()
        self.energy_used = np.zeros(n)
        self.hazard_integral = np.zeros(n)
        self.collisions = np.zeros(n, dtype=np.int64)
        self._recent_collisions = np.full((n, self.cfg.episode.max_collisions), -np.inf)
        self._anchor = self.pose[:, :2].copy()
        self._anchor_t = np.zeros(n)
        self.done = np.zeros(n, dtype=bool)
        self.reason = np.zeros(n, dtype=np.int64)
        self.v = np.zeros(n)
        self.omega = np.zeros(n)

    def _site(self, grids: PackedGrids, pos: np.ndarray) -> np.ndarray:
        """Nearest-cell value of a per-episode grid at each robot's position."""
        return grids.lookup(self._rows, pos)

    # ------------------------------------------------------------------ API
    def reset(self) -> SensorFrame:
        """The sensor frame at t = 0 (no motion yet); a BatchSim runs its episodes once."""
        if self.steps:
            raise RuntimeError("BatchSim.reset() is the t = 0 frame; build a new BatchSim "
                               "for new episodes")
        return self._sense(np.zeros(self.n, dtype=bool), np.zeros((self.n, 3)),
                           self._site(self._water, self.pose[:, :2]))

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
        a = np.asarray(action, dtype=np.float64).reshape(self.n, 2)
        v = np.clip(a[:, 0], 0.0, r.v_max)
        omega = np.clip(a[:, 1], -r.omega_max, r.omega_max)
        v[self.done] = 0.0
        omega[self.done] = 0.0

        t0 = time.perf_counter()
        water = self._site(self._water, self.pose[:, :2])
        terrain = self._site(self._terrain, self.pose[:, :2])
        drag = np.clip(1.0 - cfg.hazards.water_drag * water, 0.2, 1.0)
        t1 = time.perf_counter()
        began = self.physics.step(v * drag * terrain, omega, self.t, self.dt)
        new_pose = self.physics.poses()
        t2 = time.perf_counter()
        self.timings["world"] += t1 - t0
        self.timings["physics"] += t2 - t1

        # True motion in the previous robot frame (what the wheels should have measured).
        d = new_pose[:, :2] - self.pose[:, :2]
        c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        dth = np.angle(np.exp(1j * (new_pose[:, 2] - self.pose[:, 2])))
        true_delta = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], dth], 1)
        self.pose = new_pose
        self.v, self.omega = v, omega
        self.t += self.dt
        self.steps += 1

        # Eq. 6/7: battery drain from the commanded action.
        self.energy_used += (cfg.reward.lambda_v * v + cfg.reward.lambda_omega * np.abs(omega)
                             + r.idle_drain) * (~self.done)
        collided = began & ~self.done
        self.collisions += collided
        # The wheels slipped in the water they drove through during this step.
        return self._sense(collided, true_delta, water)

    def current_dynamic_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The dynamic obstacle edges and offsets of the latest frame (for line of sight)."""
        return self._dynamic

    # ------------------------------------------------------------------ sensing
    def _sense(self, collided: np.ndarray, true_delta: np.ndarray,
               water: np.ndarray) -> SensorFrame:
        cfg = self.cfg
        t0 = time.perf_counter()
        if self._has_dynamic:
            dseg, dstart = dynamic_segments(self.worlds, self.t)
        else:
            dseg, dstart = np.zeros((0, 4)), np.zeros(self.n + 1, dtype=np.int64)
        self._dynamic = (dseg, dstart)
        hazard, harm = self.hazards.cost_and_harm(self.pose[:, :2], self.t)
        t1 = time.perf_counter()
        if self.lidar_backend == "kernel":
            true_ranges, reflective = cast_rays(self.scene, self.pose, self.angles,
                                                self.sensing.max_range, dseg, dstart)
        else:
            true_ranges = cast_rays_pymunk(self.physics.space, self.pose, self.angles,
                                           self.sensing.max_range, self.physics.offsets,
                                           QUERY_FILTER)
            reflective = np.zeros(true_ranges.shape, dtype=bool)
        t2 = time.perf_counter()
        ranges, missing = apply_lidar_degradation(
            true_ranges, reflective, self.sensing.max_range, self.sensing.dropout,
            self.sensing.noise, self.rng, cfg.lidar)
        odom, gyro = self.odometry.measure(true_delta, water, self.dt)
        comms = self.comms.step(self.dt if self.steps else 0.0)
        decided = self.detectors.due(self.t)
        if decided:
            los = line_of_sight(self.scene, self.pose[:, :2], self._targets, dseg, dstart)
            detections = self.detectors.detect(self.pose, self.t, los, ~self.done)
        else:
            detections = np.zeros((0, DET_COLUMNS))
        thermal, gas, water_reading = hazard_readings(
            self.hazards, self.pose, self.t, true_ranges, self.angles, cfg.detectors, self.rng)
        t3 = time.perf_counter()
        self.timings["world"] += t1 - t0
        self.timings["lidar"] += t2 - t1
        self.timings["sensors"] += t3 - t2

        # The safety budget counts only what harms the robot (water slows, it does not burn).
        self.hazard_integral += harm * self.dt * (~self.done)
        self._terminate(collided)
        battery = np.clip(1.0 - self.energy_used / cfg.robot.battery_capacity, 0.0, 1.0)
        return SensorFrame(
            t=self.t, lidar_angles=self.angles, lidar_ranges=ranges, lidar_missing=missing,
            lidar_max_range=self.sensing.max_range, odom_delta=odom, gyro=gyro,
            detections=detections, thermal_points=thermal, gas=gas, water=water_reading,
            comms=comms, battery=battery, collided=collided, done=self.done.copy(),
            true_pose=self.pose.copy(), true_hazard=hazard, true_lidar=true_ranges,
            detector_decided=bool(decided))

    def _terminate(self, collided: np.ndarray) -> None:
        """Sec. 5.3 early terminations, plus T_max (Eq. 8) and an empty battery (Eq. 7)."""
        ep = self.cfg.episode
        live = ~self.done
        if collided.any():
            idx = np.flatnonzero(collided)
            self._recent_collisions[idx] = np.roll(self._recent_collisions[idx], -1, axis=1)
            self._recent_collisions[idx, -1] = self.t
        too_many = (self.t - self._recent_collisions[:, 0]) <= ep.collision_window
        moved = np.hypot(*(self.pose[:, :2] - self._anchor).T) > ep.stuck_radius
        self._anchor[moved] = self.pose[moved, :2]
        self._anchor_t[moved] = self.t
        stuck = (self.t - self._anchor_t) > ep.stuck_time
        checks = (
            (self.t >= ep.t_max - 1e-9, TIME_UP),
            (too_many, COLLISIONS),
            (stuck, STUCK),
            (self.hazard_integral > ep.hazard_budget, HAZARD),
            (self.energy_used >= self.cfg.robot.battery_capacity, BATTERY),
        )
        for cond, code in checks:
            hit = live & np.asarray(cond)
            self.reason[hit] = code
            self.done |= hit
            live &= ~hit
