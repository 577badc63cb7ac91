"""``ucmesl evolve`` and ``ucmesl normalize``: offline skill discovery (Alg. 1, App. A.1).

The work is :func:`ucmesl_cli.experiments.jobs.evolve` and ``jobs.normalize``; here are the
options, the progress bars and the printed summary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    RunSeedOpt,
    StopRequest,
    echo_json,
    finish_job,
    job_line,
)
from ucmesl_cli.experiments import jobs


def evolve(
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    iters: Annotated[int | None, typer.Option(
        "--iters", help="Total MAP-Elites iterations (a resumed run continues up to it).")] = None,
    seed: RunSeedOpt = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Archive file.")
                      ] = Path("skills.h5"),
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the file's last "
                                         "checkpoint.")] = False,
    checkpoint_every: Annotated[int | None, typer.Option(
        "--checkpoint-every", help="Checkpoint every K iterations.")] = None,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="Worker processes (0: every core).")] = None,
    backend: Annotated[str | None, typer.Option(
        "--backend", help="serial, process or ray.")] = None,
    ray_address: Annotated[str | None, typer.Option(
        "--ray-address", help="Ray cluster address (default: a local ray.init).")] = None,
    mode: Annotated[str, typer.Option(
        "--mode", help="map-elites, or single (the single-policy NEAT baseline).")
                    ] = "map-elites",
    norm: Annotated[str | None, typer.Option(
        "--norm", help="Descriptor normalisation: a file from `ucmesl normalize`, or `paper` "
        "for the published App. A.1 percentiles (default: pilot episodes of random policies "
        "in this simulator first, stored in the archive).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """MAP-Elites + NEAT skill discovery (Alg. 1) into a versioned HDF5 archive."""
    from ucmesl_cli.cli.progress import JobBars

    console = Console(stderr=True)
    with (StopRequest() as stop,
          JobBars(console, {"evolve": columns(), "pilot": ()}, disable=json_out) as bars):
        result = jobs.evolve(preset, output, config=config, seed=seed, resume=resume,
                             iters=iters, checkpoint_every=checkpoint_every, workers=workers,
                             backend=backend, ray_address=ray_address, mode=mode, norm=norm,
                             progress=bars, should_stop=lambda: stop.requested)
    if result.stopped_in_pilot:
        raise typer.Exit(130)
    if result.already_complete and json_out:
        echo_json({"output": str(output), "iteration": result.iteration,
                   "target_iterations": result.target_iterations, "already_complete": True,
                   "mode": mode})
        return
    finish_job(console, result, json_out, show_end)


def columns() -> tuple:
    """The columns of the evolve bar."""
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return (TextColumn("[bold]evolve"), BarColumn(), TextColumn("{task.completed}/"
            "{task.total}"), TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
            TimeRemainingColumn())


def show_end(console: Console, result: jobs.EvolveResult, json_out: bool) -> None:
    """The line ``ucmesl evolve`` ends with on stderr (none with --json or after a stop in
    the pilot)."""
    total = result.target_iterations
    if json_out or result.stopped_in_pilot:
        return
    if result.already_complete:
        console.print(f"already complete: {result.output} holds {result.iteration}/{total} "
                      "iterations; nothing to do")
        return
    s = result.summary
    console.print(job_line(result, (
        f"{s['iteration']}/{total} iterations, coverage {s['coverage']:.1%}, QD-score "
        f"{s['qd_score']:.2f}, max Q {s['max_q']:.3f} -> {result.output}")))


def normalize(
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    seed: RunSeedOpt = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Normalisation file.")
                      ] = Path("norm.h5"),
    episodes: Annotated[int | None, typer.Option(
        "--episodes", help="Pilot episodes (default: descriptor.pilot_episodes).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Worker processes.")] = None,
    backend: Annotated[str | None, typer.Option("--backend", help="serial, process or ray.")
                       ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output.")] = False,
    json_out: JsonOpt = False,
) -> None:
    """Pilot episodes of uniform random policies -> descriptor p1/p99 (App. A.1)."""
    from ucmesl_cli.cli.progress import JobBars
    from ucmesl_cli.storage.archive_file import normalization_dict

    console = Console(stderr=True)
    with JobBars(console, disable=json_out) as bars:
        result = jobs.normalize(preset, output, config=config, seed=seed, episodes=episodes,
                                workers=workers, backend=backend, force=force, progress=bars)
    pct = result.percentiles
    if json_out:
        echo_json({"output": str(output), "episodes": result.episodes,
                   **normalization_dict(pct)})
    else:
        for name, (lo, hi) in zip(("rho", "eta", "kappa"), pct, strict=True):
            console.print(f"{name}: p1 {lo:.4f}  p99 {hi:.4f}")
        console.print(f"-> {output}")


__all__ = ["columns", "evolve", "normalize", "show_end"]
