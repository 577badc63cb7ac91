"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
from pathlib import Path
from typing import Annotated, Any

import typer

from ucmesl_cli.config import (
    DEGRADATION_LEVELS,
    FAMILIES,
    PRESETS,
    Config,
    ConfigError,
    load_config,
)
from ucmesl_cli.errors import UcmeslError

PresetOpt = Annotated[str | None, typer.Option(
    "--preset", help=f"Configuration preset: {', '.join(PRESETS)}.")]
ConfigOpt = Annotated[Path | None, typer.Option(
    "--config", help="TOML file overriding any config field.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")]
BackendOpt = Annotated[str | None, typer.Option("--backend", help="serial, process or ray.")]
WorkersOpt = Annotated[int | None, typer.Option(
    "--workers", help="Worker processes (0: every core).")]
SeedOffsetOpt = Annotated[int, typer.Option(
    "--seed-offset", help="Start K scenario seeds into the evaluation range.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Run seed.")]
RunSeedOpt = Annotated[int | None, typer.Option(
    "--seed", help="Run seed (default: the config's `seed`).")]
IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def resolve_config(preset: str | None, config: Path | None, default: str = "paper",
                   overrides: dict[str, Any] | None = None) -> Config:
    """The config for a command: preset (or ``default``), then ``--config``, then overrides."""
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


COMPILE_SECONDS = 60
"""About how long a first run compiles the kernels (52-56 s in one process on a Xeon;
docs/performance.md, "Compilation and the numba cache")."""


def compile_note() -> bool:
    """On a first run (no cached kernels of the package), one stderr line saying the kernels
    are being compiled; whether it was printed."""
    from ucmesl_cli._jit import kernels_cached

    if kernels_cached():
        return False
    typer.echo(f"compiling kernels (first run, about {COMPILE_SECONDS} s; later runs load "
               "them from the cache)...", err=True)
    return True


H5_SUFFIXES = (".h5", ".hdf5")
"""Suffixes of the HDF5 files the commands write (archives, results, policies)."""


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
    given = dataclasses.replace(resolve_config(preset or stored.preset, config),
                                seed=stored.seed)
    a, b = _flat(json.loads(stored.to_json())), _flat(json.loads(given.to_json()))
    diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if diff:
        shown = "; ".join(f"{k}: stored {a.get(k)!r}, given {b.get(k)!r}" for k in diff[:3])
        more = f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""
        raise UcmeslError(f"--config {config} differs from the configuration {output} was "
                          f"started with: {shown}{more}")


def parse_cell(text: str, grid: tuple[int, ...]) -> tuple[int, int, int]:
    """An archive cell ``I,J,K`` inside ``grid``, or a one-line error."""
    try:
        cell = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UcmeslError(f"--cell must be three integers I,J,K, got {text!r}") from None
    if len(cell) != 3 or any(not 0 <= c < n for c, n in zip(cell, grid, strict=True)):
        raise UcmeslError(f"--cell {text!r} is outside the {'x'.join(map(str, grid))} grid")
    return cell  # type: ignore[return-value]


def _json_safe(obj: Any) -> Any:
    """Non-finite floats become null, so the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _json_safe(obj.tolist())
    if hasattr(obj, "item"):
        return _json_safe(obj.item())
    return obj


def table_console() -> tuple[Any, bool]:
    """The rich console the result tables print on (stdout), and whether Table 1 takes its
    compact layout.

    A terminal keeps its width, and Table 1 goes compact when the terminal is narrower than
    ``TABLE_WIDTH`` (100) columns. Output that is not a terminal (a log file, a pipe, a CI
    job with ``COLUMNS=80``) has no width of its own to keep: the tables are printed at
    least ``TABLE_WIDTH`` wide there, so no cell wraps."""
    from rich.console import Console

    from ucmesl_cli.experiments.tables import TABLE_WIDTH

    console = Console()
    if not console.is_terminal:
        return Console(width=max(console.width, TABLE_WIDTH)), False
    return console, console.width < TABLE_WIDTH


def fmt_number(x: float | None, spec: str) -> str:
    """``x`` formatted with ``spec``, or ``-`` for a missing or non-finite value."""
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def echo_json(obj: Any) -> None:
    """Print one JSON object on stdout."""
    typer.echo(json.dumps(_json_safe(obj), indent=2, sort_keys=True, allow_nan=False))


class StopRequest:
    """Turns SIGINT/SIGTERM into a request to stop at the next safe point (keeping the work
    done); a second signal raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested:  # a second Ctrl-C: leave now
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
