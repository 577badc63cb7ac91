"""Row selection for per-episode kernels that may compute only some rows of a batch.

A kernel given ``rows`` (episode indices) computes those rows only and writes them into
``out``, whose other rows it keeps: a finished episode's readings stand still that way
(``docs/deviations.md``, "A finished episode is switched off").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def selected_rows(n: int, rows: np.ndarray | Sequence[int] | None, out: np.ndarray | None,
                  shape: tuple[int, ...], dtype: type | np.dtype,
                  what: str) -> tuple[np.ndarray, np.ndarray]:
    """The rows to compute, (k,) int64 (every one of ``n`` when ``rows`` is None), and the
    array to write them into: ``out`` (checked: C-contiguous, ``shape``, ``dtype``), or a new
    one when ``out`` is None, which needs ``rows`` None. ``what`` names the caller in errors.
    """
    if type(shape) is not tuple:
        shape = tuple(shape)
    if out is None:
        if rows is not None:
            raise ValueError(f"{what}(rows=...) writes into out: give the other rows' values")
        out = np.empty(shape, dtype=dtype)
    elif out.shape != shape or out.dtype != dtype or not out.flags.c_contiguous:
        raise ValueError(f"{what}: out must be a C-contiguous {np.dtype(dtype).name} "
                         f"{tuple(int(s) for s in shape)} array")
    if rows is None:
        which = np.arange(n, dtype=np.int64)
    elif isinstance(rows, np.ndarray) and rows.dtype == np.int64 and rows.ndim == 1 \
            and rows.flags.c_contiguous:
        which = rows
    else:
        which = np.ascontiguousarray(rows, dtype=np.int64).reshape(-1)
    return which, out


def per_episode(value: np.ndarray | float, n: int) -> np.ndarray:
    """(n,) C-contiguous float64: ``value`` itself if it is one already (read only, never
    written), else one per episode as ``np.broadcast_to(value, (n,))`` gives them."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (n,) and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(np.broadcast_to(a, (n,)))
