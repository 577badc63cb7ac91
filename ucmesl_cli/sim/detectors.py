"""Detector-level victim sensors (Sec. 4.4) and point hazard sensors (Sec. 4.5).

Victim detectors decide at the first call and then once per ``1 / rate_hz`` s, every
modality at the same instant. Per modality and episode, each victim in reach is detected with
the modality's true-positive probability:

* thermal: line of sight, inside the 90 deg camera FOV, within ``thermal_range``, and the
  victim's elevation ``signature * victim_temp_delta`` above ``thermal_delta_t``;
* acoustic: omnidirectional, ``acoustic_tp * signature * (1 - d / acoustic_range)``, times
  ``acoustic_occluded`` without line of sight (a wall in between);
* visual: line of sight, FOV, ``d < visual_range``, ``visual_tp * (1 - smoke_loss * s)``
  with ``s`` the mean smoke density at the robot and the victim;
* CO2: the summed concentration ``signature * exp(-g^2 / (2 L^2))`` of all victims at the
  robot plus ``gas_noise`` above ``co2_threshold``, with ``g`` the free-path (geodesic)
  distance (``sim.geodesic``): the gas fills the rooms it is in, not the ones behind walls;
  the detection points at the strongest source.

False positives come from the world's distractors (``World.distractors``: warm debris,
settling rubble, human-shaped clutter, decaying matter), each fooling one modality: a
distractor in that modality's reach (the same geometry as for a victim, the CO2 reach
``co2_range`` with line of sight) fires with probability ``fp * fp_scale[b]`` (Sec. 4.4, 7.2),
times the acoustic range and wall factors. Two-modality confirmation (Sec. 5.2.2) therefore
rarely fires on clutter: distractors of different modalities lie apart.

Every detection carries a measured range (``range_noise_frac``) and bearing (``bearing_noise``).
Its confidence is the modality's nominal detection probability at the measured range, the
same function for true and false positives, so it carries no ground truth.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ucmesl_cli.config import DetectorConfig, HazardConfig
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    DET_BEARING,
    DET_COLUMNS,
    DET_CONFIDENCE,
    DET_MODALITY,
    DET_RANGE,
    DET_VICTIM,
    MOD_ACOUSTIC,
    MOD_CO2,
    MOD_THERMAL,
    MOD_VISUAL,
)
from ucmesl_cli.sim.hazards import GAS, HazardField, PackedGrids
from ucmesl_cli.sim.world import World
from ucmesl_cli.streams import RowStreams, as_streams

THERMAL_FOV = np.pi / 2
"""Horizontal field of view of the thermal camera in rad (ours)."""

VISUAL_FOV = np.pi / 2
"""Horizontal field of view of the RGB-D human detector in rad (ours)."""

THERMAL_BEARINGS = 6
"""Bearings of the thermal hazard sample points across the thermal FOV (ours)."""

THERMAL_RANGES = 8
"""Ranges of the thermal hazard sample points up to ``thermal_map_range`` (ours: every 0.5 m
at 4 m, so that the map's 0.25 m cells near the robot get readings)."""

_TIME_EPS = 1e-6


def co2_range(cfg: DetectorConfig) -> float:
    """Distance in m at which a unit-signature CO2 plume falls to the detection threshold."""
    return float(cfg.co2_diffusion * np.sqrt(2.0 * np.log(1.0 / cfg.co2_threshold)))


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _relative(points, poses, valid):  # pragma: no cover
    """Offsets (B, P) dx, dy from each robot to its episode's points (B, P, 2), and their
    length (inf where not ``valid``)."""
    n, k = valid.shape
    dx = np.empty((n, k))
    dy = np.empty((n, k))
    dist = np.empty((n, k))
    for b in range(n):
        for j in range(k):
            dx[b, j] = points[b, j, 0] - poses[b, 0]
            dy[b, j] = points[b, j, 1] - poses[b, 1]
            dist[b, j] = np.hypot(dx[b, j], dy[b, j]) if valid[b, j] else np.inf
    return dx, dy, dist


@njit(cache=True, inline="always")
def _wrap_one(angle):  # pragma: no cover
    # _wrap's bits: numba's float % is Python's (and numpy's) floored modulo.
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True, inline="always")
def _unit(x):  # pragma: no cover
    # np.clip(x, 0, 1) for an x that is never -0.0 (a difference 1.0 - y).
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@njit(cache=True)
def _robot_bearings(angle, poses):  # pragma: no cover
    """(B, K) world-frame directions ``angle`` turned into the robot's frame, wrapped."""
    n, k = angle.shape
    bearing = np.empty((n, k))
    for b in range(n):
        for j in range(k):
            bearing[b, j] = _wrap_one(angle[b, j] - poses[b, 2])
    return bearing


def _range_bearing(points: np.ndarray, poses: np.ndarray,
                   valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, K) range (inf at invalid points) and robot-frame bearing of each point.

    arctan2 stays numpy's: its SIMD version can round differently from the libm one a
    kernel calls, and the results are kept to the bit."""
    dx, dy, dist = _relative(points, poses, valid)
    with np.errstate(invalid="ignore"):
        angle = np.arctan2(dy, dx)
    return dist, _robot_bearings(angle, poses)


@njit(cache=True)
def _victim_probabilities(bearing, dist, los, thermal_ok, acoustic_sig, smoke_robot,
                          smoke_victim, smoke_loss, thermal_tp, thermal_range, acoustic_tp,
                          acoustic_range, acoustic_occluded, visual_tp,
                          visual_range):  # pragma: no cover
    """The per-modality detection probabilities (B, V, 3) of Sec. 4.4."""
    n, v = dist.shape
    p = np.zeros((n, v, 3))
    for b in range(n):
        for j in range(v):
            br = bearing[b, j]
            d = dist[b, j]
            seen = los[b, j]
            p[b, j, MOD_THERMAL] = thermal_tp * (
                1.0 if seen and thermal_ok[b, j] and abs(br) <= THERMAL_FOV / 2
                and d < thermal_range else 0.0)
            p[b, j, MOD_ACOUSTIC] = (acoustic_tp * acoustic_sig[b, j]
                                     * _unit(1.0 - d / acoustic_range)
                                     * (1.0 if seen else acoustic_occluded))
            smoke = 0.5 * (smoke_robot[b] + smoke_victim[b, j])
            p[b, j, MOD_VISUAL] = (visual_tp * _unit(1.0 - smoke_loss * smoke)
                                   * (1.0 if seen and abs(br) <= VISUAL_FOV / 2
                                      and d < visual_range else 0.0))
    return p


@njit(cache=True)
def _distractor_odds(bearing, dist, los, mod, fov, reach, fp, fp_scale, acoustic_range,
                     acoustic_occluded):  # pragma: no cover
    """Each distractor's firing probability (B, K)."""
    n, k = dist.shape
    odds = np.empty((n, k))
    for b in range(n):
        for j in range(k):
            br = bearing[b, j]
            m = mod[b, j]
            d = dist[b, j]
            if m == MOD_ACOUSTIC:
                seen = _unit(1.0 - d / acoustic_range) * (1.0 if los[b, j] else acoustic_occluded)
            else:
                seen = (1.0 if los[b, j] and abs(br) <= fov[m] / 2 and d < reach[m]
                        else 0.0)
            odds[b, j] = fp[m] * fp_scale[b] * seen
    return odds


class VictimDetectors:
    """The four victim-detection modalities of B episodes (Sec. 4.4).

    Attributes:
        n: batch size B.
        victims: (B, V, 2) victim positions, NaN-padded to V = max victim count.
        n_victims: (B,) victim count of each episode.
    """

    def __init__(self, worlds: list[World], cfg: DetectorConfig, hazards_cfg: HazardConfig,
                 fp_scale: np.ndarray, smoke_loss: float, rng: RowStreams | np.random.Generator) -> None:
        """Args:
            worlds: the B worlds.
            cfg: detector rates, ranges and noise.
            hazards_cfg: ambient and victim temperatures.
            fp_scale: (B,) factor on every modality's FP rate (Sec. 7.2 level).
            smoke_loss: fraction of the visual TP rate lost in smoke of density 1.
            rng: the episodes' random streams (one row each).
        """
        n = len(worlds)
        fp_scale = np.asarray(fp_scale, dtype=np.float64)
        if n == 0 or fp_scale.shape != (n,):
            raise ValueError(f"need at least one world and fp_scale of shape ({n},)")
        if cfg.rate_hz <= 0:
            raise ValueError("detectors.rate_hz must be > 0")
        self.n = n
        self.cfg = cfg
        self.fp_scale = fp_scale
        self.smoke_loss = float(smoke_loss)
        self._rng = as_streams(rng, n)
        self.n_victims = np.array([w.n_victims for w in worlds], dtype=np.int64)
        v = int(self.n_victims.max())
        self.victims = np.full((n, v, 2), np.nan)
        signature = np.zeros((n, v, 3))
        for b, w in enumerate(worlds):
            self.victims[b, : w.n_victims] = w.victims
            signature[b, : w.n_victims] = w.victim_signature
        self._valid = np.arange(v)[None, :] < self.n_victims[:, None]
        self._thermal_ok = signature[:, :, 0] * hazards_cfg.victim_temp_delta > cfg.thermal_delta_t
        self._acoustic_sig = signature[:, :, 1]
        self._co2_sig = signature[:, :, 2]
        self._paths = [w.victim_paths() if w.n_victims else None for w in worlds]
        k = max([len(w.distractors) for w in worlds] + [1])
        self.distractors = np.full((n, k, 2), np.nan)
        """(B, K, 2) distractor positions, NaN-padded."""
        self._dis_mod = np.zeros((n, k), dtype=np.int64)
        self._dis_valid = np.zeros((n, k), dtype=bool)
        for b, w in enumerate(worlds):
            d = len(w.distractors)
            self.distractors[b, :d] = w.distractors[:, :2]
            self._dis_mod[b, :d] = w.distractors[:, 2].astype(np.int64)
            self._dis_valid[b, :d] = True
        self._smoke = PackedGrids.from_worlds(worlds, "smoke")
        self._rows = np.arange(n, dtype=np.int64)
        bidx = np.repeat(np.arange(n), v)
        self._smoke_victim = self._smoke.lookup(
            bidx, np.nan_to_num(self.victims.reshape(-1, 2))).reshape(n, v)
        self._fp = np.array([cfg.thermal_fp, cfg.acoustic_fp, cfg.visual_fp, cfg.co2_fp])
        self._fov = np.array([THERMAL_FOV, 2 * np.pi, VISUAL_FOV, 2 * np.pi])
        self._reach = np.array([cfg.thermal_range, cfg.acoustic_range, cfg.visual_range,
                                co2_range(cfg)])
        self.period = 1.0 / cfg.rate_hz
        # Each episode decides at its first call, then every period after it.
        self._next = np.full(n, -np.inf)

    def confidence(self, modality: np.ndarray, measured_range: np.ndarray) -> np.ndarray:
        """Nominal detection probability of ``modality`` (N,) at ``measured_range`` (N,)."""
        c = self.cfg
        r = np.maximum(measured_range, 0.0)
        table = np.stack([
            np.full_like(r, c.thermal_tp),
            c.acoustic_tp * np.clip(1.0 - r / c.acoustic_range, 0.0, 1.0),
            np.full_like(r, c.visual_tp),
            np.exp(-r * r / (2.0 * c.co2_diffusion ** 2)),
        ])
        return table[modality.astype(np.int64), np.arange(r.size)]

    def due(self, t: float | np.ndarray) -> np.ndarray:
        """(B,) bool: whether a call to :meth:`detect` at time ``t`` (one for all or (B,) per
        episode clock) decides for each episode (so that the caller computes line of sight
        only then)."""
        return np.asarray(t, dtype=np.float64) + _TIME_EPS >= self._next

    def restart(self, rows: np.ndarray) -> None:
        """Episodes ``rows`` start again: they decide at their next call."""
        self._next[np.asarray(rows, dtype=np.int64)] = -np.inf

    def targets(self) -> np.ndarray:
        """(B, V + K, 2) victims then distractors: the points :meth:`detect` needs sight of."""
        return np.concatenate([self.victims, self.distractors], axis=1)

    def detect(self, poses: np.ndarray, t: float | np.ndarray, los: np.ndarray,
               active: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Detections of this control step.

        Args:
            poses: (B, 3) true robot poses x, y, theta.
            t: time in s, one for all or (B,) per episode clock.
            los: (B, V) or (B, V + K) bool, line of sight from the robot to each victim and
                then each distractor (:meth:`targets`; padding ignored; distractors without
                it are taken as occluded).
            active: (B,) bool, episodes still running.
            rows: (B,) bool, the episodes sensed by this call (default all); the others
                neither decide nor move their decision times.

        Returns:
            (N, DET_COLUMNS) rows sorted by episode then modality; (0, DET_COLUMNS) when no
            episode decides.
        """
        due = self.due(t)
        if rows is not None:
            due = due & np.asarray(rows, dtype=bool)
        if not due.any():
            return np.zeros((0, DET_COLUMNS))
        clock = np.asarray(t, dtype=np.float64)
        if clock.shape != (self.n,):
            clock = np.broadcast_to(clock, (self.n,))
        self._next[due] = clock[due] + self.period
        poses = np.asarray(poses, dtype=np.float64)
        los = np.asarray(los, dtype=bool)
        active = np.asarray(active, dtype=bool)
        v, k = self.victims.shape[1], self.distractors.shape[1]
        if los.shape == (self.n, v):
            los = np.concatenate([los, np.zeros((self.n, k), dtype=bool)], axis=1)
        if poses.shape != (self.n, 3) or los.shape != (self.n, v + k) or active.shape != (self.n,):
            raise ValueError(f"poses, los, active must be ({self.n}, 3), ({self.n}, {v + k}), "
                             f"({self.n},); got {poses.shape}, {los.shape}, {active.shape}")
        active = active & due
        return self._decide(poses, los[:, :v] & self._valid, active,
                            los[:, v:] & self._dis_valid)

    def _path_distance(self, poses: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(B, V) free-path distance from each ``active`` robot to each victim (inf if none,
        and for the other robots)."""
        out = np.full(self.victims.shape[:2], np.inf)
        for b in np.flatnonzero(active).tolist():
            paths = self._paths[b]
            if paths is not None:
                # sim.geodesic.lookup's nearest coarse cell, on scalars (one point each).
                dist, cres = paths
                cy, cx = dist.shape[1:]
                ix = min(max(int(float(poses[b, 0]) / cres), 0), cx - 1)
                iy = min(max(int(float(poses[b, 1]) / cres), 0), cy - 1)
                out[b, : self.n_victims[b]] = dist[:, iy, ix]
        return out

    def _false_positives(self, poses: np.ndarray, los: np.ndarray,
                         active: np.ndarray) -> tuple[np.ndarray, ...]:
        """Distractor firings: episode, modality, true range and bearing of each."""
        c = self.cfg
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        dist, bearing = _range_bearing(self.distractors, poses, self._dis_valid)
        mod = self._dis_mod
        odds = _distractor_odds(bearing, dist, np.ascontiguousarray(los), mod, self._fov,
                                self._reach, self._fp, self.fp_scale, c.acoustic_range,
                                c.acoustic_occluded)
        idx = np.flatnonzero(active)
        u = np.ones(dist.shape)
        u[idx] = self._rng.random(dist.shape[1], rows=idx)
        hit = (u < odds) & active[:, None] & self._dis_valid
        fb, fk = np.nonzero(hit)
        return fb, mod[fb, fk], dist[fb, fk], bearing[fb, fk]

    def _decide(self, poses: np.ndarray, los: np.ndarray, active: np.ndarray,
                dis_los: np.ndarray | None = None) -> np.ndarray:
        c, rng = self.cfg, self._rng
        v = self.victims.shape[1]
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        dist, bearing = _range_bearing(self.victims, poses, self._valid)
        p = _victim_probabilities(
            bearing, dist, np.ascontiguousarray(los), self._thermal_ok, self._acoustic_sig,
            self._smoke.lookup(self._rows, poses[:, :2]), self._smoke_victim, self.smoke_loss,
            c.thermal_tp, c.thermal_range, c.acoustic_tp, c.acoustic_range,
            c.acoustic_occluded, c.visual_tp, c.visual_range)
        # exp stays numpy's, as arctan2 does (``_range_bearing``).
        with np.errstate(invalid="ignore"):
            path = self._path_distance(poses, active)
            conc = self._co2_sig * np.exp(-(path ** 2) / (2.0 * c.co2_diffusion ** 2))
        # Every deciding episode draws from its own stream only (its result does not
        # depend on the batch): v * 3 detection coins, one gas normal.
        idx = np.flatnonzero(active)
        u = np.ones((self.n, v, 3))
        u[idx] = rng.random(v * 3, rows=idx).reshape(idx.size, v, 3)
        hit = (u < p) & active[:, None, None]
        tb, tv, tm = np.nonzero(hit)
        gas_noise = np.zeros(self.n)
        gas_noise[idx] = rng.standard_normal(None, rows=idx)
        reading = conc.sum(axis=1) + c.gas_noise * gas_noise
        co2_b = np.flatnonzero((reading > c.co2_threshold) & active & (self.n_victims > 0))
        co2_v = np.argmax(conc[co2_b], axis=1) if v else np.zeros(0, dtype=np.int64)
        if dis_los is None:
            dis_los = np.zeros(self.distractors.shape[:2], dtype=bool)
        fb, fm, f_range, f_bearing = self._false_positives(poses, dis_los, active)
        n_true, n_fp = tb.size + co2_b.size, fb.size
        rows = np.empty((n_true + n_fp, DET_COLUMNS))
        rows[:, DET_BATCH] = np.concatenate([tb, co2_b, fb])
        rows[:, DET_MODALITY] = np.concatenate([tm, np.full(co2_b.size, MOD_CO2), fm])
        rows[:, DET_VICTIM] = np.concatenate([tv, co2_v, np.full(n_fp, -1)])
        rows[:, DET_RANGE] = np.concatenate([dist[tb, tv], dist[co2_b, co2_v], f_range])
        rows[:, DET_BEARING] = np.concatenate([bearing[tb, tv], bearing[co2_b, co2_v],
                                               f_bearing])
        z = rng.normal_items(rows[:, DET_BATCH].astype(np.int64), 2, among=idx)
        # True and false detections get the same measurement noise.
        rows[:, DET_RANGE] = np.maximum(rows[:, DET_RANGE] * (1.0 + c.range_noise_frac * z[:, 0]),
                                        0.0)
        rows[:, DET_BEARING] = _wrap(rows[:, DET_BEARING] + c.bearing_noise * z[:, 1])
        rows[:, DET_CONFIDENCE] = self.confidence(rows[:, DET_MODALITY], rows[:, DET_RANGE])
        order = np.lexsort((rows[:, DET_MODALITY], rows[:, DET_BATCH]))
        return rows[order]


def thermal_sample_points(cfg: DetectorConfig) -> np.ndarray:
    """(M, 2) robot-frame bearing (rad) and range (m) of the thermal hazard samples, bearing-major."""
    bearings = ((np.arange(THERMAL_BEARINGS) + 0.5) / THERMAL_BEARINGS - 0.5) * THERMAL_FOV
    ranges = (np.arange(THERMAL_RANGES) + 1.0) / THERMAL_RANGES * cfg.thermal_map_range
    b, r = np.meshgrid(bearings, ranges, indexing="ij")
    return np.stack([b.ravel(), r.ravel()], axis=1)


_GEOMETRY_CACHE: dict[tuple[float, bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _thermal_geometry(cfg: DetectorConfig,
                      angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robot-frame points (M + 1, 2) (the robot last), sample ranges (M,), nearest ray (M,)."""
    key = (float(cfg.thermal_map_range), angles.tobytes())
    if key not in _GEOMETRY_CACHE:
        sample = thermal_sample_points(cfg)
        local = np.zeros((sample.shape[0] + 1, 2))
        local[:-1, 0] = sample[:, 1] * np.cos(sample[:, 0])
        local[:-1, 1] = sample[:, 1] * np.sin(sample[:, 0])
        ray = np.argmin(np.abs(_wrap(angles[None, :] - sample[:, :1])), axis=1)
        if len(_GEOMETRY_CACHE) > 16:
            _GEOMETRY_CACHE.clear()
        _GEOMETRY_CACHE[key] = (local, sample[:, 1].copy(), ray)
    return _GEOMETRY_CACHE[key]


def hazard_readings(field: HazardField, poses: np.ndarray, t: float | np.ndarray,
                    lidar_true: np.ndarray,
                    angles: np.ndarray, cfg: DetectorConfig,
                    rng: RowStreams | np.random.Generator, *, rows: np.ndarray | None = None,
                    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thermal hazard samples, gas and water readings of B robots (Sec. 4.5).

    Args:
        field: the batch's hazard field.
        poses: (B, 3) true robot poses.
        t: time in s, one for all or (B,) per episode.
        lidar_true: (B, R) noiseless LiDAR ranges (inf for no hit): a thermal sample farther
            than the nearest ray's range is occluded.
        angles: (R,) ray angles relative to the heading.
        cfg: thermal map range and gas noise.
        rng: the episodes' streams (the gas-sensor noise, one call per row read).
        rows: read only these robots' sensors (indices; default all); the other rows of the
            result are ``out``'s (thermal_points, gas, water; copied) and their streams do
            not advance.

    Returns:
        thermal_points: (B, M, 3) robot-frame x, y and heat intensity; whole row NaN if
            occluded (M = THERMAL_BEARINGS * THERMAL_RANGES).
        gas: (B,) gas reading at the robot in [0, 1], with ``gas_noise``.
        water: (B,) water depth at the robot in m.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = poses.shape[0]
    if poses.shape != (field.n, 3) or lidar_true.shape[0] != n:
        raise ValueError(f"poses must be ({field.n}, 3) and lidar_true ({field.n}, R)")
    local, ranges, ray = _thermal_geometry(cfg, np.ascontiguousarray(angles, dtype=np.float64))
    m = ranges.size
    if rows is not None and out is None:
        raise ValueError("hazard_readings(rows=...) needs out: the other rows' readings")
    idx = None if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
    which = np.arange(n, dtype=np.int64) if idx is None else idx
    lidar_true = np.ascontiguousarray(lidar_true, dtype=np.float64)
    # Only the heat of the samples in sight is read, and of the robot's own point all of it.
    visible = _visible_samples(ranges, ray, lidar_true, which)
    heat = field.heat_local(poses, local[:m], which, visible)
    site = field.evaluate_local(poses, local[m:], t, rows=idx)[:, 0]
    noise = as_streams(rng, n).standard_normal(None, rows=idx)
    if idx is None:
        thermal, gas, water = np.empty((n, m, 3)), np.empty(n), np.empty(n)
    else:
        thermal, gas, water = (np.array(a, dtype=np.float64, copy=True) for a in out)
    _assemble_readings(visible, heat, site, local, which, noise, cfg.gas_noise, thermal, gas,
                       water)
    return thermal, gas, water


@njit(cache=True)
def _visible_samples(ranges, ray, lidar_true, rows):  # pragma: no cover
    """(k, M) bool: a thermal sample no farther than its nearest ray's true range (else it
    is occluded; a NaN range hides nothing)."""
    out = np.empty((rows.size, ranges.size), dtype=np.bool_)
    for i in range(rows.size):
        for j in range(ranges.size):
            out[i, j] = not ranges[j] > lidar_true[rows[i], ray[j]]
    return out


@njit(cache=True)
def _assemble_readings(visible, heat, site, local, rows, noise, gas_noise, thermal, gas,
                       water):  # pragma: no cover
    """Write the readings of robots ``rows`` (heat (k, M) at the samples, read where
    ``visible``; site (k, 5) the components at the robot) into thermal (B, M, 3), gas and
    water (B,): an occluded sample is a NaN row."""
    m = heat.shape[1]
    for i in range(rows.size):
        b = rows[i]
        for j in range(m):
            if not visible[i, j]:
                thermal[b, j, 0] = np.nan
                thermal[b, j, 1] = np.nan
                thermal[b, j, 2] = np.nan
            else:
                thermal[b, j, 0] = local[j, 0]
                thermal[b, j, 1] = local[j, 1]
                thermal[b, j, 2] = heat[i, j]
        g = site[i, GAS] + gas_noise * noise[i]
        gas[b] = 0.0 if g < 0.0 else (1.0 if g > 1.0 else g)  # np.clip (g is never -0.0)
        water[b] = site[i, 4]
