"""``ucmesl train-selector``: train the learned selector (Sec. 5.4.3) into its archive file.

The work is :func:`ucmesl_cli.experiments.jobs.train_selector`; here are the options, the
progress bar and the printed summary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    RunSeedOpt,
    StopRequest,
    echo_json,
    finish_job,
    fmt_number,
    job_line,
)
from ucmesl_cli.cli.progress import JobBars
from ucmesl_cli.experiments import jobs


def train_selector(
    archive: Annotated[Path, typer.Argument(help="Archive file (skills.h5); the selector is "
                                            "written into it.")],
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    steps: Annotated[int | None, typer.Option(
        "--steps", help="Total environment steps (selector decisions), rounded up to whole "
                        "rollouts; default selector.total_steps.")] = None,
    seed: RunSeedOpt = None,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Continue the selector stored in the archive (start one if it holds "
                        "none).")] = False,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace a selector the archive already holds.")] = False,
    json_out: JsonOpt = False,
) -> None:
    """Train the learned selector (MaskablePPO over the archive's frozen elites).

    Without --preset or --config the archive's own config is used. Checkpoints and the
    result are written into the archive file; Ctrl-C stops at the next step with a
    checkpoint (exit 130), --resume continues it (and starts one if there is none).
    """
    console = Console(stderr=True)
    with (StopRequest() as stop,
          JobBars(console, {"*": columns()}, disable=json_out) as bars):
        result = jobs.train_selector(archive, preset, config=config, steps=steps, seed=seed,
                                     resume=resume, force=force, progress=bars,
                                     should_stop=lambda: stop.requested)
    if result.already_complete and json_out:
        echo_json({"archive": str(archive), "steps": result.steps,
                   "target_steps": result.target_steps, "already_complete": True})
        return
    finish_job(console, result, json_out, show_end)


def columns() -> tuple:
    """The columns of the train-selector bar."""
    return (TextColumn("[bold]train-selector"), BarColumn(),
            TextColumn("{task.completed}/{task.total}"), TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(), TimeRemainingColumn())


def show_end(console: Console, result: jobs.TrainResult, json_out: bool) -> None:
    """The line ``ucmesl train-selector`` ends with on stderr (none with --json)."""
    if json_out:
        return
    archive, total, s = result.output, result.target_steps, result.summary
    if result.already_complete:
        console.print(f"already complete: the selector in {archive} has "
                      f"{result.steps}/{total} steps; nothing to do")
        return
    console.print(job_line(result, (
        f"{result.steps}/{total} steps over {s['k']} elites, mean episode reward "
        f"{fmt_number(s['mean_reward'], '.3f')}, victims "
        f"{fmt_number(s['mean_victims'], '.2f')} -> {archive}")))


__all__ = ["columns", "show_end", "train_selector"]
