"""``ucmesl ablate``: Table 3 (Sec. 7.8), UC-MESL (learned) with one component removed.

The work is :func:`ucmesl_cli.experiments.jobs.ablate`; here are the options, the progress
bars and the tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ucmesl_cli.cli.common import (
    BackendOpt,
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    SeedOffsetOpt,
    StopRequest,
    WorkersOpt,
    echo_json,
    table_console,
)
from ucmesl_cli.cli.progress import JobBars
from ucmesl_cli.experiments import jobs
from ucmesl_cli.experiments.names import ABLATION_VARIANTS


def ablate(
    archive: Annotated[Path, typer.Argument(help="MAP-Elites skill archive (skills.h5).")],
    family: Annotated[str, typer.Option("--family", help="rubble, flood or urban.")
                      ] = "rubble",
    degradation: Annotated[str, typer.Option(
        "--degradation", help="none, low, medium or high.")] = "low",
    seeds: Annotated[int | None, typer.Option(
        "--seeds", help="Evaluation scenarios (default: evaluation.seeds).")] = None,
    seed_offset: SeedOffsetOpt = 0,
    variants: Annotated[str | None, typer.Option(
        "--variants", help=f"Comma-separated variants beside full UC-MESL (default: all of "
        f"{', '.join(ABLATION_VARIANTS)}).")] = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    backend: BackendOpt = None,
    workers: WorkersOpt = None,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Results file; an earlier output of the same command is "
        "resumed (its trained selectors and finished variants are reused).")
                      ] = Path("ablate.h5"),
    json_out: JsonOpt = False,
) -> None:
    """Table 3: full UC-MESL (learned) against its ablations on one family and level.

    Variants whose inputs differ from full UC-MESL's (no-semantics, no-uncertainty) get their
    own selector, trained with the same budget on the blanked inputs and cached in the output;
    with the process backend the trainings run side by side, one per worker, to the same
    models. Without --preset/--config the preset is the one the archive was evolved with. Ctrl-C
    keeps the selectors trained so far and the finished variants (exit 130).
    """
    console = Console(stderr=True)
    with (StopRequest() as stop,
          JobBars(console, {"*": columns()}, disable=json_out) as bars):
        result = jobs.ablate(
            archive, output, family=family, degradation=degradation, seeds=seeds,
            seed_offset=seed_offset, variants=None if variants is None else variants.split(","),
            cfg=preset, config=config, backend=backend, workers=workers, progress=bars,
            should_stop=lambda: stop.requested)
    if json_out:
        echo_json(result.report())
    else:
        _tables(result)
    show_end(console, result, json_out)
    if not result.complete:
        raise typer.Exit(130)


def _tables(result: jobs.AblateResult) -> None:
    """Table 3, its switching table and its comparisons on stdout."""
    from ucmesl_cli.experiments import ablation as ab
    from ucmesl_cli.experiments.tables import comparison_table, switching_table, table1

    summary, level = result.summary, result.degradation
    out, compact = table_console()
    for table in table1(summary["results"], level, result.t_max, labels=ab.LABELS,
                        title="Ablation (Table 3)", underline=ab.REFERENCE, compact=compact):
        out.print(table)
    switching = switching_table(summary["results"], labels=ab.LABELS)
    if switching is not None:
        out.print(switching)
    if summary["comparisons"]:
        out.print(comparison_table(summary["comparisons"], level,
                                   against="full UC-MESL (learned)", labels=ab.LABELS))


def columns() -> tuple:
    """The columns of the ablate bars (the selector trainings and the evaluation)."""
    return (TextColumn("[bold]{task.description}"), BarColumn(),
            TextColumn("{task.completed}/{task.total} {task.fields[unit]}"),
            TimeElapsedColumn(), TimeRemainingColumn())


def show_end(console: Console, result: jobs.AblateResult, json_out: bool) -> None:
    """The lines ``ucmesl ablate`` ends with on stderr: the episodes written (without
    --json), and after a stop what it kept."""
    if not json_out:
        console.print(f"{len(result.rows['method'])} episodes -> {result.output}")
    if not result.complete:
        names = result.variants
        missing = [v for v in names if v not in result.finished]
        console.print(f"stopped: {len(result.finished)} of {len(names)} variants finished, "
                      f"trained selectors kept in {result.output}; run the same command to "
                      f"continue ({', '.join(missing)} left)", soft_wrap=True)


__all__ = ["ablate", "columns", "show_end"]
