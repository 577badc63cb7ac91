"""Tests of the estimated hazard map and h_t (Sec. 4.5)."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import Config
from ucmesl_cli.estimation.hazard_map import GAS_MAX_SAMPLES, HAZARD_RES, HazardMap, krige


def _plume(x, y):
    return 0.6 * np.exp(-((x - 5.0) ** 2 + (y - 4.0) ** 2) / (2 * 2.0 ** 2))


def _no_thermal(n):
    return np.full((n, 1, 3), np.nan)


def test_kriging_interpolates_a_smooth_field():
    gx, gy = np.arange(0.5, 10.0, 1.25), np.arange(0.5, 8.0, 1.25)
    sx, sy = np.meshgrid(gx, gy)
    samples = np.stack([sx.ravel(), sy.ravel(), _plume(sx, sy).ravel()], axis=1)
    np.testing.assert_allclose(krige(samples, gx, gy), _plume(sx, sy), atol=1e-9)
    hx, hy = gx[:-1] + 0.625, gy[:-1] + 0.625
    mx, my = np.meshgrid(hx, hy)
    err = np.abs(krige(samples, hx, hy) - _plume(mx, my))
    assert err.max() < 0.05 and err.mean() < 0.01


def test_gas_layer_follows_the_field_along_a_sweep():
    cfg = Config()
    hm = HazardMap(1, (10.0, 8.0), cfg)
    # Lawnmower sweep at 0.4 m/s over the plume; the estimate equals the truth here.
    path = [(x, y) for y in (2.0, 4.0, 6.0) for x in np.arange(1.0, 9.0, 0.04)]
    t = 0.0
    for x, y in path:
        pose = np.array([[x, y, 0.0]])
        hm.update(pose, _no_thermal(1), np.array([_plume(x, y)]), np.zeros(1), t)
        t += 0.1
    assert hm.n_samples[0] <= GAS_MAX_SAMPLES and hm.krige_calls > 0
    # Between the last two sample rows, inside the last kriged window, the layer tracks the
    # field (beyond the last sample, x > 8, kriging extrapolates towards the mean).
    ys, xs = np.mgrid[4.0:6.0:HAZARD_RES, 5.0:8.0:HAZARD_RES] + HAZARD_RES / 2
    layer = hm.gas[0, (ys / HAZARD_RES).astype(int), (xs / HAZARD_RES).astype(int)]
    err = np.abs(layer - _plume(xs, ys))
    assert err.mean() < 0.02 and err.max() < 0.05


def test_no_gas_means_no_kriging():
    hm = HazardMap(2, (10.0, 8.0), Config())
    for k in range(200):
        poses = np.array([[1.0 + 0.04 * k, 2.0, 0.0], [1.0, 1.0 + 0.03 * k, 0.0]])
        hm.update(poses, _no_thermal(2), np.full(2, 0.01), np.zeros(2), 0.1 * k)
    assert hm.krige_calls == 0 and hm.n_samples.min() >= 5
    assert np.all(hm.gas == 0.0)


def test_thermal_points_project_at_the_estimated_pose():
    hm = HazardMap(2, (10.0, 10.0), Config())
    poses = np.array([[5.0, 5.0, np.pi / 2], [5.0, 5.0, 0.0]])
    pts = np.full((2, 2, 3), np.nan)
    pts[0, 0] = (2.0, 0.0, 0.8)       # 2 m ahead, facing +y: world (5, 7)
    pts[0, 1] = (9.0, 0.0, 1.0)       # beyond thermal_map_range: ignored
    active = np.array([True, False])
    hm.update(poses, pts, np.zeros(2), np.zeros(2), 0.0, active)
    assert hm.thermal[0, 28, 20] == pytest.approx(0.8)
    pts[0, 0, 2] = 0.4
    hm.update(poses, pts, np.zeros(2), np.zeros(2), 0.1, active)
    assert hm.thermal[0, 28, 20] == pytest.approx(0.6)
    assert np.count_nonzero(hm.thermal) == 1


def _cells_within(x, y, radius, shape):
    """Reference: every (iy, ix) whose centre lies within radius, by brute force."""
    ny, nx = shape
    return [(iy, ix) for iy in range(ny) for ix in range(nx)
            if ((ix + 0.5) * HAZARD_RES - x) ** 2 + ((iy + 0.5) * HAZARD_RES - y) ** 2
            <= radius ** 2]


def test_local_hazard_matches_hand_computed_mean():
    cfg = Config()
    hm = HazardMap(3, (10.0, 10.0), cfg)
    hm.thermal[0] = 0.6
    hm.thermal[1, 20:24, 20:24] = 1.0      # the 1 m block [5, 6] x [5, 6]
    hm.gas[1, 20:24, 22:26] = 0.5          # overlaps the block's right half
    hm.water[2] = 1.0
    # Every cell observed (the mean runs over observed cells only).
    hm._thermal_n[:] = 1
    hm.refresh()
    pos = np.array([[5.5, 5.5], [5.5, 5.5], [0.2, 0.2]])
    h = hm.local_hazard(pos)
    radius = cfg.maps.hazard_radius
    disk = _cells_within(5.5, 5.5, radius, (40, 40))
    assert h[0] == pytest.approx(0.6)
    # Noisy-or: 1 on the block, 0.5 on the 8 gas-only cells, (iy 20..23, ix 24..25).
    gas_only = sum((iy, ix) in disk for iy in range(20, 24) for ix in range(24, 26))
    assert h[1] == pytest.approx((16 + 0.5 * gas_only) / len(disk))
    # Near the corner only the in-arena cells count; water enters with its weight.
    assert h[2] == pytest.approx(cfg.hazards.water_hazard_weight)
    comp = hm.composite()
    assert comp[1, 21, 21] == 1.0
    assert comp[2, 0, 0] == pytest.approx(cfg.hazards.water_hazard_weight, abs=1e-12)


def test_water_reading_is_normalised_by_hazard_depth():
    cfg = Config()
    hm = HazardMap(1, (10.0, 10.0), cfg)
    depth = 0.5 * cfg.hazards.water_hazard_depth
    hm.update(np.array([[5.1, 5.1, 0.0]]), _no_thermal(1), np.zeros(1), np.array([depth]), 0.0)
    assert hm.water[0, 20, 20] == pytest.approx(0.5)
    assert hm.water[0, 20, 25] == 0.0


def test_composite_is_noisy_or_of_layers():
    cfg = Config()
    hm = HazardMap(1, (4.0, 4.0), cfg)
    hm.thermal[0, 0, 0], hm.gas[0, 0, 0], hm.water[0, 0, 0] = 0.5, 0.4, 1.0
    w = cfg.hazards.water_hazard_weight
    assert hm.composite()[0, 0, 0] == pytest.approx(1 - 0.5 * 0.6 * (1 - w))
    assert hm.composite()[0, 1, 1] == 0.0


def test_local_hazard_averages_observed_cells_only():
    cfg = Config()
    hm = HazardMap(2, (10.0, 10.0), cfg)
    hm.thermal[:, 20:24, 20:24] = 0.8
    hm._thermal_n[0, 20:24, 20:24] = 1     # episode 0 read the block, episode 1 read nothing
    hm.refresh()
    h = hm.local_hazard(np.array([[5.5, 5.5], [5.5, 5.5]]))
    assert h[0] == pytest.approx(0.8)
    assert h[1] == 0.0
