"""``ucmesl train-baseline ppo|sac``: the end-to-end RL baselines (Sec. 7.4)."""

from __future__ import annotations

import dataclasses
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    RunSeedOpt,
    StopRequest,
    check_h5_output,
    check_output,
    check_positive,
    echo_json,
    fmt_number,
    resolve_config,
)
from ucmesl_cli.cli.progress import CliProgress
from ucmesl_cli.config import config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.storage.lock import output_lock

ALGOS = ("ppo", "sac")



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
    if algo not in ALGOS:
        raise UcmeslError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    if steps is not None:
        check_positive(steps, "--steps")
    if envs is not None:
        check_positive(envs, "--envs")
    if output.suffix.lower() == ".zip":
        raise UcmeslError(f"-o {output}: policy files are .h5 (no pickles); write an SB3 zip "
                          "with --export-sb3")
    if from_sb3 is not None and resume:
        raise UcmeslError("--from-sb3 starts a new run; it cannot be combined with --resume")
    if from_sb3 is not None and not trust:
        raise UcmeslError(f"{from_sb3}: a Stable-Baselines3 zip holds Python pickles, and "
                          "loading one can run arbitrary code; pass --trust only for a file "
                          "you made yourself or fully trust")
    if from_sb3 is not None and not from_sb3.is_file():
        raise UcmeslError(f"{from_sb3}: no such file")
    check_h5_output(output)
    with output_lock(output), ExitStack() as export_lock:  # one writer; the folder writable
        if export_sb3 is not None:  # the zip's folder may be another one
            export_lock.enter_context(output_lock(export_sb3))
        _train(algo, preset, config, steps, seed, resume, envs, output, force, export_sb3,
               from_sb3, trust, json_out)


def _train(algo: str, preset: str | None, config: Path | None, steps: int | None,
           seed: int | None, resume: bool, envs: int | None, output: Path, force: bool,
           export_sb3: Path | None, from_sb3: Path | None, trust: bool, json_out: bool) -> None:
    from ucmesl_cli.storage.policy_file import load_policy_file

    stored_target = None
    if resume:
        if not output.exists():
            raise UcmeslError(f"nothing to resume: {output} does not exist")
        for flag, value in (("--config", config), ("--seed", seed), ("--preset", preset)):
            if value is not None:
                raise UcmeslError(f"{flag} cannot change a run being resumed: {output} keeps "
                                  "the settings it was started with")
        # Read (and so check) the file before anything is shown: its budget is the bar's.
        stored = load_policy_file(output)
        if stored.algo != algo:
            raise UcmeslError(f"{output} holds a {stored.algo} policy, not {algo}")
        cfg = config_from_json(stored.config_json)
        stored_target = stored.target_steps
    else:
        check_output(output, force, hint="pass --force to overwrite, or --resume to continue")
        cfg = resolve_config(preset, config)
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
    if export_sb3 is not None:
        check_output(export_sb3, True, suffixes=(".zip",))
    if export_sb3 is not None and export_sb3.resolve() == output.resolve():
        raise UcmeslError("--export-sb3 must differ from -o")

    from ucmesl_cli.baselines.rl import budget, train  # torch and SB3 load only here

    console = Console(stderr=True)
    total = (steps if steps is not None else stored_target if stored_target
             else budget(algo, cfg))
    columns = (TextColumn(f"[bold]{algo}"), BarColumn(),
               TextColumn("{task.completed:,}/{task.total:,} steps"),
               TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn())
    with StopRequest() as stop, CliProgress(*columns, console=console, disable=json_out) as progress:
        task = progress.add_task(algo, total=total, info="")

        def on_progress(s: dict[str, Any]) -> None:
            progress.update(task, completed=s["timesteps"], info=(
                f"reward {fmt_number(s['mean_reward'], '.2f')}  victims "
                f"{fmt_number(s['mean_victims'], '.2f')}  {s['episodes']} episodes  "
                f"{s['steps_per_s']:,.1f} steps/s"))

        summary = train(algo, cfg, output=output, steps=steps, n_envs=envs, resume=resume,
                        from_sb3=None if from_sb3 is None else str(from_sb3), trust=trust,
                        export_sb3=export_sb3, on_progress=on_progress,
                        should_stop=lambda: stop.requested)
        progress.update(task, total=summary["target_steps"], completed=summary["timesteps"])
    if json_out:
        echo_json(summary)
    else:
        status = "stopped (checkpoint written)" if summary["interrupted"] else "done"
        console.print(f"{status}: {summary['timesteps']:,}/{summary['target_steps']:,} steps, "
                      f"{summary['episodes']} episodes, mean reward "
                      f"{fmt_number(summary['mean_reward'], '.2f')}, victims "
                      f"{fmt_number(summary['mean_victims'], '.2f')}, "
                      f"{summary['steps_per_s']:,.1f} steps/s -> {output}")
    if summary["interrupted"]:
        raise typer.Exit(130)


__all__ = ["train_baseline"]
