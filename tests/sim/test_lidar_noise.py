"""LiDAR degradation against the Sec. 7.2 table, multipath, spurious returns, sensing params."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES, load_config
from ucmesl_cli.sim.lidar_noise import (
    NOISE_REFERENCE,
    apply_lidar_degradation,
    sample_training_sensing,
    sensing_params,
)

B, R = 32, 180


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper")


def scan(true: float, params: dict, lidar_cfg, rng, reflective: bool = False, repeats: int = 1):
    """Degrade a constant-range scan ``repeats`` times; stacked ranges and missing."""
    ranges, missing = [], []
    for _ in range(repeats):
        r, m = apply_lidar_degradation(
            np.full((B, R), true), np.full((B, R), reflective), np.full(B, params["max_range"]),
            np.full(B, params["dropout"]), np.full(B, params["noise"]), rng, lidar_cfg)
        ranges.append(r)
        missing.append(m)
    return np.stack(ranges), np.stack(missing)


@pytest.mark.parametrize("level", DEGRADATION_LEVELS)
def test_dropout_and_noise_match_the_degradation_table(cfg, level):
    row = cfg.degradation.level(level)
    params = sensing_params(cfg, "rubble", level)
    lidar = dataclasses.replace(cfg.lidar, false_return_rate=0.0)
    ranges, missing = scan(4.0, params, lidar, np.random.default_rng(0), repeats=10)
    n = missing.size
    tol = 4 * np.sqrt(row.lidar_dropout * (1 - row.lidar_dropout) / n) + 1e-9
    assert missing.mean() == pytest.approx(row.lidar_dropout, abs=tol)
    residual = ranges[~missing] - 4.0
    assert residual.std() == pytest.approx(row.range_noise, rel=0.03)
    assert abs(residual.mean()) < 4 * row.range_noise / np.sqrt(residual.size)


def test_sensing_params_follow_family_and_level(cfg):
    for family in FAMILIES:
        fam = cfg.scenarios.family(family)
        for level in DEGRADATION_LEVELS:
            row = cfg.degradation.level(level)
            p = sensing_params(cfg, family, level)
            assert p["dropout"] == row.lidar_dropout
            assert p["noise"] == max(row.range_noise, fam.lidar_noise_floor)
            assert p["max_range"] == fam.lidar_max_range
            assert p["fp_scale"] == pytest.approx(cfg.degradation.fp_scale(level))
    # The flood floor lifts the clean and low levels.
    assert sensing_params(cfg, "flood", "none")["noise"] > cfg.degradation.none.range_noise


def test_no_hit_reads_max_range_and_is_not_missing(cfg):
    lidar = dataclasses.replace(cfg.lidar, false_return_rate=0.0)
    true = np.full((B, R), np.inf)
    true[:, ::3] = np.nan
    true[:, 1::3] = 25.0
    ranges, missing = apply_lidar_degradation(true, np.zeros((B, R), bool), np.full(B, 8.0),
                                              np.zeros(B), np.full(B, 0.1),
                                              np.random.default_rng(1), lidar)
    assert not missing.any()
    assert np.all(ranges == 8.0)


def test_reflective_surfaces_return_multipath_ranges(cfg):
    params = {"max_range": 4.0, "dropout": 0.0, "noise": 0.0}
    true = 1.5
    ranges, _ = scan(true, params, cfg.lidar, np.random.default_rng(2), reflective=True,
                     repeats=5)
    false = ranges != true
    rate = cfg.lidar.reflective_false_rate
    assert false.mean() == pytest.approx(rate, abs=4 * np.sqrt(rate * (1 - rate) / false.size))
    assert np.all((ranges[false] > true) & (ranges[false] <= 4.0))
    # Multipath is uniform between the true and the max range.
    assert np.mean(ranges[false]) == pytest.approx((true + 4.0) / 2, abs=0.02)
    plain, _ = scan(true, params, cfg.lidar, np.random.default_rng(2), reflective=False)
    assert np.all(plain == true)


def test_spurious_short_returns_scale_with_noise(cfg):
    lidar = dataclasses.replace(cfg.lidar, false_return_rate=0.05)
    true = 5.0
    rates = []
    for noise in (0.05, 0.1, 0.2):
        params = {"max_range": 10.0, "dropout": 0.0, "noise": noise}
        ranges, _ = scan(true, params, lidar, np.random.default_rng(3), repeats=20)
        short = ranges < true - 8 * noise  # far outside the Gaussian noise
        rates.append(short.mean() / ((true - 8 * noise) / true))
        expected = lidar.false_return_rate * noise / NOISE_REFERENCE
        assert rates[-1] == pytest.approx(expected, rel=0.1)
    assert rates[0] < rates[1] < rates[2]


def test_ranges_clipped_to_zero_and_max(cfg):
    rng = np.random.default_rng(4)
    true = rng.uniform(0.0, 12.0, (B, R))
    ranges, missing = apply_lidar_degradation(true, rng.random((B, R)) < 0.3, np.full(B, 10.0),
                                              np.full(B, 0.2), np.full(B, 2.0), rng, cfg.lidar)
    assert np.all((ranges >= 0.0) & (ranges <= 10.0))
    assert np.all(ranges[missing] == 10.0)
    assert np.any(ranges == 0.0)


def test_per_episode_parameters_and_determinism(cfg):
    true = np.full((2, R), 3.0)
    args = (true, np.zeros((2, R), bool), np.array([10.0, 10.0]), np.array([0.0, 0.5]),
            np.array([0.0, 0.1]))
    a = apply_lidar_degradation(*args, np.random.default_rng(5), cfg.lidar)
    b = apply_lidar_degradation(*args, np.random.default_rng(5), cfg.lidar)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not a[1][0].any() and np.all(a[0][0] == 3.0)
    assert a[1][1].any()
    with pytest.raises(ValueError, match="must be"):
        apply_lidar_degradation(true, np.zeros((2, R), bool), np.ones(3), np.zeros(2),
                                np.zeros(2), np.random.default_rng(0), cfg.lidar)


def test_training_sensing_draws_inside_the_sec_5_3_ranges(cfg):
    me = cfg.map_elites
    draw = sample_training_sensing(cfg, 500, np.random.default_rng(6))
    for key, (lo, hi) in (("dropout", me.train_dropout), ("noise", me.train_noise),
                          ("outage_rate", me.train_outage_rate)):
        assert draw[key].shape == (500,)
        assert np.all((draw[key] >= lo) & (draw[key] <= hi))
        assert draw[key].std() > (hi - lo) / 5  # spread over the range, not constant
    assert np.all(draw["max_range"] == cfg.scenarios.family(me.train_family).lidar_max_range)
    assert draw["fp_scale"].min() >= cfg.degradation.fp_scale("none")
    assert draw["fp_scale"].max() <= cfg.degradation.fp_scale("high")
    fixed = sample_training_sensing(
        dataclasses.replace(cfg, map_elites=dataclasses.replace(me, randomize_sensing=False)),
        4, np.random.default_rng(6))
    base = sensing_params(cfg, me.train_family, cfg.evaluation.degradation)
    for key, value in base.items():
        assert np.all(fixed[key] == value)
