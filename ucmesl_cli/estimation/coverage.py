"""Coverage S_coverage = |F_explored| / |F| of the onboard occupancy map (Sec. 5.2.2, Eq. 3).

F is the set of ground-truth free cells (``World.free_mask``, at the map resolution); a cell is
explored when its occupancy belief is known: p > known_hi or p < known_lo ("log-odds
certainty exceeding 0.7"). Explored counts the robot's own belief, so a drift-smeared map
explores cells off the true free space and misses others, as on a real robot.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli.estimation.occupancy import OccupancyGrid


def explored_free_cells(occ: OccupancyGrid, free_masks: list[np.ndarray] | None = None,
                        *, rescan: bool = False) -> np.ndarray:
    """(B,) int64 |F_explored|: ground-truth free cells whose occupancy is known.

    With the grid's own free masks (the ones it was built or reset with, or ``free_masks``
    None) this reads the counters the scan kernel keeps, O(B); otherwise, or with
    ``rescan=True``, it recounts the grids.

    Args:
        occ: the occupancy maps.
        free_masks: B ground-truth free masks, each of the episode's grid shape.
        rescan: force the full recount (the reference for the incremental counters).
    """
    if free_masks is None:
        if not occ.has_free_masks:
            raise ValueError("this OccupancyGrid has no free masks; pass free_masks, or build "
                             "it with OccupancyGrid(..., free_masks=...)")
        if not rescan:
            return occ.n_known_free.copy()
        free_masks = [occ.free[b, :ny, :nx] for b, (ny, nx) in enumerate(occ.shapes)]
    elif not rescan and occ.masks_match(free_masks):
        return occ.n_known_free.copy()
    if len(free_masks) != occ.n:
        raise ValueError(f"got {len(free_masks)} free masks for {occ.n} episodes")
    out = np.zeros(occ.n, dtype=np.int64)
    for b, mask in enumerate(free_masks):
        known = occ.known_mask(b)
        if mask.shape != known.shape:
            raise ValueError(f"free mask of episode {b} has shape {mask.shape}, grid is "
                             f"{known.shape}")
        out[b] = int(np.count_nonzero(known & mask))
    return out


def coverage(occ: OccupancyGrid, free_masks: list[np.ndarray] | None = None, *,
             rescan: bool = False) -> np.ndarray:
    """(B,) fraction of ground-truth free cells whose occupancy is known (Sec. 5.2.2).

    Args:
        occ: the occupancy maps.
        free_masks: B ``World.free_mask`` arrays; None uses the masks the grid was built with.
            Passing the same arrays reads the incremental counters (O(B)); other arrays are
            recounted.
        rescan: force the full recount.

    Returns:
        (B,) coverage in [0, 1]; 0 for an episode without free cells.
    """
    explored = explored_free_cells(occ, free_masks, rescan=rescan)
    if free_masks is None or occ.masks_match(free_masks):
        total = occ.n_free
    else:
        total = np.array([int(np.count_nonzero(m)) for m in free_masks], dtype=np.int64)
    return np.where(total > 0, explored / np.maximum(total, 1), 0.0)
