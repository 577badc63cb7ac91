"""The safety layer (Eq. 17-18, App. A.3) on hand-built scans."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.runtime.safety import SafetyLayer, escape_heading
from ucmesl_cli.sim.lidar import ray_angles

CFG = load_config("paper")
ANGLES = ray_angles(180, np.pi)


def layer() -> SafetyLayer:
    return SafetyLayer(CFG.safety, CFG.robot, ANGLES)


def scan(n: int, value: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    return np.full((n, 180), value), np.zeros((n, 180), dtype=bool)


def apply(action, *, clearance=1.0, hazard=0.0, battery=1.0, ranges=None, missing=None):
    a = np.atleast_2d(np.asarray(action, dtype=float))
    n = a.shape[0]
    r, m = scan(n) if ranges is None else (ranges, missing)
    return layer().apply(a, clearance=np.full(n, clearance), ranges=r, missing=m,
                         max_range=np.full(n, 10.0), hazard=np.full(n, hazard),
                         battery=np.full(n, battery))


def test_nothing_changes_in_open_safe_conditions():
    out = apply([[0.4, -0.3]])
    np.testing.assert_array_equal(out.action, [[0.4, -0.3]])
    assert not any(f.any() for f in out.flags.values())


def test_emergency_stop_under_d_min_turns_toward_the_open_side():
    ranges, missing = scan(1, 0.3)
    ranges[0, ANGLES > np.deg2rad(40)] = 6.0  # open to the left (positive angles)
    out = apply([[0.5, -1.0]], clearance=0.15, ranges=ranges, missing=missing)
    v, w = out.action[0]
    assert v == 0.0
    assert 0.0 < w <= 0.8  # Eq. 18 escape turn, capped at omega_esc,max
    assert out.flags["emergency_stop"][0]
    ranges, missing = scan(1, 0.3)
    ranges[0, ANGLES < np.deg2rad(-40)] = 6.0  # open to the right
    out = apply([[0.5, 1.0]], clearance=0.15, ranges=ranges, missing=missing)
    assert out.action[0, 0] == 0.0 and -0.8 <= out.action[0, 1] < 0.0


def test_emergency_stop_with_open_front_turns_away_from_the_nearest_return():
    ranges, missing = scan(1, 6.0)
    ranges[0, np.argmin(np.abs(ANGLES - np.deg2rad(85)))] = 0.25  # something close on the left
    out = apply([[0.3, 0.0]], clearance=0.1, ranges=ranges, missing=missing)
    assert out.action[0, 0] == 0.0 and out.action[0, 1] < 0.0


def test_clearance_at_d_min_does_not_stop():
    out = apply([[0.4, 0.0]], clearance=CFG.safety.d_min)
    assert out.action[0, 0] == 0.4 and not out.flags["emergency_stop"][0]


@pytest.mark.parametrize(("h", "cap"), [(0.49, None), (0.5, 0.25), (0.6, 0.2), (0.75, 0.125),
                                        (0.95, 0.025)])
def test_hazard_cap_is_v_max_times_one_minus_h(h, cap):
    out = apply([[0.5, 0.7]], hazard=h)
    expected = 0.5 if cap is None else cap  # v_max = 0.5 m/s (Sec. 5.1)
    assert out.action[0, 0] == pytest.approx(expected)
    assert out.action[0, 1] == 0.7
    assert out.flags["hazard_cap"][0] == (cap is not None)


def test_hazard_cap_only_counts_when_it_slows_the_robot():
    out = apply([[0.1, 0.0]], hazard=0.6)
    assert out.action[0, 0] == 0.1 and not out.flags["hazard_cap"][0]


def test_energy_saving_under_b_min():
    out = apply([[0.5, -1.0]], battery=0.1)
    assert out.action[0, 0] == pytest.approx(0.25) and out.action[0, 1] == pytest.approx(-0.5)
    assert out.flags["energy_saving"][0]
    out = apply([[0.5, -1.0]], battery=0.2)
    np.testing.assert_array_equal(out.action, [[0.5, -1.0]])


def test_raw_actions_outside_the_limits_are_clipped_first():
    out = apply([[2.0, -5.0]])
    np.testing.assert_array_equal(out.action, [[0.5, -1.0]])


def test_batch_rows_are_independent():
    ranges, missing = scan(3)
    out = layer().apply(np.array([[0.5, 0.0]] * 3), clearance=np.array([1.0, 0.1, 1.0]),
                        ranges=ranges, missing=missing, max_range=np.full(3, 10.0),
                        hazard=np.array([0.0, 0.0, 0.8]), battery=np.ones(3))
    assert out.action[0, 0] == 0.5
    assert out.action[1, 0] == 0.0
    assert out.action[2, 0] == pytest.approx(0.1)


def test_escape_heading_prefers_the_most_open_sector_and_least_turn_on_ties():
    r = np.full((2, 180), 2.0)
    r[0, (ANGLES > 0.8) & (ANGLES < 1.4)] = 8.0
    h = escape_heading(r, np.zeros_like(r, dtype=bool), ANGLES, np.full(2, 10.0), np.pi / 2, 0.2)
    assert 0.9 < h[0] < 1.3
    assert abs(h[1]) < np.deg2rad(1.0)  # all equal: straight ahead
