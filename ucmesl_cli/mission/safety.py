"""The safety override layer between every controller and the actuators (Sec. 5.5, App. A.3).

Three overrides, applied in this order to a batch of raw actions; nothing upstream can
bypass them, since :class:`~ucmesl_cli.mission.mission.Mission` applies the layer to whatever
action a controller returns:

* **Emergency stop** (Eq. 17-18): when the clearance ahead -- the least gap between the front
  of the footprint and a LiDAR return inside the corridor the robot would sweep driving
  forward, widened by ``d_min`` on each side -- is under ``d_min``, ``v = 0`` and the robot
  turns toward the escape heading, the direction within +-90 deg whose sector has the largest
  minimum range, at a rate capped by ``omega_esc_max``. The turn direction chosen when a stop
  begins is kept until the stop ends, so range noise cannot make the robot dither.
* **Hazard speed cap** (Eq. 17): for ``h_t >= h_scale``, ``v <= v_max (1 - h_t)``.
* **Energy saving** (App. A.3): for ``b_t <= b_min``, ``v`` and ``omega`` are capped at
  ``energy_speed_fraction`` of their limits.

Each override is counted per episode when it changes the action.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import RobotConfig, SafetyConfig
from ucmesl_cli.numerics import clip_actions, clip_scalar

OVERRIDES = ("emergency_stop", "hazard_cap", "energy_saving")
"""Override kinds, in the order they are applied."""

_SECTOR_EPS = 1e-12
"""Slack on the arc and sector bounds, so that a ray exactly at a bound is inside."""

_TIE_EPS = 1e-9
"""Sector scores this close to the best count as equally open."""


@dataclass
class SafetyOutput:
    """What the safety layer did to one batch of actions."""

    action: np.ndarray
    """(B, 2) safe (v, omega)."""
    flags: dict[str, np.ndarray]
    """(B,) bool per override kind: it changed this step's action."""


@njit(cache=True, inline="always")
def _minimum(a, b):  # pragma: no cover
    # np.minimum's bits: NaN from either side, b when a == b (so +0.0 for min(-0.0, +0.0)).
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@njit(cache=True)
def _forward_gap(ranges, cos_a, abs_sin, half_length, corridor, rows, out):  # pragma: no cover
    for i in range(rows.size):
        b = rows[i]
        best = np.inf
        for j in range(ranges.shape[1]):
            r = ranges[b, j]
            if not np.isfinite(r):
                continue  # x or y is then inf or NaN: never ahead
            x = r * cos_a[j]
            if x > 0 and r * abs_sin[j] <= corridor:
                gap = x - half_length
                if gap < best:
                    best = gap
        out[b] = best


@njit(cache=True)
def _escape_row(r, angles, cand, abs_cand, start, rays):  # pragma: no cover
    """Escape heading of one scan ``r`` (R,) with no-returns already set to the max range."""
    n_cand = cand.size
    if n_cand == 0:
        return 0.0
    score = np.empty(n_cand)
    best = -np.inf
    nan = False
    for c in range(n_cand):
        m = np.inf
        for q in range(start[c], start[c + 1]):
            v = r[rays[q]]
            if v != v:
                m = v
                break
            if v < m:
                m = v
        score[c] = m
        if m != m:
            nan = True
        elif m > best:
            best = m
    pick = 0
    if not nan:  # a NaN score makes every tie test False: argmin of all-inf turns is 0
        threshold = best - _TIE_EPS
        least = np.inf
        for c in range(n_cand):
            if score[c] >= threshold and abs_cand[c] < least:
                least = abs_cand[c]
                pick = c
    return angles[cand[pick]]


@njit(cache=True)
def _escape_heading(ranges, missing, max_range, angles, cand, abs_cand, start,
                    rays):  # pragma: no cover
    n, n_rays = ranges.shape
    out = np.empty(n)
    r = np.empty(n_rays)
    for b in range(n):
        for j in range(n_rays):
            v = ranges[b, j]
            r[j] = max_range[b] if missing[b, j] or not np.isfinite(v) else v
        out[b] = _escape_row(r, angles, cand, abs_cand, start, rays)
    return out


@njit(cache=True)
def _apply_kernel(v_in, w_in, ranges, max_range, hazard, battery, escape, angles, cos_a, abs_sin,
                  cand, abs_cand, start, rays, v_max, omega_max, b_min, frac, h_scale,
                  half_length, corridor, d_min, omega_esc_max,
                  escape_window):  # pragma: no cover
    n, n_rays = ranges.shape
    safe = np.empty((n, 2))
    flags = np.zeros((3, n), dtype=np.bool_)
    gap = np.empty(n)
    _forward_gap(ranges, cos_a, abs_sin, half_length, corridor, np.arange(n), gap)
    r = np.empty(n_rays)
    v_low = frac * v_max
    w_low = frac * omega_max
    for b in range(n):
        raw_v = v_in[b]
        raw_w = w_in[b]
        v = raw_v
        w = raw_w
        # Energy saving (App. A.3), then the hazard cap (Eq. 17, second case).
        if battery[b] <= b_min:
            v = _minimum(v, v_low)
            w = clip_scalar(w, -w_low, w_low)
            flags[2, b] = (v != raw_v) or (w != raw_w)
        h = hazard[b]
        if h >= h_scale:
            before = v
            v = _minimum(v, v_max * clip_scalar(1.0 - h, 0.0, 1.0))
            flags[1, b] = v < before
        # Emergency stop and escape turn (Eq. 17 first case, Eq. 18): it has the last word.
        if gap[b] < d_min:
            if escape[b] == 0.0:
                for j in range(n_rays):
                    x = ranges[b, j]
                    r[j] = x if np.isfinite(x) else max_range[b]
                heading = _escape_row(r, angles, cand, abs_cand, start, rays)
                if abs(heading) <= escape_window:
                    # Straight ahead scores best (the obstacle is at the edge of the
                    # corridor): turn away from the nearest return (np.argmin's pick).
                    k = 0
                    for j in range(n_rays):
                        x = ranges[b, j]
                        if x != x:
                            k = j
                            break
                        if x < ranges[b, k]:
                            k = j
                    escape[b] = -1.0 if angles[k] >= 0.0 else 1.0
                else:
                    escape[b] = np.sign(heading)
            v = 0.0
            w = escape[b] * omega_esc_max
            flags[0, b] = (v != raw_v) or (w != raw_w)
        else:
            escape[b] = 0.0
        safe[b, 0] = v
        safe[b, 1] = w
    return safe, flags


_SECTOR_CACHE: dict[tuple[bytes, float, float], tuple[np.ndarray, ...]] = {}


def _sectors(angles: np.ndarray, arc: float,
             window: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Candidate rays within +-``arc`` (C,), their |angle| (C,), and each one's sector (the
    rays within +-``window`` of it) as offsets (C + 1,) into ray indices in ray order
    (kept per scan geometry: a controller asks for one robot at a time)."""
    key = (angles.tobytes(), float(arc), float(window))
    if key not in _SECTOR_CACHE:
        if len(_SECTOR_CACHE) > 16:
            _SECTOR_CACHE.clear()
        _SECTOR_CACHE[key] = _build_sectors(angles, arc, window)
    return _SECTOR_CACHE[key]


def _build_sectors(angles: np.ndarray, arc: float,
                   window: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    cand = np.flatnonzero(np.abs(angles) <= arc + _SECTOR_EPS)
    inside = np.abs(angles[None, :] - angles[cand, None]) <= window + _SECTOR_EPS  # (C, R)
    start = np.zeros(cand.size + 1, dtype=np.int64)
    start[1:] = np.cumsum(inside.sum(axis=1))
    rays = np.nonzero(inside)[1].astype(np.int64)
    return cand.astype(np.int64), np.abs(angles[cand]), start, rays


def forward_gap(ranges: np.ndarray, angles: np.ndarray, length: float, width: float,
                margin: float) -> np.ndarray:
    """(B,) gap in m between the front of the footprint and the nearest return ahead.

    A return at robot-frame (x, y) is ahead if x > 0 and |y| <= width / 2 + margin: the
    corridor the footprint sweeps driving straight on, widened by ``margin`` on each side.
    inf where nothing is ahead.

    Args:
        ranges: (B, R) ranges in m (inf or NaN: no return).
        angles: (R,) ray angles in rad, robot frame.
        length, width: footprint in m (the robot centre is its centre).
        margin: extra half-width of the corridor in m.
    """
    ranges = np.ascontiguousarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    out = np.empty(ranges.shape[0])
    _forward_gap(ranges, np.cos(angles), np.abs(np.sin(angles)), length / 2,
                 width / 2 + margin, np.arange(ranges.shape[0]), out)
    return out


def escape_heading(ranges: np.ndarray, missing: np.ndarray, angles: np.ndarray,
                   max_range: np.ndarray, arc: float, window: float) -> np.ndarray:
    """(B,) robot-frame heading within +-``arc`` whose +-``window`` sector is most open.

    A sector's score is its minimum range; rays that returned nothing count as open
    (``max_range``). Ties go to the heading nearest straight ahead.

    Args:
        ranges, missing: (B, R) LiDAR scan.
        angles: (R,) ray angles in rad.
        max_range: (B,) LiDAR range in m.
        arc: half-width of the search arc in rad (Sec. 5.5: pi / 2).
        window: half-width of each scored sector in rad.
    """
    angles = np.ascontiguousarray(angles, dtype=np.float64)
    return _escape_heading(np.ascontiguousarray(ranges, dtype=np.float64),
                           np.ascontiguousarray(missing, dtype=np.bool_),
                           np.ascontiguousarray(max_range, dtype=np.float64), angles,
                           *_sectors(angles, arc, window))


class SafetyLayer:
    """Eq. 17-18 and App. A.3 over a batch.

    Args:
        safety: the App. A.3 values.
        robot: platform limits (``v_max``, ``omega_max``).
        angles: (R,) LiDAR ray angles in rad.
    """

    def __init__(self, safety: SafetyConfig, robot: RobotConfig, angles: np.ndarray) -> None:
        self.cfg = safety
        self.v_max = float(robot.v_max)
        self.omega_max = float(robot.omega_max)
        self.length = float(robot.length)
        self.width = float(robot.width)
        self.angles = np.ascontiguousarray(angles, dtype=np.float64)
        self._escape: np.ndarray | None = None
        # What does not depend on the scan: ray directions and the escape sectors.
        self._cos = np.cos(self.angles)
        self._abs_sin = np.abs(np.sin(self.angles))
        self._sectors = _sectors(self.angles, safety.escape_arc, safety.escape_window)

    @property
    def escape_direction(self) -> np.ndarray | None:
        """(B,) +1 (left) / -1 (right) escape turn of an ongoing stop, 0 for none."""
        return None if self._escape is None else self._escape.copy()

    def reset(self, slots: np.ndarray | None = None) -> None:
        """Forget the committed escape turns (of ``slots`` only, if given)."""
        if self._escape is not None and slots is not None:
            self._escape[np.asarray(slots)] = 0.0
        else:
            self._escape = None

    def apply(self, action: np.ndarray, *, ranges: np.ndarray, max_range: np.ndarray,
              hazard: np.ndarray, battery: np.ndarray) -> SafetyOutput:
        """The safe actions for raw ``action``.

        Args:
            action: (B, 2) raw (v, omega) from the controller.
            ranges: (B, R) the robot's LiDAR ranges in m, inf where no return (best
                de-noised, ``OnboardEstimator.filtered_ranges``).
            max_range: (B,) LiDAR range in m.
            hazard: (B,) local hazard intensity h_t from the robot's hazard map (Sec. 4.5).
            battery: (B,) battery fraction b_t.
        """
        c = self.cfg
        a = np.ascontiguousarray(action, dtype=np.float64).reshape(-1, 2)
        n = a.shape[0]
        v, w = np.empty(n), np.empty(n)
        if not clip_actions(a, np.zeros(n, dtype=np.bool_), float(self.v_max),
                            float(self.omega_max), v, w):
            v = np.clip(a[:, 0], 0.0, self.v_max)
            w = np.clip(a[:, 1], -self.omega_max, self.omega_max)
        if self._escape is None or self._escape.shape != (n,):
            self._escape = np.zeros(n)
        safe, flags = _apply_kernel(
            v, w, np.ascontiguousarray(ranges, dtype=np.float64),
            np.ascontiguousarray(max_range, dtype=np.float64),
            np.ascontiguousarray(hazard, dtype=np.float64),
            np.ascontiguousarray(battery, dtype=np.float64), self._escape, self.angles,
            self._cos, self._abs_sin, *self._sectors, self.v_max, self.omega_max, c.b_min,
            c.energy_speed_fraction, c.h_scale, self.length / 2, self.width / 2 + c.d_min,
            c.d_min, c.omega_esc_max, c.escape_window)
        k0, k1, k2 = OVERRIDES
        return SafetyOutput(action=safe, flags={k0: flags[0], k1: flags[1], k2: flags[2]})
