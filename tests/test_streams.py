"""Per-episode random streams: a row's draws depend on its own seed and calls alone."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.streams import RowStreams, as_episode_seeds, as_streams, episode_seeds


def test_a_rows_draws_do_not_depend_on_the_other_rows_or_the_width():
    seeds = np.array([11, 22, 33], dtype=np.uint64)
    batch = RowStreams(seeds, purpose=7)
    alone = RowStreams(seeds[1:2], purpose=7)
    # Row 1 of the batch makes the same calls as the lone stream, with other widths and with
    # the other rows drawing (or not) in between.
    a1 = batch.random(5)[1]
    b1 = alone.random(5)[0]
    np.testing.assert_array_equal(a1, b1)
    batch.standard_normal(3, rows=np.array([0, 2]))  # rows 0 and 2 only
    wide = batch.random(9, rows=np.array([1]))[0]
    narrow = alone.random(4)[0]
    np.testing.assert_array_equal(wide[:4], narrow)
    np.testing.assert_array_equal(batch.bits(rows=np.array([1])), alone.bits())


def test_seeding_a_row_restarts_its_stream_and_purposes_differ():
    s = RowStreams(np.array([5, 6], dtype=np.uint64), purpose=1)
    first = s.random(4)
    s.random(4)
    s.seed_rows([0], np.array([5], dtype=np.uint64))
    again = s.random(4)
    np.testing.assert_array_equal(again[0], first[0])
    assert not np.array_equal(again[1], first[1])
    other = RowStreams(np.array([5, 6], dtype=np.uint64), purpose=2).random(4)
    assert not np.array_equal(other, first)


def test_items_follow_their_own_rows_order():
    s = RowStreams(np.arange(4, dtype=np.uint64), purpose=3)
    t = RowStreams(np.arange(4, dtype=np.uint64), purpose=3)
    owners = np.array([2, 0, 2, 2, 0])
    z = s.normal_items(owners, 2, among=np.arange(4))
    assert z.shape == (5, 2)
    # Row 2's three items alone, in their order, from a fresh copy of the streams.
    z2 = t.normal_items(np.array([2, 2, 2]), 2)
    np.testing.assert_array_equal(z[[0, 2, 3]], z2)
    # Row 1 and 3 were among the callers without items: their streams moved on by one call.
    u = RowStreams(np.arange(4, dtype=np.uint64), purpose=3)
    u.random(None, rows=np.array([1, 3]))
    np.testing.assert_array_equal(s.random(2, rows=np.array([1, 3])),
                                  u.random(2, rows=np.array([1, 3])))
    with pytest.raises(ValueError, match="among"):
        s.random_items(np.array([1]), 1, among=np.array([0]))


def test_uniforms_and_normals_have_the_right_law():
    s = RowStreams(episode_seeds(1, 2, 0, 400), purpose=9)
    u = s.random(500).ravel()
    z = s.standard_normal(500).ravel()
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.005 and abs(u.var() * 12 - 1.0) < 0.02
    assert abs(z.mean()) < 0.01 and abs(z.var() - 1.0) < 0.02
    assert abs(np.mean(np.abs(z) > 1.96) - 0.05) < 0.003
    # Consecutive calls and neighbouring rows are uncorrelated.
    v = s.random(500)
    assert abs(np.corrcoef(u, v.ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(v[:-1].ravel(), v[1:].ravel())[0, 1]) < 0.01


def test_episode_seeds_depend_on_the_episode_not_the_slice():
    whole = episode_seeds(3, 4, 0, 10)
    np.testing.assert_array_equal(episode_seeds(3, 4, 6, 4), whole[6:])
    assert len(set(whole.tolist())) == 10
    assert not np.array_equal(episode_seeds(3, 5, 0, 10), whole)
    np.testing.assert_array_equal(as_episode_seeds(3, 10), episode_seeds(3, 0, 0, 10))
    np.testing.assert_array_equal(as_episode_seeds(whole, 10), whole)
    with pytest.raises(ValueError, match="one episode seed per episode"):
        as_episode_seeds(whole, 9)


def test_a_numpy_generator_is_accepted_for_components_used_alone():
    s = as_streams(np.random.default_rng(0), 3)
    assert isinstance(s, RowStreams) and s.n == 3
    with pytest.raises(ValueError):
        as_streams(s, 4)
    with pytest.raises(TypeError):
        as_streams(42, 3)


def _items_reference(s: RowStreams, owners, m, among=None, normal=False):
    """The padded draw the item methods stand for: every caller draws m * (max rank + 1)
    values (numpy's unique / argsort bookkeeping), each item takes its rank's m columns."""
    from ucmesl_cli.streams import _normal_rows, _uniform_rows
    owners = np.asarray(owners, dtype=np.int64).reshape(-1)
    callers = np.unique(owners) if among is None else np.asarray(among, dtype=np.int64)
    order = np.argsort(owners, kind="stable")
    ranked = owners[order]
    rank = np.empty(owners.size, dtype=np.int64)
    rank[order] = np.arange(owners.size) - np.searchsorted(ranked, ranked, side="left")
    width = m * (int(rank.max()) + 1 if owners.size else 0)
    draws = np.empty((callers.size, width))
    (_normal_rows if normal else _uniform_rows)(s.state, callers, width, draws)
    where = np.full(s.n, -1, dtype=np.int64)
    where[callers] = np.arange(callers.size)
    cols = rank[:, None] * m + np.arange(m)[None, :]
    return draws[where[owners][:, None], cols]


@pytest.mark.parametrize("normal", [False, True])
def test_item_draws_equal_the_padded_row_draws_bit_for_bit(normal):
    gen = np.random.default_rng(4)
    seeds = episode_seeds(2, 3, 0, 7)
    for trial in range(40):
        n_items = int(gen.integers(0, 12))
        owners = gen.integers(0, 7, n_items) if trial % 5 else np.sort(gen.integers(0, 7, n_items))
        among = None
        if trial % 3 == 0:
            # Extra callers without items, in any order, one of them twice.
            among = np.concatenate([np.unique(owners), gen.integers(0, 7, 2)])
            gen.shuffle(among)
        m = int(gen.integers(0, 4))
        s, ref = RowStreams(seeds, 5), RowStreams(seeds, 5)
        s.random(2, rows=np.array([3]))
        ref.random(2, rows=np.array([3]))
        got = (s.normal_items if normal else s.random_items)(owners, m, among=among)
        want = _items_reference(ref, owners, m, among, normal)
        np.testing.assert_array_equal(got, want)
        # Both left every stream in the same state: the next call draws the same values.
        np.testing.assert_array_equal(s.state, ref.state)
    # One stream (B = 1), no items.
    s, ref = RowStreams(seeds[:1], 5), RowStreams(seeds[:1], 5)
    assert s.random_items(np.zeros(0, dtype=np.int64), 3).shape == (0, 3)
    np.testing.assert_array_equal(s.random_items(np.zeros(4, dtype=np.int64), 2),
                                  _items_reference(ref, np.zeros(4, dtype=np.int64), 2))


def test_item_rows_out_of_range_are_refused():
    s = RowStreams(np.arange(3, dtype=np.uint64), purpose=3)
    with pytest.raises(ValueError, match="rows must lie"):
        s.random_items(np.array([3]), 1)
    with pytest.raises(ValueError, match="among"):
        s.normal_items(np.array([1]), 1, among=np.zeros(0, dtype=np.int64))
