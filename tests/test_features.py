"""o_t's LiDAR block: 5-degree sector minima of the valid rays, as Sec. 5.1 defines them."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.features import (
    R_MAX_NORM,
    assemble_features,
    lidar_features,
    normalise_trace,
    window_median,
)
from ucmesl_cli.layout import OBS_DIM, OBS_SLICES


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


def _plain_features(ranges, missing, v_hist, w_hist, v_max_robot, omega_max, patch, h_local,
                    h_global, trace, h_sem, stats, est, flat, goal_angle, v_approach, battery,
                    comms, hazard):
    """o_t and g_t as the step assembled them with numpy before the fused kernel."""
    norm_trace = normalise_trace  # the documented definition (docs/observation.md)
    bearing = np.arctan2(stats[:, 3] - est[:, 1], stats[:, 2] - est[:, 0]) - est[:, 2]
    vic = np.column_stack([stats[:, 0], stats[:, 1], np.sin(bearing), np.cos(bearing)])
    vic[stats[:, 0] <= flat, 2:] = 0.0
    rel = goal_angle - est[:, 2]
    goal = np.column_stack([np.cos(rel), np.sin(rel)])
    goal[np.isnan(goal_angle) | (vic[:, 0] >= v_approach)] = 0.0
    odo = np.column_stack([v_hist[:, 0] / v_max_robot, w_hist[:, 0] / omega_max,
                           v_hist[:, 1] / v_max_robot, v_hist[:, 2] / v_max_robot,
                           w_hist[:, 1] / omega_max, w_hist[:, 2] / omega_max])
    obs = np.zeros((ranges.shape[0], OBS_DIM))
    lr, lm = lidar_features(ranges, missing)
    obs[:, OBS_SLICES["lidar_range"]] = lr
    obs[:, OBS_SLICES["lidar_missing"]] = lm
    obs[:, OBS_SLICES["odometry"]] = np.clip(odo, -1, 1)
    obs[:, OBS_SLICES["semantic_patch"]] = patch
    obs[:, OBS_SLICES["uncertainty"]] = np.stack(
        [h_local, h_global, norm_trace(trace), h_sem], axis=1)
    obs[:, OBS_SLICES["victim"]] = np.column_stack([vic[:, 0], vic[:, 1], vic[:, 2:4]])
    obs[:, OBS_SLICES["resource"]] = np.stack([battery, comms], axis=1)
    obs[:, OBS_SLICES["goal"]] = goal
    g = np.clip(np.stack([h_local, h_global, h_sem, norm_trace(trace), hazard, vic[:, 0],
                          battery, comms], axis=1).astype(np.float64), 0.0, 1.0)
    return obs, g


@pytest.mark.parametrize("b", [1, 2, 13])
def test_assemble_features_is_the_numpy_assembly(b):
    rng = np.random.default_rng(b)
    ranges = rng.uniform(0.0, 14.0, (b, 180))
    missing = rng.random((b, 180)) < 0.2
    ranges[0, :5] = np.inf
    missing[-1, 10:15] = True
    v_hist = rng.normal(0.0, 0.6, (b, 3))
    w_hist = rng.normal(0.0, 1.5, (b, 3))
    v_hist[0, 0], w_hist[0, 1] = 5.0, -0.0  # beyond v_max (clipped), a signed zero
    patch = rng.random((b, 42)).astype(np.float32)
    h_local, h_global, h_sem = rng.random(b), rng.random(b), rng.random(b)
    h_local[0] = 1.0 + 1e-12  # clipped in g_t only
    trace = rng.choice([0.0, 1e-4, 0.005, 0.3, 1.0, 7.0, np.nan, np.inf], b)
    prior = 0.05
    flat = prior * (1 + 1e-9)
    stats = np.column_stack([rng.choice([prior, flat, 0.3, 0.7, 0.9], b), rng.random(b),
                             rng.uniform(0, 10, b), rng.uniform(0, 10, b)])
    est = np.column_stack([rng.uniform(0, 10, b), rng.uniform(0, 10, b),
                           rng.uniform(-np.pi, np.pi, b)])
    stats[0, 2:] = est[0, :2]  # the peak under the robot
    goal_angle = rng.uniform(-4.0, 4.0, b)
    goal_angle[rng.random(b) < 0.3] = np.nan
    battery, comms, hazard = rng.random(b), rng.integers(0, 2, b) * 1.0, rng.random(b) * 1.2
    got = assemble_features(
        ranges=ranges, missing=missing, v_hist=v_hist, w_hist=w_hist, v_max_robot=0.5,
        omega_max=1.2, semantic_patch=patch, h_local=h_local, h_global=h_global, trace=trace,
        h_sem=h_sem, victim_stats=stats,
        victim_bearing=np.arctan2(stats[:, 3] - est[:, 1], stats[:, 2] - est[:, 0]) - est[:, 2],
        victim_flat=flat, goal_angle=goal_angle, goal_rel=goal_angle - est[:, 2],
        v_approach=0.7, battery=battery, comms=comms, hazard=hazard)
    want = _plain_features(ranges, missing, v_hist, w_hist, 0.5, 1.2, patch, h_local, h_global,
                           trace, h_sem, stats, est, flat, goal_angle, 0.7, battery, comms,
                           hazard)
    for a, w in zip(got, want, strict=True):
        assert a.shape == w.shape and a.dtype == w.dtype
        np.testing.assert_array_equal(a, w)
        assert a.tobytes() == w.tobytes()  # signed zeros and NaN too


def _median_per_ray(ranges: np.ndarray, missing: np.ndarray, window: int) -> np.ndarray:
    """The per-ray rule in plain Python: a window of 9 away from the ends whose 9-term sum
    (left to right) is not NaN takes Paeth's compare-exchange network, every other window
    an insertion sort (NaN if it holds one)."""
    def cx(a, b):
        return (a, b) if a <= b else (b, a)

    def net9(p):
        p = list(p)
        for i, j in ((1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8),
                     (0, 3), (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4),
                     (4, 2)):
            p[i], p[j] = cx(p[i], p[j])
        return p[4]

    b, r = ranges.shape
    h = window // 2
    out = np.empty((b, r))
    for i in range(b):
        v = [np.inf if missing[i, q] else float(ranges[i, q]) for q in range(r)]
        for k in range(r):
            if window == 9 and h <= k < r - h:
                win = v[k - 4:k + 5]
                total = win[0]
                for x in win[1:]:
                    total = total + x
                if total == total:
                    out[i, k] = net9(win)
                    continue
            buf = []
            for j in range(window):
                x = v[min(max(k - h + j, 0), r - 1)]
                m = len(buf)
                buf.append(x)
                while m > 0 and buf[m - 1] > x:
                    buf[m] = buf[m - 1]
                    m -= 1
                buf[m] = x
            out[i, k] = np.nan if any(x != x for x in buf) else buf[h]
    return out


@pytest.mark.parametrize("window", [1, 3, 9])
@pytest.mark.parametrize("n_rays", [1, 5, 9, 10, 180])
def test_window_median_is_the_per_ray_rule_bit_for_bit(window, n_rays):
    rng = np.random.default_rng(10 * window + n_rays)
    b = 9
    ranges = rng.uniform(0.0, 10.0, (b, n_rays))
    ranges[:, ::3] = np.round(ranges[:, ::3])  # ties
    ranges[0, ::2] = -0.0  # signed zeros tie with 0.0
    ranges[0, 1::2] = 0.0
    ranges[1, ::4] = np.inf
    ranges[2, n_rays // 2] = np.nan
    ranges[3, ::5] = -np.inf  # both infinities in one window: a NaN sum
    ranges[3, 1::5] = np.inf
    ranges[4] = rng.choice([-1e308, 1e308, 1.0], size=n_rays)  # sums that overflow
    ranges[5, 0] = -1e300  # exactly at the network's floor
    missing = rng.random(ranges.shape) < 0.2
    missing[6] = True
    missing[7] = False
    want = _median_per_ray(ranges, missing, window)
    got = window_median(ranges, missing, window)
    assert got.tobytes() == want.tobytes()
    rows = np.array([b - 1, 2, 5])
    out = np.full((b, n_rays), -7.0)
    part = window_median(ranges, missing, window, rows=rows, out=out)
    keep = np.setdiff1d(np.arange(b), rows)
    assert part[rows].tobytes() == want[rows].tobytes()
    assert (part[keep] == -7.0).all()
    one = window_median(ranges[5:6], missing[5:6], window)
    assert one.tobytes() == want[5:6].tobytes()
