"""Summaries of hand-made result rows: reference choice, pooling, censoring, Delta pairing."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.experiments.evaluate import summarize_results
from ucmesl_cli.storage.results_file import EPISODE_KEYS


def _rows(spec):
    """spec: list of (method, family, level, seed, victims, ttfv)."""
    n = len(spec)
    rows = {k: np.zeros(n) for k in EPISODE_KEYS}
    for key, i in (("method", 0), ("family", 1), ("degradation", 2)):
        rows[key] = np.array([s[i] for s in spec], dtype=object)
    rows["seed"] = np.array([s[3] for s in spec])
    rows["victims"] = np.array([s[4] for s in spec], dtype=float)
    rows["ttfv"] = np.array([s[5] for s in spec], dtype=float)
    return rows


NAN = float("nan")


def test_reference_is_the_best_single_policy_method_by_victims():
    spec = []
    for fam, fp, sn in (("rubble", 1.0, 2.0), ("flood", 3.0, 0.0)):
        for seed in range(3):
            spec += [("frontier-pid", fam, "low", seed, fp, 100.0),
                     ("single-neat", fam, "low", seed, sn, 100.0),
                     ("best-elite", fam, "low", seed, 4.0, 50.0)]
    out = summarize_results(_rows(spec), t_max=600.0)
    refs = {(c["family"], c["method"]): c["reference"] for c in out["comparisons"]}
    assert refs[("rubble", "best-elite")] == "single-neat"
    assert refs[("flood", "best-elite")] == "frontier-pid"
    # pooled: frontier-pid 2.0 on average, single-neat 1.0
    assert refs[("all", "best-elite")] == "frontier-pid"
    assert ("rubble", "single-neat") not in refs  # the reference is not tested against itself
    c = next(c for c in out["comparisons"] if c["family"] == "rubble"
             and c["method"] == "best-elite" and c["metric"] == "victims")
    assert c["relative_difference"] == pytest.approx((4.0 - 2.0) / 2.0)
    t = next(c for c in out["comparisons"] if c["family"] == "rubble"
             and c["method"] == "best-elite" and c["metric"] == "ttfv")
    assert t["relative_difference"] == pytest.approx(-0.5)


def test_ttfv_censored_and_found_fraction():
    spec = [("best-elite", "urban", "none", s, v, t)
            for s, v, t in ((0, 1, 100.0), (1, 0, NAN), (2, 0, NAN), (3, 2, 20.0))]
    out = summarize_results(_rows(spec), t_max=600.0)
    (entry,) = out["results"]
    assert entry["ttfv"]["mean"] == pytest.approx((100 + 600 + 600 + 20) / 4)
    assert entry["found_fraction"] == pytest.approx(0.5)
    assert entry["victims"]["mean"] == pytest.approx(0.75)
    assert out["comparisons"] == [] and out["robustness"] == []


def test_delta_pairs_episodes_by_seed():
    clean = [("best-elite", "rubble", "none", s, v, 1.0) for s, v in ((5, 2.0), (6, 4.0))]
    high = [("best-elite", "rubble", "high", s, v, 1.0) for s, v in ((6, 1.0), (5, 2.0))]
    out = summarize_results(_rows(clean + high), t_max=600.0)
    (r,) = out["robustness"]
    assert r["degradation"] == "high" and r["n"] == 2
    assert r["delta"] == pytest.approx((3.0 - 1.5) / (3.0 + 1e-6))
