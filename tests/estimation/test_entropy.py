"""Log-odds, cell entropy and Dirichlet entropy against their formulas (Sec. 4.1, 4.2)."""

import math

import numpy as np
import pytest

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation.entropy import (
    cell_entropy,
    dirichlet_entropy,
    entropy_from_logodds,
    entropy_table,
    expected_gain_table,
    logodds,
    lookup_linear,
    prob,
)


def test_cell_entropy_known_values():
    assert cell_entropy(0.5) == pytest.approx(1.0)
    assert cell_entropy(0.0) == 0.0
    assert cell_entropy(1.0) == 0.0
    h = -0.25 * math.log2(0.25) - 0.75 * math.log2(0.75)
    assert cell_entropy(0.25) == pytest.approx(h)
    assert cell_entropy(0.75) == pytest.approx(h)
    p = np.linspace(0.01, 0.99, 99)
    assert (cell_entropy(p) <= 1.0 + 1e-12).all()
    assert np.argmax(cell_entropy(p)) == 49


def test_entropy_from_logodds_matches_probability_form():
    lv = np.linspace(-30.0, 30.0, 601)
    p = prob(lv)
    inner = (p > 1e-12) & (p < 1 - 1e-12)
    np.testing.assert_allclose(entropy_from_logodds(lv)[inner], cell_entropy(p)[inner],
                               rtol=1e-9, atol=1e-12)
    assert np.isfinite(entropy_from_logodds(np.array([1e4, -1e4]))).all()


def test_logodds_and_prob_are_inverse():
    cfg = MapConfig()
    assert logodds(0.5) == 0.0
    assert logodds(cfg.p_occ) == pytest.approx(math.log(cfg.p_occ / (1 - cfg.p_occ)))
    assert logodds(cfg.p_free) == pytest.approx(-logodds(cfg.p_occ))
    p = np.linspace(0.001, 0.999, 50)
    np.testing.assert_allclose(prob(logodds(p)), p, rtol=1e-12)


def test_logodds_update_is_bayes_rule():
    # Adding log-odds of two independent observations equals the normalised product.
    cfg = MapConfig()
    for p0 in (0.5, 0.3, 0.9):
        for z in (cfg.p_occ, cfg.p_free):
            post = prob(logodds(p0) + logodds(z))
            bayes = p0 * z / (p0 * z + (1 - p0) * (1 - z))
            assert post == pytest.approx(bayes)


def test_dirichlet_entropy_bounds_and_formula():
    assert dirichlet_entropy(np.ones(6)) == pytest.approx(1.0)
    assert dirichlet_entropy(np.array([1e9, 1e-9, 1e-9, 1e-9, 1e-9, 1e-9])) < 1e-6
    alpha = np.array([3.0, 1.0, 0.5, 0.5, 1.0, 2.0])
    pi = alpha / alpha.sum()
    assert dirichlet_entropy(alpha) == pytest.approx(-(pi * np.log2(pi)).sum() / math.log2(6))
    rng = np.random.default_rng(0)
    batch = rng.gamma(1.0, size=(100, 6)) + 1e-3
    h = dirichlet_entropy(batch)
    assert h.shape == (100,)
    assert ((h >= 0) & (h <= 1 + 1e-12)).all()
    with pytest.raises(ValueError):
        dirichlet_entropy(np.ones(1))


def test_tables_interpolate_their_functions():
    table, lo, scale = entropy_table(4.0)
    for x in np.linspace(-4.0, 4.0, 97) + 1e-3:
        x = min(x, 4.0)
        assert lookup_linear(table, lo, scale, x) == pytest.approx(
            float(entropy_from_logodds(x)), abs=1e-7)
    cfg = MapConfig()
    l_occ, l_free = float(logodds(cfg.p_occ)), float(logodds(cfg.p_free))
    gain, lo, scale = expected_gain_table(l_occ, l_free, 4.0)
    # At p = 0.5 both outcomes are equally likely and symmetric: G = 1 - H(p_occ).
    g0 = lookup_linear(gain, lo, scale, 0.0)
    assert g0 == pytest.approx(1.0 - float(cell_entropy(cfg.p_occ)), abs=1e-6)
    # An unknown cell is worth more than a confidently known one.
    assert g0 > lookup_linear(gain, lo, scale, 3.5)
    assert g0 > lookup_linear(gain, lo, scale, -3.5)
