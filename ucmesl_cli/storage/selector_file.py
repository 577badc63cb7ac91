"""The learned selector inside its archive file (archive format v2).

A trained selector (Sec. 5.4.3) only makes sense with the elites it was trained on, so it
travels in the same file as one shareable artifact: the ``/selector`` group
(``storage/selector_group.py``, ``docs/archive-format.md``, "The learned selector"). This
module stores a selector in an archive file (:func:`write_selector`), reads it
(:func:`read_selector`, :func:`load_selector`) and names the elites it was trained on
(:func:`elite_ids`).

A selector whose recorded elites differ from the file's current elites (e.g. after
``evolve --resume`` changed the archive) is *stale*: :func:`load_selector` refuses it with a
one-line message instead of applying it to skills it never saw.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.skills.genome import CONN_DTYPE, NODE_DTYPE
from ucmesl_cli.storage.archive_file import (
    ARCHIVE_FORMAT,
    ARCHIVE_VERSION,
    Archive,
    load_archive,
)
from ucmesl_cli.storage.elites import Elite
from ucmesl_cli.storage.hdf5 import ArchiveError, atomic_write, open_checked
from ucmesl_cli.storage.selector_group import (
    HISTORY_COLUMNS,
    SELECTOR_GROUP,
    SelectorModel,
    selector_in,
    write_group,
)


class StaleSelectorError(ArchiveError):
    """The selector was trained on other elites than the archive now holds."""


# ------------------------------------------------------------------------ elite identities


def genome_digest(genome: Any) -> str:
    """The first 16 hex digits of the SHA-256 of a genome's node and connection tables."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(genome.nodes, dtype=NODE_DTYPE)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(genome.conns, dtype=CONN_DTYPE)).tobytes())
    h.update(f"{int(genome.n_in)},{int(genome.n_out)}".encode())
    return h.hexdigest()[:16]


def elite_ids(elites: Iterable[Elite] | Archive) -> list[str]:
    """``"i,j,k:<genome digest>"`` per elite, in the order the selector's actions use."""
    if isinstance(elites, Archive):
        elites = elites.elites()
    return [f"{e.cell[0]},{e.cell[1]},{e.cell[2]}:{genome_digest(e.genome)}" for e in elites]


def staleness(model: SelectorModel, data: Archive) -> str | None:
    """Why ``model`` does not fit the archive's current elites, or None if it does."""
    current = elite_ids(data)
    if current == model.elite_ids:
        return None
    differ = len(set(model.elite_ids) ^ set(current))
    return (f"trained on {model.k} elites, the archive now holds {len(current)} "
            f"({differ} identities differ)")


# ------------------------------------------------------------------------------- writing


def write_selector(path: str | os.PathLike, model: SelectorModel) -> Path:
    """Store ``model`` as the ``/selector`` group of the archive at ``path``, atomically.

    Everything else in the file is copied unchanged (a previous selector is replaced); the
    file becomes format version 2. The archive is validated first and the model must fit its
    current elites.

    Raises:
        ArchiveError: the file is not a valid archive; StaleSelectorError: the model was
            trained on other elites.
    """
    p = Path(path)
    data = load_archive(p)
    problem = staleness(model, data)
    if problem:
        raise StaleSelectorError(f"{p}: cannot store a selector {problem}")
    for name in HISTORY_COLUMNS:
        model.history.setdefault(name, np.zeros(0))

    def writer(h5: h5py.File) -> None:
        with h5py.File(p, "r") as src:
            for key, value in src.attrs.items():
                h5.attrs[key] = value
            for name in src:
                if name != SELECTOR_GROUP:
                    src.copy(src[name], h5, name=name)
        h5.attrs["format_version"] = np.int64(ARCHIVE_VERSION)
        write_group(h5.create_group(SELECTOR_GROUP), model)

    return atomic_write(p, writer)


# ------------------------------------------------------------------------------- reading


def has_selector(path: str | os.PathLike) -> bool:
    """The archive at ``path`` holds a ``/selector`` group."""
    with open_checked(Path(path), ARCHIVE_FORMAT, ARCHIVE_VERSION) as h5:
        return SELECTOR_GROUP in h5


def read_selector(path: str | os.PathLike) -> SelectorModel | None:
    """The stored selector (without checking it against the elites), or None if there is none.

    Raises:
        ArchiveError: one line, if the file or its selector group is damaged.
    """
    p = Path(path)
    with open_checked(p, ARCHIVE_FORMAT, ARCHIVE_VERSION) as h5:
        return selector_in(h5, p)


def load_selector(path: str | os.PathLike, data: Archive | None = None) -> SelectorModel:
    """The archive's selector, checked against its current elites.

    Args:
        path: the archive file.
        data: the archive already loaded (``load_archive(path)``), to avoid reading it twice.

    Raises:
        ArchiveError: there is no selector, or it is damaged; StaleSelectorError: the
            selector was trained on other elites than the file now holds.
    """
    p = Path(path)
    model = read_selector(p)
    if model is None:
        raise ArchiveError(f"{p}: holds no trained selector (run `ucmesl train-selector {p}`)")
    problem = staleness(model, load_archive(p) if data is None else data)
    if problem:
        raise StaleSelectorError(f"{p}: stale selector, {problem}; retrain it with "
                                 f"`ucmesl train-selector {p} --force`")
    return model


__all__ = ["StaleSelectorError", "elite_ids", "genome_digest", "has_selector", "load_selector",
           "read_selector", "staleness", "write_selector"]
