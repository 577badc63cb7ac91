"""Odometry / IMU drift: growth with distance, model ordering, water slip, gyro."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import OdometryConfig
from ucmesl_cli.sim.odometry import DRIFT_HIGH, DRIFT_MODERATE, Odometry


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Apply robot-frame increments (n, 3) to world poses (n, 3)."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    return np.stack([pose[:, 0] + c * delta[:, 0] - s * delta[:, 1],
                     pose[:, 1] + s * delta[:, 0] + c * delta[:, 1],
                     pose[:, 2] + delta[:, 2]], axis=1)


def drive(odo: Odometry, steps: int, depth: float = 0.0, dt: float = 0.1,
          checkpoints: tuple[int, ...] = ()) -> dict[int, np.ndarray]:
    """Drive a gentle S-curve at 0.5 m/s; position error norm (n,) at each checkpoint step."""
    n = odo.n
    true = np.zeros((n, 3))
    est = np.zeros((n, 3))
    errors = {}
    for k in range(1, steps + 1):
        delta = np.tile([0.5 * dt, 0.0, 0.2 * dt * np.sin(k * dt / 5.0)], (n, 1))
        odom, _ = odo.measure(delta, np.full(n, depth), dt)
        true = compose(true, delta)
        est = compose(est, odom)
        if k in checkpoints:
            errors[k] = np.hypot(*(est[:, :2] - true[:, :2]).T)
    return errors


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


def test_no_motion_no_translation():
    odo = Odometry(10, ["moderate"] * 10, OdometryConfig(), np.random.default_rng(0))
    odom, gyro = odo.measure(np.zeros((10, 3)), np.zeros(10), 0.1)
    np.testing.assert_array_equal(odom, 0.0)
    assert np.all(np.isfinite(gyro))


def test_drift_grows_with_distance():
    odo = Odometry(400, ["moderate"] * 400, OdometryConfig(), np.random.default_rng(1))
    err = drive(odo, 1000, checkpoints=(100, 400, 1000))  # 5 m, 20 m, 50 m
    assert rms(err[100]) < rms(err[400]) < rms(err[1000])
    assert rms(err[1000]) > 3 * rms(err[100])


def test_high_drift_exceeds_moderate():
    cfg = OdometryConfig()
    errs = {}
    for name in ("moderate", "high"):
        odo = Odometry(400, [name] * 400, cfg, np.random.default_rng(2))
        errs[name] = rms(drive(odo, 600, checkpoints=(600,))[600])
    assert errs["high"] > 1.5 * errs["moderate"]


def test_water_adds_slip_and_over_reads():
    cfg = OdometryConfig()
    n, steps, dt = 500, 200, 0.1
    ratios = {}
    for depth in (0.0, 0.3):
        odo = Odometry(n, ["moderate"] * n, cfg, np.random.default_rng(3))
        travelled = np.zeros(n)
        per_step = []
        for _ in range(steps):
            odom, _ = odo.measure(np.tile([0.05, 0.0, 0.0], (n, 1)), np.full(n, depth), dt)
            travelled += odom[:, 0]
            per_step.append(odom[:, 0] / 0.05)
        ratios[depth] = (travelled / (steps * 0.05), np.std(per_step))
    dry, wet = ratios[0.0], ratios[0.3]
    assert np.mean(dry[0]) == pytest.approx(1.0, abs=0.005)
    assert np.mean(wet[0]) > np.mean(dry[0]) + 0.02
    assert wet[1] > 2 * dry[1]


def test_gyro_is_rate_plus_bias_plus_noise():
    cfg = OdometryConfig()
    n, dt = 400, 0.1
    odo = Odometry(n, ["high"] * n, cfg, np.random.default_rng(4))
    readings = np.stack([odo.measure(np.tile([0.0, 0.0, 0.05], (n, 1)), np.zeros(n), dt)[1]
                         for _ in range(200)])
    np.testing.assert_allclose(readings.mean(axis=0), 0.5 + odo.gyro_bias, atol=0.003)
    assert np.std(readings - readings.mean(axis=0)) == pytest.approx(cfg.gyro_noise, rel=0.05)
    assert np.std(odo.gyro_bias) == pytest.approx(cfg.gyro_bias, rel=0.2)


def test_codes_and_names_agree_and_seed_reproduces():
    cfg = OdometryConfig()
    delta = np.tile([0.05, 0.01, 0.02], (4, 1))
    a = Odometry(4, ["moderate", "high", "high", "moderate"], cfg, np.random.default_rng(5))
    b = Odometry(4, np.array([DRIFT_MODERATE, DRIFT_HIGH, DRIFT_HIGH, DRIFT_MODERATE]), cfg,
                 np.random.default_rng(5))
    for _ in range(3):
        oa, ga = a.measure(delta, np.zeros(4), 0.1)
        ob, gb = b.measure(delta, np.zeros(4), 0.1)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ga, gb)


def test_bad_inputs_raise():
    cfg = OdometryConfig()
    with pytest.raises(ValueError, match="drift model"):
        Odometry(2, ["moderate", "extreme"], cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        Odometry(3, ["moderate"] * 2, cfg, np.random.default_rng(0))
    odo = Odometry(2, ["moderate"] * 2, cfg, np.random.default_rng(0))
    with pytest.raises(ValueError, match="true_delta"):
        odo.measure(np.zeros((3, 3)), np.zeros(3), 0.1)


def _reference_measure(odo: Odometry, true_delta, water_depth, dt):
    """The measurement as array code (the definition the compiled step must equal)."""
    depth = np.maximum(np.asarray(water_depth, dtype=np.float64), 0.0)
    z = odo._rng.standard_normal(3)
    dist = np.hypot(true_delta[:, 0], true_delta[:, 1])
    water = odo.cfg.water_slip * depth
    noise = (odo._trans + water) * np.sqrt(dist * 1.0) * z[:, 0]
    scale = 1.0 + odo.scale_bias + 0.5 * water + noise / np.maximum(dist, 1e-12)
    dth = true_delta[:, 2]
    heading_std = odo._rot * np.sqrt(np.abs(dth) + 1.0 * dist)
    out = np.empty_like(true_delta)
    out[:, 0] = true_delta[:, 0] * scale
    out[:, 1] = true_delta[:, 1] * scale
    out[:, 2] = dth * (1.0 + odo.rot_bias) + heading_std * z[:, 1]
    return out, dth / dt + odo.gyro_bias + odo.cfg.gyro_noise * z[:, 2]


@pytest.mark.parametrize("n", [1, 32])
def test_measure_equals_its_array_definition_bit_for_bit(n):
    drift = np.where(np.arange(n) % 2, DRIFT_HIGH, DRIFT_MODERATE)
    got = Odometry(n, drift, OdometryConfig(), np.random.default_rng(4))
    want = Odometry(n, drift, OdometryConfig(), np.random.default_rng(4))
    rng = np.random.default_rng(n)
    for _ in range(50):
        delta = rng.normal(0, 0.05, (n, 3)) * (rng.random((n, 1)) < 0.8)  # some at rest
        delta[rng.random(n) < 0.1, :2] = 1e-13
        depth = rng.choice([-0.0, 0.0, -0.1, 0.2, 0.5], n)
        a, b = got.measure(delta, depth, 0.1)
        ra, rb = _reference_measure(want, delta, depth, 0.1)
        np.testing.assert_array_equal(a, ra)
        np.testing.assert_array_equal(b, rb)
