"""``ucmesl evaluate``: every method on the same evaluation scenarios (Tables 1-2, Sec. 7.6-7.7).

The work is :func:`ucmesl_cli.experiments.jobs.evaluate`; here are the options, the progress
bar and the tables."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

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
from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES
from ucmesl_cli.experiments import jobs
from ucmesl_cli.experiments.methods import METHODS

if TYPE_CHECKING:
    from ucmesl_cli.experiments.evaluate import EvaluationPlan


def _split(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def evaluate(
    archive: Annotated[Path, typer.Option("--archive", help="MAP-Elites skill archive.")
                       ] = Path("skills.h5"),
    single: Annotated[Path | None, typer.Option(
        "--single", help="Archive of an `evolve --mode single` run (the Single NEAT method).")
                      ] = None,
    ppo: Annotated[Path | None, typer.Option(
        "--ppo", help="Policy file of `train-baseline ppo` (the PPO method).")] = None,
    sac: Annotated[Path | None, typer.Option(
        "--sac", help="Policy file of `train-baseline sac` (the SAC method).")] = None,
    methods: Annotated[str | None, typer.Option(
        "--methods", help=f"Comma-separated methods (default: all of {', '.join(METHODS)}; "
        "those without a model file are listed as missing).")] = None,
    families: Annotated[str | None, typer.Option(
        "--families", help=f"Comma-separated families (default: {','.join(FAMILIES)}).")
                        ] = None,
    degradation: Annotated[str | None, typer.Option(
        "--degradation", help=f"{'|'.join(DEGRADATION_LEVELS)}|all (default: "
        "evaluation.degradation; all adds the Table 2 robustness values).")] = None,
    seeds: Annotated[int | None, typer.Option(
        "--seeds", help="Scenarios per family and level (default: evaluation.seeds).")] = None,
    seed_offset: SeedOffsetOpt = 0,
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    backend: BackendOpt = None,
    workers: WorkersOpt = None,
    trace: Annotated[bool, typer.Option("--trace", help="Store per-step traces too.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output.")] = False,
    output: Annotated[Path, typer.Option("-o", "--output", help="Results file.")
                      ] = Path("results.h5"),
    json_out: JsonOpt = False,
) -> None:
    """Evaluate the methods on the evaluation scenarios; Table 1 (and Table 2) statistics.

    Without --preset/--config the preset is the one the archive was evolved with.
    """
    from ucmesl_cli.cli.progress import JobBars

    console = Console(stderr=True)
    with (StopRequest() as stop,
          JobBars(console, {"evaluate": columns()}, disable=json_out) as bars):
        result = jobs.evaluate(
            output, archive=archive, single=single, ppo=ppo, sac=sac, methods=_split(methods),
            families=_split(families), degradation=degradation, seeds=seeds,
            seed_offset=seed_offset, cfg=preset, config=config, backend=backend,
            workers=workers, trace=trace, force=force, progress=bars,
            should_stop=lambda: stop.requested)
    _show(result.plan, result.meta, result.rows, result.output, json_out, result.levels)
    show_end(console, result, json_out)
    if not result.complete:
        raise typer.Exit(130)


def columns() -> tuple:
    """The columns of the evaluate bar."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return (TextColumn("[bold]evaluate"), BarColumn(), TextColumn("{task.completed}/"
            "{task.total} episodes"), TimeElapsedColumn(), TimeRemainingColumn())


def show_end(console: Console, result: jobs.EvaluateResult, json_out: bool) -> None:
    """The lines ``ucmesl evaluate`` ends with on stderr: the episodes written (without
    --json), and after a stop where they are."""
    if not json_out and result.output is not None:
        console.print(f"{result.episodes} episodes -> {result.output}")
    if not result.complete:
        where = (f"{result.episodes} of {result.total} episodes written to {result.output}; "
                 "run the same command to continue" if result.output is not None
                 else "nothing written")
        console.print(f"stopped: {where}", soft_wrap=True)


def _show(plan: EvaluationPlan, meta: dict[str, Any], rows: dict[str, Any],
          output: Path | None, json_out: bool, levels: list[str]) -> None:
    """The tables (or the --json report) of the rows."""
    from ucmesl_cli.experiments.evaluate import report, summarize_results
    from ucmesl_cli.experiments.tables import comparison_table, switching_table, table1, table2

    summary = summarize_results(rows, plan.t_max, plan.methods)
    if json_out:
        echo_json(report(meta, summary) | {"output": None if output is None else str(output)})
    else:
        out, compact = table_console()
        for level in levels:
            if any(r["degradation"] == level for r in summary["results"]):
                for table in table1(summary["results"], level, plan.t_max, compact=compact):
                    out.print(table)
        switching = switching_table(summary["results"])
        if switching is not None:
            out.print(switching)
        if summary["robustness"]:
            out.print(table2(summary["robustness"]))
        for level in levels:
            if any(c["degradation"] == level for c in summary["comparisons"]):
                out.print(comparison_table(summary["comparisons"], level))
