"""``ucmesl train-selector``: train the learned selector (Sec. 5.4.3) into its archive file."""

from __future__ import annotations

import dataclasses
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
    check_resume_options,
    echo_json,
    fmt_number,
    resolve_config,
)
from ucmesl_cli.cli.progress import CliProgress
from ucmesl_cli.config import config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.lock import output_lock
from ucmesl_cli.storage.selector_file import load_selector, read_selector, write_selector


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
    if steps is not None and steps < 1:
        raise UcmeslError(f"--steps must be >= 1, got {steps}")
    if resume and force:
        raise UcmeslError("--resume and --force exclude each other")
    with output_lock(archive):  # one writer; also checks the folder is writable
        _train(archive, preset, config, steps, seed, resume, force, json_out)


def _train(archive: Path, preset: str | None, config: Path | None, steps: int | None,
           seed: int | None, resume: bool, force: bool, json_out: bool) -> None:
    from ucmesl_cli.selectors.learned import parameter_count
    from ucmesl_cli.selectors.training import train_selector as train

    console = Console(stderr=True)
    data = load_archive(archive)
    if len(data.archive) == 0:
        raise UcmeslError(f"{archive} holds no elites to select from")
    existing = read_selector(archive)
    previous = None
    if resume and existing is None:
        console.print(f"note: {archive} holds no selector yet; starting a new training",
                      soft_wrap=True, markup=False, highlight=False)
        resume = False
    if resume:
        previous = load_selector(archive, data)  # refuses a stale selector
        cfg = config_from_json(previous.config_json)
        check_resume_options(archive, cfg, preset, config, seed)
        seed = previous.seed
        total = previous.target_steps if steps is None else steps
        if total < previous.trained_steps:
            raise UcmeslError(f"--steps {total} is below the {previous.trained_steps} steps "
                              f"already trained in {archive}")
        if previous.trained_steps >= total:
            # Nothing to train: the archive is left as it is.
            if json_out:
                echo_json({"archive": str(archive), "steps": previous.trained_steps,
                           "target_steps": total, "already_complete": True})
            else:
                console.print(f"already complete: the selector in {archive} has "
                              f"{previous.trained_steps}/{total} steps; nothing to do")
            return
    else:
        if existing is not None and not force:
            raise UcmeslError(f"{archive} already holds a selector trained for "
                              f"{existing.trained_steps} steps (pass --resume to continue it "
                              "or --force to replace it)")
        cfg = (resolve_config(preset, config) if preset is not None or config is not None
               else config_from_json(data.config_json))
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
        seed = cfg.seed
        total = cfg.selector.total_steps if steps is None else steps
    if tuple(cfg.descriptor.grid) != tuple(data.archive.grid):
        raise UcmeslError(f"the config's descriptor grid {tuple(cfg.descriptor.grid)} is not "
                          f"the archive's {tuple(data.archive.grid)}")

    k = len(data.archive)
    last: dict[str, Any] = {"mean_reward": float("nan"), "mean_victims": float("nan"),
                            "episodes": 0, "steps_per_s": float("nan"),
                            "control_steps_per_s": float("nan")}
    columns = (TextColumn("[bold]train-selector"), BarColumn(),
               TextColumn("{task.completed}/{task.total}"), TextColumn("{task.fields[info]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with StopRequest() as stop, CliProgress(*columns, console=console, disable=json_out) as progress:
        task = progress.add_task("train-selector", total=total,
                                 completed=previous.trained_steps if previous else 0, info="")

        def on_progress(info: dict[str, Any]) -> None:
            last.update(info)
            progress.update(task, completed=min(info["steps"], total), info=(
                f"reward {fmt_number(info['mean_reward'], '.2f')}  victims "
                f"{fmt_number(info['mean_victims'], '.2f')}  episodes {info['episodes']}  "
                f"{info['steps_per_s']:.1f} steps/s"))

        model = train(cfg, data, steps=total, seed=seed, previous=previous,
                      checkpoint=lambda m: write_selector(archive, m),
                      on_progress=on_progress, should_stop=lambda: stop.requested)
    summary = {"archive": str(archive), "steps": model.trained_steps, "target_steps": total,
               "k": k, "parameters": parameter_count(k, tuple(cfg.selector.hidden)),
               "episodes": last["episodes"], "mean_reward": last["mean_reward"],
               "mean_victims": last["mean_victims"], "wall_time": model.extra["wall_time"],
               "steps_per_s": model.extra["steps_per_s"],
               "control_steps": model.extra["control_steps"],
               "interrupted": bool(stop.requested), "resumed": previous is not None}
    if json_out:
        echo_json(summary)
    else:
        status = "stopped (checkpoint written)" if stop.requested else "done"
        console.print(f"{status}: {model.trained_steps}/{total} steps over {k} elites, mean "
                      f"episode reward {fmt_number(last['mean_reward'], '.3f')}, victims "
                      f"{fmt_number(last['mean_victims'], '.2f')} -> {archive}")
    if stop.requested:
        raise typer.Exit(130)
