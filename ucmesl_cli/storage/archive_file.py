"""The skill-archive file (``ucmesl-archive`` v2) and the normalisation file
(``ucmesl-normalization`` v1). The layout is documented in ``docs/archive-format.md``.

An archive file holds everything needed to use the skills or to resume evolution: the elites
(cell, descriptor, Q, per-metric means), their genomes as node/connection tables, the
descriptor normalisation, the history of Alg. 1 line 19, and the loop state (iteration, the
numpy generator state, the innovation tracker, optionally the current population). There are
no pickles: every value is a numeric dataset or a JSON string attribute.

Version 2 adds the optional ``/selector`` group of a learned selector trained on the file's
elites (``storage/selector_file.py``); version-1 files (no selector) load unchanged.

:func:`check_archive` is the one validator every command that reads an archive goes
through; :func:`load_archive` runs the same checks.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.skills.genome import (
    CONN_DTYPE,
    NODE_DTYPE,
    Genome,
)
from ucmesl_cli.skills.skill import Skill, SkillSet
from ucmesl_cli.skills.skill_types import skill_type
from ucmesl_cli.storage.elites import DESCRIPTOR_NAMES, Elite, EliteGrid, cell_index
from ucmesl_cli.storage.hdf5 import (
    ArchiveError,
    atomic_write,
    attr_value,
    create_dataset,
    open_checked,
    read_header,
    write_header,
)
from ucmesl_cli.storage.selector_group import SELECTOR_GROUP, selector_in

if TYPE_CHECKING:
    from ucmesl_cli.storage.selector_group import SelectorModel

ARCHIVE_FORMAT = "ucmesl-archive"
ARCHIVE_VERSION = 2
"""Written by this ucmesl; every version from 1 up to it is read (v2: optional /selector)."""
NORMALIZATION_FORMAT = "ucmesl-normalization"
NORMALIZATION_VERSION = 1

HISTORY_COLUMNS = ("iteration", "coverage", "qd_score", "max_q", "mean_q", "evaluations",
                   "robot_steps", "wall_time")
"""Required columns of ``/history``, one row per logged iteration (Alg. 1 line 19)."""
_INT_COLUMNS = {"iteration", "evaluations", "robot_steps"}
_LOOP_KEYS = {"iteration", "rng_state", "innovation", "population"}


class Archive:
    """A loaded, validated archive file (read-only): what :func:`load_archive` returns.

    Everything the file holds -- the grid of elites with their genomes, the producing
    config, the descriptor normalisation, the history, the loop state, the learned selector
    -- and the reads on it: per-elite arrays, elites by cell, the best elite, skill types, and
    the elites' networks (:meth:`skill`, :meth:`skills`). Every per-elite array is in cell
    order (flat index ``i_rho * N_eta * N_kappa + i_eta * N_kappa + i_kappa``), the order of
    :meth:`elites`. Continue evolving it with
    :meth:`SkillArchive.of(archive) <ucmesl_cli.qd.archive.SkillArchive.of>`.

    Attributes:
        path: the file it was read from.
        elite_grid: the elites as a read-only
            :class:`~ucmesl_cli.storage.elites.EliteGrid` (cells, descriptors, Q, metrics,
            genomes).
        config_json: the producing config as JSON (:attr:`config` parses it).
        normalization: ``{"rho": [p1, p99], "eta": [...], "kappa": [...], ...}`` used to
            normalise the descriptors (App. A.1).
        history: column name -> (H,) array, one row per logged iteration (Alg. 1 line 19).
        loop_state: the resumable MAP-Elites state: ``iteration``, ``rng_state``,
            ``innovation``, ``population`` (list or None), extras such as ``mode``.
        header: the file's root attributes (format, versions, creation time, platform).
        info: the :func:`check_archive` summary.
        selector: the learned selector stored with the elites (``/selector``), or None.
    """

    def __init__(self, *, elite_grid: EliteGrid, config_json: str,
                 normalization: dict[str, Any], history: dict[str, np.ndarray],
                 loop_state: dict[str, Any], header: dict[str, Any] | None = None,
                 info: ArchiveInfo | None = None, path: Path | None = None,
                 selector: SelectorModel | None = None) -> None:
        self.elite_grid = elite_grid
        self.config_json = config_json
        self.normalization = normalization
        self.history = history
        self.loop_state = loop_state
        self.header = {} if header is None else header
        self.info = info
        self.path = path
        self.selector = selector
        self._arrays: dict[str, Any] | None = None
        self._elites: list[Elite] | None = None

    @cached_property
    def config(self) -> Config:
        """The configuration the archive was made with (parsed from :attr:`config_json`)."""
        return config_from_json(self.config_json)

    def __len__(self) -> int:
        return len(self.elite_grid)

    def __repr__(self) -> str:
        return (f"Archive({str(self.path)!r}, {len(self)}/{self.elite_grid.cells} cells, "
                f"QD-score {self.elite_grid.qd_score():.4g})")

    @property
    def grid(self) -> tuple[int, int, int]:
        """Bins per axis (N_rho, N_eta, N_kappa); (10, 10, 8) in the paper."""
        g = self.elite_grid.grid
        return (int(g[0]), int(g[1]), int(g[2]))

    @property
    def mode(self) -> str:
        """``"map-elites"``, or ``"single"`` for the single-policy NEAT baseline."""
        return str(self.loop_state.get("mode", "map-elites"))

    @property
    def metric_names(self) -> tuple[str, ...]:
        """Names of the per-elite metrics (per-episode means)."""
        return tuple(self.elite_grid.metric_names)

    def _rows(self) -> dict[str, Any]:
        if self._arrays is None:
            self._arrays = self.elite_grid.as_arrays()
        return self._arrays

    @property
    def cells(self) -> np.ndarray:
        """(K, 3) int cells (i_rho, i_eta, i_kappa) of the filled cells."""
        return np.asarray(self._rows()["index"], dtype=np.int64).reshape(-1, 3)

    @property
    def descriptors(self) -> np.ndarray:
        """(K, 3) normalised descriptors (rho, eta, kappa) in [0, 1]."""
        return self._rows()["descriptor"].copy()

    @property
    def quality(self) -> np.ndarray:
        """(K,) quality Q of each elite (Sec. 5.2.2)."""
        return self._rows()["quality"].copy()

    @property
    def metrics(self) -> dict[str, np.ndarray]:
        """Metric name -> (K,) per-episode means (NaN where undefined, e.g. ``ttfv``)."""
        return {k: v.copy() for k, v in self._rows()["metrics"].items()}

    @property
    def genomes(self) -> list[Genome]:
        """(K,) the elites' genomes, in cell order."""
        return list(self._rows()["genomes"])

    def as_arrays(self) -> dict[str, Any]:
        """Every elite as arrays in cell order (:meth:`EliteGrid.as_arrays`)."""
        return self.elite_grid.as_arrays()

    def elites(self) -> list[Elite]:
        """Every elite (cell, index, descriptor, quality, metrics, genome), in cell order."""
        if self._elites is None:
            self._elites = list(self.elite_grid.elites())
        return list(self._elites)

    def elite_at(self, cell: Sequence[int]) -> Elite | None:
        """The elite of grid cell ``cell``, or None if it is empty."""
        return self.elite_grid.elite_at(cell)

    def elite(self, cell: Sequence[int]) -> Elite:
        """The elite of ``cell`` (i_rho, i_eta, i_kappa).

        Raises:
            UcmeslError: if the cell is outside the grid or empty.
        """
        c = tuple(int(x) for x in cell)
        if len(c) != 3 or any(not 0 <= x < n for x, n in zip(c, self.grid, strict=True)):
            raise UcmeslError(f"cell {c} is outside the {'x'.join(map(str, self.grid))} grid")
        found = self.elite_grid.elite_at(c)
        if found is None:
            raise UcmeslError(f"cell {c} of {self.path} is empty")
        return found

    def best(self) -> Elite:
        """The elite with the highest Q (the first in cell order on ties)."""
        elites = self.elites()
        if not elites:
            raise UcmeslError(f"{self.path} holds no elites")
        return elites[int(np.argmax(self._rows()["quality"]))]

    def skill_types(self) -> list[str]:
        """(K,) Sec. 7.5 skill-type label of each elite (rule in ``docs/deviations.md``)."""
        v_max = self.config.robot.v_max
        return [skill_type(e.descriptor, e.metrics.get("mean_speed", 0.0) / v_max)
                for e in self.elites()]

    def skill(self, cell: Sequence[int]) -> Skill:
        """The skill of ``cell``, scaled by the stored config's ``robot.v_max``/``omega_max``.

        Raises:
            UcmeslError: if the cell is outside the grid or empty.
        """
        e = self.elite(cell)
        return Skill(e.genome, v_max=self.config.robot.v_max,
                     omega_max=self.config.robot.omega_max, elite=e)

    def skills(self, cells: Sequence[Sequence[int]] | np.ndarray | None = None) -> SkillSet:
        """Several skills compiled together; every elite (in cell order) by default.

        Args:
            cells: (S, 3) cells to include, in the order :meth:`SkillSet.act` indexes them.
        """
        elites = (self.elites() if cells is None
                  else [self.elite(c) for c in np.asarray(cells, dtype=np.int64).reshape(-1, 3)])
        return SkillSet(elites, v_max=self.config.robot.v_max,
                        omega_max=self.config.robot.omega_max)


@dataclass
class ArchiveInfo:
    """What :func:`check_archive` found in a valid archive file (Sec. 7.5 quantities)."""

    path: str
    format_version: int
    ucmesl_version: str
    created: str
    iterations: int
    grid: tuple[int, int, int]
    cells: int
    filled: int
    coverage: float
    qd_score: float
    max_q: float
    mean_q: float
    min_q: float
    metric_names: list[str]
    mean_hidden_nodes: float
    mean_enabled_connections: float
    history_rows: int
    population_size: int

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN stays NaN; ``json.dumps`` writes it as ``NaN``)."""
        d = asdict(self)
        d["grid"] = list(self.grid)
        return d


@dataclass
class NormalizationData:
    """The contents of a normalisation file (App. A.1)."""

    percentiles: np.ndarray
    """(3, 2) [p1, p99] of raw rho, eta, kappa."""
    samples: np.ndarray
    """(N, 3) raw descriptors of the pilot episodes."""
    n_episodes: int
    """Pilot episodes run."""
    config_json: str
    """The producing config as JSON."""
    header: dict[str, Any] = field(default_factory=dict)
    """Root header attributes."""

    def as_dict(self) -> dict[str, list[float]]:
        """``{"rho": [p1, p99], ...}``, the form stored in an archive file."""
        return normalization_dict(self.percentiles)


def normalization_dict(percentiles: np.ndarray) -> dict[str, list[float]]:
    """``{"rho": [p1, p99], "eta": [...], "kappa": [...]}`` from a (3, 2) array."""
    pct = np.asarray(percentiles, dtype=np.float64)
    if pct.shape != (3, 2):
        raise ValueError(f"percentiles must have shape (3, 2), got {pct.shape}")
    return {name: [float(pct[i, 0]), float(pct[i, 1])] for i, name in enumerate(DESCRIPTOR_NAMES)}


def empty_history() -> dict[str, np.ndarray]:
    """A history with every required column and no rows."""
    return {c: np.zeros(0, dtype=np.int64 if c in _INT_COLUMNS else np.float64)
            for c in HISTORY_COLUMNS}


# ----------------------------------------------------------------------------- genome tables


def write_genome_tables(group: h5py.Group, genomes: Sequence[Genome]) -> None:
    """Store genomes as concatenated NODE_DTYPE / CONN_DTYPE tables with (K+1,) offsets."""
    for g in genomes:
        if not isinstance(g, Genome):
            raise TypeError(f"only Genome objects can be saved, got {type(g).__name__}")
    n_in = {g.n_in for g in genomes}
    n_out = {g.n_out for g in genomes}
    if len(n_in) > 1 or len(n_out) > 1:
        raise ValueError(f"all genomes must share n_in and n_out, got {n_in} and {n_out}")
    nodes = [np.asarray(g.nodes, dtype=NODE_DTYPE) for g in genomes]
    conns = [np.asarray(g.conns, dtype=CONN_DTYPE) for g in genomes]
    create_dataset(group, "nodes", data=np.concatenate(nodes) if nodes
                         else np.zeros(0, NODE_DTYPE))
    create_dataset(group, "node_offset", data=_offsets(nodes))
    create_dataset(group, "conns", data=np.concatenate(conns) if conns
                         else np.zeros(0, CONN_DTYPE))
    create_dataset(group, "conn_offset", data=_offsets(conns))
    group.attrs["n_in"] = np.int64(n_in.pop() if n_in else 0)
    group.attrs["n_out"] = np.int64(n_out.pop() if n_out else 0)


def _offsets(tables: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum([len(t) for t in tables])]).astype(np.int64)


def read_genome_tables(group: h5py.Group, where: str, p: Path) -> list[Genome]:
    """Read and structurally check the genomes of ``group``; ArchiveError on any defect."""
    nodes = _dataset(group, "nodes", where, p)
    conns = _dataset(group, "conns", where, p)
    node_off = _dataset(group, "node_offset", where, p)
    conn_off = _dataset(group, "conn_offset", where, p)
    if nodes.dtype != NODE_DTYPE or nodes.ndim != 1:
        raise ArchiveError(f"{p}: {where}/nodes is not a NODE_DTYPE table")
    if conns.dtype != CONN_DTYPE or conns.ndim != 1:
        raise ArchiveError(f"{p}: {where}/conns is not a CONN_DTYPE table")
    for name, off, table in (("node_offset", node_off, nodes), ("conn_offset", conn_off, conns)):
        if (off.ndim != 1 or len(off) < 1 or not np.issubdtype(off.dtype, np.integer)
                or off[0] != 0 or off[-1] != len(table) or np.any(np.diff(off) < 0)):
            raise ArchiveError(f"{p}: {where}/{name} is not a monotone offset table "
                               f"from 0 to {len(table)}")
    if len(node_off) != len(conn_off):
        raise ArchiveError(f"{p}: {where}/node_offset and conn_offset disagree on the "
                           "number of genomes")
    n_in = int(attr_value(group.attrs.get("n_in", -1)))
    n_out = int(attr_value(group.attrs.get("n_out", -1)))
    k = len(node_off) - 1
    if k and (n_in < 1 or n_out < 1):
        raise ArchiveError(f"{p}: {where} needs positive 'n_in' and 'n_out' attributes")
    genomes = []
    for i in range(k):
        g = Genome(nodes[node_off[i]:node_off[i + 1]].copy(),
                   conns[conn_off[i]:conn_off[i + 1]].copy(), n_in, n_out)
        problem = genome_structure_problem(g)
        if problem:
            raise ArchiveError(f"{p}: genome {i} of {where}: {problem}")
        genomes.append(g)
    return genomes


def genome_structure_problem(g: Genome) -> str | None:
    """The first structural defect of a genome (``variation.validate_genome``), or None."""
    from ucmesl_cli.skills.variation import validate_genome

    try:
        validate_genome(g)
    except ValueError as exc:
        return str(exc).splitlines()[0] if str(exc) else "invalid genome"
    return None


def save_archive(path: str | os.PathLike, archive: EliteGrid, cfg_json: str,
                 normalization: dict[str, Any], history: dict[str, np.ndarray],
                 loop_state: dict[str, Any], *, keep_selector: bool = True) -> Path:
    """Write ``archive`` and the loop's state to ``path`` atomically (format v2).

    Args:
        path: the target ``.h5`` file; replaced only once the new file is complete.
        archive: the elites; every solution must be a :class:`Genome`.
        cfg_json: the producing config (``Config.to_json()``).
        normalization: ``{"rho": [p1, p99], "eta": [...], "kappa": [...]}``; further
            JSON-ready keys (e.g. ``"source"``) are kept.
        history: every column of :data:`HISTORY_COLUMNS` as an (H,) array; extra numeric
            columns are kept.
        loop_state: ``iteration`` (int), ``rng_state`` (numpy ``bit_generator.state``),
            optional ``innovation`` (dict of numeric arrays or scalars), optional
            ``population`` (list of Genomes); any other JSON-ready keys are kept.
        keep_selector: carry over the ``/selector`` group of the file being replaced (an
            ``evolve --resume`` checkpoint keeps a trained selector; if the elites changed,
            loading the selector then refuses it as stale).

    Returns:
        The path written.
    """
    _check_normalization(normalization, ValueError, "normalization")
    hist = _check_history({k: np.asarray(v) for k, v in history.items()}, ValueError, "history")
    if "iteration" not in loop_state or "rng_state" not in loop_state:
        raise ValueError("loop_state needs 'iteration' and 'rng_state'")
    iteration = int(loop_state["iteration"])
    rng_json = json.dumps(loop_state["rng_state"], sort_keys=True)
    extra = {k: v for k, v in loop_state.items() if k not in _LOOP_KEYS}
    extra_json = json.dumps(extra, sort_keys=True)
    arrays = archive.as_arrays()
    population = loop_state.get("population")

    def writer(h5: h5py.File) -> None:
        write_header(h5, ARCHIVE_FORMAT, ARCHIVE_VERSION, cfg_json,
                     {"normalization": normalization, "iterations": np.int64(iteration)})
        el = h5.create_group("elites")
        el.attrs["grid"] = np.asarray(archive.grid, dtype=np.int64)
        el.attrs["metric_names"] = json.dumps(list(archive.metric_names))
        create_dataset(el, "index", data=arrays["index"].astype(np.int32))
        create_dataset(el, "descriptor", data=arrays["descriptor"])
        create_dataset(el, "quality", data=arrays["quality"])
        met = el.create_group("metrics")
        for name in archive.metric_names:
            create_dataset(met, name, data=arrays["metrics"][name])
        write_genome_tables(h5.create_group("genomes"), arrays["genomes"])
        hg = h5.create_group("history")
        hg.attrs["columns"] = json.dumps(list(hist))
        for name, col in hist.items():
            create_dataset(hg, name, data=col)
        st = h5.create_group("state")
        st.attrs["iteration"] = np.int64(iteration)
        st.attrs["rng_state"] = rng_json
        st.attrs["extra"] = extra_json
        inn = st.create_group("innovation")
        for name, value in (loop_state.get("innovation") or {}).items():
            create_dataset(inn, name, data=np.asarray(value))
        if population is not None:
            write_genome_tables(st.create_group("population"), list(population))
        if keep_selector:
            _carry_group(Path(path), h5, SELECTOR_GROUP)

    return atomic_write(path, writer)


def _carry_group(source: Path, h5: h5py.File, name: str) -> None:
    """Copy group ``name`` of an existing archive file into ``h5`` (nothing if unreadable)."""
    if not source.is_file():
        return
    try:
        with h5py.File(source, "r") as old:
            if (attr_value(old.attrs.get("format")) == ARCHIVE_FORMAT and name in old
                    and isinstance(old[name], h5py.Group)):
                old.copy(old[name], h5, name=name)
    except OSError:
        return


def load_archive(path: str | os.PathLike) -> Archive:
    """Read and validate a skill archive (the checks of :func:`check_archive`).

    The one reader of an archive file (``ucmesl_cli.load_archive`` is this function).

    Args:
        path: a ``ucmesl-archive`` file (``skills.h5``).

    Returns:
        The :class:`Archive`, its :attr:`~Archive.info` the :func:`check_archive` summary.

    Raises:
        ArchiveError: (a :class:`~ucmesl_cli.errors.UcmeslError`, one line) if the file is
            missing, damaged, foreign or written by a newer ucmesl.
    """
    return _read_archive(Path(path))


def check_archive(path: str | os.PathLike) -> ArchiveInfo:
    """Validate every part of an archive file and summarise it.

    Checks the header (format, version), every dataset's presence, dtype and shape, that
    cell indices are unique, inside the grid and equal to floor(b * N) of the stored
    descriptors, that Q is finite, the history columns, the loop state, that every genome
    passes :func:`genome_structure_problem`, and the ``/selector`` group if there is one
    (readable, its weights an MLP of the stored shapes; not whether it fits the elites).

    Raises:
        ArchiveError: with a one-line message naming the first problem found.
    """
    info = _read_archive(Path(path)).info
    assert info is not None
    return info


def _read_archive(p: Path) -> Archive:
    with open_checked(p, ARCHIVE_FORMAT, ARCHIVE_VERSION,
                      required=("elites", "elites/metrics", "genomes", "history", "state")) as h5:
        try:
            return _read_archive_open(h5, p)
        except ArchiveError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise ArchiveError(f"{p}: damaged archive file ({_first_line(exc)})") from None


def _read_archive_open(h5: h5py.File, p: Path) -> Archive:
    header = read_header(h5)
    config_json = _json_attr(h5.attrs, "config", "/", p)
    if not isinstance(json.loads(config_json), dict):
        raise ArchiveError(f"{p}: root attribute 'config' is not a JSON object")
    normalization = json.loads(_json_attr(h5.attrs, "normalization", "/", p))
    _check_normalization(normalization, ArchiveError, f"{p}: root attribute 'normalization'")
    iterations = _int_attr(h5.attrs, "iterations", "/", p)

    el = h5["elites"]
    grid = np.asarray(attr_value(el.attrs.get("grid", [])), dtype=np.int64)
    if grid.shape != (3,) or np.any(grid < 1):
        raise ArchiveError(f"{p}: /elites attribute 'grid' must be three positive bin counts")
    metric_names = json.loads(_json_attr(el.attrs, "metric_names", "/elites", p))
    index = _dataset(el, "index", "/elites", p)
    k = len(index)
    _expect(index, (k, 3), np.integer, "/elites/index", p)
    descriptor = _dataset(el, "descriptor", "/elites", p)
    _expect(descriptor, (k, 3), np.floating, "/elites/descriptor", p)
    quality = _dataset(el, "quality", "/elites", p)
    _expect(quality, (k,), np.floating, "/elites/quality", p)
    if not (np.all(np.isfinite(descriptor)) and np.all((descriptor >= 0) & (descriptor <= 1))):
        raise ArchiveError(f"{p}: /elites/descriptor has values outside [0, 1]")
    if not np.all(np.isfinite(quality)):
        raise ArchiveError(f"{p}: /elites/quality has non-finite values")
    if np.any(index < 0) or np.any(index >= grid):
        raise ArchiveError(f"{p}: /elites/index has cells outside the grid {grid.tolist()}")
    flat = np.ravel_multi_index(index.T, grid) if k else np.zeros(0, dtype=np.int64)
    if len(np.unique(flat)) != k:
        raise ArchiveError(f"{p}: /elites/index holds the same cell twice")
    if k and not np.array_equal(cell_index(descriptor, grid), index):
        raise ArchiveError(f"{p}: /elites/index does not match floor(descriptor * grid)")
    metrics = {}
    for name in metric_names:
        arr = _dataset(el["metrics"], name, "/elites/metrics", p)
        _expect(arr, (k,), np.number, f"/elites/metrics/{name}", p)
        metrics[name] = arr.astype(np.float64)
    genomes = read_genome_tables(h5["genomes"], "/genomes", p)
    if len(genomes) != k:
        raise ArchiveError(f"{p}: /genomes holds {len(genomes)} genomes for {k} elites")

    hg = h5["history"]
    columns = json.loads(_json_attr(hg.attrs, "columns", "/history", p))
    history = {c: _dataset(hg, c, "/history", p) for c in columns}
    _check_history(history, ArchiveError, f"{p}: /history")

    st = h5["state"]
    rng_state = json.loads(_json_attr(st.attrs, "rng_state", "/state", p))
    if not isinstance(rng_state, dict) or "bit_generator" not in rng_state:
        raise ArchiveError(f"{p}: /state attribute 'rng_state' is not a numpy generator state")
    extra = json.loads(_json_attr(st.attrs, "extra", "/state", p))
    innovation = {}
    if "innovation" in st:
        for name, ds in st["innovation"].items():
            value = ds[()]
            innovation[name] = value.item() if np.ndim(value) == 0 else value
    population = (read_genome_tables(st["population"], "/state/population", p)
                  if "population" in st else None)
    _check_resume_state(rng_state, innovation, p)
    loop_state = {**extra, "iteration": _int_attr(st.attrs, "iteration", "/state", p),
                  "rng_state": rng_state, "innovation": innovation, "population": population}
    # The selector is read here so that every reader refuses a damaged one, not only the
    # commands that run it: a file is either whole or refused.
    selector = selector_in(h5, p)

    # The checks above make the stored rows a valid archive as they are: no insertion rule
    # (and no pyribs import) is needed to hold them.
    archive = EliteGrid.from_rows(grid=tuple(grid.tolist()), metric_names=metric_names,
                                     cells=index, genomes=genomes, descriptors=descriptor,
                                     quality=quality, metrics=metrics)
    q = quality
    info = ArchiveInfo(
        path=str(p), format_version=int(header["format_version"]),
        ucmesl_version=str(header.get("ucmesl_version", "")),
        created=str(header.get("created", "")), iterations=iterations,
        grid=tuple(int(x) for x in grid), cells=archive.cells, filled=k,
        coverage=archive.coverage(), qd_score=float(q.sum()),
        max_q=float(q.max()) if k else float("nan"), mean_q=float(q.mean()) if k else float("nan"),
        min_q=float(q.min()) if k else float("nan"), metric_names=list(metric_names),
        mean_hidden_nodes=float(np.mean([g.n_hidden for g in genomes])) if k else float("nan"),
        mean_enabled_connections=(float(np.mean([g.n_enabled for g in genomes])) if k
                                  else float("nan")),
        history_rows=len(history["iteration"]),
        population_size=len(population) if population is not None else 0)
    return Archive(elite_grid=archive, config_json=config_json, normalization=normalization,
                   history=history, loop_state=loop_state, header=header, info=info, path=p,
                   selector=selector)


# ------------------------------------------------------------------------- normalisation file


def _check_resume_state(rng_state: dict[str, Any], innovation: dict[str, Any], p: Path) -> None:
    """Refuse a loop state that ``--resume`` could not rebuild."""
    from ucmesl_cli.skills.innovation import InnovationTracker

    try:
        np.random.default_rng().bit_generator.state = rng_state
    except (TypeError, ValueError, KeyError) as exc:
        raise ArchiveError(f"{p}: /state rng_state is damaged ({exc})") from None
    if innovation:
        try:
            InnovationTracker.from_state(innovation)
        except (TypeError, ValueError, KeyError) as exc:
            raise ArchiveError(f"{p}: /state/innovation is damaged ({exc})") from None


def save_normalization(path: str | os.PathLike, percentiles: np.ndarray, cfg_json: str,
                       n_episodes: int, samples: np.ndarray | None = None) -> Path:
    """Write the pilot-episode percentiles of App. A.1 atomically (``ucmesl-normalization`` v1).

    Args:
        path: the target file.
        percentiles: (3, 2) [p1, p99] of raw rho, eta, kappa.
        cfg_json: the producing config as JSON.
        n_episodes: pilot episodes run.
        samples: (N, 3) raw descriptors of the pilot episodes (stored so the percentiles can
            be recomputed or plotted); None stores an empty (0, 3) table.
    """
    pct = np.asarray(percentiles, dtype=np.float64)
    _check_normalization(normalization_dict(pct), ValueError, "percentiles")
    raw = np.zeros((0, 3)) if samples is None else np.asarray(samples, dtype=np.float64)
    if raw.ndim != 2 or raw.shape[1] != 3:
        raise ValueError(f"samples must have shape (N, 3), got {raw.shape}")

    def writer(h5: h5py.File) -> None:
        write_header(h5, NORMALIZATION_FORMAT, NORMALIZATION_VERSION, cfg_json,
                     {"n_episodes": np.int64(n_episodes),
                      "descriptor_names": list(DESCRIPTOR_NAMES)})
        create_dataset(h5, "percentiles", data=pct)
        create_dataset(h5, "samples", data=raw)

    return atomic_write(path, writer)


def load_normalization(path: str | os.PathLike) -> NormalizationData:
    """Read and validate a normalisation file; ArchiveError (one line) if it is unusable."""
    p = Path(path)
    with open_checked(p, NORMALIZATION_FORMAT, NORMALIZATION_VERSION,
                      required=("percentiles", "samples")) as h5:
        try:
            pct = _dataset(h5, "percentiles", "", p)
            _expect(pct, (3, 2), np.floating, "/percentiles", p)
            _check_normalization(normalization_dict(pct), ArchiveError, f"{p}: /percentiles")
            samples = _dataset(h5, "samples", "", p)
            _expect(samples, (len(samples), 3), np.floating, "/samples", p)
            return NormalizationData(
                percentiles=pct.astype(np.float64), samples=samples.astype(np.float64),
                n_episodes=_int_attr(h5.attrs, "n_episodes", "/", p),
                config_json=_json_attr(h5.attrs, "config", "/", p), header=read_header(h5))
        except ArchiveError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise ArchiveError(f"{p}: damaged normalisation file ({_first_line(exc)})") from None


# ---------------------------------------------------------------------------------- helpers


def _check_normalization(norm: Any, err: type[Exception], where: str) -> None:
    if not isinstance(norm, dict):
        raise err(f"{where} must be a dict with keys {', '.join(DESCRIPTOR_NAMES)}")
    for name in DESCRIPTOR_NAMES:
        r = norm.get(name)
        if (not isinstance(r, list | tuple) or len(r) != 2
                or not all(isinstance(x, int | float) and np.isfinite(x) for x in r)
                or not r[1] > r[0]):
            raise err(f"{where}[{name!r}] must be [p1, p99] with p99 > p1, got {r!r}")


def _check_history(history: dict[str, np.ndarray], err: type[Exception], where: str
                   ) -> dict[str, np.ndarray]:
    missing = [c for c in HISTORY_COLUMNS if c not in history]
    if missing:
        raise err(f"{where} is missing column(s) {', '.join(missing)}")
    lengths = {len(np.atleast_1d(v)) for v in history.values()}
    out = {}
    for name, col in history.items():
        col = np.asarray(col)
        if col.ndim != 1 or len(lengths) != 1 or not np.issubdtype(col.dtype, np.number):
            raise err(f"{where} columns must be numeric (H,) arrays of one length")
        if name in _INT_COLUMNS:
            col = col.astype(np.int64)
        out[name] = col
    return out


def _dataset(group: h5py.Group, name: str, where: str, p: Path) -> np.ndarray:
    if name not in group or not isinstance(group[name], h5py.Dataset):
        raise ArchiveError(f"{p}: missing dataset {where}/{name}")
    return group[name][()]


def _expect(arr: np.ndarray, shape: tuple[int, ...], kind: type, where: str, p: Path) -> None:
    if arr.shape != shape or not np.issubdtype(arr.dtype, kind):
        raise ArchiveError(f"{p}: {where} has shape {arr.shape} and dtype {arr.dtype}, "
                           f"expected shape {shape} of {kind.__name__}")


def _json_attr(attrs: h5py.AttributeManager, name: str, where: str, p: Path) -> str:
    if name not in attrs:
        raise ArchiveError(f"{p}: {where} is missing attribute {name!r}")
    value = attr_value(attrs[name])
    try:
        json.loads(value)
    except (TypeError, ValueError):
        raise ArchiveError(f"{p}: {where} attribute {name!r} is not valid JSON") from None
    return value


def _int_attr(attrs: h5py.AttributeManager, name: str, where: str, p: Path) -> int:
    value = attr_value(attrs.get(name))
    if isinstance(value, bool) or not isinstance(value, int):
        raise ArchiveError(f"{p}: {where} attribute {name!r} must be an integer")
    return value


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
