"""The output file of ``ucmesl ablate``: a ``ucmesl-results`` v1 file with its selectors.

It is an ordinary results file (``docs/results-format.md``; the variant names stand in the
``method`` column) with meta ``kind = "ablation"`` and one more group, ``/selectors``: the
learned selectors the run trained, one subgroup per selector key (``full``,
``no-semantics``, ``no-uncertainty``) in the layout of an archive's ``/selector`` group
(``docs/archive-format.md``, "The learned selector"). A re-run of the same command reads them
back instead of training again; a selector stopped half-way is continued from its stored
training state.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.storage.hdf5 import ArchiveError
from ucmesl_cli.storage.results_file import ResultsData, load_results, save_results
from ucmesl_cli.storage.selector_group import SelectorModel, read_group, write_group

ABLATION_KIND = "ablation"
"""``meta["kind"]`` of an ablation file."""
SELECTORS_GROUP = "selectors"


def save_ablation(path: str | os.PathLike, rows: dict[str, np.ndarray], cfg_json: str,
                  meta: dict[str, Any], selectors: dict[str, SelectorModel]) -> Path:
    """Write the ablation rows, meta (``kind`` added) and cached selectors atomically."""

    def extra(h5: h5py.File) -> None:
        group = h5.create_group(SELECTORS_GROUP)
        for key, model in selectors.items():
            write_group(group.create_group(key), model)

    return save_results(path, rows, cfg_json, {**meta, "kind": ABLATION_KIND}, extra=extra)


def load_ablation(path: str | os.PathLike) -> tuple[ResultsData, dict[str, SelectorModel]]:
    """The results and cached selectors of an ablation file.

    Raises:
        ArchiveError: one line, if the file is no results file, is damaged, or is the output
            of another command (``evaluate``).
    """
    p = Path(path)
    data = load_results(p)
    if data.meta.get("kind") != ABLATION_KIND:
        raise ArchiveError(f"{p}: is not the output of `ucmesl ablate`")
    selectors: dict[str, SelectorModel] = {}
    try:
        with h5py.File(p, "r") as h5:
            group = h5.get(SELECTORS_GROUP)
            for key in ([] if group is None else list(group)):
                selectors[key] = read_group(group[key], p)
    except ArchiveError:
        raise
    except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ArchiveError(f"{p}: damaged /{SELECTORS_GROUP} group ({first})") from None
    return data, selectors


__all__ = ["ABLATION_KIND", "SELECTORS_GROUP", "load_ablation", "save_ablation"]
