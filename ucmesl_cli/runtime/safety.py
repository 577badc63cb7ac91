"""The safety override layer between every controller and the actuators (Sec. 5.5, App. A.3).

Three overrides, applied in this order to a batch of raw actions; nothing upstream can
bypass them, since :class:`~ucmesl_cli.runtime.mission.Mission` applies the layer to whatever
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

from ucmesl_cli.config import RobotConfig, SafetyConfig

OVERRIDES = ("emergency_stop", "hazard_cap", "energy_saving")
"""Override kinds, in the order they are applied."""


@dataclass
class SafetyOutput:
    """What the safety layer did to one batch of actions."""

    action: np.ndarray
    """(B, 2) safe (v, omega)."""
    flags: dict[str, np.ndarray]
    """(B,) bool per override kind: it changed this step's action."""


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
    r = np.where(np.isfinite(ranges), ranges, np.inf)
    x = r * np.cos(angles)[None, :]
    y = r * np.abs(np.sin(angles))[None, :]
    with np.errstate(invalid="ignore"):
        ahead = (x > 0) & (y <= width / 2 + margin)
    return np.where(ahead, x - length / 2, np.inf).min(axis=1)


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
    r = np.where(missing | ~np.isfinite(ranges), max_range[:, None], ranges)
    cand = np.flatnonzero(np.abs(angles) <= arc + 1e-12)
    if cand.size == 0:
        return np.zeros(r.shape[0])
    # (C, R) mask of the rays inside each candidate's sector.
    inside = np.abs(angles[None, :] - angles[cand, None]) <= window + 1e-12
    score = np.where(inside[None, :, :], r[:, None, :], np.inf).min(axis=2)  # (B, C)
    best = score.max(axis=1, keepdims=True)
    tie = score >= best - 1e-9
    # Among equally open headings take the one needing the least turn.
    turn = np.where(tie, np.abs(angles[cand])[None, :], np.inf)
    return angles[cand][np.argmin(turn, axis=1)]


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
        self.angles = np.asarray(angles, dtype=np.float64)
        self._escape: np.ndarray | None = None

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
        a = np.array(action, dtype=np.float64).reshape(-1, 2)
        v = np.clip(a[:, 0], 0.0, self.v_max)
        w = np.clip(a[:, 1], -self.omega_max, self.omega_max)
        raw_v, raw_w = v.copy(), w.copy()

        # Energy saving (App. A.3), then the hazard cap (Eq. 17, second case).
        low = np.asarray(battery, dtype=np.float64) <= c.b_min
        frac = c.energy_speed_fraction
        v = np.where(low, np.minimum(v, frac * self.v_max), v)
        w = np.where(low, np.clip(w, -frac * self.omega_max, frac * self.omega_max), w)
        energy = low & ((v != raw_v) | (w != raw_w))
        h = np.asarray(hazard, dtype=np.float64)
        capped = h >= c.h_scale
        cap = self.v_max * np.clip(1.0 - h, 0.0, 1.0)
        before = v.copy()
        v = np.where(capped, np.minimum(v, cap), v)
        hazard_cap = capped & (v < before)

        # Emergency stop and escape turn (Eq. 17 first case, Eq. 18): it has the last word.
        ranges = np.asarray(ranges, dtype=np.float64)
        n = len(v)
        if self._escape is None or self._escape.shape != (n,):
            self._escape = np.zeros(n)
        stop = forward_gap(ranges, self.angles, self.length, self.width, c.d_min) < c.d_min
        self._escape[~stop] = 0.0
        fresh = stop & (self._escape == 0.0)
        if fresh.any():
            idx = np.flatnonzero(fresh)
            r = ranges[idx]
            heading = escape_heading(r, ~np.isfinite(r), self.angles,
                                     np.asarray(max_range, dtype=np.float64)[idx],
                                     c.escape_arc, c.escape_window)
            # Straight ahead scores best (the obstacle is at the edge of the corridor):
            # turn away from the nearest return.
            nearest = self.angles[np.argmin(r, axis=1)]
            away = np.where(nearest >= 0.0, -1.0, 1.0)
            ahead = np.abs(heading) <= c.escape_window
            self._escape[idx] = np.where(ahead, away, np.sign(heading))
        if stop.any():
            v[stop] = 0.0
            w[stop] = self._escape[stop] * c.omega_esc_max
        stop_flag = stop & ((v != raw_v) | (w != raw_w))
        return SafetyOutput(action=np.column_stack([v, w]),
                            flags={"emergency_stop": stop_flag, "hazard_cap": hazard_cap,
                                   "energy_saving": energy})
