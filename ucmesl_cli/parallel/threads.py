"""Thread pools of numba and torch, set in one place.

Batch-1 missions (the sub-missions of the RL environments) and small networks gain nothing
from numba's parallel kernels or torch's intra-op threads; on shared cores those threads
only spin against each other (a batch-1 mission step is ~14x slower with them,
``docs/performance.md``).
"""

from __future__ import annotations


def single_threaded() -> tuple[int, int]:
    """Run torch and numba on one thread each; returns the previous (torch, numba) counts."""
    import numba
    import torch

    previous = (torch.get_num_threads(), numba.get_num_threads())
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    return previous


def restore_threads(previous: tuple[int, int]) -> None:
    """Undo :func:`single_threaded` with the counts it returned."""
    import numba
    import torch

    torch.set_num_threads(previous[0])
    numba.set_num_threads(previous[1])
