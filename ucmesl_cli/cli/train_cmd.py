"""``ucmesl train-baseline ppo|sac``: the end-to-end RL baselines (Sec. 7.4).

The work is :func:`ucmesl_cli.experiments.jobs.train_baseline`; here are the options, the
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
    finish_job,
    fmt_number,
    job_line,
)
from ucmesl_cli.cli.progress import JobBars
from ucmesl_cli.experiments import jobs


def train_baseline(
    algo: Annotated[str, typer.Argument(help="ppo or sac.")],
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    steps: Annotated[int | None, typer.Option(
        "--steps", help="Total environment steps (default: the preset's budget; a resumed "
        "run continues up to it).")] = None,
    seed: RunSeedOpt = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in -o.")] = False,
    envs: Annotated[int | None, typer.Option(
        "--envs", help="Sub-missions stepped side by side (default baselines.n_envs).")] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Policy file (.h5).")
                      ] = Path("policy.h5"),
    force: Annotated[bool, typer.Option("--force", help="Overwrite -o.")] = False,
    export_sb3: Annotated[Path | None, typer.Option(
        "--export-sb3", help="Also write Stable-Baselines3's own zip of the final model.")
                          ] = None,
    from_sb3: Annotated[Path | None, typer.Option(
        "--from-sb3", help="Start from the weights of a Stable-Baselines3 zip (needs --trust)."
    )] = None,
    trust: Annotated[bool, typer.Option(
        "--trust", help="Allow reading a Stable-Baselines3 zip (its pickles can run code).")
                     ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Train an end-to-end PPO or SAC policy on o_t with the Eq. 1-6 reward (Sec. 7.4)."""
    console = Console(stderr=True)
    with (StopRequest() as stop,
          JobBars(console, {"*": columns(algo)}, disable=json_out) as bars):
        result = jobs.train_baseline(
            algo, output, preset, config=config, steps=steps, seed=seed, resume=resume,
            envs=envs, force=force, export_sb3=export_sb3, from_sb3=from_sb3, trust=trust,
            progress=bars, should_stop=lambda: stop.requested)
    finish_job(console, result, json_out, show_end)


def columns(algo: str) -> tuple:
    """The columns of the ``algo`` training bar."""
    return (TextColumn(f"[bold]{algo}"), BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} steps"),
            TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn())


def show_end(console: Console, result: jobs.TrainResult, json_out: bool) -> None:
    """The line ``ucmesl train-baseline`` ends with on stderr (none with --json)."""
    if json_out:
        return
    s = result.summary
    console.print(job_line(result, (
        f"{s['timesteps']:,}/{s['target_steps']:,} steps, {s['episodes']} episodes, mean "
        f"reward {fmt_number(s['mean_reward'], '.2f')}, victims "
        f"{fmt_number(s['mean_victims'], '.2f')}, {s['steps_per_s']:,.1f} steps/s -> "
        f"{result.output}")))


__all__ = ["columns", "show_end", "train_baseline"]
