"""The compiled termination pass against the plain per-step rules it replaces."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.sim.batch import (
    BATTERY,
    COLLISIONS,
    HAZARD,
    RUNNING,
    STUCK,
    TIME_UP,
    _terminate_kernel,
)

EP = dict(t_max=60.0, window=10.0, stuck_radius=0.3, stuck_time=30.0, hazard_budget=5.0,
          capacity=100.0)


def _reference(t, pose, collided, rows, done, reason, recent, anchor, anchor_t, hazard, energy):
    """Sec. 5.3 terminations written out with numpy, in their order of precedence."""
    live = ~done & rows
    if collided.any():
        idx = np.flatnonzero(collided)
        recent[idx] = np.roll(recent[idx], -1, axis=1)
        recent[idx, -1] = t[idx]
    too_many = (t - recent[:, 0]) <= EP["window"]
    moved = (np.hypot(*(pose[:, :2] - anchor).T) > EP["stuck_radius"]) & rows
    anchor[moved] = pose[moved, :2]
    anchor_t[moved] = t[moved]
    stuck = (t - anchor_t) > EP["stuck_time"]
    for cond, code in ((t >= EP["t_max"] - 1e-9, TIME_UP), (too_many, COLLISIONS),
                       (stuck, STUCK), (hazard > EP["hazard_budget"], HAZARD),
                       (energy >= EP["capacity"], BATTERY)):
        hit = live & cond
        reason[hit] = code
        done |= hit
        live &= ~hit


def test_terminate_kernel_matches_the_rules_step_by_step():
    rng = np.random.default_rng(11)
    n, m = 64, 3
    state = dict(
        t=rng.choice([0.0, 20.0, 45.0, 60.0 - 1e-9, 60.0 - 2e-9, 61.0], n),
        pose=np.column_stack([rng.uniform(0, 1, (n, 2)), rng.uniform(-3, 3, n)]),
        collided=rng.random(n) < 0.4, rows=rng.random(n) < 0.8, done=rng.random(n) < 0.2,
        reason=np.zeros(n, dtype=np.int64),
        recent=np.sort(rng.choice([-np.inf, 5.0, 15.0, 40.0], (n, m)), axis=1),
        anchor=rng.uniform(0, 1, (n, 2)), anchor_t=rng.choice([0.0, 10.0, 40.0], n),
        hazard=rng.choice([0.0, 4.0, 6.0], n), energy=rng.choice([10.0, 100.0, 120.0], n))
    ref = {k: np.array(v, copy=True) for k, v in state.items()}
    for step in range(5):
        _reference(*ref.values())
        _terminate_kernel(*state.values(), EP["t_max"], EP["window"], EP["stuck_radius"],
                          EP["stuck_time"], EP["hazard_budget"], EP["capacity"])
        for k in state:
            np.testing.assert_array_equal(state[k], ref[k], err_msg=f"{k} at step {step}")
        move = rng.normal(0, 0.2, (n, 2)) * (rng.random((n, 1)) < 0.5)
        hit = rng.random(n) < 0.4
        for s in (state, ref):
            s["t"] += 7.5
            s["pose"][:, :2] += move
            s["collided"] = hit.copy()
    # Every end was reached, so each rule was exercised.
    assert set(np.unique(state["reason"])) >= {RUNNING, TIME_UP, COLLISIONS, STUCK, HAZARD,
                                                BATTERY}
