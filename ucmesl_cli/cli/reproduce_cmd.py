"""``ucmesl reproduce``: the whole study in one command, resumable stage by stage.

The work is :func:`ucmesl_cli.experiments.study.reproduce`; here are the options, the
progress bars of each stage's job, the line each job's own command ends with, and the
output (the report's path, or ``--json``)."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from ucmesl_cli.cli import ablate_cmd, evaluate_cmd, evolve_cmd, selector_cmd, train_cmd
from ucmesl_cli.cli.common import BackendOpt, ConfigOpt, StopRequest, WorkersOpt, echo_json
from ucmesl_cli.config import FAMILIES, PRESETS

ENDS = {"skills": evolve_cmd.show_end, "single": evolve_cmd.show_end,
        "selector": selector_cmd.show_end, "ppo": train_cmd.show_end,
        "sac": train_cmd.show_end, "evaluate": evaluate_cmd.show_end,
        "ablate": ablate_cmd.show_end}
"""Stage -> what its job's command prints on stderr when the job ends."""
BARS: dict[str, Any] = {
    "pilot": (), "evolve": evolve_cmd.columns, "train-selector": selector_cmd.columns,
    "ppo": partial(train_cmd.columns, "ppo"), "sac": partial(train_cmd.columns, "sac"),
    "evaluate": evaluate_cmd.columns, "ablate": ablate_cmd.columns}
"""The jobs' groups of bars -> their columns, as each job's own command draws them."""


def reproduce(
    preset: Annotated[str, typer.Option(
        "--preset", help=f"Configuration preset of every stage: {', '.join(PRESETS)}.")
                      ] = "lab",
    output: Annotated[Path, typer.Option("-o", "--output", help="Study folder (created).")
                      ] = Path("study"),
    config: ConfigOpt = None,
    workers: WorkersOpt = None,
    backend: BackendOpt = None,
    norm: Annotated[str | None, typer.Option(
        "--norm", help="evolve's --norm: `paper` or a file of `ucmesl normalize` (default: "
        "the App. A.1 pilot episodes, run by evolve).")] = None,
    families: Annotated[str | None, typer.Option(
        "--families", help=f"Comma-separated families to evaluate (default: "
        f"{','.join(FAMILIES)}); Table 3 runs on the first.")] = None,
    json_out: Annotated[bool, typer.Option(
        "--json", help="Print one JSON object listing the outputs; the stages' progress "
        "bars stay off.")] = False,
) -> None:
    """The whole study: MAP-Elites, Single NEAT, the learned selector, PPO, SAC, evaluate
    (every method, every degradation level, traces), ablate, every figure and the report.

    Run the same command again after an interruption: complete stages are skipped, partial
    ones continue from their checkpoints. Stages run one after the other in this process;
    `examples/full-study.sh` runs the same stages from the shell.
    """
    from ucmesl_cli.cli.progress import JobBars
    from ucmesl_cli.experiments.study import reproduce as run_study

    console = Console(stderr=True)
    with StopRequest() as stop, JobBars(console, BARS, disable=json_out) as bars:
        def on_event(event: Any) -> None:
            if event.kind == "result":
                ENDS[event.task](console, event.data["result"], json_out)
            else:
                bars(event)

        result = run_study(output, preset=preset, config=config, workers=workers,
                           backend=backend, norm=norm,
                           families=families.split(",") if families else None,
                           on_event=on_event, should_stop=lambda: stop.requested)
    if result.interrupted:
        raise typer.Exit(130)
    if json_out:
        echo_json(result.report())
    else:
        typer.echo(str(result.markdown))


__all__ = ["reproduce"]
