"""The quality objective Q (Sec. 5.2.2)."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.quality import (
    collision_score,
    energy_score,
    quality,
    victim_score,
    victim_scores,
)

Q_CFG = load_config("smoke").quality


def test_victim_score_rewards_early_discovery():
    a = Q_CFG.alpha
    assert victim_score(np.array([]), a) == 0.0
    assert victim_score(np.array([0.0]), a) == pytest.approx(1.0)
    assert victim_score(np.array([100.0, 300.0]), a) == pytest.approx(
        np.exp(-a * 100) + np.exp(-a * 300))
    assert victim_score(np.array([300.0, 100.0]), a) == victim_score(np.array([100.0, 300.0]), a)
    assert victim_score(np.array([10.0]), a) > victim_score(np.array([500.0]), a)
    np.testing.assert_allclose(victim_scores([np.array([]), np.array([0.0, 0.0])], a), [0, 2])
    with pytest.raises(ValueError):
        victim_score(np.array([-1.0]), a)


def test_energy_score_is_mean_per_step_sum():
    v = np.array([0.5, -0.5, 0.0, 0.2])
    w = np.array([0.0, 1.0, -1.0, 0.5])
    lam = Q_CFG.energy_lambda
    expected = np.mean(np.abs(v) + lam * np.abs(w))
    assert float(energy_score(v, w, lam)) == pytest.approx(expected)
    np.testing.assert_allclose(energy_score(np.stack([v, 2 * v]), np.stack([w, w]), lam),
                               [expected, np.mean(np.abs(2 * v) + lam * np.abs(w))])


def test_collision_score_weights_near_misses():
    np.testing.assert_allclose(collision_score(np.array([0, 2]), np.array([3, 1]),
                                               Q_CFG.near_miss_beta),
                               [3 * Q_CFG.near_miss_beta, 2 + Q_CFG.near_miss_beta])


def test_quality_is_the_weighted_sum_with_signs():
    w = Q_CFG.weights
    base = dict(s_victim=1.0, s_coverage=0.5, rho=0.2, s_energy=0.3, s_collision=1.0)
    q0 = float(quality(**base, weights=w))
    assert q0 == pytest.approx(w[0] * 1.0 + w[1] * 0.5 - w[2] * 0.2 - w[3] * 0.3 - w[4] * 1.0)
    signs = {"s_victim": +1, "s_coverage": +1, "rho": -1, "s_energy": -1, "s_collision": -1}
    for i, (name, sign) in enumerate(signs.items()):
        bumped = dict(base, **{name: base[name] + 0.1})
        assert float(quality(**bumped, weights=w)) - q0 == pytest.approx(sign * w[i] * 0.1)


def test_quality_broadcasts_over_a_batch():
    n = 5
    rng = np.random.default_rng(1)
    terms = rng.uniform(0, 1, size=(5, n))
    q = quality(*terms, weights=Q_CFG.weights)
    assert q.shape == (n,)
    for j in range(n):
        assert q[j] == pytest.approx(float(quality(*terms[:, j], weights=Q_CFG.weights)))
    with pytest.raises(ValueError):
        quality(*terms, weights=(1.0, 2.0))
