"""The skill observation o_t (Sec. 5.1) and the mission state g_t (Sec. 5.4.1), batched.

Both are assembled from the robot's belief only. The layout (sizes, order, names) lives in
``ucmesl_cli/layout.py`` and ``docs/observation.md``; this module fills it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ucmesl_cli._jit import njit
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


def window_median_capped(ranges: np.ndarray, missing: np.ndarray, window: int,
                         rows: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """(B, R) ``np.minimum(window_median(ranges, missing, window, rows=rows, out=inf),
    cap[:, None])``, the same floats, in one compiled pass: the scans of ``rows``
    (indices, or a (B,) bool mask) filtered and capped at their row's ``cap`` (B,), every
    other row ``cap``."""
    rows = np.asarray(rows)
    if rows.dtype == np.bool_:
        rows = np.flatnonzero(rows)
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be odd and positive, got {window}")
    out = np.empty(ranges.shape, dtype=np.float64)
    _window_median_capped(np.ascontiguousarray(ranges, dtype=np.float64),
                          np.ascontiguousarray(missing, dtype=np.bool_), window,
                          np.ascontiguousarray(rows, dtype=np.int64).reshape(-1),
                          np.ascontiguousarray(cap, dtype=np.float64), out)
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


NETWORK_FLOOR = -1e300
"""A scan whose values all lie at or above this (and are not NaN) takes the 9-ray network at
every interior ray: no sum of 9 of its values is NaN (ours; see :func:`_window_median`)."""


@njit(cache=True, inline="always")
def _median_at(v, k, window, buf):  # pragma: no cover
    """The median of the ``window`` rays centred on ray k of scan ``v``, edge rays repeated:
    the 9-ray network where the window's 9-term sum is not NaN, else the insertion sort
    (NaN if the window holds one)."""
    r = v.size
    h = window // 2
    if window == 9 and h <= k < r - h:
        p0, p1, p2 = v[k - 4], v[k - 3], v[k - 2]
        p3, p4, p5 = v[k - 1], v[k], v[k + 1]
        p6, p7, p8 = v[k + 2], v[k + 3], v[k + 4]
        total = p0 + p1 + p2 + p3 + p4 + p5 + p6 + p7 + p8
        if total == total:  # no NaN (else the general path below)
            return _median9(p0, p1, p2, p3, p4, p5, p6, p7, p8)
    nan = False
    for j in range(window):
        x = v[min(max(k - h + j, 0), r - 1)]
        if x != x:
            nan = True
        # Insertion sort of the window so far.
        m = j
        while m > 0 and buf[m - 1] > x:
            buf[m] = buf[m - 1]
            m -= 1
        buf[m] = x
    return np.nan if nan else buf[h]


@njit(cache=True)
def _window_median(ranges, missing, window, rows, out):  # pragma: no cover
    """Each scan is read once into a buffer (inf where missing), then every ray takes
    :func:`_median_at`. A scan free of NaN whose values all lie at or above
    ``NETWORK_FLOOR`` has no window whose 9-term sum is NaN (a running sum of 9 values
    >= -9e300 cannot reach -inf, so it is NaN only with a NaN or both infinities), so its
    interior rays take the network in one branch-free loop, which the compiler vectorises
    across rays; only its 4 rays at each end go through :func:`_median_at`."""
    r = ranges.shape[1]
    h = window // 2
    buf = np.empty(window)
    v = np.empty(r)
    for row in range(rows.size):
        i = rows[row]
        fast = window == 9 and r > 2 * h
        for q in range(r):
            x = np.inf if missing[i, q] else ranges[i, q]
            v[q] = x
            fast &= x >= NETWORK_FLOOR  # False for NaN
        if fast:
            o = out[i]
            # Indexed from the window's first ray (never negative, so no wraparound test).
            for j in range(r - 8):
                o[j + 4] = _median9(v[j], v[j + 1], v[j + 2], v[j + 3], v[j + 4], v[j + 5],
                                    v[j + 6], v[j + 7], v[j + 8])
            for k in range(h):
                out[i, k] = _median_at(v, k, window, buf)
                out[i, r - 1 - k] = _median_at(v, r - 1 - k, window, buf)
        else:
            for k in range(r):
                out[i, k] = _median_at(v, k, window, buf)


@njit(cache=True)
def _window_median_capped(ranges, missing, window, rows, cap, out):  # pragma: no cover
    """:func:`window_median_capped`: every row ``cap`` (numpy's minimum of inf and it), the
    medians of ``rows``, then numpy's minimum with the cap (``a < c or isnan(a)``: a,
    else c)."""
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[b, k] = cap[b]
    _window_median(ranges, missing, window, rows, out)
    for row in range(rows.size):
        i = rows[row]
        c = cap[i]
        for k in range(out.shape[1]):
            a = out[i, k]
            out[i, k] = a if (a < c or a != a) else c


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


_TRACE_SPAN = float(np.log(TRACE_RANGE[1] / TRACE_RANGE[0]))
"""The denominator of :func:`normalise_trace`, as numpy's ``log`` gives it."""


def assemble_features(*, ranges: np.ndarray, missing: np.ndarray, v_hist: np.ndarray,
                      w_hist: np.ndarray, v_max_robot: float, omega_max: float,
                      semantic_patch: np.ndarray, h_local: np.ndarray, h_global: np.ndarray,
                      trace: np.ndarray, h_sem: np.ndarray, victim_stats: np.ndarray,
                      victim_bearing: np.ndarray, victim_flat: float, goal_angle: np.ndarray,
                      goal_rel: np.ndarray, v_approach: float, battery: np.ndarray,
                      comms: np.ndarray, hazard: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """o_t (B, OBS_DIM) and g_t (B, 8) for B robots in one compiled pass (Sec. 5.1, 5.4.1).

    The transcendental parts (the log of the pose trace, sines and cosines of the victim
    and goal bearings) are numpy's, computed here on (B,) arrays; the kernel only pools,
    scales, masks and clips, so every entry is the float the plain numpy assembly gives.

    Args:
        ranges, missing: (B, R) LiDAR scan.
        v_hist, w_hist: (B, 3) odometry speeds [t, t-1, t-2] in m/s and rad/s.
        v_max_robot, omega_max: the robot's speed limits that scale them.
        semantic_patch: (B, 42) the 6 x 7 local patch.
        h_local, h_global, h_sem: (B,) entropies in [0, 1].
        trace: (B,) Tr(Sigma_pp) in m^2 (normalised here, :func:`normalise_trace`).
        victim_stats: (B, 4) v_max, local mean, peak x, peak y.
        victim_bearing: (B,) robot-frame bearing to the peak in rad.
        victim_flat: the bearing reads (0, 0) where v_max is at most this.
        goal_angle: (B,) world-frame goal heading, NaN where there is none.
        goal_rel: (B,) that heading in the robot frame.
        v_approach: the goal reads (0, 0) where v_max reaches this (Sec. 5.4.4).
        battery, comms, hazard: (B,) resource state and h_t.

    Returns:
        o_t (B, OBS_DIM) and g_t (B, G_DIM), float64.
    """
    b, r = ranges.shape
    if r % LIDAR_SECTORS:
        raise ValueError(f"{r} rays do not pool into {LIDAR_SECTORS} equal sectors")
    lo = TRACE_RANGE[0]
    log_trace = np.log(np.maximum(np.asarray(trace, dtype=np.float64), lo) / lo)
    obs = np.empty((b, OBS_DIM))
    g = np.empty((b, G_DIM))
    _assemble(np.ascontiguousarray(ranges, dtype=np.float64),
              np.ascontiguousarray(missing, dtype=np.bool_), v_hist, w_hist,
              float(v_max_robot), float(omega_max), semantic_patch, h_local, h_global,
              log_trace, _TRACE_SPAN, h_sem, victim_stats, np.sin(victim_bearing),
              np.cos(victim_bearing), float(victim_flat), goal_angle, np.cos(goal_rel),
              np.sin(goal_rel), float(v_approach), battery, comms, hazard, obs, g)
    return obs, g


_S_RANGE = OBS_SLICES["lidar_range"].start
_S_MISSING = OBS_SLICES["lidar_missing"].start
_S_ODO = OBS_SLICES["odometry"].start
_S_PATCH = OBS_SLICES["semantic_patch"].start
_N_PATCH = OBS_SLICES["semantic_patch"].stop - _S_PATCH
_S_UNC = OBS_SLICES["uncertainty"].start
_S_VICTIM = OBS_SLICES["victim"].start
_S_RESOURCE = OBS_SLICES["resource"].start
_S_GOAL = OBS_SLICES["goal"].start


@njit(cache=True, inline="always")
def _clip(x, lo, hi):  # pragma: no cover
    """np.clip of one float: NaN stays NaN, and a value equal to a bound is kept."""
    x = x if (x >= lo or np.isnan(x)) else lo
    return x if (x <= hi or np.isnan(x)) else hi


@njit(cache=True)
def _assemble(ranges, missing, v_hist, w_hist, v_max, omega_max, patch, h_local, h_global,
              log_trace, trace_span, h_sem, stats, bear_sin, bear_cos, flat, goal_angle,
              goal_cos, goal_sin, v_approach, battery, comms, hazard, obs,
              g):  # pragma: no cover
    """:func:`assemble_features` after numpy's transcendentals."""
    b = ranges.shape[0]
    sectors = _S_MISSING - _S_RANGE
    _pool_sectors(ranges, missing, obs[:, _S_RANGE:_S_MISSING],
                  obs[:, _S_MISSING:_S_MISSING + sectors])
    for i in range(b):
        o = obs[i]
        o[_S_ODO] = _clip(v_hist[i, 0] / v_max, -1.0, 1.0)
        o[_S_ODO + 1] = _clip(w_hist[i, 0] / omega_max, -1.0, 1.0)
        o[_S_ODO + 2] = _clip(v_hist[i, 1] / v_max, -1.0, 1.0)
        o[_S_ODO + 3] = _clip(v_hist[i, 2] / v_max, -1.0, 1.0)
        o[_S_ODO + 4] = _clip(w_hist[i, 1] / omega_max, -1.0, 1.0)
        o[_S_ODO + 5] = _clip(w_hist[i, 2] / omega_max, -1.0, 1.0)
        for k in range(_N_PATCH):
            o[_S_PATCH + k] = patch[i, k]
        trace_n = _clip(log_trace[i] / trace_span, 0.0, 1.0)
        o[_S_UNC] = h_local[i]
        o[_S_UNC + 1] = h_global[i]
        o[_S_UNC + 2] = trace_n
        o[_S_UNC + 3] = h_sem[i]
        v_peak = stats[i, 0]
        o[_S_VICTIM] = v_peak
        o[_S_VICTIM + 1] = stats[i, 1]
        if v_peak <= flat:
            o[_S_VICTIM + 2] = 0.0
            o[_S_VICTIM + 3] = 0.0
        else:
            o[_S_VICTIM + 2] = bear_sin[i]
            o[_S_VICTIM + 3] = bear_cos[i]
        o[_S_RESOURCE] = battery[i]
        o[_S_RESOURCE + 1] = comms[i]
        if np.isnan(goal_angle[i]) or v_peak >= v_approach:
            o[_S_GOAL] = 0.0
            o[_S_GOAL + 1] = 0.0
        else:
            o[_S_GOAL] = goal_cos[i]
            o[_S_GOAL + 1] = goal_sin[i]
        gi = g[i]
        gi[0] = _clip(h_local[i], 0.0, 1.0)
        gi[1] = _clip(h_global[i], 0.0, 1.0)
        gi[2] = _clip(h_sem[i], 0.0, 1.0)
        gi[3] = trace_n
        gi[4] = _clip(hazard[i], 0.0, 1.0)
        gi[5] = _clip(v_peak, 0.0, 1.0)
        gi[6] = _clip(battery[i], 0.0, 1.0)
        gi[7] = _clip(comms[i], 0.0, 1.0)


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

