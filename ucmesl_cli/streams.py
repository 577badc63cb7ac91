"""Per-episode random streams: each row of a batch draws from its own stream.

Every random draw of an episode (sensor noise, detectors, comms, odometry, estimation noise,
the random pilot policy) comes from a stream keyed by that episode's seed alone. An
episode's result therefore does not depend on the batch it runs in, on its slot, on the
other episodes or on the order in which a chunk's slots are refilled.

Why not numpy Generators: one Generator per row costs a Python call per row and draw site
(about 1 us each, 64 rows x ~20 sites per step), more than a whole robot-step of the
pipeline; numpy has no vectorised "one stream per row" draw and numba's ``np.random`` has
one global state per thread. The streams here are counter-based (SplitMix64, Steele et al.,
2014): a row's state advances by one per *call*, and the ``j``-th value of a call is a hash
of (call key, j). A call's number of values per row (e.g. a batch padded to its largest
victim count) therefore does not shift the row's later draws either.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ucmesl_cli._jit import njit

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
"""SplitMix64's increment (the golden ratio in 64 bits): one per call."""
_GAMMA_ELEMENT = np.uint64(0xD1B54A32D192ED03)
"""Odd increment between the values of one call."""
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / 9007199254740992.0
"""2**-53: a 53-bit integer to [0, 1)."""
_TWO_PI = 2.0 * np.pi


@njit(cache=True)
def mix64(z: np.uint64) -> np.uint64:
    """SplitMix64's output function (a bijective 64-bit hash)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def call_key(state: np.ndarray, b: int) -> np.uint64:
    """Advance row ``b``'s stream by one call; the call's key."""
    state[b] += _GAMMA
    return mix64(state[b])


@njit(cache=True)
def element_bits(key: np.uint64, j: int) -> np.uint64:
    """The ``j``-th 64-bit value of the call with ``key``."""
    return mix64(key + np.uint64(j + 1) * _GAMMA_ELEMENT)


@njit(cache=True)
def element_uniform(key: np.uint64, j: int) -> float:
    """The ``j``-th uniform in [0, 1) of the call with ``key``."""
    return float(element_bits(key, j) >> np.uint64(11)) * _TO_UNIT


@njit(cache=True)
def normal_of(key: np.uint64, ja: int, jb: int) -> float:
    """A standard normal from the call's uniforms ``ja`` and ``jb`` (Box-Muller)."""
    u1 = 1.0 - element_uniform(key, ja)  # (0, 1]: log is finite
    u2 = element_uniform(key, jb)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(_TWO_PI * u2)


@njit(cache=True)
def element_normal(key: np.uint64, j: int) -> float:
    """The ``j``-th standard normal of the call with ``key`` (uniforms ``2j``, ``2j + 1``)."""
    return normal_of(key, 2 * j, 2 * j + 1)


@njit(cache=True)
def _uniform_rows(state: np.ndarray, rows: np.ndarray, m: int, out: np.ndarray) -> None:
    for i in range(rows.size):
        key = call_key(state, rows[i])
        for j in range(m):
            out[i, j] = element_uniform(key, j)


@njit(cache=True)
def _normal_rows(state: np.ndarray, rows: np.ndarray, m: int, out: np.ndarray) -> None:
    for i in range(rows.size):
        key = call_key(state, rows[i])
        for j in range(m):
            out[i, j] = element_normal(key, j)


@njit(cache=True)
def _bits_rows(state: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    for i in range(rows.size):
        out[i] = element_bits(call_key(state, rows[i]), 0)


@njit(cache=True)
def _items_kernel(state: np.ndarray, owners: np.ndarray, callers: np.ndarray, m: int,
                  normal: bool, out: np.ndarray) -> int:
    """Draw ``m`` values for each item ``i`` of row ``owners[i]`` into ``out[i]``.

    Each row of ``callers`` (empty: each distinct owner) makes one call, in that order; an
    item takes the values ``rank * m .. rank * m + m - 1`` of its row's call, ``rank`` being
    its position among the row's items. These are the values the padded (callers, m * max
    rank) draw of ``_uniform_rows`` / ``_normal_rows`` puts there, without the padding.
    Returns 0, or 1 if an item's row is not among the callers, 2 if a row is out of range
    (then no further item is drawn).
    """
    n = state.size
    keys = np.empty(n, dtype=np.uint64)
    called = np.zeros(n, dtype=np.bool_)
    for i in range(callers.size):
        b = callers[i]
        if b < 0 or b >= n:
            return 2
        keys[b] = call_key(state, b)
        called[b] = True
    every_owner = callers.size == 0
    for i in range(owners.size):
        b = owners[i]
        if b < 0 or b >= n:
            return 2
        if every_owner and not called[b]:
            keys[b] = call_key(state, b)
            called[b] = True
    rank = np.zeros(n, dtype=np.int64)
    for i in range(owners.size):
        b = owners[i]
        if not called[b]:
            return 1
        base = rank[b] * m
        rank[b] += 1
        for t in range(m):
            if normal:
                out[i, t] = element_normal(keys[b], base + t)
            else:
                out[i, t] = element_uniform(keys[b], base + t)
    return 0


def _keys(seeds: Sequence[int] | np.ndarray) -> np.ndarray:
    """Episode seeds (any int, possibly negative or >= 2**63) as uint64 keys."""
    arr = np.asarray(seeds)
    if arr.dtype == np.uint64:
        return arr.reshape(-1).copy()
    return np.array([int(s) % (1 << 64) for s in arr.reshape(-1).tolist()], dtype=np.uint64)


def stream_state(seeds: Sequence[int] | np.ndarray, purpose: int) -> np.ndarray:
    """(n,) starting states of the ``purpose`` streams of episodes with ``seeds``."""
    keys = _keys(seeds)
    tag = np.uint64(int(purpose) % (1 << 64))
    with np.errstate(over="ignore"):
        return np.array([mix64(k ^ mix64(tag)) for k in keys], dtype=np.uint64)


class RowStreams:
    """One random stream per row of a batch, all of one purpose.

    The draw methods take ``m`` values per row (``m=None``: one value, (k,) result) for
    the rows ``rows`` (default: every row, in order); each row's stream advances by one call
    whatever ``m``. Rows not drawn do not advance.

    Args:
        seeds: (B,) the episodes' seeds.
        purpose: a :mod:`ucmesl_cli.seeds` tag (the simulator's and the estimator's streams
            of one episode differ).
    """

    def __init__(self, seeds: Sequence[int] | np.ndarray, purpose: int) -> None:
        self.purpose = int(purpose)
        self.state = stream_state(seeds, self.purpose)
        self.n = self.state.size
        self._all = np.arange(self.n, dtype=np.int64)

    def seed_rows(self, rows: Sequence[int] | np.ndarray,
                  seeds: Sequence[int] | np.ndarray) -> None:
        """Rows ``rows`` start the streams of new episodes with ``seeds``."""
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        self.state[idx] = stream_state(seeds, self.purpose)

    def _rows(self, rows: np.ndarray | None) -> np.ndarray:
        if rows is None:
            return self._all
        return np.ascontiguousarray(rows, dtype=np.int64).reshape(-1)

    def random(self, m: int | None = None, rows: np.ndarray | None = None) -> np.ndarray:
        """Uniforms in [0, 1): (k, m), or (k,) for ``m=None``."""
        idx = self._rows(rows)
        out = np.empty((idx.size, 1 if m is None else int(m)))
        _uniform_rows(self.state, idx, out.shape[1], out)
        return out[:, 0] if m is None else out

    def standard_normal(self, m: int | None = None,
                        rows: np.ndarray | None = None) -> np.ndarray:
        """Standard normals: (k, m), or (k,) for ``m=None``."""
        idx = self._rows(rows)
        out = np.empty((idx.size, 1 if m is None else int(m)))
        _normal_rows(self.state, idx, out.shape[1], out)
        return out[:, 0] if m is None else out

    def random_items(self, owners: np.ndarray, m: int,
                     among: np.ndarray | None = None) -> np.ndarray:
        """(N, m) uniforms for N items, item ``i`` belonging to row ``owners[i]``.

        A row's items take its values in their order in ``owners`` (so a row's draws depend
        on its own items only). Each row of ``among`` (default: the owners) makes one call,
        with or without items; every owner must be among them.
        """
        return self._items(owners, m, among, False)

    def normal_items(self, owners: np.ndarray, m: int,
                     among: np.ndarray | None = None) -> np.ndarray:
        """(N, m) standard normals for N items of rows ``owners``, as :meth:`random_items`."""
        return self._items(owners, m, among, True)

    def _items(self, owners: np.ndarray, m: int, among: np.ndarray | None,
               normal: bool) -> np.ndarray:
        owners = np.ascontiguousarray(owners, dtype=np.int64).reshape(-1)
        callers = (np.zeros(0, dtype=np.int64) if among is None
                   else np.ascontiguousarray(among, dtype=np.int64).reshape(-1))
        if among is not None and callers.size == 0 and owners.size:
            raise ValueError("every item's row must be among the calling rows")
        out = np.empty((owners.size, int(m)))
        code = _items_kernel(self.state, owners, callers, int(m), normal, out)
        if code == 1:
            raise ValueError("every item's row must be among the calling rows")
        if code == 2:
            raise ValueError(f"rows must lie in [0, {self.n})")
        return out

    def bits(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(k,) uint64: one 64-bit value per row (e.g. the seed of a row's compiled draws)."""
        idx = self._rows(rows)
        out = np.empty(idx.size, dtype=np.uint64)
        _bits_rows(self.state, idx, out)
        return out


def episode_seeds(seed: int, stream: int, start: int, count: int) -> np.ndarray:
    """(count,) uint64 seeds of episodes ``start .. start + count - 1`` of ``stream`` (an
    iteration, or a named stage) under run ``seed``: the same episode gets the same seed
    whatever chunk, batch or slot runs it."""
    base = np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, np.uint64)[0]
    with np.errstate(over="ignore"):
        return np.array([mix64(base + np.uint64(start + i) * _GAMMA) for i in range(count)],
                        dtype=np.uint64)


def as_episode_seeds(seed: int | Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    """(n,) uint64 episode seeds: ``seed`` itself when it is one per episode, else the
    seeds of episodes ``0 .. n - 1`` of stream 0 under the run seed ``seed``."""
    arr = np.asarray(seed)
    if arr.ndim == 0:
        return episode_seeds(int(seed), 0, 0, n)
    keys = _keys(arr)
    if keys.size != n:
        raise ValueError(f"need one episode seed per episode ({n}), got {keys.size}")
    return keys


def as_streams(rng: RowStreams | np.random.Generator, n: int) -> RowStreams:
    """``rng`` itself, or for a numpy Generator the streams of ``n`` episodes whose seeds it
    draws (a convenience for using a component on its own)."""
    if isinstance(rng, RowStreams):
        if rng.n != n:
            raise ValueError(f"the streams have {rng.n} rows, the batch {n}")
        return rng
    if isinstance(rng, np.random.Generator):
        return RowStreams(rng.integers(0, 2 ** 63, size=n, dtype=np.int64).view(np.uint64), 0)
    raise TypeError(f"expected RowStreams or numpy Generator, got {type(rng).__name__}")
