"""Statistics of the result tables on hand-made samples (expected values by hand or formula)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ucmesl_cli.experiments import statistics as st


def test_summarize_mean_std_and_ci():
    s = st.summarize([1.0, 2.0, 3.0, 4.0])
    assert s.n == 4
    assert s.mean == pytest.approx(2.5)
    assert s.std == pytest.approx(math.sqrt(5.0 / 3.0))  # sum of squares 5, ddof 1
    lo, hi = s.ci
    assert 1.0 <= lo < 2.5 < hi <= 4.0
    assert st.summarize([4.0, 3.0, 2.0, 1.0]).ci == s.ci  # fixed seed, order-free statistic


def test_bootstrap_ci_matches_the_normal_interval_on_a_large_sample():
    x = np.random.default_rng(3).normal(10.0, 2.0, 400)
    half = 1.959964 * x.std(ddof=1) / math.sqrt(len(x))
    lo, hi = st.bootstrap_ci(x)
    assert lo == pytest.approx(x.mean() - half, abs=0.1 * half)
    assert hi == pytest.approx(x.mean() + half, abs=0.1 * half)


def test_summarize_degenerate_samples():
    c = st.summarize([2.0, 2.0, 2.0])
    assert (c.mean, c.std, c.ci) == (2.0, 0.0, (2.0, 2.0))
    one = st.summarize([5.0])
    assert one.mean == 5.0 and math.isnan(one.std) and all(math.isnan(v) for v in one.ci)
    with_nan = st.summarize([1.0, float("nan"), 3.0])
    assert with_nan.n == 2 and with_nan.mean == 2.0
    assert with_nan.to_dict()["ci"] == list(with_nan.ci)


def test_censored_ttfv():
    out = st.censored_ttfv([10.0, float("nan"), 700.0, 0.5], 600.0)
    assert out.tolist() == [10.0, 600.0, 600.0, 0.5]


def test_delta_formula():
    assert st.delta(2.0, 1.0) == pytest.approx(1.0 / (2.0 + 1e-6))
    assert st.delta(0.0, 0.0) == 0.0
    d = st.degradation_delta([2, 2, 2, 2], [1, 1, 1, 1])
    assert d["delta"] == pytest.approx(0.5, rel=1e-5)
    assert d["ci"] == [pytest.approx(0.5, rel=1e-5)] * 2 and d["n"] == 4


def test_degradation_delta_resamples_pairs():
    # Every pair is equal, so every paired resample has Delta 0; unpaired ones would not.
    d = st.degradation_delta([1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0])
    assert d["delta"] == 0.0
    assert d["ci"] == [pytest.approx(0.0, abs=1e-12)] * 2
    # clean mean 3, degraded mean 1.5: Delta = 1.5 / 3
    d = st.degradation_delta([2.0, 4.0, 3.0], [1.0, 2.0, 1.5])
    assert d["delta"] == pytest.approx(0.5, rel=1e-5)
    assert d["ci"][0] <= d["delta"] <= d["ci"][1]
    with pytest.raises(ValueError):
        st.degradation_delta([1.0, 2.0], [1.0])


def test_relative_difference():
    assert st.relative_difference(3.0, 2.0) == pytest.approx(0.5)
    assert st.relative_difference(1.0, -2.0) == pytest.approx(1.5)
    assert math.isnan(st.relative_difference(1.0, 0.0))


def test_mann_whitney_exact_small_samples():
    # U = 0 for fully separated samples of 3 and 3: exact two-sided p = 2 / C(6, 3) = 0.1.
    assert st.mann_whitney([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == pytest.approx(0.1)
    assert st.mann_whitney([4.0, 5.0, 6.0], [1.0, 2.0, 3.0]) == pytest.approx(0.1)
    assert st.mann_whitney([0.0, 0.0], [0.0, 0.0, 0.0]) == 1.0
    assert math.isnan(st.mann_whitney([], [1.0]))


def test_compare():
    c = st.compare([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert c["mean"] == 2.0 and c["reference_mean"] == 5.0
    assert c["relative_difference"] == pytest.approx(-0.6)
    assert c["p_value"] == pytest.approx(0.1)


def test_rank_marks_direction_and_ties():
    assert st.rank_marks([1.0, 3.0, 2.0, float("nan")], True) == ["", "best", "second", ""]
    assert st.rank_marks([1.0, 3.0, 2.0], False) == ["best", "", "second"]
    assert st.rank_marks([2.0, 2.0, 1.0], True) == ["best", "best", "second"]
    assert st.rank_marks([5.0], True) == ["best"]


def test_degradation_delta_is_undefined_when_the_clean_run_found_nothing():
    d = st.degradation_delta([0.0, 0.0, 0.0], [1.0, 0.0, 2.0])
    assert np.isnan(d["delta"]) and all(np.isnan(d["ci"])) and d["n"] == 3
    # a single clean victim is enough to define it: (1/3 - 1) / (1/3)
    d = st.degradation_delta([1.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    assert d["delta"] == pytest.approx(-2.0, rel=1e-5)


def test_degradation_delta_gives_the_paired_difference_beside_the_ratio():
    d = st.degradation_delta([2.0, 4.0, 3.0], [1.0, 2.0, 1.5])
    assert d["difference"] == pytest.approx(1.5)  # mean of the pairs' clean - degraded
    lo, hi = d["difference_ci"]
    assert 1.0 <= lo <= 1.5 <= hi <= 2.0
    # no clean victim: the ratio is undefined, the difference is not
    d = st.degradation_delta([0.0, 0.0, 0.0], [1.0, 0.0, 2.0])
    assert math.isnan(d["delta"]) and d["difference"] == pytest.approx(-1.0)
    assert all(math.isfinite(v) for v in d["difference_ci"])
    assert math.isnan(st.degradation_delta([], [])["difference"])
