"""The compiled safety layer against the plain numpy definition, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.safety import OVERRIDES, SafetyLayer, escape_heading, forward_gap
from ucmesl_cli.sim.lidar import ray_angles

CFG = load_config("lab")


def reference_forward_gap(ranges, angles, length, width, margin):
    r = np.where(np.isfinite(ranges), ranges, np.inf)
    with np.errstate(invalid="ignore"):
        x = r * np.cos(angles)[None, :]
        y = r * np.abs(np.sin(angles))[None, :]
        ahead = (x > 0) & (y <= width / 2 + margin)
    return np.where(ahead, x - length / 2, np.inf).min(axis=1)


def reference_escape_heading(ranges, missing, angles, max_range, arc, window):
    r = np.where(missing | ~np.isfinite(ranges), max_range[:, None], ranges)
    cand = np.flatnonzero(np.abs(angles) <= arc + 1e-12)
    if cand.size == 0:
        return np.zeros(r.shape[0])
    inside = np.abs(angles[None, :] - angles[cand, None]) <= window + 1e-12
    score = np.where(inside[None, :, :], r[:, None, :], np.inf).min(axis=2)
    best = score.max(axis=1, keepdims=True)
    tie = score >= best - 1e-9
    turn = np.where(tie, np.abs(angles[cand])[None, :], np.inf)
    return angles[cand][np.argmin(turn, axis=1)]


class ReferenceLayer:
    """The layer as plain array code (the definition the kernel must equal)."""

    def __init__(self, safety, robot, angles):
        self.cfg, self.angles = safety, np.asarray(angles, dtype=np.float64)
        self.v_max, self.omega_max = float(robot.v_max), float(robot.omega_max)
        self.length, self.width = float(robot.length), float(robot.width)
        self.escape = None

    def apply(self, action, ranges, max_range, hazard, battery):
        c = self.cfg
        a = np.array(action, dtype=np.float64).reshape(-1, 2)
        v = np.clip(a[:, 0], 0.0, self.v_max)
        w = np.clip(a[:, 1], -self.omega_max, self.omega_max)
        raw_v, raw_w = v.copy(), w.copy()
        low = battery <= c.b_min
        frac = c.energy_speed_fraction
        v = np.where(low, np.minimum(v, frac * self.v_max), v)
        w = np.where(low, np.clip(w, -frac * self.omega_max, frac * self.omega_max), w)
        energy = low & ((v != raw_v) | (w != raw_w))
        capped = hazard >= c.h_scale
        cap = self.v_max * np.clip(1.0 - hazard, 0.0, 1.0)
        before = v.copy()
        v = np.where(capped, np.minimum(v, cap), v)
        hazard_cap = capped & (v < before)
        n = len(v)
        if self.escape is None:
            self.escape = np.zeros(n)
        stop = reference_forward_gap(ranges, self.angles, self.length, self.width,
                                     c.d_min) < c.d_min
        self.escape[~stop] = 0.0
        fresh = stop & (self.escape == 0.0)
        if fresh.any():
            idx = np.flatnonzero(fresh)
            r = ranges[idx]
            heading = reference_escape_heading(r, ~np.isfinite(r), self.angles, max_range[idx],
                                               c.escape_arc, c.escape_window)
            nearest = self.angles[np.argmin(r, axis=1)]
            away = np.where(nearest >= 0.0, -1.0, 1.0)
            ahead = np.abs(heading) <= c.escape_window
            self.escape[idx] = np.where(ahead, away, np.sign(heading))
        if stop.any():
            v[stop] = 0.0
            w[stop] = self.escape[stop] * c.omega_esc_max
        stop_flag = stop & ((v != raw_v) | (w != raw_w))
        return np.column_stack([v, w]), {"emergency_stop": stop_flag, "hazard_cap": hazard_cap,
                                         "energy_saving": energy}


def random_scans(rng, n, angles):
    """Scans with near walls, open sectors, inf, NaN, quantised ranges (ties) and zeros."""
    r = rng.choice([0.05, 0.2, 0.35, 0.5, 1.0, 3.0], size=(n, angles.size))
    r = np.where(rng.random(r.shape) < 0.5, r, rng.uniform(0.0, 6.0, r.shape))
    r[rng.random(r.shape) < 0.15] = np.inf
    r[rng.random(r.shape) < 0.01] = np.nan
    r[rng.random(r.shape) < 0.01] = 0.0
    whole = rng.random(n)
    r[whole < 0.1] = np.inf  # nothing in range
    r[(whole >= 0.1) & (whole < 0.2)] = 2.0  # every sector ties
    r[whole >= 0.6] += 1.0  # nothing close: stops begin and end from step to step
    return r


def random_actions(rng, n):
    a = rng.uniform(-1.5, 1.5, (n, 2))
    a[rng.random(n) < 0.1, 0] = -0.0
    a[rng.random(n) < 0.1, 1] = 0.0
    a[rng.random(n) < 0.05] = np.nan
    a[rng.random(n) < 0.05, 0] = np.inf
    return a


@pytest.mark.parametrize("n", [1, 2, 7, 32])
def test_the_layer_equals_its_array_definition_bit_for_bit(n):
    rng = np.random.default_rng(n)
    angles = ray_angles(CFG.lidar.n_rays, CFG.lidar.fov)
    layer = SafetyLayer(CFG.safety, CFG.robot, angles)
    ref = ReferenceLayer(CFG.safety, CFG.robot, angles)
    for _ in range(40):  # consecutive steps: committed escape turns carry over
        ranges = random_scans(rng, n, angles)
        max_range = rng.choice([4.0, 8.0], n)
        hazard = rng.choice([0.0, 0.3, 0.5, 0.9, 1.0, 1.7], n)
        battery = rng.choice([1.0, 0.5, CFG.safety.b_min, 0.05], n)
        action = random_actions(rng, n)
        want, want_flags = ref.apply(action, ranges, max_range, hazard, battery)
        got = layer.apply(action, ranges=ranges, max_range=max_range, hazard=hazard,
                          battery=battery)
        np.testing.assert_array_equal(got.action, want)
        np.testing.assert_array_equal(np.signbit(got.action), np.signbit(want))
        for k in OVERRIDES:
            np.testing.assert_array_equal(got.flags[k], want_flags[k])
        np.testing.assert_array_equal(layer.escape_direction, ref.escape)


def test_forward_gap_and_escape_heading_equal_their_array_definitions():
    rng = np.random.default_rng(5)
    for angles in (ray_angles(180, 2 * np.pi), ray_angles(180, np.pi), ray_angles(7, 0.3)):
        ranges = random_scans(rng, 64, angles)
        missing = rng.random(ranges.shape) < 0.1
        max_range = rng.choice([4.0, 8.0, np.nan], 64, p=[0.45, 0.45, 0.1])
        np.testing.assert_array_equal(forward_gap(ranges, angles, 0.6, 0.4, 0.2),
                                      reference_forward_gap(ranges, angles, 0.6, 0.4, 0.2))
        for arc, window in ((np.pi / 2, 0.2), (0.0, 0.0), (np.pi, 1.0), (-1.0, 0.2)):
            np.testing.assert_array_equal(
                escape_heading(ranges, missing, angles, max_range, arc, window),
                reference_escape_heading(ranges, missing, angles, max_range, arc, window))
