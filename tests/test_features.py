"""o_t's LiDAR block: 5-degree sector minima of the valid rays, as Sec. 5.1 defines them."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.features import R_MAX_NORM, lidar_features, window_median


def _reference(ranges: np.ndarray, missing: np.ndarray, sectors: int):
    """Per robot and sector, in plain Python: least valid range / r_max in [0, 1]; 1 and
    flagged where nothing returned (every ray missing, or the only returns unbounded)."""
    b, r = ranges.shape
    width = r // sectors
    near, flag = np.zeros((b, sectors)), np.zeros((b, sectors))
    for i in range(b):
        for s in range(sectors):
            valid = [ranges[i, k] for k in range(s * width, (s + 1) * width)
                     if not missing[i, k]]
            if not valid or min(valid) == np.inf:
                near[i, s], flag[i, s] = 1.0, 1.0
            else:
                near[i, s] = min(max(min(valid) / R_MAX_NORM, 0.0), 1.0)
    return near, flag


@pytest.mark.parametrize("rays,sectors", [(180, 36), (360, 36), (36, 36), (180, 1)])
def test_lidar_features_pool_sectors(rays, sectors):
    rng = np.random.default_rng(rays + sectors)
    b = 9
    ranges = rng.uniform(0.05, 14.0, (b, rays))
    missing = rng.random((b, rays)) < 0.3
    missing[0] = True  # a robot that sees nothing
    missing[1, : rays // sectors] = True  # one blind sector
    ranges[2, 3] = 0.0
    ranges[3] = 10.0  # exactly r_max
    ranges[4, rays // 2] = np.inf  # an unbounded valid return
    near, flag = lidar_features(ranges, missing, sectors)
    want_near, want_flag = _reference(ranges, missing, sectors)
    assert near.tobytes() == want_near.tobytes()
    assert flag.tobytes() == want_flag.tobytes()
    assert flag[0].all() and flag[1, 0] == 1.0 and not flag[2:].all()
    assert near.dtype == flag.dtype == np.float64


def test_lidar_features_need_equal_sectors():
    with pytest.raises(ValueError, match="equal sectors"):
        lidar_features(np.ones((1, 10)), np.zeros((1, 10), dtype=bool), 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("window", [1, 3, 9])
def test_window_median_is_numpys_sliding_median(seed, window):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.0, 10.0, (7, 180))
    ranges[:, ::13] = np.round(ranges[:, ::13])  # ties
    ranges[1] = 2.5  # a constant row
    ranges[2, 40:60] = np.inf
    ranges[3, 100] = np.nan
    missing = rng.random(ranges.shape) < 0.15
    missing[4] = True
    missing[3, 100] = False
    r = np.where(missing, np.inf, ranges)
    h = window // 2
    padded = np.pad(r, ((0, 0), (h, h)), mode="edge")
    want = np.median(np.lib.stride_tricks.sliding_window_view(padded, window, axis=1), axis=2)
    got = window_median(ranges, missing, window)
    assert got.shape == want.shape
    assert np.isnan(got).sum() == window and np.isnan(want).sum() == window
    assert got.tobytes() == want.tobytes()


def test_window_median_needs_an_odd_window():
    with pytest.raises(ValueError, match="odd"):
        window_median(np.zeros((1, 5)), np.zeros((1, 5), dtype=bool), 4)
