"""The MAP-Elites skill archive (Sec. 5.2, 5.2.3), on top of pyribs' ``GridArchive``.

pyribs inserts the elites: the solution field has ``dtype=object`` so a cell holds a
:class:`~ucmesl_cli.skills.genome.Genome` (or any object, e.g. a genome id), the objective is
Q, the measures are the normalised descriptor, and each per-episode-mean metric is an extra
float field. The archive keeps a copy of its rows in cell order, which every read serves, and
builds pyribs' archive only on its first ``add``: a loaded archive is read, inspected and
plotted without importing pyribs (which loads torch and scikit-learn); reading an archive
file gives an :class:`~ucmesl_cli.storage.archive_file.Archive` holding the rows alone (a
:class:`~ucmesl_cli.storage.elites.EliteGrid`), and :meth:`SkillArchive.of` continues from
it. The measure space is ``[0, 1]^3`` with pyribs'
index epsilon set to 0, so the
cell of a descriptor is exactly ``floor(b * N)`` of Sec. 5.2.3 (b = 1 in the last bin), the
same as :func:`ucmesl_cli.storage.elites.cell_index`.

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

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.storage.elites import EliteGrid

if TYPE_CHECKING:
    from ribs.archives import GridArchive

    from ucmesl_cli.storage.archive_file import Archive

__all__ = ["SkillArchive"]


class SkillArchive(EliteGrid):
    """The MAP-Elites archive of a run: an :class:`~ucmesl_cli.storage.elites.EliteGrid`
    that takes candidates by the Sec. 5.2.3 rule (:meth:`add`, :meth:`update`).

    Args:
        grid: bins per descriptor axis (``cfg.descriptor.grid``).
        metric_names: names of the per-metric means kept next to each elite; each must be a
            Python identifier other than pyribs' reserved field names.
    """

    def __init__(self, *, grid: Sequence[int], metric_names: Sequence[str] = ()) -> None:
        super().__init__(grid=grid, metric_names=metric_names)
        self.last_add_value = np.zeros(0)
        """pyribs' ``value`` of the last :meth:`add` (the Q gained in each candidate's cell:
        Q for a new cell, Q minus the old elite's for an improvement), for improvement
        emitters."""
        self._ribs: GridArchive | None = None
        """pyribs' archive, built on the first :meth:`add` (reading never needs it)."""

    @classmethod
    def of(cls, source: EliteGrid | Archive) -> SkillArchive:
        """An archive holding exactly the elites of ``source``: a loaded archive file
        (:func:`~ucmesl_cli.storage.archive_file.load_archive`, to continue evolving it) or a
        grid of elites; pyribs is built on the first :meth:`add`."""
        grid: EliteGrid = getattr(source, "elite_grid", source)
        out = cls(grid=grid.grid, metric_names=grid.metric_names)
        out._rows = {k: v.copy() for k, v in grid._rows.items()}
        return out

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

    @property
    def ribs_archive(self) -> GridArchive:
        """The underlying pyribs archive (for pyribs' plotting helpers; do not add to it)."""
        return self._pyribs()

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
