"""The MAP-Elites skill archive (Sec. 5.2, 5.2.3), on top of pyribs' ``GridArchive``.

pyribs inserts the elites: the solution field has ``dtype=object`` so a cell holds a
:class:`~ucmesl_cli.skills.genome.Genome` (or any object, e.g. a genome id), the objective is
Q, the measures are the normalised descriptor, and each per-episode-mean metric is an extra
float field. The archive keeps a copy of its rows in cell order, which every read serves, and
builds pyribs' archive only on its first ``add``: a loaded archive is read, inspected and
plotted without importing pyribs (which loads torch and scikit-learn). The measure space is ``[0, 1]^3`` with pyribs' index epsilon set to 0, so the
cell of a descriptor is exactly ``floor(b * N)`` of Sec. 5.2.3 (b = 1 in the last bin), the
same as :func:`ucmesl_cli.qd.descriptors.cell_index`.

pyribs' ``add`` with its defaults (``learning_rate=1``, ``threshold_min=-inf``) is the
Sec. 5.2.3 rule: a cell's threshold is its elite's Q, a candidate goes in only if its Q is
strictly greater (an empty cell has threshold -inf), and within one batch the best candidate
per cell wins, the earliest on ties -- the same outcome as inserting the batch one by one.

Two things are done here rather than by pyribs: the QD-score is the plain sum of Q over filled
cells (Sec. 5.2.3; pyribs' ``stats.qd_score`` subtracts ``qd_score_offset`` per elite), and
every read is ordered by cell index, so the parent list the loop draws from (Alg. 1 line 7,
``ucmesl_cli.skills.variation.reproduce``) does not depend on insertion history and a
reloaded archive gives exactly the same draws as the original.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ribs.archives import GridArchive

_RESERVED = {"solution", "objective", "measures", "threshold", "index"}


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


class SkillArchive:
    """A 3-D grid of elites indexed by the normalised descriptor (Sec. 5.2).

    Args:
        grid: bins per descriptor axis (``cfg.descriptor.grid``).
        metric_names: names of the per-metric means kept next to each elite; each must be a
            Python identifier other than pyribs' reserved field names.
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
        self.last_add_value = np.zeros(0)
        """pyribs' ``value`` of the last :meth:`add` (the Q gained in each candidate's cell:
        Q for a new cell, Q minus the old elite's for an improvement), for improvement
        emitters."""
        self._rows = self._empty_rows()
        """The elites in flat-index order: ``index``, ``solution``, ``objective``,
        ``measures`` and one column per metric (what every read serves)."""
        self._ribs: GridArchive | None = None
        """pyribs' archive, built on the first :meth:`add` (reading never needs it)."""

    @classmethod
    def from_config(cls, cfg: Any, metric_names: Sequence[str] = ()) -> SkillArchive:
        """An empty archive with the grid of ``cfg.descriptor``."""
        return cls(grid=cfg.descriptor.grid, metric_names=metric_names)

    def _empty_rows(self) -> dict[str, np.ndarray]:
        rows = {"index": np.zeros(0, dtype=np.int32), "solution": np.empty(0, dtype=object),
                "objective": np.zeros(0), "measures": np.zeros((0, 3))}
        rows.update({m: np.zeros(0) for m in self.metric_names})
        return rows

    def _pyribs(self) -> GridArchive:
        """pyribs' archive holding exactly the current elites (built on first use).

        Imported here: pyribs takes seconds to import (it loads torch and scikit-learn),
        which reading, inspecting and plotting an archive never need.
        """
        if self._ribs is None:
            from ribs.archives import GridArchive

            self._ribs = GridArchive(
                solution_dim=(), dims=list(self.grid), ranges=[(0.0, 1.0)] * 3, epsilon=0.0,
                solution_dtype=object,
                extra_fields={m: ((), np.float64) for m in self.metric_names})
            if len(self):
                # One elite per cell and empty thresholds: every row goes in unchanged.
                r = self._rows
                self._ribs.add(r["solution"], r["objective"], r["measures"],
                               **{m: r[m] for m in self.metric_names})
        return self._ribs

    def _sync(self) -> None:
        """Re-read the rows from pyribs after it changed them."""
        data = self._ribs.data()
        order = np.argsort(data["index"], kind="stable")
        self._rows = {k: data[k][order] for k in ("index", "solution", "objective",
                                                  "measures", *self.metric_names)}

    @classmethod
    def from_rows(cls, *, grid: Sequence[int], metric_names: Sequence[str],
                  cells: np.ndarray, genomes: Sequence[Any], descriptors: np.ndarray,
                  quality: np.ndarray, metrics: dict[str, np.ndarray]) -> SkillArchive:
        """An archive holding the given elites as they are (a reader's constructor; no
        insertion rule runs and pyribs is not imported).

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
    def ribs_archive(self) -> GridArchive:
        """The underlying pyribs archive (for pyribs' plotting helpers; do not add to it)."""
        return self._pyribs()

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

    def add(self, genomes: Sequence[Any], descriptors: np.ndarray, quality: np.ndarray,
            metrics: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Offer a batch of candidates to the archive (Sec. 5.2.3, Alg. 1 lines 14-17).

        A candidate replaces a cell's elite only if the cell is empty or its Q is strictly
        greater. Candidates of one batch landing in the same cell compete as if inserted in
        order.

        Args:
            genomes: N solutions (Genomes or ids).
            descriptors: (N, 3) normalised descriptors in [0, 1].
            quality: (N,) Q values.
            metrics: dict mapping every name in ``metric_names`` to an (N,) array.

        Returns:
            (N,) int32 pyribs statuses: 0 not added, 1 replaced an elite, 2 filled an empty
            cell (``ribs.archives.AddStatus``).
        """
        n = len(genomes)
        solutions = np.empty(n, dtype=object)
        for i, g in enumerate(genomes):
            solutions[i] = g
        descriptors = np.asarray(descriptors, dtype=np.float64)
        quality = np.asarray(quality, dtype=np.float64)
        if descriptors.shape != (n, 3):
            raise ValueError(f"descriptors must have shape ({n}, 3), got {descriptors.shape}")
        if quality.shape != (n,):
            raise ValueError(f"quality must have shape ({n},), got {quality.shape}")
        if not (np.all(np.isfinite(descriptors)) and np.all(np.isfinite(quality))):
            raise ValueError("descriptors and quality must be finite")
        if np.any(descriptors < 0.0) or np.any(descriptors > 1.0):
            raise ValueError("descriptors must be normalised to [0, 1] (Eq. A1-A3)")
        metrics = dict(metrics or {})
        if set(metrics) != set(self.metric_names):
            raise ValueError(f"metrics must have exactly the keys {list(self.metric_names)}, "
                             f"got {sorted(metrics)}")
        fields = {}
        for name in self.metric_names:
            arr = np.asarray(metrics[name], dtype=np.float64)
            if arr.shape != (n,):
                raise ValueError(f"metric {name!r} must have shape ({n},), got {arr.shape}")
            fields[name] = arr
        if n == 0:
            return np.zeros(0, dtype=np.int32)
        info = self._pyribs().add(solutions, quality, descriptors, **fields)
        self._sync()
        self.last_add_value = np.asarray(info["value"], dtype=np.float64)
        return info["status"]

    def update(self, cells: Sequence[int], genomes: Sequence[Any], descriptors: np.ndarray,
               quality: np.ndarray, metrics: dict[str, np.ndarray]) -> None:
        """Replace the elites of the flat cells ``cells`` by new estimates of themselves.

        Used after a re-evaluation: each elite's running-mean Q, descriptor and metrics
        replace the stored ones. An elite whose new descriptor lies in another cell leaves its
        own (which is then empty) and competes in the new one by the Sec. 5.2.3 rule; every
        other elite stays as it was.

        Args:
            cells: N flat indices of filled cells (``Elite.index``), distinct.
            genomes, descriptors, quality, metrics: the N updated elites, as for :meth:`add`.
        """
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        if len(set(cells.tolist())) != len(cells):
            raise ValueError("cells to update must be distinct")
        data = self._sorted()
        pos = np.searchsorted(data["index"], cells)
        if np.any(pos >= len(data["index"])) or np.any(data["index"][np.minimum(
                pos, len(data["index"]) - 1)] != cells):
            raise ValueError("update names a cell that holds no elite")
        keep = np.ones(len(data["index"]), dtype=bool)
        keep[pos] = False
        rest_genomes = list(data["solution"][keep])
        rest_metrics = {m: data[m][keep] for m in self.metric_names}
        self._pyribs().clear()
        self._rows = self._empty_rows()
        # The untouched elites go back first and alone (one per cell, so all are taken); the
        # updated ones then compete like any candidate.
        if keep.any():
            self.add(rest_genomes, data["measures"][keep], data["objective"][keep],
                     rest_metrics)
        self.add(list(genomes), descriptors, quality, metrics)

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

