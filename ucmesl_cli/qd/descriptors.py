"""The archive side of the behaviour descriptors (Sec. 5.2.1, 5.2.3, App. A.1-A.2).

The per-episode descriptor ``b = (rho, eta, kappa)`` is computed by the mission's episode
accumulator (``mission/metrics.py``); here are the pilot-episode percentiles its raw values
are normalised with (App. A.1) and the grid cell of a normalised descriptor on the
``10 x 10 x 8`` grid (Sec. 5.2.3, App. A.2).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

DESCRIPTOR_NAMES = ("rho", "eta", "kappa")
"""Names of the three descriptor components, in grid-axis order (Sec. 5.2.1)."""

PERCENTILE_LEVELS = (1.0, 99.0)
"""Pilot-episode percentiles mapped to 0 and 1 (App. A.1; config.py has no field) (ours)."""


def percentile_ranges(raw: np.ndarray, low: float = PERCENTILE_LEVELS[0],
                      high: float = PERCENTILE_LEVELS[1]) -> np.ndarray:
    """The [p_low, p_high] percentiles of each raw descriptor column (App. A.1).

    Args:
        raw: (N, 3) raw descriptors of pilot episodes.
        low: lower percentile (App. A.1 uses 1).
        high: upper percentile (App. A.1 uses 99).

    Returns:
        (3, 2) array of [p_low, p_high] per descriptor.
    """
    raw = _check_batch3(raw, "raw")
    if len(raw) == 0:
        raise ValueError("need at least one pilot episode to compute percentiles")
    return np.stack([np.percentile(raw, low, axis=0), np.percentile(raw, high, axis=0)], axis=1)


def cell_index(b: np.ndarray, grid: Sequence[int]) -> np.ndarray:
    """Grid cell c(b) = floor(b * [N_rho, N_eta, N_kappa]) (Sec. 5.2.3).

    b = 1 falls into the last bin (App. A.2 bins are closed at the top), so every point of
    [0, 1]^3 has a cell.

    Args:
        b: (N, 3) normalised descriptors in [0, 1].
        grid: the three bin counts (``cfg.descriptor.grid``).

    Returns:
        (N, 3) int64 cell indices.
    """
    b = _check_batch3(b, "b")
    if not np.all(np.isfinite(b)):
        raise ValueError("descriptors must be finite")
    dims = np.asarray(grid, dtype=np.int64)
    if dims.shape != (3,) or np.any(dims < 1):
        raise ValueError(f"grid must be three positive bin counts, got {list(grid)}")
    return np.clip(np.floor(b * dims).astype(np.int64), 0, dims - 1)


def _check_batch3(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {x.shape}")
    return x
