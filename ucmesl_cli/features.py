"""The skill observation o_t (Sec. 5.1) and the mission state g_t (Sec. 5.4.1), batched.

Both are assembled from the robot's belief only. The layout (sizes, order, names) lives in
``ucmesl_cli/layout.py`` and ``docs/observation.md``; this module fills it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numba import njit

from ucmesl_cli.layout import G_DIM, G_INDEX, OBS_DIM, OBS_GROUPS, OBS_SLICES
from ucmesl_cli.rowsel import selected_rows

LIDAR_SECTORS = OBS_SLICES["lidar_range"].stop - OBS_SLICES["lidar_range"].start
R_MAX_NORM = 10.0
"""r_max normalising every LiDAR feature, whatever the family's range (Sec. 5.1)."""
TRACE_RANGE = (0.005, 1.0)
"""Tr(Sigma_pp) in m^2 mapped to 0 and 1 on a log scale (ours; Sec. 5.4.1 normalisation):
chosen from the measured spread of Tr(Sigma_pp) across families and degradation levels
(``benchmarks/probe_mission.py``, ``docs/observation.md``)."""


def lidar_features(ranges: np.ndarray, missing: np.ndarray,
                   sectors: int = LIDAR_SECTORS) -> tuple[np.ndarray, np.ndarray]:
    """Pool R rays into ``sectors`` equal sectors (Sec. 5.1: 5 deg over the 180 deg FOV).

    Args:
        ranges: (B, R) measured ranges in m.
        missing: (B, R) bool dropout mask.
        sectors: number of sectors; R must be a multiple of it.

    Returns:
        (B, sectors) min valid range / r_max clipped to [0, 1] (1 where nothing returned),
        and (B, sectors) 1.0 where every ray of the sector is missing.
    """
    b, r = ranges.shape
    if r % sectors:
        raise ValueError(f"{r} rays do not pool into {sectors} equal sectors")
    near = np.empty((b, sectors))
    all_missing = np.empty((b, sectors))
    _pool_sectors(np.ascontiguousarray(ranges, dtype=np.float64),
                  np.ascontiguousarray(missing, dtype=np.bool_), near, all_missing)
    return near, all_missing


def window_median(ranges: np.ndarray, missing: np.ndarray, window: int, *,
                  rows: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """(B, R) each ray's range (inf where ``missing``) replaced by the median over the
    ``window`` (odd) rays centred on it, edge rays repeated: numpy's
    ``np.median(sliding_window_view(np.pad(r, mode="edge")), axis=2)``, value for value
    (NaN where a window holds one), in one compiled pass.

    With ``rows`` (indices) only those scans are filtered, into ``out`` (B, R) float64,
    whose other rows are kept."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be odd and positive, got {window}")
    which, out = selected_rows(ranges.shape[0], rows, out, ranges.shape, np.float64,
                               "window_median")
    _window_median(np.ascontiguousarray(ranges, dtype=np.float64),
                   np.ascontiguousarray(missing, dtype=np.bool_), window, which, out)
    return out


@njit(cache=True, inline="always")
def _cx(a, b):  # pragma: no cover
    return (a, b) if a <= b else (b, a)


@njit(cache=True, inline="always")
def _median9(p0, p1, p2, p3, p4, p5, p6, p7, p8):  # pragma: no cover
    """The median of 9 NaN-free values: Paeth's compare-exchange network (``opt_med9``)."""
    p1, p2 = _cx(p1, p2)
    p4, p5 = _cx(p4, p5)
    p7, p8 = _cx(p7, p8)
    p0, p1 = _cx(p0, p1)
    p3, p4 = _cx(p3, p4)
    p6, p7 = _cx(p6, p7)
    p1, p2 = _cx(p1, p2)
    p4, p5 = _cx(p4, p5)
    p7, p8 = _cx(p7, p8)
    p0, p3 = _cx(p0, p3)
    p5, p8 = _cx(p5, p8)
    p4, p7 = _cx(p4, p7)
    p3, p6 = _cx(p3, p6)
    p1, p4 = _cx(p1, p4)
    p2, p5 = _cx(p2, p5)
    p4, p7 = _cx(p4, p7)
    p4, p2 = _cx(p4, p2)
    p6, p4 = _cx(p6, p4)
    p4, p2 = _cx(p4, p2)
    return p4


@njit(cache=True, inline="always")
def _ray(ranges, missing, i, q):  # pragma: no cover
    return np.inf if missing[i, q] else ranges[i, q]


@njit(cache=True)
def _window_median(ranges, missing, window, rows, out):  # pragma: no cover
    r = ranges.shape[1]
    h = window // 2
    buf = np.empty(window)
    for row in range(rows.size):
        i = rows[row]
        for k in range(r):
            if window == 9 and h <= k < r - h:
                p0, p1, p2 = (_ray(ranges, missing, i, k - 4), _ray(ranges, missing, i, k - 3),
                              _ray(ranges, missing, i, k - 2))
                p3, p4, p5 = (_ray(ranges, missing, i, k - 1), _ray(ranges, missing, i, k),
                              _ray(ranges, missing, i, k + 1))
                p6, p7, p8 = (_ray(ranges, missing, i, k + 2), _ray(ranges, missing, i, k + 3),
                              _ray(ranges, missing, i, k + 4))
                total = p0 + p1 + p2 + p3 + p4 + p5 + p6 + p7 + p8
                if total == total:  # no NaN (else the general path below)
                    out[i, k] = _median9(p0, p1, p2, p3, p4, p5, p6, p7, p8)
                    continue
            nan = False
            for j in range(window):
                q = min(max(k - h + j, 0), r - 1)
                v = np.inf if missing[i, q] else ranges[i, q]
                if v != v:
                    nan = True
                # Insertion sort of the window so far.
                m = j
                while m > 0 and buf[m - 1] > v:
                    buf[m] = buf[m - 1]
                    m -= 1
                buf[m] = v
            out[i, k] = np.nan if nan else buf[h]


@njit(cache=True)
def _pool_sectors(ranges, missing, near_out, missing_out):  # pragma: no cover
    """:func:`lidar_features` in one pass, with numpy's semantics: the sector minimum over
    non-missing rays (inf if none; NaN propagates), inf -> 1 and flagged, then
    np.clip's maximum/minimum (``a >= b or isnan(a) ? a : b``)."""
    b, r = ranges.shape
    sectors = near_out.shape[1]
    width = r // sectors
    for i in range(b):
        for s in range(sectors):
            near = np.inf
            for k in range(s * width, (s + 1) * width):
                if not missing[i, k]:
                    v = ranges[i, k]
                    if not v >= near:  # v < near, or v is NaN
                        near = v
                        if np.isnan(v):
                            break
            if np.isinf(near):
                missing_out[i, s] = 1.0
                x = R_MAX_NORM / R_MAX_NORM
            else:
                missing_out[i, s] = 0.0
                x = near / R_MAX_NORM
            x = x if (x >= 0.0 or np.isnan(x)) else 0.0
            near_out[i, s] = x if (x <= 1.0 or np.isnan(x)) else 1.0


def normalise_trace(trace: np.ndarray) -> np.ndarray:
    """Map Tr(Sigma_pp) >= 0 into [0, 1]: log10 between the ends of ``TRACE_RANGE``, clipped.

    Pose uncertainty spans orders of magnitude (a clean rubble run to a drifting flood run),
    so a log scale keeps both ends apart.
    """
    lo, hi = TRACE_RANGE
    t = np.maximum(np.asarray(trace, dtype=np.float64), lo)
    return np.clip(np.log(t / lo) / np.log(hi / lo), 0.0, 1.0)


def build_observation(*, ranges: np.ndarray, missing: np.ndarray, odometry: np.ndarray,
                      semantic_patch: np.ndarray, h_local: np.ndarray, h_global: np.ndarray,
                      trace: np.ndarray, h_sem: np.ndarray, v_max: np.ndarray,
                      v_mean: np.ndarray, v_direction: np.ndarray, battery: np.ndarray,
                      comms: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Assemble o_t for B robots.

    Args:
        ranges, missing: (B, R) LiDAR scan.
        odometry: (B, 6) already normalised: v, omega, v_{t-1}, v_{t-2}, omega_{t-1}, omega_{t-2}.
        semantic_patch: (B, 42) the 6 x 7 local patch.
        h_local, h_global, h_sem: (B,) entropies in [0, 1].
        trace: (B,) Tr(Sigma_pp) in m^2 (normalised here).
        v_max, v_mean: (B,) victim likelihood features.
        v_direction: (B, 2) sin, cos of the bearing to the local peak.
        battery, comms: (B,) resource state.
        goal: (B, 2) robot-frame goal direction.

    Returns:
        (B, OBS_DIM) float64.
    """
    n = ranges.shape[0]
    obs = np.zeros((n, OBS_DIM))
    lr, lm = lidar_features(ranges, missing)
    obs[:, OBS_SLICES["lidar_range"]] = lr
    obs[:, OBS_SLICES["lidar_missing"]] = lm
    obs[:, OBS_SLICES["odometry"]] = odometry
    obs[:, OBS_SLICES["semantic_patch"]] = semantic_patch
    obs[:, OBS_SLICES["uncertainty"]] = np.stack(
        [h_local, h_global, normalise_trace(trace), h_sem], axis=1)
    obs[:, OBS_SLICES["victim"]] = np.column_stack([v_max, v_mean, v_direction])
    obs[:, OBS_SLICES["resource"]] = np.stack([battery, comms], axis=1)
    obs[:, OBS_SLICES["goal"]] = goal
    return obs


def build_mission_state(*, h_local: np.ndarray, h_global: np.ndarray, h_sem: np.ndarray,
                        trace: np.ndarray, hazard: np.ndarray, v_max: np.ndarray,
                        battery: np.ndarray, comms: np.ndarray) -> np.ndarray:
    """Assemble g_t (Sec. 5.4.1) for B robots: (B, 8), every entry in [0, 1]."""
    g = np.stack([h_local, h_global, h_sem, normalise_trace(trace), hazard, v_max, battery,
                  comms], axis=1).astype(np.float64)
    assert g.shape[1] == G_DIM
    return np.clip(g, 0.0, 1.0)


def blank_groups(obs: np.ndarray, g: np.ndarray, groups: Iterable[str]) -> None:
    """Zero the named ablation groups (Table 3) in place in o_t (B, OBS_DIM) and g_t (B, 8)."""
    for name in groups:
        if name not in OBS_GROUPS:
            raise ValueError(f"unknown feature group {name!r}; choose from {sorted(OBS_GROUPS)}")
        spec = OBS_GROUPS[name]
        for part, sub in spec["obs"]:
            sl = OBS_SLICES[part]
            if sub is None:
                obs[:, sl] = 0.0
            else:
                obs[:, [sl.start + i for i in sub]] = 0.0
        for key in spec["g"]:
            g[:, G_INDEX[key]] = 0.0


def odometry_history(v_hist: np.ndarray, w_hist: np.ndarray, v_max: float,
                     omega_max: float) -> np.ndarray:
    """The 6 odometry entries from (B, 3) histories [t, t-1, t-2] of v and omega."""
    return np.column_stack([v_hist[:, 0] / v_max, w_hist[:, 0] / omega_max,
                            v_hist[:, 1] / v_max, v_hist[:, 2] / v_max,
                            w_hist[:, 1] / omega_max, w_hist[:, 2] / omega_max])
