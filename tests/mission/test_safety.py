"""The safety layer (Eq. 17-18, App. A.3) on hand-built scans."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.safety import SafetyLayer, escape_heading, forward_gap
from ucmesl_cli.sim.lidar import ray_angles

CFG = load_config("paper")
ANGLES = ray_angles(180, np.pi)


def layer() -> SafetyLayer:
    return SafetyLayer(CFG.safety, CFG.robot, ANGLES)


def scan(n: int, value: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    return np.full((n, 180), value), np.zeros((n, 180), dtype=bool)


def apply(action, *, hazard=0.0, battery=1.0, ranges=None, missing=None, safety=None):
    a = np.atleast_2d(np.asarray(action, dtype=float))
    n = a.shape[0]
    r, m = scan(n) if ranges is None else (ranges, missing)
    return (safety or layer()).apply(a, ranges=np.where(m, np.inf, r),
                                     max_range=np.full(n, 10.0), hazard=np.full(n, hazard),
                                     battery=np.full(n, battery))


def wall_ahead(gap: float) -> tuple[np.ndarray, np.ndarray]:
    """A scan of a wall across the heading, ``gap`` metres from the front bumper (0.3 m)."""
    d = 0.3 + gap
    with np.errstate(divide="ignore"):
        r = np.where(np.cos(ANGLES) > 1e-9, d / np.cos(ANGLES), np.inf)
    return np.minimum(r, 6.0)[None, :], np.zeros((1, 180), dtype=bool)


def test_nothing_changes_in_open_safe_conditions():
    out = apply([[0.4, -0.3]])
    np.testing.assert_array_equal(out.action, [[0.4, -0.3]])
    assert not any(f.any() for f in out.flags.values())


def test_emergency_stop_under_d_min_turns_toward_the_open_side():
    ranges, missing = wall_ahead(0.15)
    ranges[0, ANGLES > np.deg2rad(40)] = 6.0  # a gap to the left (positive angles)
    out = apply([[0.5, -1.0]], ranges=ranges, missing=missing)
    v, w = out.action[0]
    assert v == 0.0
    assert w == pytest.approx(0.8)  # Eq. 18 escape turn at omega_esc,max
    assert out.flags["emergency_stop"][0]
    ranges, missing = wall_ahead(0.15)
    ranges[0, ANGLES < np.deg2rad(-40)] = 6.0  # a gap to the right
    out = apply([[0.5, 1.0]], ranges=ranges, missing=missing)
    assert out.action[0, 0] == 0.0 and out.action[0, 1] == pytest.approx(-0.8)


def test_the_escape_direction_is_kept_while_the_stop_lasts():
    """Noise may flip the most open side; the turn chosen at the stop's start holds."""
    safety = layer()
    ranges, missing = wall_ahead(0.15)
    ranges[0, ANGLES > np.deg2rad(40)] = 6.0
    first = apply([[0.5, 0.0]], ranges=ranges, missing=missing, safety=safety)
    ranges, missing = wall_ahead(0.15)
    ranges[0, ANGLES < np.deg2rad(-40)] = 6.5  # now the right looks (slightly) better
    second = apply([[0.5, 0.0]], ranges=ranges, missing=missing, safety=safety)
    assert first.action[0, 1] > 0 and second.action[0, 1] > 0
    free = apply([[0.5, 0.0]], safety=safety)  # the stop ends: the commitment is dropped
    assert free.action[0, 0] == 0.5
    third = apply([[0.5, 0.0]], ranges=ranges, missing=missing, safety=safety)
    assert third.action[0, 1] < 0


def test_a_wall_beside_the_robot_does_not_stop_it():
    """Only returns inside the swept corridor (widened by d_min) block forward motion."""
    r = np.full((1, 180), 6.0)
    side = np.abs(np.sin(ANGLES)) > 0.5
    r[0, side] = np.minimum(6.0, 0.45 / np.abs(np.sin(ANGLES[side])))  # walls 0.45 m to the sides
    out = apply([[0.4, 0.0]], ranges=r, missing=np.zeros_like(r, dtype=bool))
    assert out.action[0, 0] == 0.4 and not out.flags["emergency_stop"][0]


def test_forward_gap_measures_from_the_front_bumper():
    ranges, _ = wall_ahead(0.5)
    assert forward_gap(ranges, ANGLES, 0.6, 0.4, 0.2)[0] == pytest.approx(0.5, abs=1e-9)
    assert np.isinf(forward_gap(np.full((1, 180), np.inf), ANGLES, 0.6, 0.4, 0.2)[0])


def test_emergency_stop_with_open_front_turns_away_from_the_nearest_return():
    ranges, missing = scan(1, 6.0)
    # one post just ahead, left of the centre line but inside the corridor
    post = np.argmin(np.abs(ANGLES - np.arctan2(0.25, 0.4)))
    ranges[0, post] = np.hypot(0.25, 0.4)
    out = apply([[0.3, 0.0]], ranges=ranges, missing=missing)
    assert out.action[0, 0] == 0.0 and out.action[0, 1] < 0.0


def test_a_gap_of_d_min_does_not_stop():
    ranges, missing = wall_ahead(CFG.safety.d_min + 1e-6)
    out = apply([[0.4, 0.0]], ranges=ranges, missing=missing)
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
    ranges, _ = scan(3)
    ranges[1] = wall_ahead(0.1)[0][0]
    out = layer().apply(np.array([[0.5, 0.0]] * 3), ranges=ranges, max_range=np.full(3, 10.0),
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
