"""Log-odds and entropy helpers shared by the onboard maps (Sec. 4.1, 4.2).

All entropies are in bits. Occupancy cell entropy is the binary Shannon entropy, 1 bit at
p = 0.5 (Sec. 4.2). The semantic entropy is the Shannon entropy of the Dirichlet posterior
mean over the class set C, divided by log2 |C| so that it lies in [0, 1] like the occupancy
entropy (Sec. 4.2 prints it unnormalised, in no stated base; normalising makes
``H_sem_global`` directly comparable with ``H_global`` in g_t).

The map kernels read H(l) and the expected information gain G(l) from tables over the clamped
log-odds range with :func:`lookup_linear` (numba), which is cheaper than exp and log per
touched cell; the array functions are plain numpy for callers and tests.
"""

from __future__ import annotations

import math

import numpy as np

from ucmesl_cli._jit import njit

_LN2 = math.log(2.0)


def logodds(p: np.ndarray | float) -> np.ndarray:
    """Log-odds l = log(p / (1 - p)) in nats, elementwise (Sec. 4.1)."""
    p = np.asarray(p, dtype=np.float64)
    return np.log(p) - np.log1p(-p)


def prob(log_odds: np.ndarray | float) -> np.ndarray:
    """Probability p = 1 / (1 + exp(-l)) from log-odds l, elementwise."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(log_odds, dtype=np.float64)))


def cell_entropy(p: np.ndarray | float) -> np.ndarray:
    """Binary Shannon entropy H(p) in bits, with 0 log 0 = 0 (Sec. 4.2).

    Args:
        p: occupancy probabilities of any shape, in [0, 1].

    Returns:
        Array of the same shape; 1 at p = 0.5, 0 at p in {0, 1}.
    """
    p = np.asarray(p, dtype=np.float64)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        hp = np.where(p > 0.0, -p * np.log2(np.where(p > 0.0, p, 1.0)), 0.0)
        hq = np.where(q > 0.0, -q * np.log2(np.where(q > 0.0, q, 1.0)), 0.0)
    return hp + hq


def entropy_from_logodds(log_odds: np.ndarray | float) -> np.ndarray:
    """H(p) in bits evaluated directly from log-odds l (stable for large |l|).

    H = (log1p(e) + |l| e / (1 + e)) / ln 2 with e = exp(-|l|).
    """
    a = np.abs(np.asarray(log_odds, dtype=np.float64))
    e = np.exp(-a)
    return (np.log1p(e) + a * e / (1.0 + e)) / _LN2


def dirichlet_entropy(alpha: np.ndarray) -> np.ndarray:
    """Normalised entropy of the mean class posterior of Dirichlet counts (Sec. 4.2).

    H_sem = -sum_c pi_c log2 pi_c / log2 |C| with pi = alpha / sum(alpha), so a uniform
    posterior gives 1 and a one-hot posterior gives 0.

    Args:
        alpha: (..., C) positive Dirichlet parameters (prior plus pseudo-counts), C >= 2.

    Returns:
        (...) entropies in [0, 1].
    """
    alpha = np.asarray(alpha, dtype=np.float64)
    n_classes = alpha.shape[-1]
    if n_classes < 2:
        raise ValueError(f"dirichlet_entropy needs at least 2 classes, got {n_classes}")
    pi = alpha / alpha.sum(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(pi > 0.0, -pi * np.log2(np.where(pi > 0.0, pi, 1.0)), 0.0)
    return terms.sum(axis=-1) / math.log2(n_classes)


def entropy_table(clamp: float, n: int = 16385) -> tuple[np.ndarray, float, float]:
    """Tabulated H(l) in bits on an even grid over [-clamp, clamp], for :func:`lookup_linear`.

    With the default 16385 points the linear interpolation error is below 1e-7 bits.

    Returns:
        table: (n,) entropies; lo: -clamp; scale: points per unit log-odds.
    """
    grid = np.linspace(-clamp, clamp, n)
    return entropy_from_logodds(grid), -clamp, (n - 1) / (2.0 * clamp)


def expected_gain_table(l_occ: float, l_free: float, clamp: float,
                        n: int = 16385) -> tuple[np.ndarray, float, float]:
    """Tabulated expected entropy reduction of one observation, as a function of log-odds.

    G(l) = H(l) - [p H(l + l_occ) + (1 - p) H(l + l_free)], p = prob(l), with the updated
    log-odds clamped to [-clamp, clamp] as in the occupancy filter (Sec. 5.4.4).

    Returns:
        table: (n,) G on an even grid over [-clamp, clamp].
        lo: the grid's first log-odds value (-clamp).
        scale: cells per unit log-odds, so index = (l - lo) * scale.
    """
    grid = np.linspace(-clamp, clamp, n)
    p = prob(grid)
    h_now = entropy_from_logodds(grid)
    h_occ = entropy_from_logodds(np.clip(grid + l_occ, -clamp, clamp))
    h_free = entropy_from_logodds(np.clip(grid + l_free, -clamp, clamp))
    table = h_now - (p * h_occ + (1.0 - p) * h_free)
    return table, -clamp, (n - 1) / (2.0 * clamp)


@njit(cache=True)
def lookup_linear(table: np.ndarray, lo: float, scale: float, x: float) -> float:
    """Linear interpolation in an evenly spaced table (numba); clamps outside the range."""
    u = (x - lo) * scale
    last = table.shape[0] - 1
    if u <= 0.0:
        return table[0]
    if u >= last:
        return table[last]
    i = int(u)
    w = u - i
    return table[i] * (1.0 - w) + table[i + 1] * w
