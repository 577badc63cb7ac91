"""Wheel-odometry and IMU drift (App. A.6 "moderate" / "high"; Sec. 7.1 wheel-slip model).

Per control step the robot-frame pose increment (dx, dy, dth) is corrupted as follows:

* Translation: multiplied by ``1 + scale_bias + water_bias + noise``. The per-episode
  ``scale_bias`` (wheel-radius error) makes the error grow linearly with distance; the
  white ``noise`` has variance proportional to the distance of the step, so the random part
  grows like sqrt(distance) independently of the control period. Water adds
  ``water_slip * depth`` to the slip std and biases the odometry towards over-reading: the
  wheels turn at the commanded speed while drag slows the body.
* Heading: a per-episode rotational scale bias (wheel-base error) proportional to dth, plus
  white noise whose variance grows with |dth| and with the distance of the step.
* Gyro: the true yaw rate plus a per-episode bias plus white noise.

All stds come from :class:`ucmesl_cli.config.OdometryConfig` for the episode's drift model.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import OdometryConfig
from ucmesl_cli.streams import RowStreams, as_streams

DRIFT_MODELS = ("moderate", "high")
"""Drift model names; their index is the drift code."""

DRIFT_MODERATE, DRIFT_HIGH = 0, 1

SCALE_BIAS_FRACTION = 0.5
"""Std of the per-episode odometry scale bias, as a fraction of the model's slip std (ours)."""

HEADING_PER_METRE = 1.0
"""Heading-noise variance per metre travelled, in units of the variance per radian turned (ours)."""

WATER_SLIP_BIAS = 0.5
"""Mean over-reading per unit of water slip std: mean factor 1 + 0.5 water_slip depth (ours)."""

_REFERENCE_DISTANCE = 1.0
"""Distance in m over which the slip std of the config is the translational error std."""


def drift_codes(drift: np.ndarray | list) -> np.ndarray:
    """Drift model names or codes (n,) -> int codes (n,); raises ValueError on unknown names."""
    arr = np.asarray(drift)
    if arr.dtype.kind in "iu":
        if np.any((arr < 0) | (arr >= len(DRIFT_MODELS))):
            raise ValueError(f"drift codes must be in [0, {len(DRIFT_MODELS)})")
        return arr.astype(np.int64)
    names = [str(d) for d in arr.reshape(-1)]
    bad = sorted(set(names) - set(DRIFT_MODELS))
    if bad:
        raise ValueError(f"unknown odometry drift model(s) {bad}; choose from {DRIFT_MODELS}")
    return np.array([DRIFT_MODELS.index(d) for d in names], dtype=np.int64).reshape(arr.shape)


class Odometry:
    """Drifting wheel odometry and gyro of n episodes.

    Attributes:
        n: number of episodes.
        scale_bias: (n,) per-episode translational scale error.
        rot_bias: (n,) per-episode rotational scale error.
        gyro_bias: (n,) per-episode gyro bias in rad/s.
    """

    def __init__(self, n: int, drift: np.ndarray | list, cfg: OdometryConfig,
                 rng: RowStreams | np.random.Generator) -> None:
        """Args:
            n: number of episodes.
            drift: (n,) "moderate"/"high" or codes DRIFT_MODERATE/DRIFT_HIGH.
            cfg: the drift stds.
            rng: the episodes' random streams (one row each).
        """
        codes = drift_codes(drift)
        if codes.shape != (n,):
            raise ValueError(f"drift must have shape ({n},), got {codes.shape}")
        self.n = n
        self.cfg = cfg
        self._rng = as_streams(rng, n)
        self._trans = np.zeros(n)
        self._rot = np.zeros(n)
        self.scale_bias = np.zeros(n)
        self.rot_bias = np.zeros(n)
        self.gyro_bias = np.zeros(n)
        self.reset_rows(np.arange(n), codes)

    def reset_rows(self, rows: np.ndarray, drift: np.ndarray | list) -> None:
        """New episodes in ``rows`` with drift models ``drift`` (one per row): fresh biases."""
        rows = np.asarray(rows, dtype=np.int64)
        codes = drift_codes(drift).reshape(rows.size)
        cfg = self.cfg
        self._trans[rows] = np.array([cfg.moderate_trans, cfg.high_trans])[codes]
        self._rot[rows] = np.array([cfg.moderate_rot, cfg.high_rot])[codes]
        z = self._rng.standard_normal(3, rows=rows)
        self.scale_bias[rows] = SCALE_BIAS_FRACTION * self._trans[rows] * z[:, 0]
        self.rot_bias[rows] = self._rot[rows] * z[:, 1]
        self.gyro_bias[rows] = cfg.gyro_bias * z[:, 2]

    def measure(self, true_delta: np.ndarray, water_depth: np.ndarray,
                dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Odometry increment and gyro rate for one control step.

        Args:
            true_delta: (n, 3) true increment dx, dy, dth in the previous robot frame.
            water_depth: (n,) water depth in m under the robot.
            dt: control period in s.

        Returns:
            odom_delta: (n, 3) measured dx, dy, dth.
            gyro: (n,) measured yaw rate in rad/s.
        """
        true_delta = np.asarray(true_delta, dtype=np.float64)
        if true_delta.shape != (self.n, 3):
            raise ValueError(f"true_delta must have shape ({self.n}, 3), got {true_delta.shape}")
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        depth = np.ascontiguousarray(water_depth, dtype=np.float64)
        if depth.shape != (self.n,):
            depth = np.ascontiguousarray(np.broadcast_to(depth, (self.n,)))
        z = self._rng.standard_normal(3)
        return _measure_kernel(np.ascontiguousarray(true_delta), depth, z, self._trans,
                               self._rot, self.scale_bias, self.rot_bias, self.gyro_bias,
                               self.cfg.water_slip, self.cfg.gyro_noise, float(dt))


@njit(cache=True)
def _measure_kernel(true_delta, depth, z, trans, rot, scale_bias, rot_bias, gyro_bias,
                    water_slip, gyro_noise, dt):  # pragma: no cover
    """:meth:`Odometry.measure` row by row (the array form's operations, in its order)."""
    n = true_delta.shape[0]
    out = np.empty((n, 3))
    gyro = np.empty(n)
    for b in range(n):
        dx = true_delta[b, 0]
        dy = true_delta[b, 1]
        dth = true_delta[b, 2]
        d = depth[b]
        if not d > 0.0 and d == d:
            d = 0.0  # np.maximum(depth, 0.0): NaN stays, negatives and -0.0 become 0.0
        dist = np.hypot(dx, dy)
        water = water_slip * d
        # Sec. 7.1 wheel slip: error variance proportional to the distance of the step.
        slip_std = trans[b] + water
        noise = slip_std * np.sqrt(dist * _REFERENCE_DISTANCE) * z[b, 0]
        guard = dist if dist > 1e-12 or dist != dist else 1e-12  # np.maximum's NaN
        scale = 1.0 + scale_bias[b] + WATER_SLIP_BIAS * water + noise / guard
        heading_std = rot[b] * np.sqrt(abs(dth) + HEADING_PER_METRE * dist)
        out[b, 0] = dx * scale
        out[b, 1] = dy * scale
        out[b, 2] = dth * (1.0 + rot_bias[b]) + heading_std * z[b, 1]
        gyro[b] = dth / dt + gyro_bias[b] + gyro_noise * z[b, 2]
    return out, gyro
