"""The grid of elites an archive file holds (Sec. 5.2.3): cells, descriptors, Q, metrics.

:class:`EliteGrid` is a 3-D grid of elites indexed by the normalised descriptor, read-only:
what an archive file stores and what every reader of one (the API, the selectors, the
experiments and plots) sees. It keeps its rows in cell (flat-index) order, so every read is
ordered by cell and a reloaded archive gives exactly the same reads as the original.
:class:`~ucmesl_cli.qd.archive.SkillArchive`, the MAP-Elites archive of a run, is an
``EliteGrid`` that also takes candidates by the Sec. 5.2.3 insertion rule (through pyribs).

The cell of a normalised descriptor is :func:`cell_index`, ``floor(b * N)`` (b = 1 in the
last bin); the descriptor's axes are :data:`DESCRIPTOR_NAMES`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

DESCRIPTOR_NAMES = ("rho", "eta", "kappa")
"""Names of the three descriptor components, in grid-axis order (Sec. 5.2.1)."""

_RESERVED = {"solution", "objective", "measures", "threshold", "index"}
"""Column names the rows use (and pyribs reserves), never a metric's."""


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
    b = np.asarray(b, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3:
        raise ValueError(f"b must have shape (N, 3), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError("descriptors must be finite")
    dims = np.asarray(grid, dtype=np.int64)
    if dims.shape != (3,) or np.any(dims < 1):
        raise ValueError(f"grid must be three positive bin counts, got {list(grid)}")
    return np.clip(np.floor(b * dims).astype(np.int64), 0, dims - 1)


@dataclass
class Elite:
    """One filled cell of the archive."""

    cell: tuple[int, int, int]
    """Grid index (i_rho, i_eta, i_kappa)."""
    index: int
    """Flat (row-major) cell index in [0, prod(grid))."""
    descriptor: np.ndarray
    """(3,) normalised descriptor (rho, eta, kappa)."""
    quality: float
    """Q of the elite (Sec. 5.2.2)."""
    metrics: dict[str, float]
    """Per-episode means of the recorded metrics."""
    genome: Any
    """The stored solution (a Genome, or whatever object was added)."""


class EliteGrid:
    """A 3-D grid of elites indexed by the normalised descriptor (Sec. 5.2), read-only.

    Args:
        grid: bins per descriptor axis (``cfg.descriptor.grid``).
        metric_names: names of the per-metric means kept next to each elite; each must be a
            Python identifier other than the rows' own column names.
    """

    def __init__(self, *, grid: Sequence[int], metric_names: Sequence[str] = ()) -> None:
        self.grid = tuple(int(g) for g in grid)
        if len(self.grid) != 3 or min(self.grid) < 1:
            raise ValueError(f"grid must be three positive bin counts, got {list(grid)}")
        self.metric_names = tuple(metric_names)
        for name in self.metric_names:
            if not name.isidentifier() or name in _RESERVED:
                raise ValueError(f"invalid metric name {name!r}: use a Python identifier "
                                 f"other than {', '.join(sorted(_RESERVED))}")
        if len(set(self.metric_names)) != len(self.metric_names):
            raise ValueError(f"metric names must be unique, got {list(self.metric_names)}")
        self._rows = self._empty_rows()
        """The elites in flat-index order: ``index``, ``solution``, ``objective``,
        ``measures`` and one column per metric (what every read serves)."""

    @classmethod
    def from_config(cls, cfg: Any, metric_names: Sequence[str] = ()) -> Self:
        """An empty archive with the grid of ``cfg.descriptor``."""
        return cls(grid=cfg.descriptor.grid, metric_names=metric_names)

    def _empty_rows(self) -> dict[str, np.ndarray]:
        rows = {"index": np.zeros(0, dtype=np.int32), "solution": np.empty(0, dtype=object),
                "objective": np.zeros(0), "measures": np.zeros((0, 3))}
        rows.update({m: np.zeros(0) for m in self.metric_names})
        return rows

    @classmethod
    def from_rows(cls, *, grid: Sequence[int], metric_names: Sequence[str],
                  cells: np.ndarray, genomes: Sequence[Any], descriptors: np.ndarray,
                  quality: np.ndarray, metrics: dict[str, np.ndarray]) -> Self:
        """A grid holding the given elites as they are (a reader's constructor; no insertion
        rule runs).

        Args:
            grid: bins per axis.
            metric_names: the metric columns.
            cells: (K, 3) distinct grid cells, each ``floor(descriptor * grid)``.
            genomes, descriptors, quality, metrics: the K elites, as for :meth:`add`.
        """
        out = cls(grid=grid, metric_names=metric_names)
        k = len(genomes)
        flat = (np.ravel_multi_index(np.asarray(cells, dtype=np.int64).reshape(-1, 3).T,
                                     out.grid).astype(np.int32) if k
                else np.zeros(0, dtype=np.int32))
        if len(np.unique(flat)) != k:
            raise ValueError("from_rows needs one elite per cell")
        order = np.argsort(flat, kind="stable")
        solutions = np.empty(k, dtype=object)
        for i, g in enumerate(genomes):
            solutions[i] = g
        out._rows = {"index": flat[order], "solution": solutions[order],
                     "objective": np.asarray(quality, dtype=np.float64).reshape(k)[order],
                     "measures": np.asarray(descriptors, dtype=np.float64).reshape(k, 3)[order]}
        out._rows.update({m: np.asarray(metrics[m], dtype=np.float64).reshape(k)[order]
                          for m in out.metric_names})
        return out

    @property
    def cells(self) -> int:
        """Total number of cells (800 for the paper's grid)."""
        return int(np.prod(self.grid))

    def __len__(self) -> int:
        return len(self._rows["index"])

    @property
    def empty(self) -> bool:
        """True when no cell is filled."""
        return len(self) == 0

    def _sorted(self) -> dict[str, np.ndarray]:
        return self._rows

    def _grid_index(self, flat: np.ndarray) -> np.ndarray:
        """(N, 3) int32 grid indices of flat (row-major) cell indices, as pyribs numbers them."""
        return np.column_stack(np.unravel_index(np.asarray(flat, dtype=np.int64),
                                                self.grid)).astype(np.int32).reshape(-1, 3)

    def filled_cells(self) -> np.ndarray:
        """(K, 3) int32 grid indices of the filled cells, in flat-index order."""
        return self._grid_index(self._rows["index"])

    def qualities(self) -> np.ndarray:
        """(K,) Q of the filled cells, in flat-index order."""
        return self._sorted()["objective"]

    def qd_score(self) -> float:
        """Sum of Q over filled cells (Sec. 5.2.3), without pyribs' offset."""
        # Summed in cell order so a reloaded archive gives the identical float.
        return float(np.sum(self.qualities()))

    def coverage(self) -> float:
        """Filled cells / total cells (Sec. 5.2.3)."""
        return len(self) / self.cells

    def summary(self) -> dict[str, float]:
        """Filled cells, coverage, QD-score and max/mean/min Q (NaN when empty)."""
        q = self._rows["objective"]
        return {
            "filled": float(len(q)), "coverage": self.coverage(), "qd_score": float(q.sum()),
            "max_q": float(q.max()) if len(q) else np.nan,
            "mean_q": float(q.mean()) if len(q) else np.nan,
            "min_q": float(q.min()) if len(q) else np.nan,
        }

    def elite_at(self, cell: Sequence[int]) -> Elite | None:
        """The elite of grid cell ``cell``, or None if it is empty."""
        cell = np.asarray([cell], dtype=np.int64)
        if cell.shape != (1, 3) or np.any(cell < 0) or np.any(cell >= np.asarray(self.grid)):
            raise ValueError(f"cell must be three indices inside the grid {self.grid}")
        flat = int(np.ravel_multi_index(cell[0], self.grid))
        data = self._sorted()
        i = int(np.searchsorted(data["index"], flat))
        if i == len(data["index"]) or data["index"][i] != flat:
            return None
        return self._elite({k: v[i] for k, v in data.items()}, flat)

    def elites(self) -> Iterator[Elite]:
        """Every elite, in flat-index order."""
        data = self._sorted()
        for i in range(len(data["index"])):
            yield self._elite({k: v[i] for k, v in data.items()}, int(data["index"][i]))

    def _elite(self, row: dict[str, Any], flat: int) -> Elite:
        cell = self._grid_index(np.asarray([flat]))[0]
        return Elite(cell=(int(cell[0]), int(cell[1]), int(cell[2])), index=flat,
                     descriptor=np.asarray(row["measures"], dtype=np.float64).copy(),
                     quality=float(row["objective"]),
                     metrics={m: float(row[m]) for m in self.metric_names},
                     genome=row["solution"])

    def as_arrays(self) -> dict[str, Any]:
        """Everything in the archive as arrays in flat-index order.

        Returns:
            Dict with ``index`` (K, 3) int32 grid indices, ``descriptor`` (K, 3),
            ``quality`` (K,), ``metrics`` (dict of (K,)), ``genomes`` (list of K solutions).
        """
        data = self._sorted()
        return {
            "index": self._grid_index(data["index"]),
            "descriptor": data["measures"].astype(np.float64),
            "quality": data["objective"].astype(np.float64),
            "metrics": {m: data[m].astype(np.float64) for m in self.metric_names},
            "genomes": list(data["solution"]),
        }


__all__ = ["DESCRIPTOR_NAMES", "Elite", "EliteGrid", "cell_index"]
