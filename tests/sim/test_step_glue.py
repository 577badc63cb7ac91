"""The compiled passes of the simulator step against the numpy forms they replace.

Each reference below is the array code the pass replaced, written out here; the compiled
pass must give the same bits (signed zeros included) on random inputs with NaN, inf, signed
zeros, ties, finished rows and B = 1.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.sim.helpers import open_loop_actions
from ucmesl_cli.config import load_config
from ucmesl_cli.mission.mission import _tally
from ucmesl_cli.mission.runner import _slot_ends
from ucmesl_cli.numerics import and_rows, clip_actions
from ucmesl_cli.rowsel import selected_rows
from ucmesl_cli.sim import comms as comms_mod
from ucmesl_cli.sim.batch import (
    BatchSim,
    Sensing,
    _advance_kernel,
    _clip_action,
    _close_step_kernel,
    _drive_speed,
    _scanned_kernel,
    _terminate_kernel,
)
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.physics import _drive_kernel

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN and inf inputs

SIZES = (1, 2, 6, 7, 8, 32, 33)
"""Batch sizes around numpy's short-array clip (shorter than 7) and SIMD widths."""

SPECIAL = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-300, -1e-300, 5e-324, 1.0, -1.0,
                    0.7, 0.70000001, 2.5, -2.5])


def _same(a, b, what=""):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_array_equal(a, b, err_msg=what)
    assert a.dtype == b.dtype, what
    if a.dtype.kind == "f":  # the sign of every zero (a NaN's sign bit is not a value)
        num = ~np.isnan(a)
        np.testing.assert_array_equal(np.signbit(a[num]), np.signbit(b[num]),
                                      err_msg=f"{what} (sign)")


def _values(rng, shape, special=SPECIAL, p=0.3):
    x = rng.uniform(-3.0, 3.0, shape)
    pick = rng.random(shape) < p
    x[pick] = rng.choice(special, int(pick.sum()))
    return x


@pytest.mark.parametrize("n", SIZES)
def test_action_clip_is_numpys(n):
    rng = np.random.default_rng(n)
    for trial in range(40):
        a = _values(rng, (n, 2), p=0.5)
        if trial % 2:  # the compiled path: no -0.0 speed
            a[:, 0] = np.where((a[:, 0] == 0.0) & np.signbit(a[:, 0]), 0.0, a[:, 0])
        done = rng.random(n) < 0.3
        v_max, omega_max = (0.8, 1.2) if trial % 5 else (0.0, 1.2)
        ref_v = np.clip(a[:, 0], 0.0, v_max)
        ref_w = np.clip(a[:, 1], -omega_max, omega_max)
        ref_v[done] = 0.0
        ref_w[done] = 0.0
        v, w = _clip_action(a, done, v_max, omega_max)
        _same(v, ref_v, "v")
        _same(w, ref_w, "omega")
        # The safety layer's clip (no finished row there).
        sv, sw = np.empty(n), np.empty(n)
        if clip_actions(a, np.zeros(n, dtype=np.bool_), v_max, omega_max, sv, sw):
            _same(sv, np.clip(a[:, 0], 0.0, v_max), "safety v")
            _same(sw, np.clip(a[:, 1], -omega_max, omega_max), "safety omega")
        else:
            assert v_max == 0.0 or ((a[:, 0] == 0.0) & np.signbit(a[:, 0])).any()


def test_action_clip_falls_back_for_a_negative_zero_speed():
    for n in (3, 32):
        a = np.zeros((n, 2))
        a[0, 0] = -0.0
        v, _ = _clip_action(a, np.zeros(n, dtype=bool), 0.8, 1.2)
        _same(v, np.clip(a[:, 0], 0.0, 0.8))
        assert not clip_actions(a, np.zeros(n, dtype=np.bool_), 0.8, 1.2, np.empty(n),
                                np.empty(n))


@pytest.mark.parametrize("n", SIZES)
def test_drive_speed_is_the_array_form(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        v = np.abs(_values(rng, n))
        water = _values(rng, n)
        terrain = _values(rng, n)
        ref = v * np.clip(1.0 - 2.0 * water, 0.2, 1.0) * terrain
        _same(_drive_speed(v, water, terrain, 2.0), ref)


@pytest.mark.parametrize("n", SIZES)
def test_advance_is_the_array_form(n):
    rng = np.random.default_rng(200 + n)
    for _ in range(20):
        pose, new_pose = _values(rng, (n, 3)), _values(rng, (n, 3))
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        turn = np.exp(1j * (new_pose[:, 2] - pose[:, 2]))
        dth = np.arctan2(turn.imag, turn.real)
        v, omega = _values(rng, n), _values(rng, n)
        done, began = rng.random(n) < 0.3, rng.random(n) < 0.4
        t, steps = rng.uniform(0, 100, n), rng.integers(0, 1000, n)
        energy, collisions = _values(rng, n), rng.integers(0, 5, n)
        # The numpy lines of BatchSim.step this pass replaced.
        d = new_pose[:, :2] - pose[:, :2]
        ref_delta = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                              np.angle(np.exp(1j * (new_pose[:, 2] - pose[:, 2])))], 1)
        ref_t, ref_steps = t + 0.1, steps + 1
        ref_energy = energy + (0.3 * v + 0.2 * np.abs(omega) + 0.05) * (~done)
        ref_collided = began & ~done
        ref_collisions = collisions + ref_collided
        delta, collided = np.empty((n, 3)), np.empty(n, dtype=bool)
        _advance_kernel(pose, new_pose, c, s, dth, v, omega, done, began, t, 0.1, steps, energy,
                        0.3, 0.2, 0.05, collisions, delta, collided)
        for got, ref, what in ((delta, ref_delta, "delta"), (t, ref_t, "t"),
                               (steps, ref_steps, "steps"), (energy, ref_energy, "energy"),
                               (collided, ref_collided, "collided"),
                               (collisions, ref_collisions, "collisions")):
            _same(got, ref, what)


def test_the_turn_is_np_angle():
    x = _values(np.random.default_rng(5), 4000) * 10
    turn = np.exp(1j * x)
    _same(np.arctan2(turn.imag, turn.real), np.angle(np.exp(1j * x)))


@pytest.mark.parametrize("n", SIZES)
def test_close_step_is_hazard_sum_terminations_and_battery_clip(n):
    rng = np.random.default_rng(300 + n)
    ep = (60.0, 10.0, 0.3, 30.0, 5.0, 100.0)
    for _ in range(10):
        state = dict(
            t=rng.choice([0.0, 20.0, 45.0, 60.0, 61.0], n),
            pose=np.column_stack([rng.uniform(0, 1, (n, 2)), rng.uniform(-3, 3, n)]),
            collided=rng.random(n) < 0.4, rows=rng.random(n) < 0.8, done=rng.random(n) < 0.2,
            reason=np.zeros(n, dtype=np.int64),
            recent=np.sort(rng.choice([-np.inf, 5.0, 15.0, 40.0], (n, 3)), axis=1),
            anchor=rng.uniform(0, 1, (n, 2)), anchor_t=rng.choice([0.0, 10.0, 40.0], n),
            hazard=rng.choice([0.0, 4.0, 4.99, 6.0, np.nan], n),
            energy=rng.choice([10.0, 100.0, 120.0, -0.0, np.nan, 1e300], n))
        harm = _values(rng, n)
        ref = {k: np.array(v, copy=True) for k, v in state.items()}
        # The numpy lines of BatchSim._sense / _terminate this pass replaced.
        ref["hazard"] += harm * 0.1 * (~ref["done"] & ref["rows"])
        _terminate_kernel(*ref.values(), *ep)
        ref_battery = np.clip(1.0 - ref["energy"] / ep[-1], 0.0, 1.0)
        battery = np.empty(n)
        _close_step_kernel(*state.values(), *ep, harm, 0.1, battery)
        for k in state:
            _same(state[k], ref[k], k)
        _same(battery, ref_battery, "battery")


@pytest.mark.parametrize("n", (0, 1, 7, 32))
def test_row_masks_and_counts(n):
    rng = np.random.default_rng(400 + n)
    for _ in range(10):
        a, b = rng.random(n) < 0.6, rng.random(n) < 0.6
        out = np.empty(n, dtype=bool)
        assert _scanned_kernel(a, b, out) == int((a & ~b).sum())
        _same(out, a & ~b)
        assert and_rows(a, b, out) == int((a & b).sum())
        _same(out, a & b)
        live, done = rng.random(n) < 0.7, rng.random(n) < 0.3
        steps = rng.integers(0, 12, n)
        ended = np.empty(n, dtype=bool)
        any_live, any_ended = _slot_ends(live, done, steps, 10, ended)
        ref = live & (done | (steps >= 10))
        _same(ended, ref)
        assert (any_live, any_ended) == (bool(live.any()), bool(ref.any()))


@pytest.mark.parametrize("n", (1, 7, 32))
def test_override_tally(n):
    rng = np.random.default_rng(500 + n)
    active = rng.random(n) < 0.7
    flags = [rng.random(n) < 0.5 for _ in range(3)]
    counts = [rng.integers(0, 9, n) for _ in range(3)]
    ref = [c + (f & active) for c, f in zip(counts, flags, strict=True)]
    assert _tally(active, *flags, *counts) == int(active.sum())
    for got, want in zip(counts, ref, strict=True):
        _same(got, want)


@pytest.mark.parametrize("n", (1, 7, 32))
def test_comms_tick(n):
    rng = np.random.default_rng(600 + n)
    for per_row in (False, True):
        remaining = rng.choice([np.inf, 0.05, 0.1, 0.15, 3.0, -0.0, np.nan], n)
        outage = rng.random(n) < 0.5
        dt = rng.choice([0.0, 0.1], n) if per_row else 0.1
        ref_remaining = remaining - dt
        ref_expired = bool((ref_remaining <= 0.0).any())
        available = np.empty(n)
        got = comms_mod._tick(remaining, dt if per_row else comms_mod._NO_DT,
                              0.0 if per_row else dt, outage, available)
        assert got == ref_expired
        _same(remaining, ref_remaining)
        _same(available, (~outage).astype(np.float64))


@pytest.mark.parametrize("robots,stepped", [(1, 1), (5, 3), (40, 32)])
def test_drive_velocities(robots, stepped):
    rng = np.random.default_rng(700 + robots)
    angle = rng.uniform(-4.0, 4.0, robots)  # finite headings (math.cos)
    rows = rng.permutation(robots)[:stepped]
    v, omega = _values(rng, robots), rng.uniform(-2.0, 2.0, robots)
    omega[:1] = -0.0
    # Along the chord of the arc: the heading half a step on.
    ref = np.empty((stepped, 3))
    for i, b in enumerate(rows):
        a = angle[b] + 0.5 * omega[b] * 0.1
        ref[i] = v[b] * math.cos(a), v[b] * math.sin(a), omega[b]
    _same(_drive_kernel(angle, rows, v, omega, 0.1), ref)


def test_selected_rows_checks_and_passes_rows_through():
    rows = np.array([2, 0], dtype=np.int64)
    out = np.zeros((3, 4))
    which, got = selected_rows(3, rows, out, (3, 4), np.float64, "f")
    assert which is rows and got is out
    which, got = selected_rows(3, [1, 2], out, out.shape, np.float64, "f")
    _same(which, np.array([1, 2], dtype=np.int64))
    which, got = selected_rows(3, None, None, (3, 4), np.bool_, "f")
    _same(which, np.arange(3, dtype=np.int64))
    assert got.shape == (3, 4) and got.dtype == np.bool_
    with pytest.raises(ValueError, match="C-contiguous float64 \\(3, 4\\)"):
        selected_rows(3, rows, np.zeros((3, 4), dtype=np.float32), (3, 4), np.float64, "f")
    with pytest.raises(ValueError, match="writes into out"):
        selected_rows(3, rows, None, (3, 4), np.float64, "f")


def test_world_segments_are_kept_until_the_obstacles_are_replaced():
    cfg = load_config("smoke")
    w = generate_world("rubble", 3, cfg)
    seg, refl = w.segments()
    assert w.segments()[0] is seg and not seg.flags.writeable
    fresh = dataclasses.replace(w, _segments=None)
    _same(fresh.segments()[0], seg)
    w.obstacles = w.obstacles[:-1]
    w.obstacle_reflective = w.obstacle_reflective[:-1]
    assert len(w.segments()[0]) == len(seg) - len(fresh.obstacles[-1])


def _frames_equal(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "landmark_visible":
            x, y = x(), y()
        _same(x, y, f.name)


@pytest.mark.parametrize("family", ["rubble", "urban"])
def test_kept_heading_trigonometry_and_positions_change_nothing(family, monkeypatch):
    """A BatchSim that recomputes the headings' cos and sin and the positions at every step
    (what the step did before it kept them) gives the same frames, across slot resets."""
    cfg = load_config("smoke", overrides={"episode": {"t_max": 30.0}})
    worlds = [generate_world(family, 20 + i, cfg) for i in range(3)]
    new = [generate_world(family, 60, cfg)]

    def sim():
        return BatchSim(cfg, worlds, sensing=Sensing.for_level(cfg, worlds, "high"), seed=9)

    kept, fresh = sim(), sim()

    def recompute(self):
        heading = self.pose[:, 2]
        return np.cos(heading), np.sin(heading)

    monkeypatch.setattr(fresh, "_heading_trig", recompute.__get__(fresh))
    monkeypatch.setattr(fresh, "_position",
                        lambda: np.ascontiguousarray(fresh.pose[:, :2]))
    actions = open_loop_actions(40, 3, 4, v=(0.0, 0.6), omega=(-0.9, 0.9))
    _frames_equal(kept.reset(), fresh.reset())
    for k, a in enumerate(actions):
        if k == 15:
            args = ([1], new, Sensing.for_level(cfg, new, "high"), np.array([77], np.uint64))
            _frames_equal(kept.reset_slots(*args), fresh.reset_slots(*args))
        _frames_equal(kept.step(a), fresh.step(a))
    assert kept._trig is not None and kept._xy is not None  # the kept values were in use
