"""The archive side of the descriptors: the pilot-episode percentiles (App. A.1)."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.config import load_config
from ucmesl_cli.qd.descriptors import percentile_ranges

CFG = load_config("smoke")


def test_percentile_ranges_of_uniform_samples():
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 1, size=(20000, 3)) * np.array([1.0, 2.0, 10.0])
    r = percentile_ranges(raw)
    np.testing.assert_allclose(r[:, 0], [0.01, 0.02, 0.1], atol=0.01)
    np.testing.assert_allclose(r[:, 1], [0.99, 1.98, 9.9], atol=0.05)
