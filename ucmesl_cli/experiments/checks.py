"""Checks of a job's inputs that every job shares: options, output paths, resumed runs.

Each raises :class:`~ucmesl_cli.errors.UcmeslError` with a one-line message naming the
command-line option (``--workers``, ``-o``) the value comes from, so that the jobs of
:mod:`ucmesl_cli.experiments.jobs` and the commands over them report a bad value alike.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from ucmesl_cli.config import (
    DEGRADATION_LEVELS,
    FAMILIES,
    Config,
    ConfigError,
    load_config,
)
from ucmesl_cli.errors import UcmeslError

H5_SUFFIXES = (".h5", ".hdf5")
"""Suffixes of the HDF5 files the jobs write (archives, results, policies)."""


def resolve_config(preset: str | None, config: Path | None, default: str = "paper",
                   overrides: dict[str, Any] | None = None) -> Config:
    """The config for a job: preset (or ``default``), then ``--config``, then overrides."""
    return load_config(preset or default, config, overrides)


def check_choice(value: str, choices: tuple[str, ...], what: str) -> str:
    """``value`` if it is one of ``choices``, else a one-line error naming them."""
    if value not in choices:
        raise ConfigError(f"unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


def check_family(value: str) -> str:
    """Validate an environment family name."""
    return check_choice(value, FAMILIES, "family")


def check_level(value: str) -> str:
    """Validate a degradation level name."""
    return check_choice(value, DEGRADATION_LEVELS, "degradation level")


def check_positive(value: int, name: str) -> int:
    """``value`` if >= 1, else a one-line error."""
    if value < 1:
        raise UcmeslError(f"{name} must be >= 1, got {value}")
    return value


def check_run_options(*, backend: str | None = None, workers: int | None = None,
                      seed_offset: int | None = None, iters: int | None = None,
                      ray_address: str | None = None) -> None:
    """The options of how a job runs, checked alike by every job: ``--backend`` one of the
    executors, ``--workers`` >= 0 (0: every core), ``--seed-offset`` >= 0, ``--iters`` >= 1,
    and ``--ray-address`` only with ``--backend ray``. ``None`` is not checked."""
    from ucmesl_cli.parallel.executors import BACKENDS

    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if iters is not None and iters < 1:
        raise UcmeslError(f"--iters must be >= 1, got {iters}")
    if workers is not None and workers < 0:
        raise UcmeslError(f"--workers must be >= 0, got {workers}")
    if seed_offset is not None and seed_offset < 0:
        raise UcmeslError(f"--seed-offset must be >= 0, got {seed_offset}")
    if ray_address and (backend or "") != "ray":
        raise UcmeslError("--ray-address needs --backend ray")


def check_output(path: Path, overwrite: bool = False, *,
                 hint: str = "pass --force to overwrite",
                 suffixes: tuple[str, ...] | None = None) -> Path:
    """Refuse an output that would overwrite a file (unless asked), that lies in a missing
    or read-only folder, or whose suffix is not one of ``suffixes``."""
    if path.exists() and path.is_dir():
        raise UcmeslError(f"output path is a directory: {path}")
    if path.exists() and not overwrite:
        raise UcmeslError(f"output file exists: {path} ({hint})")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UcmeslError(f"output folder does not exist: {parent}")
    if not os.access(parent, os.W_OK):
        raise UcmeslError(f"output folder is not writable: {parent}")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise UcmeslError(f"output {path} must end in one of {', '.join(suffixes)}")
    return path


def check_h5_output(path: Path, option: str = "-o") -> Path:
    """Refuse an HDF5 output named with another suffix (``-o x.txt``), before any work."""
    if path.suffix.lower() not in H5_SUFFIXES:
        stem = Path(path.stem)
        example = stem.name if stem.suffix.lower() in H5_SUFFIXES else f"{stem.name}.h5"
        raise UcmeslError(f"{option} {path}: the output is an HDF5 file, its name must end "
                          f"in {' or '.join(H5_SUFFIXES)} (e.g. {example})")
    return path


def _flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out |= _flat(v, f"{prefix}{k}.")
        return out
    return {prefix[:-1]: obj}


def config_difference(output: Path, stored: Config, given: Config, what: str) -> None:
    """Refuse a resume whose configuration ``given`` differs from the ``stored`` one (the
    seed aside: it is compared on its own)."""
    given = dataclasses.replace(given, seed=stored.seed)
    a, b = _flat(json.loads(stored.to_json())), _flat(json.loads(given.to_json()))
    diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if diff:
        shown = "; ".join(f"{k}: stored {a.get(k)!r}, given {b.get(k)!r}" for k in diff[:3])
        more = f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""
        raise UcmeslError(f"{what} differs from the configuration {output} was "
                          f"started with: {shown}{more}")


def check_resume_options(output: Path, stored: Config, preset: str | None,
                         config: Path | None, seed: int | None) -> None:
    """Refuse a resume whose options really differ from the ones ``output`` was started with.

    An option left out is not compared; one given must resolve to the stored value.
    """
    if seed is not None and seed != stored.seed:
        raise UcmeslError(f"{output} was started with --seed {stored.seed}; --seed {seed} "
                          "cannot change a run being resumed")
    if preset is not None and preset != stored.preset:
        raise UcmeslError(f"{output} was started with --preset {stored.preset}; --preset "
                          f"{preset} cannot change a run being resumed")
    if config is None:
        return
    config_difference(output, stored, resolve_config(preset or stored.preset, config),
                      f"--config {config}")


__all__ = ["H5_SUFFIXES", "check_choice", "check_family", "check_h5_output", "check_level",
           "check_output", "check_positive", "check_resume_options", "check_run_options",
           "config_difference", "resolve_config"]
