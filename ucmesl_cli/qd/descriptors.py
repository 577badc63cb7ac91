"""The archive side of the behaviour descriptors (Sec. 5.2.1, 5.2.3, App. A.1-A.2).

The per-episode descriptor ``b = (rho, eta, kappa)`` is computed by the mission's episode
accumulator (``mission/metrics.py``); here are the pilot-episode percentiles its raw values
are normalised with (App. A.1). The grid cell of a normalised descriptor on the
``10 x 10 x 8`` grid (Sec. 5.2.3, App. A.2) is ``storage/elites.py::cell_index``, beside the
grid of elites an archive file holds.
"""

from __future__ import annotations

import numpy as np

PERCENTILE_LEVELS = (1.0, 99.0)
"""Pilot-episode percentiles mapped to 0 and 1 (App. A.1; the config has no field) (ours)."""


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


def _check_batch3(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {x.shape}")
    return x
