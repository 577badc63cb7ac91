"""o_t's LiDAR block: 5-degree sector minima of the valid rays, as Sec. 5.1 defines them."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.features import R_MAX_NORM, lidar_features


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
