"""The safety override layer between every controller and the actuators (Sec. 5.5, App. A.3).

Three overrides, applied in this order to a batch of raw actions; nothing upstream can
bypass them, since :class:`~ucmesl_cli.runtime.mission.Mission` applies the layer to whatever
action a controller returns:

* **Emergency stop** (Eq. 17-18): when the minimum clearance is under ``d_min``, ``v = 0``
  and the robot turns toward the escape heading, the direction within +-90 deg whose sector
  has the largest minimum range, at a rate capped by ``omega_esc_max``.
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
        self.angles = np.asarray(angles, dtype=np.float64)

    def apply(self, action: np.ndarray, *, clearance: np.ndarray, ranges: np.ndarray,
              missing: np.ndarray, max_range: np.ndarray, hazard: np.ndarray,
              battery: np.ndarray) -> SafetyOutput:
        """The safe actions for raw ``action``.

        Args:
            action: (B, 2) raw (v, omega) from the controller.
            clearance: (B,) minimum clearance from the footprint in m (the robot's LiDAR).
            ranges, missing: (B, R) the LiDAR scan, for the escape heading.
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
        stop = np.asarray(clearance, dtype=np.float64) < c.d_min
        if stop.any():
            idx = np.flatnonzero(stop)
            heading = escape_heading(ranges[idx], missing[idx], self.angles,
                                     np.asarray(max_range, dtype=np.float64)[idx],
                                     c.escape_arc, c.escape_window)
            # Straight ahead is most open: the obstacle is beside the robot, so turn away
            # from the nearest return instead of standing still.
            r = np.where(missing[idx], np.inf, ranges[idx])
            nearest = self.angles[np.argmin(r, axis=1)]
            ahead = np.abs(heading) <= c.escape_window
            away = np.where(nearest >= 0.0, -1.0, 1.0)
            heading = np.where(ahead, away * c.escape_arc, heading)
            gain = c.omega_esc_max / max(c.escape_arc / 2, 1e-9)
            v[idx] = 0.0
            w[idx] = np.clip(gain * heading, -c.omega_esc_max, c.omega_esc_max)
        stop_flag = stop & ((v != raw_v) | (w != raw_w))
        return SafetyOutput(action=np.column_stack([v, w]),
                            flags={"emergency_stop": stop_flag, "hazard_cap": hazard_cap,
                                   "energy_saving": energy})
