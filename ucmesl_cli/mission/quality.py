"""The quality objective Q of a skill (Sec. 5.2.2).

``Q = w1 S_victim + w2 S_coverage - w3 rho - w4 S_energy - w5 S_collision`` with

* ``S_victim = sum_j exp(-alpha t_j)`` over confirmed victims, t_j the confirmation time in s;
* ``S_coverage``: explored fraction of the free cells;
* ``rho``: the *normalised* risk exposure, the same number as the descriptor's first axis;
* ``S_energy = mean_t (|v_t| + lambda |omega_t|)``;
* ``S_collision = N_collisions + beta N_near_miss``.

All functions are batch-first and broadcast over leading axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def victim_score(times: np.ndarray, alpha: float) -> float:
    """S_victim = sum over confirmed victims of exp(-alpha t_j) (Sec. 5.2.2).

    Args:
        times: (k,) confirmation times in s of one episode's victims (k may be 0).
        alpha: decay rate in 1/s (``cfg.quality.alpha``).

    Returns:
        The score; 0 when no victim was confirmed.
    """
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    if np.any(times < 0) or not np.all(np.isfinite(times)):
        raise ValueError("victim confirmation times must be finite and >= 0")
    return float(np.exp(-alpha * times).sum())


def victim_scores(times: Sequence[np.ndarray], alpha: float) -> np.ndarray:
    """(n,) S_victim of n episodes, given a list of their confirmation-time arrays."""
    return np.array([victim_score(t, alpha) for t in times], dtype=np.float64)


def energy_score(v: np.ndarray, omega: np.ndarray, energy_lambda: float) -> np.ndarray:
    """S_energy = (1/T) sum_t |v_t| + lambda |omega_t| over the last axis (Sec. 5.2.2).

    Args:
        v: (..., T) linear speeds in m/s.
        omega: (..., T) angular rates in rad/s.
        energy_lambda: weight of |omega| (``cfg.quality.energy_lambda``).

    Returns:
        (...,) mean per-step energy (a 0-d array for 1-d inputs).
    """
    v = np.asarray(v, dtype=np.float64)
    omega = np.asarray(omega, dtype=np.float64)
    return np.mean(np.abs(v) + energy_lambda * np.abs(omega), axis=-1)


def collision_score(collisions: np.ndarray, near_misses: np.ndarray, beta: float
                    ) -> np.ndarray:
    """S_collision = N_collisions + beta N_near_miss (Sec. 5.2.2)."""
    return (np.asarray(collisions, dtype=np.float64)
            + beta * np.asarray(near_misses, dtype=np.float64))


def quality(s_victim: np.ndarray, s_coverage: np.ndarray, rho: np.ndarray,
            s_energy: np.ndarray, s_collision: np.ndarray, weights: Sequence[float]
            ) -> np.ndarray:
    """Q = w1 S_victim + w2 S_coverage - w3 rho - w4 S_energy - w5 S_collision (Sec. 5.2.2).

    ``rho`` is the normalised risk exposure in [0, 1] (Eq. A1): the symbol is the first
    component of b(pi), which Sec. 5.2.1 defines as normalised, and using it keeps the
    penalty on the same scale as the descriptor axis the selector reads.

    Args:
        s_victim: (...,) victim discovery scores.
        s_coverage: (...,) coverage fractions in [0, 1].
        rho: (...,) normalised risk exposure in [0, 1].
        s_energy: (...,) energy penalties.
        s_collision: (...,) collision penalties.
        weights: w1..w5 (``cfg.quality.weights``).

    Returns:
        (...,) quality values (float64; a 0-d array for scalar inputs).
    """
    if len(weights) != 5:
        raise ValueError(f"weights must hold w1..w5, got {len(weights)} values")
    w1, w2, w3, w4, w5 = (float(w) for w in weights)
    return (w1 * np.asarray(s_victim, dtype=np.float64)
            + w2 * np.asarray(s_coverage, dtype=np.float64)
            - w3 * np.asarray(rho, dtype=np.float64)
            - w4 * np.asarray(s_energy, dtype=np.float64)
            - w5 * np.asarray(s_collision, dtype=np.float64))
