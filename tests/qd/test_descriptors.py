"""The archive side of the descriptors: pilot percentiles (App. A.1) and grid cells (App. A.2)."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.qd.descriptors import cell_index, percentile_ranges

CFG = load_config("smoke")


def test_percentile_ranges_of_uniform_samples():
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 1, size=(20000, 3)) * np.array([1.0, 2.0, 10.0])
    r = percentile_ranges(raw)
    np.testing.assert_allclose(r[:, 0], [0.01, 0.02, 0.1], atol=0.01)
    np.testing.assert_allclose(r[:, 1], [0.99, 1.98, 9.9], atol=0.05)


def test_cell_index_floor_with_top_edge_in_last_bin():
    grid = CFG.descriptor.grid
    b = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.1, 0.55, 0.125], [0.0999, 0.95, 0.999]])
    idx = cell_index(b, grid)
    np.testing.assert_array_equal(idx[0], [0, 0, 0])
    np.testing.assert_array_equal(idx[1], np.asarray(grid) - 1)
    np.testing.assert_array_equal(idx[2], [1, 5, 1])
    np.testing.assert_array_equal(idx[3], [0, 9, 7])
    with pytest.raises(ValueError):
        cell_index(np.array([[np.nan, 0, 0]]), grid)
