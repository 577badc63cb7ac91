"""The evaluation-results file (``ucmesl-results`` v3), documented in ``docs/results-format.md``.

One row per evaluation episode (method, family, degradation level, scenario seed, every
per-episode metric), the producing config, the identity (sha256) of the model files, the
methods that could not run, and optionally a compact per-step trace of every episode.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES
from ucmesl_cli.storage.hdf5 import (
    ArchiveError,
    atomic_write,
    attr_value,
    open_checked,
    read_header,
    write_header,
)

RESULTS_FORMAT = "ucmesl-results"
RESULTS_VERSION = 3
"""3: traces hold the running skill, the rule and the confirmations (``evaluate --trace``);
2: ``episode_seed`` replaced ``chunk_seed``. Versions 1-3 are read (older traces lack the
skill entries)."""
EPISODE_KEYS = ("rho", "eta", "kappa", "rho_norm", "eta_norm", "kappa_norm", "Q", "S_victim",
                "S_coverage", "S_energy", "S_collision", "victims", "collisions",
                "near_misses", "steps", "ttfv", "mean_speed", "false_confirmations",
                "termination", "hazard", "coverage", "emergency_stop", "hazard_cap",
                "energy_saving", "safety_overrides", "switches_per_min")
"""Per-episode metrics of every evaluation episode, as (n,) float arrays: what every mission
chunk returns (``mission/runner.py``) and the metric columns of ``/episodes``."""
SWITCHING_KEYS = ("switches", "switch_cooccurrence")
"""Per-episode Sec. 7.9 figures a chunk also returns: from the controller's
``episode_metrics()`` when it has one (the switching controllers), NaN otherwise; the
optional columns of ``/episodes``."""
STRING_COLUMNS = ("method", "family", "degradation")
INT_COLUMNS = ("seed", "episode", "episode_seed")
COLUMNS = (*STRING_COLUMNS, *INT_COLUMNS, *EPISODE_KEYS)
"""Required columns of ``/episodes``."""
OPTIONAL_COLUMNS = SWITCHING_KEYS
"""Float columns written when the rows have them and read as NaN when a file lacks them
(files written before the Sec. 7.9 columns were added): an additive change of v1."""
_META_KEYS = ("methods", "missing", "models", "families", "levels", "episodes", "seed_offset",
              "t_max", "complete", "ttfv_censoring")


@dataclass
class ResultsData:
    """Everything in a results file."""

    rows: dict[str, np.ndarray]
    """Column -> (E,) array; the string columns are object arrays of str."""
    config_json: str
    """The producing config as JSON."""
    meta: dict[str, Any]
    """``methods`` (run), ``missing`` (method -> reason), ``models`` (key -> path, sha256),
    ``families``, ``levels``, ``episodes`` per group, ``seed_offset``, ``t_max`` (s),
    ``complete`` (False after a stop), ``ttfv_censoring``."""
    traces: list[dict[str, np.ndarray]] | None = None
    """Per-row step traces, if recorded."""
    header: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rows["method"])


def _create(group: h5py.Group, name: str, data: np.ndarray) -> None:
    if len(data):
        group.create_dataset(name, data=data, fletcher32=True, compression="gzip",
                             compression_opts=4, shuffle=True)
    else:
        group.create_dataset(name, data=data)


def save_results(path: str | os.PathLike, rows: dict[str, np.ndarray], cfg_json: str,
                 meta: dict[str, Any], traces: list[dict[str, np.ndarray]] | None = None,
                 *, extra: Callable[[h5py.File], None] | None = None) -> Path:
    """Write the results atomically (``ucmesl-results``, ``RESULTS_VERSION``).

    Args:
        path: the target file.
        rows: every ``COLUMNS`` entry as an (E,) array (and any ``OPTIONAL_COLUMNS``).
        cfg_json: the producing config as JSON.
        meta: every key of ``ResultsData.meta`` (JSON-ready); further keys are stored as
            JSON root attributes too and read back into ``meta``.
        traces: None, or one dict of (steps, ...) arrays per row.
        extra: writes further groups into the new file (``ucmesl ablate``'s ``/selectors``).
    """
    missing = [c for c in COLUMNS if c not in rows]
    if missing:
        raise ValueError(f"results rows lack column(s) {', '.join(missing)}")
    n = len(rows["method"])
    if any(len(rows[c]) != n for c in COLUMNS):
        raise ValueError("results columns must have one length")
    if traces is not None and len(traces) != n:
        raise ValueError(f"{len(traces)} traces for {n} rows")
    lacking = [k for k in _META_KEYS if k not in meta]
    if lacking:
        raise ValueError(f"results meta lacks {', '.join(lacking)}")

    optional = [c for c in OPTIONAL_COLUMNS if c in rows]
    if any(len(rows[c]) != n for c in optional):
        raise ValueError("results columns must have one length")

    def writer(h5: h5py.File) -> None:
        write_header(h5, RESULTS_FORMAT, RESULTS_VERSION, cfg_json,
                     {k: json.dumps(meta[k], sort_keys=True) for k in _META_KEYS})
        others = sorted(k for k in meta if k not in _META_KEYS)
        h5.attrs["meta_extra"] = json.dumps(others)
        for k in others:
            h5.attrs[f"meta_{k}"] = json.dumps(meta[k], sort_keys=True)
        ep = h5.create_group("episodes")
        ep.attrs["columns"] = json.dumps([*COLUMNS, *optional])
        for c in STRING_COLUMNS:
            _create(ep, c, np.array([str(v).encode() for v in rows[c]], dtype="S32")
                    if n else np.zeros(0, dtype="S32"))
        for c in INT_COLUMNS:
            _create(ep, c, np.asarray(rows[c], dtype=np.int64))
        for c in (*EPISODE_KEYS, *optional):
            _create(ep, c, np.asarray(rows[c], dtype=np.float64))
        if extra is not None:
            extra(h5)
        if traces is not None:
            tr = h5.create_group("traces")
            keys = sorted({k for t in traces for k in t})
            tr.attrs["keys"] = json.dumps(keys)
            lengths = [len(next(iter(t.values()))) if t else 0 for t in traces]
            _create(tr, "offset", np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64))
            for k in keys:
                _create(tr, k, np.concatenate([t[k] for t in traces]))

    return atomic_write(path, writer)


def load_results(path: str | os.PathLike) -> ResultsData:
    """Read and validate a results file; ArchiveError (one line) if it is unusable."""
    p = Path(path)
    with open_checked(p, RESULTS_FORMAT, RESULTS_VERSION, required=("episodes",)) as h5:
        try:
            return _read(h5, p)
        except ArchiveError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            text = str(exc).strip().splitlines()
            raise ArchiveError(f"{p}: damaged results file "
                               f"({text[0] if text else type(exc).__name__})") from None


def _read(h5: h5py.File, p: Path) -> ResultsData:
    header = read_header(h5)
    config_json = attr_value(h5.attrs.get("config", ""))
    if not isinstance(json.loads(config_json), dict):
        raise ArchiveError(f"{p}: root attribute 'config' is not a JSON object")
    meta = {}
    for key in _META_KEYS:
        if key not in h5.attrs:
            raise ArchiveError(f"{p}: missing root attribute {key!r}")
        meta[key] = json.loads(attr_value(h5.attrs[key]))
    for key in json.loads(attr_value(h5.attrs.get("meta_extra", "[]"))):
        meta[key] = json.loads(attr_value(h5.attrs[f"meta_{key}"]))
    ep = h5["episodes"]
    rows: dict[str, np.ndarray] = {}
    for c in COLUMNS:
        if c not in ep or not isinstance(ep[c], h5py.Dataset):
            raise ArchiveError(f"{p}: missing dataset /episodes/{c}")
        arr = ep[c][()]
        if arr.ndim != 1:
            raise ArchiveError(f"{p}: /episodes/{c} is not one-dimensional")
        if c in STRING_COLUMNS:
            if arr.dtype.kind != "S":
                raise ArchiveError(f"{p}: /episodes/{c} is not a string column")
            arr = np.array([v.decode() for v in arr], dtype=object)
        elif not np.issubdtype(arr.dtype, np.number):
            raise ArchiveError(f"{p}: /episodes/{c} is not numeric")
        rows[c] = arr
    for c in OPTIONAL_COLUMNS:
        if c in ep:
            arr = ep[c][()]
            if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.number):
                raise ArchiveError(f"{p}: /episodes/{c} is not a numeric column")
            rows[c] = arr
        else:
            rows[c] = np.full(len(rows["method"]), np.nan)
    n = len(rows["method"])
    if any(len(v) != n for v in rows.values()):
        raise ArchiveError(f"{p}: /episodes columns differ in length")
    for c, allowed in (("family", FAMILIES), ("degradation", DEGRADATION_LEVELS)):
        bad = set(rows[c].tolist()) - set(allowed)
        if bad:
            raise ArchiveError(f"{p}: /episodes/{c} holds unknown value(s) {sorted(bad)}")
    traces = None
    if "traces" in h5:
        tr = h5["traces"]
        keys = json.loads(attr_value(tr.attrs["keys"]))
        off = tr["offset"][()]
        if (off.ndim != 1 or len(off) != n + 1 or off[0] != 0 or np.any(np.diff(off) < 0)):
            raise ArchiveError(f"{p}: /traces/offset is not a monotone (E+1,) offset table")
        data = {k: tr[k][()] for k in keys}
        if any(len(v) != off[-1] for v in data.values()):
            raise ArchiveError(f"{p}: /traces arrays do not match /traces/offset")
        traces = [{k: v[off[i]: off[i + 1]] for k, v in data.items()} for i in range(n)]
    return ResultsData(rows=rows, config_json=config_json, meta=meta, traces=traces,
                       header=header)
