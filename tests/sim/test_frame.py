"""Lazy frame readings: computed on first use, all rows or only the rows asked for."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.sim.frame import LazyReading


class _Rows:
    """A (5, 3) reading whose row b is b + column; records the rows of each call."""

    def __init__(self) -> None:
        self.calls: list[list[int] | None] = []

    def __call__(self, rows=None) -> np.ndarray:
        self.calls.append(None if rows is None else list(rows))
        out = np.zeros((5, 3))
        for b in range(5) if rows is None else rows:
            out[b] = b + np.arange(3)
        return out


FULL = np.arange(5)[:, None] + np.arange(3)[None, :]


def test_a_reading_without_rows_is_computed_once():
    f = _Rows()
    r = LazyReading(f)
    np.testing.assert_array_equal(r(), FULL)
    np.testing.assert_array_equal(r(np.array([1])), FULL)  # not by rows: the whole reading
    assert f.calls == [None]


def test_a_reading_by_rows_computes_each_row_once():
    f = _Rows()
    r = LazyReading(f, by_rows=True)
    got = r(np.array([3, 1]))
    np.testing.assert_array_equal(got[[1, 3]], FULL[[1, 3]])
    assert not got[[0, 2, 4]].any()
    got = r(np.array([1, 4]))
    np.testing.assert_array_equal(got[[1, 3, 4]], FULL[[1, 3, 4]])
    r(np.array([4]))
    r(np.zeros(0, dtype=np.int64))
    np.testing.assert_array_equal(r(), FULL)          # the rest, then every row
    np.testing.assert_array_equal(r(np.array([0])), FULL)
    assert f.calls == [[3, 1], [4], [0, 2]]
    g = _Rows()
    whole = LazyReading(g, by_rows=True)
    np.testing.assert_array_equal(whole(), FULL)
    assert g.calls == [None]
