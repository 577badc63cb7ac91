"""Compiled scalar helpers that give numpy's bits, shared by the kernels of several modules.

numba inlines them into their callers; an edit of this file recompiles every kernel of the
package (``ucmesl_cli/_jit.py``, ``HELPER_MODULES``).
"""

from __future__ import annotations

import math

from ucmesl_cli._jit import njit


@njit(cache=True, inline="always")
def clip_scalar(x, lo, hi):  # pragma: no cover
    """``np.clip`` of one float where no bound is a signed zero (NaN stays NaN).

    At a zero bound numpy itself keeps a -0.0 in arrays shorter than 7 and not in longer
    ones, which no scalar rule reproduces; callers keep numpy's clip for that case
    (:func:`clip_actions`)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True)
def clip_actions(a, done, v_max, omega_max, v, omega):  # pragma: no cover
    """``np.clip`` of the (B, 2) actions ``a`` to [0, v_max] and [-omega_max, omega_max]
    into ``v`` and ``omega``, 0 for the ``done`` rows.

    Returns False, with nothing to trust, where numpy's clip must be the reference: a bound
    that is not positive, or a -0.0 speed at the zero bound (numpy returns -0.0 there in
    arrays shorter than 7 and +0.0 in longer ones)."""
    if not (v_max > 0.0 and omega_max > 0.0):
        return False
    for b in range(a.shape[0]):
        x = a[b, 0]
        if x == 0.0 and math.copysign(1.0, x) < 0.0:
            return False
        if done[b]:
            v[b] = 0.0
            omega[b] = 0.0
        else:
            v[b] = clip_scalar(x, 0.0, v_max)
            omega[b] = clip_scalar(a[b, 1], -omega_max, omega_max)
    return True


@njit(cache=True)
def and_rows(a, b, out):  # pragma: no cover
    """``out = a & b`` of two (B,) bool masks; returns ``out.sum()``."""
    count = 0
    for i in range(out.size):
        hit = a[i] and b[i]
        out[i] = hit
        count += hit
    return count


@njit(cache=True)
def pairwise_leaf(a, lo, n):  # pragma: no cover
    """numpy's pairwise sum of ``a[lo:lo + n]`` for n <= 128 terms (one leaf of its
    recursion): a plain sum below 8 terms, else eight partial sums combined as numpy does."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    m = n - n % 8
    while i < m:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res
