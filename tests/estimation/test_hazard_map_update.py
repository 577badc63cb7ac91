"""The compiled hazard map update against its array definition, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ucmesl_cli.config import Config
from ucmesl_cli.estimation.hazard_map import (
    GAS_MAX_SAMPLES,
    GAS_MERGE_RADIUS,
    GAS_SAMPLE_SPACING,
    GAS_SURPRISE,
    KRIGE_PERIOD,
    THERMAL_MEMORY,
    WATER_RADIUS,
    HazardMap,
)

STATE = ("thermal", "gas", "water", "_thermal_n", "_gas_seen", "_water_n", "_haz", "_bare",
         "samples", "n_samples", "_next", "_last_sample", "_last_krige", "_dirty")


def _noisy_or(t, g, w, weight):
    return 1.0 - ((1.0 - t) * (1.0 - g) * (1.0 - weight * w))


def reference_update(hm, est_poses, thermal_points, gas, water, t, active):
    """HazardMap.update as the per-stage array and loop code it replaces."""
    poses = np.asarray(est_poses, dtype=np.float64)
    pts = np.asarray(thermal_points, dtype=np.float64)
    res, weight = hm.res, hm.water_weight
    for b in np.flatnonzero(active):  # thermal projection, every row first
        c, s = math.cos(poses[b, 2]), math.sin(poses[b, 2])
        for px, py, val in pts[b]:
            if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(val)):
                continue
            if px * px + py * py > hm.thermal_range * hm.thermal_range:
                continue
            wx = poses[b, 0] + c * px - s * py
            wy = poses[b, 1] + s * px + c * py
            ix, iy = math.floor(wx / res), math.floor(wy / res)
            if ix < 0 or iy < 0 or ix >= hm.shapes[b, 1] or iy >= hm.shapes[b, 0]:
                continue
            n_old, old = hm._thermal_n[b, iy, ix], hm.thermal[b, iy, ix]
            nc = min(n_old + 1, THERMAL_MEMORY)
            hm._thermal_n[b, iy, ix] = nc
            v = old + (min(max(val, 0.0), 1.0) - old) / nc
            hm.thermal[b, iy, ix] = v
            if n_old == 0 or v != old:
                g, w = ((0.0, 0.0) if hm._bare[b]
                        else (hm.gas[b, iy, ix], hm.water[b, iy, ix]))
                hm._haz[b, iy, ix] = _noisy_or(v, g, w, weight)
    level = np.clip(np.asarray(water, dtype=np.float64) / hm.water_depth, 0.0, 1.0)
    for b in np.flatnonzero(active):  # water splat
        x, y, r = poses[b, 0], poses[b, 1], WATER_RADIUS
        for iy in range(max(int((y - r) / res), 0), min(int((y + r) / res) + 1, hm.shapes[b, 0])):
            for ix in range(max(int((x - r) / res), 0),
                            min(int((x + r) / res) + 1, hm.shapes[b, 1])):
                if ((ix + 0.5) * res - x) ** 2 + ((iy + 0.5) * res - y) ** 2 > r * r:
                    continue
                n_old, old = hm._water_n[b, iy, ix], hm.water[b, iy, ix]
                nc = min(n_old + 1, THERMAL_MEMORY)
                hm._water_n[b, iy, ix] = nc
                w = old + (level[b] - old) / nc
                hm.water[b, iy, ix] = w
                if w != 0.0:
                    hm._bare[b] = False
                if n_old == 0 or w != old:
                    hm._haz[b, iy, ix] = _noisy_or(hm.thermal[b, iy, ix], hm.gas[b, iy, ix], w,
                                                   weight)
    moved = np.hypot(*(poses[:, :2] - hm._last_sample).T)
    for b in np.flatnonzero(active & (moved >= GAS_SAMPLE_SPACING)):  # gas samples
        x, y = poses[b, :2]
        m = hm.n_samples[b]
        d = np.hypot(hm.samples[b, :m, 0] - x, hm.samples[b, :m, 1] - y)
        if m and d.min() < GAS_MERGE_RADIUS:
            slot = int(np.argmin(d))
        elif m < GAS_MAX_SAMPLES:
            slot = m
            hm.n_samples[b] = m + 1
        else:
            slot = int(hm._next[b])
            hm._next[b] = (slot + 1) % GAS_MAX_SAMPLES
        hm.samples[b, slot] = (x, y, gas[b])
        hm._last_sample[b] = (x, y)
        hm._dirty[b] = True
        ix = min(max(int(x / res), 0), hm.shapes[b, 1] - 1)
        iy = min(max(int(y / res), 0), hm.shapes[b, 0] - 1)
        if abs(hm.gas[b, iy, ix] - gas[b]) > GAS_SURPRISE:
            hm._last_krige[b] = -np.inf
    clock = np.broadcast_to(np.asarray(t, dtype=np.float64), (hm.n,))
    due = active & hm._dirty & (clock - hm._last_krige >= KRIGE_PERIOD)
    for b in np.flatnonzero(due):
        hm._krige(int(b), poses[b])
        hm._last_krige[b] = clock[b]


@pytest.mark.parametrize("n", [1, 5])
def test_the_update_equals_its_array_definition_bit_for_bit(n):
    rng = np.random.default_rng(n)
    cfg = Config()
    sizes = rng.uniform(8.0, 12.0, (n, 2))
    got, want = HazardMap(n, sizes, cfg), HazardMap(n, sizes, cfg)
    pos = rng.uniform(0.5, 3.5, (n, 2))
    clock = np.zeros(n)
    kriged = 0
    for step in range(150):
        # Small steps and jumps (a gas sample on most), some robots off the map.
        pos += rng.normal(0.0, 0.6, (n, 2))
        jump = rng.random(n) < 0.5
        pos[jump] = rng.uniform(0.0, 8.0, (int(jump.sum()), 2))
        if step % 37 == 5:
            pos[0] = [-0.3, 8.0]
        poses = np.column_stack([pos, rng.uniform(-4.0, 4.0, n)])
        points = np.column_stack([rng.uniform(-5.0, 5.0, (n * 9, 2)),
                                  rng.choice([-0.2, 0.0, 0.3, 0.7, 1.4], n * 9)]).reshape(n, 9, 3)
        points[rng.random((n, 9)) < 0.2] = np.nan
        gas = rng.choice([0.0, 0.01, 0.08, 0.3, 0.6], n)
        water = rng.choice([-0.1, -0.0, 0.0, 0.05, 0.2, 5.0], n)
        if step == 77:
            water[0] = np.nan
        clock += rng.choice([0.0, 0.5, 2.0], n)
        t = float(clock[0]) if step % 9 == 0 else clock.copy()
        active = rng.random(n) < 0.85
        got.update(poses, points, gas, water, t, active)
        reference_update(want, poses, points, gas, water, t, active)
        for name in STATE:
            a, b = getattr(got, name), getattr(want, name)
            np.testing.assert_array_equal(a, b, err_msg=name)
            if a.dtype.kind == "f":
                np.testing.assert_array_equal(np.signbit(a), np.signbit(b), err_msg=name)
        assert got.krige_calls == want.krige_calls
        kriged = got.krige_calls
    assert kriged > 0 and got.n_samples.max() == GAS_MAX_SAMPLES and not got._bare.all()
