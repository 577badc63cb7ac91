"""Sec. 7.3 semi-Markov comms process: stationarity, durations, outage-rate parameter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ucmesl_cli.config import CommsConfig
from ucmesl_cli.sim.comms import CommsProcess, default_outage_rate, steady_state_outage_fraction


def lognormal_mean(mu: float, sigma: float) -> float:
    return float(np.exp(mu + sigma ** 2 / 2))


def run(process: CommsProcess, dt: float, steps: int) -> np.ndarray:
    """(steps, n) availability trace."""
    return np.stack([process.step(dt) for _ in range(steps)])


def test_analytic_fraction_matches_lognormal_means_and_is_near_a_quarter():
    cfg = CommsConfig()
    m_out = lognormal_mean(cfg.outage_mu, cfg.outage_sigma)
    m_av = lognormal_mean(cfg.available_mu, cfg.available_sigma)
    frac = steady_state_outage_fraction(cfg)
    assert frac == pytest.approx(m_out / (m_out + m_av))
    assert frac == pytest.approx(0.24, abs=0.01)  # Sec. 7.3: "approx 24%"


def test_outage_fraction_is_stationary_from_the_first_step():
    cfg = CommsConfig()
    n = 20000
    process = CommsProcess(n, cfg, np.ones(n, dtype=bool), np.random.default_rng(0))
    first = 1.0 - process.step(0.1).mean()
    assert first == pytest.approx(steady_state_outage_fraction(cfg), abs=0.015)


def test_long_run_fraction_and_mean_durations():
    cfg = CommsConfig()
    n, dt, steps = 300, 0.5, 6000
    trace = run(CommsProcess(n, cfg, np.ones(n, dtype=bool), np.random.default_rng(1)), dt, steps)
    outage = trace == 0.0
    assert outage.mean() == pytest.approx(steady_state_outage_fraction(cfg), abs=0.02)
    assert outage.mean() == pytest.approx(0.24, abs=0.03)
    # Completed runs of each state (drop the first and last, which are cut off).
    runs = {True: [], False: []}
    for col in outage.T:
        edges = np.flatnonzero(np.diff(col.astype(np.int8))) + 1
        bounds = np.concatenate([[0], edges, [steps]])
        for a, b in zip(bounds[1:-2], bounds[2:-1], strict=True):
            runs[bool(col[a])].append((b - a) * dt)
    assert np.mean(runs[True]) == pytest.approx(
        lognormal_mean(cfg.outage_mu, cfg.outage_sigma), rel=0.05)
    assert np.mean(runs[False]) == pytest.approx(
        lognormal_mean(cfg.available_mu, cfg.available_sigma), rel=0.05)


def test_disabled_episodes_always_available():
    enabled = np.array([True, False] * 50)
    process = CommsProcess(100, CommsConfig(), enabled, np.random.default_rng(2))
    trace = run(process, 1.0, 1000)
    assert np.all(trace[:, ~enabled] == 1.0)
    assert np.any(trace[:, enabled] == 0.0)
    assert set(np.unique(trace)) <= {0.0, 1.0}


def test_outage_rate_controls_the_fraction():
    cfg = CommsConfig()
    rates = np.repeat([0.0, 0.005, 0.02, 0.05], 150)
    process = CommsProcess(rates.size, cfg, np.ones(rates.size, dtype=bool),
                           np.random.default_rng(3), outage_rate=rates)
    outage = run(process, 1.0, 3000) == 0.0
    measured = [outage[:, rates == r].mean() for r in np.unique(rates)]
    expected = [steady_state_outage_fraction(cfg, r) for r in np.unique(rates)]
    assert measured[0] == 0.0 and expected[0] == 0.0
    assert np.all(np.diff(measured) > 0)
    np.testing.assert_allclose(measured, expected, atol=0.03)


def test_default_rate_reproduces_the_default_process():
    cfg = CommsConfig()
    rate = default_outage_rate(cfg)
    assert steady_state_outage_fraction(cfg, rate) == pytest.approx(
        steady_state_outage_fraction(cfg))
    with_rate = dataclasses.replace(cfg, outage_rate=0.05)
    assert steady_state_outage_fraction(with_rate) == pytest.approx(
        steady_state_outage_fraction(cfg, 0.05))


def test_config_outage_rate_used_when_no_array_given():
    cfg = dataclasses.replace(CommsConfig(), outage_rate=0.0)
    process = CommsProcess(50, cfg, np.ones(50, dtype=bool), np.random.default_rng(4))
    assert np.all(run(process, 5.0, 200) == 1.0)


def test_same_seed_same_trace_and_errors():
    cfg = CommsConfig()
    a = run(CommsProcess(20, cfg, np.ones(20, dtype=bool), np.random.default_rng(5)), 1.0, 500)
    b = run(CommsProcess(20, cfg, np.ones(20, dtype=bool), np.random.default_rng(5)), 1.0, 500)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="outage_rate"):
        CommsProcess(2, cfg, np.ones(2, dtype=bool), np.random.default_rng(0),
                     outage_rate=np.array([0.01, -1.0]))
    with pytest.raises(ValueError, match="enabled"):
        CommsProcess(3, cfg, np.ones(2, dtype=bool), np.random.default_rng(0))
