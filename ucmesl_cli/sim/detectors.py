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

from ucmesl_cli._jit import njit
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
from ucmesl_cli.sim.hazards import HazardField, PackedGrids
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


@njit(cache=True, inline="always")
def _wrap_one(angle):  # pragma: no cover
    # _wrap's bits: numba's float % is Python's (and numpy's) floored modulo.
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True, inline="always")
def _unit(x):  # pragma: no cover
    # np.clip(x, 0, 1) for an x that is never -0.0 (a difference 1.0 - y).
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@njit(cache=True)
def _due_rows(clock, next_t, sensed, active, eps, period):  # pragma: no cover
    """The episodes that decide now: due (``clock + eps >= next_t``) among ``sensed``, their
    next decision time moved one period on; returns the due and ``active`` ones (ascending)
    and whether any was due."""
    n = clock.size
    idx = np.empty(n, dtype=np.int64)
    k = 0
    any_due = False
    for b in range(n):
        if sensed[b] and clock[b] + eps >= next_t[b]:
            any_due = True
            next_t[b] = clock[b] + period
            if active[b]:
                idx[k] = b
                k += 1
    return idx[:k], any_due


@njit(cache=True)
def _decide_geometry(points, poses, valid, rows, arg, co2_sig, two_l_sq):  # pragma: no cover
    """Offsets dx, dy and range (inf where not ``valid``; dx = dy = 0 there) from each robot of
    ``rows`` to its episode's victims then distractors -> (3, k, V + K); in place, the path
    distances ``arg[0]`` (k, V) become the CO2 exponent ``-(g ** 2) / (2 L^2)`` and ``arg[1]``
    the victims' CO2 signatures."""
    k, p = rows.size, points.shape[1]
    geo = np.empty((3, k, p))
    for i in range(k):
        b = rows[i]
        for j in range(p):
            if valid[b, j]:
                dx = points[b, j, 0] - poses[b, 0]
                dy = points[b, j, 1] - poses[b, 1]
                geo[0, i, j] = dx
                geo[1, i, j] = dy
                geo[2, i, j] = np.hypot(dx, dy)
            else:
                geo[0, i, j] = 0.0
                geo[1, i, j] = 0.0
                geo[2, i, j] = np.inf
        for j in range(arg.shape[2]):
            g = arg[0, i, j]
            arg[0, i, j] = -(g * g) / two_l_sq
            arg[1, i, j] = co2_sig[b, j]
    return geo


@njit(cache=True)
def _decide_kernel(rows, poses, angle, geo, los, valid, n_vic, thermal_ok, acoustic_sig,
                   smoke_values, smoke_res, smoke_shape, smoke_victim, conc, reading, gas_z,
                   n_victims, dis_mod, fov, reach, fp, fp_scale, u, fu, thermal_tp,
                   thermal_range, acoustic_tp, acoustic_range, acoustic_occluded, visual_tp,
                   visual_range, smoke_loss, gas_noise, co2_threshold):  # pragma: no cover
    """The detections of the deciding robots ``rows`` before measurement noise, each row's
    in the order true detections (victim, then modality), CO2, false positives (distractor):
    (n, 5) episode, modality, victim (-1 for a false positive), true range and bearing; and
    the (n,) episode of each."""
    k, p = angle.shape
    out = np.empty((k * (3 * n_vic + 1 + p), 5))
    owner = np.empty(out.shape[0], dtype=np.int64)
    n = 0
    for i in range(k):
        b = rows[i]
        # PackedGrids.lookup's nearest cell (World.grid_value), the smoke at the robot.
        ix = min(max(int(poses[b, 0] / smoke_res[b]), 0), smoke_shape[b, 1] - 1)
        iy = min(max(int(poses[b, 1] / smoke_res[b]), 0), smoke_shape[b, 0] - 1)
        smoke_robot = smoke_values[b, iy, ix]
        for j in range(n_vic):
            br = _wrap_one(angle[i, j] - poses[b, 2])
            d = geo[2, i, j]
            seen = los[b, j] and valid[b, j]
            p_thermal = thermal_tp * (
                1.0 if seen and thermal_ok[b, j] and abs(br) <= THERMAL_FOV / 2
                and d < thermal_range else 0.0)
            p_acoustic = (acoustic_tp * acoustic_sig[b, j] * _unit(1.0 - d / acoustic_range)
                          * (1.0 if seen else acoustic_occluded))
            smoke = 0.5 * (smoke_robot + smoke_victim[b, j])
            p_visual = (visual_tp * _unit(1.0 - smoke_loss * smoke)
                        * (1.0 if seen and abs(br) <= VISUAL_FOV / 2
                           and d < visual_range else 0.0))
            for m in range(3):
                pm = (p_thermal if m == MOD_THERMAL
                      else (p_acoustic if m == MOD_ACOUSTIC else p_visual))
                if u[i, j * 3 + m] < pm:
                    out[n, 0] = b
                    out[n, 1] = m
                    out[n, 2] = j
                    out[n, 3] = d
                    out[n, 4] = br
                    owner[n] = b
                    n += 1
        if reading[i] + gas_noise * gas_z[i] > co2_threshold and n_victims[b] > 0:
            best = 0
            for j in range(1, n_vic):
                if conc[i, j] > conc[i, best]:
                    best = j
            out[n, 0] = b
            out[n, 1] = MOD_CO2
            out[n, 2] = best
            out[n, 3] = geo[2, i, best]
            out[n, 4] = _wrap_one(angle[i, best] - poses[b, 2])
            owner[n] = b
            n += 1
        for j in range(n_vic, p):
            q = j - n_vic
            m = dis_mod[b, q]
            d = geo[2, i, j]
            br = _wrap_one(angle[i, j] - poses[b, 2])
            seen = los[b, j] and valid[b, j]
            if m == MOD_ACOUSTIC:
                s = _unit(1.0 - d / acoustic_range) * (1.0 if seen else acoustic_occluded)
            else:
                s = 1.0 if seen and abs(br) <= fov[m] / 2 and d < reach[m] else 0.0
            if fu[i, q] < fp[m] * fp_scale[b] * s and valid[b, j]:
                out[n, 0] = b
                out[n, 1] = m
                out[n, 2] = -1
                out[n, 3] = d
                out[n, 4] = br
                owner[n] = b
                n += 1
    return out[:n], owner[:n]


@njit(cache=True)
def _measure(found, z, range_noise_frac, bearing_noise, two_l_sq, thermal_tp, acoustic_tp,
             acoustic_range, visual_tp):  # pragma: no cover
    """The detections ``found`` (grouped by episode, ascending) with their measured range and
    bearing and confidence, sorted by episode then modality (stably) -> (n, DET_COLUMNS);
    and each one's CO2 confidence exponent ``-r * r / (2 L^2)`` (n,), which the caller turns
    into the CO2 rows' confidence."""
    n = found.shape[0]
    rows = np.empty((n, DET_COLUMNS))
    arg = np.empty(n)
    order = np.arange(n)
    # Insertion sort by (episode, modality), stable: equal keys keep their order.
    for i in range(1, n):
        o = order[i]
        j = i - 1
        while j >= 0 and (found[order[j], 0] > found[o, 0] or (
                found[order[j], 0] == found[o, 0] and found[order[j], 1] > found[o, 1])):
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = o
    for i in range(n):
        s = order[i]
        r = found[s, 3] * (1.0 + range_noise_frac * z[s, 0])
        r = r if (r > 0.0 or r != r) else 0.0  # np.maximum(r, 0.0): NaN kept, -0.0 -> 0.0
        m = int(found[s, 1])
        rows[i, DET_BATCH] = found[s, 0]
        rows[i, DET_MODALITY] = found[s, 1]
        rows[i, DET_VICTIM] = found[s, 2]
        rows[i, DET_RANGE] = r
        rows[i, DET_BEARING] = _wrap_one(found[s, 4] + bearing_noise * z[s, 1])
        if m == MOD_THERMAL:
            rows[i, DET_CONFIDENCE] = thermal_tp
        elif m == MOD_ACOUSTIC:
            rows[i, DET_CONFIDENCE] = acoustic_tp * _unit(1.0 - r / acoustic_range)
        elif m == MOD_VISUAL:
            rows[i, DET_CONFIDENCE] = visual_tp
        else:
            rows[i, DET_CONFIDENCE] = np.nan
        arg[i] = -r * r / two_l_sq
    return rows, arg


@njit(cache=True)
def _co2_confidence(rows, conf):  # pragma: no cover
    """The CO2 rows' confidence from ``conf`` (n,)."""
    for i in range(rows.shape[0]):
        if rows[i, DET_MODALITY] == MOD_CO2:
            rows[i, DET_CONFIDENCE] = conf[i]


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
        bidx = np.repeat(np.arange(n), v)
        self._smoke_victim = self._smoke.lookup(
            bidx, np.nan_to_num(self.victims.reshape(-1, 2))).reshape(n, v)
        self._fp = np.array([cfg.thermal_fp, cfg.acoustic_fp, cfg.visual_fp, cfg.co2_fp])
        self._fov = np.array([THERMAL_FOV, 2 * np.pi, VISUAL_FOV, 2 * np.pi])
        self._reach = np.array([cfg.thermal_range, cfg.acoustic_range, cfg.visual_range,
                                co2_range(cfg)])
        self._points = self.targets()  # victims then distractors, C-contiguous
        self._point_valid = np.ascontiguousarray(np.concatenate([self._valid, self._dis_valid],
                                                                axis=1))
        self._paths_at = [None if p is None else (p[0], float(p[1]), p[0].shape[1],
                                                  p[0].shape[2], int(m))
                          for p, m in zip(self._paths, self.n_victims.tolist(), strict=True)]
        self._sensed_all = np.ones(n, dtype=bool)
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
        clock = np.asarray(t, dtype=np.float64)
        if clock.shape != (self.n,) or not clock.flags.c_contiguous:
            clock = np.ascontiguousarray(np.broadcast_to(clock, (self.n,)))
        sensed = self._sensed_all if rows is None else np.asarray(rows, dtype=bool)
        if sensed.shape != (self.n,) or not sensed.flags.c_contiguous:
            sensed = np.ascontiguousarray(np.broadcast_to(sensed, (self.n,)))
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        los = np.asarray(los, dtype=bool)
        active = np.ascontiguousarray(active, dtype=bool)
        v, k = self.victims.shape[1], self.distractors.shape[1]
        if active.shape != (self.n,):
            raise ValueError(f"active must be ({self.n},); got {active.shape}")
        # The due episodes among the sensed ones move their decision time, running or not.
        idx, any_due = _due_rows(clock, self._next, sensed, active, _TIME_EPS, self.period)
        if not any_due:
            return np.zeros((0, DET_COLUMNS))
        if los.shape == (self.n, v):
            los = np.concatenate([los, np.zeros((self.n, k), dtype=bool)], axis=1)
        if poses.shape != (self.n, 3) or los.shape != (self.n, v + k):
            raise ValueError(f"poses, los, active must be ({self.n}, 3), ({self.n}, {v + k}), "
                             f"({self.n},); got {poses.shape}, {los.shape}, {active.shape}")
        if idx.size == 0:
            return np.zeros((0, DET_COLUMNS))
        return self._decide(poses, np.ascontiguousarray(los), idx)

    def _path_distance(self, poses: np.ndarray, rows: np.ndarray,
                       out: np.ndarray | None = None) -> np.ndarray:
        """(k, V) free-path distance from the robot of each of ``rows`` to each victim (inf if
        none), written into ``out`` (k, V) if given."""
        if out is None:
            out = np.full((rows.size, self.victims.shape[1]), np.inf)
        for i, b in enumerate(rows.tolist()):
            at = self._paths_at[b]
            if at is not None:
                # sim.geodesic.lookup's nearest coarse cell, on scalars (one point each).
                dist, cres, cy, cx, m = at
                ix = min(max(int(float(poses[b, 0]) / cres), 0), cx - 1)
                iy = min(max(int(float(poses[b, 1]) / cres), 0), cy - 1)
                out[i, :m] = dist[:, iy, ix]
        return out

    def _decide(self, poses: np.ndarray, los: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The detections of the deciding robots ``rows`` (k,) ascending; ``los`` (B, V + K)
        sight lines to the victims then the distractors (padding is ignored)."""
        c, rng = self.cfg, self._rng
        v = self.victims.shape[1]
        two_l_sq = 2.0 * c.co2_diffusion ** 2
        # Path distances, then in place the CO2 exponents and the victims' signatures.
        arg = np.full((2, rows.size, v), np.inf)
        self._path_distance(poses, rows, out=arg[0])
        geo = _decide_geometry(self._points, poses, self._point_valid, rows, arg,
                               self._co2_sig, two_l_sq)
        # arctan2 and exp stay numpy's: their SIMD versions can round differently from the
        # libm ones a kernel calls, and the results are kept to the bit.
        angle = np.arctan2(geo[1], geo[0])
        conc = np.exp(arg[0])
        conc *= arg[1]
        reading = conc.sum(axis=1)
        # Every deciding episode draws from its own stream only (its result does not
        # depend on the batch): v * 3 detection coins, one gas normal, a coin per
        # distractor, then two normals per detection.
        u = rng.random(v * 3, rows=rows)
        gas_z = rng.standard_normal(None, rows=rows)
        fu = rng.random(self.distractors.shape[1], rows=rows)
        found, owner = _decide_kernel(
            rows, poses, angle, geo, los, self._point_valid, v, self._thermal_ok,
            self._acoustic_sig, self._smoke.values, self._smoke.res, self._smoke.shape,
            self._smoke_victim, conc, reading, gas_z, self.n_victims, self._dis_mod, self._fov,
            self._reach, self._fp, self.fp_scale, u, fu, c.thermal_tp, c.thermal_range,
            c.acoustic_tp, c.acoustic_range, c.acoustic_occluded, c.visual_tp, c.visual_range,
            self.smoke_loss, c.gas_noise, c.co2_threshold)
        z = rng.normal_items(owner, 2, among=rows)
        if owner.size == 0:
            return np.zeros((0, DET_COLUMNS))
        out, exponent = _measure(found, z, c.range_noise_frac, c.bearing_noise, two_l_sq,
                                 c.thermal_tp, c.acoustic_tp, c.acoustic_range, c.visual_tp)
        _co2_confidence(out, np.exp(exponent))
        return out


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
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    n = poses.shape[0]
    if poses.shape != (field.n, 3) or lidar_true.shape[0] != n:
        raise ValueError(f"poses must be ({field.n}, 3) and lidar_true ({field.n}, R)")
    local, ranges, ray = _thermal_geometry(cfg, np.ascontiguousarray(angles, dtype=np.float64))
    m = ranges.size
    if rows is not None and out is None:
        raise ValueError("hazard_readings(rows=...) needs out: the other rows' readings")
    idx = None if rows is None else np.ascontiguousarray(rows, dtype=np.int64).reshape(-1)
    noise = as_streams(rng, n).standard_normal(None, rows=idx)
    if idx is None:
        thermal, gas, water = np.empty((n, m, 3)), np.empty(n), np.empty(n)
    else:
        thermal = np.array(out[0], dtype=np.float64, copy=True)
        gas = np.array(out[1], dtype=np.float64, copy=True)
        water = np.array(out[2], dtype=np.float64, copy=True)
    # Only the heat of the samples in sight is computed, and at the robot's own point only
    # the gas and the water depth (the components read).
    field.sensor_readings(poses, t, local, ranges, ray,
                          np.ascontiguousarray(lidar_true, dtype=np.float64),
                          np.arange(n, dtype=np.int64) if idx is None else idx, noise,
                          cfg.gas_noise, (thermal, gas, water))
    return thermal, gas, water
