"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import math
import signal
from pathlib import Path
from typing import Annotated, Any

import typer

from ucmesl_cli.config import PRESETS
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.checks import (  # noqa: F401  (the commands' checks live there)
    H5_SUFFIXES,
    check_choice,
    check_family,
    check_h5_output,
    check_level,
    check_output,
    check_positive,
    check_resume_options,
    check_run_options,
    resolve_config,
)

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


def compile_note() -> bool:
    """On a first run (no cached kernels of the package), one stderr line saying the kernels
    are being compiled (``jobs.compile_message``); whether it was printed."""
    from ucmesl_cli.experiments.jobs import compile_message

    text = compile_message()
    if text is None:
        return False
    typer.echo(text, err=True)
    return True


def parse_cell(text: str, grid: tuple[int, ...]) -> tuple[int, int, int]:
    """An archive cell ``I,J,K`` inside ``grid``, or a one-line error."""
    try:
        cell = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UcmeslError(f"--cell must be three integers I,J,K, got {text!r}") from None
    if len(cell) != 3 or any(not 0 <= c < n for c, n in zip(cell, grid, strict=True)):
        raise UcmeslError(f"--cell {text!r} is outside the {'x'.join(map(str, grid))} grid")
    return cell  # type: ignore[return-value]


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
    from ucmesl_cli.experiments.jobs import json_text

    typer.echo(json_text(obj))


def job_line(result: Any, text: str) -> str:
    """``done: TEXT``, or ``stopped (checkpoint written): TEXT`` when a stop was asked for:
    the line a training or evolution job ends with."""
    status = "stopped (checkpoint written)" if result.interrupted else "done"
    return f"{status}: {text}"


def finish_job(console: Any, result: Any, json_out: bool, show_end: Any) -> None:
    """End a training or evolution job as every such command does: its summary as JSON, or
    the command's closing line (``show_end(console, result, json_out)``, see
    :func:`job_line`); exit 130 after a stop."""
    if json_out:
        echo_json(result.summary)
    else:
        show_end(console, result, json_out)
    if result.interrupted:
        raise typer.Exit(130)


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
