"""``ucmesl evolve`` and ``ucmesl normalize``: offline skill discovery (Alg. 1, App. A.1)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    RunSeedOpt,
    StopRequest,
    check_output,
    check_positive,
    echo_json,
    resolve_config,
)
from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.parallel.executors import BACKENDS, make_executor
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.qd.descriptors import descriptor_ranges, percentile_ranges
from ucmesl_cli.qd.evaluation import GenomeEvaluator, pilot_descriptors
from ucmesl_cli.qd.map_elites import METRIC_NAMES, MapElites
from ucmesl_cli.storage.archive_file import (
    load_archive,
    load_normalization,
    normalization_dict,
    save_archive,
    save_normalization,
)

MODES = ("map-elites", "single")


def _ranges(norm: dict[str, Any]) -> np.ndarray:
    return np.array([norm["rho"], norm["eta"], norm["kappa"]], dtype=np.float64)


def _default_norm(cfg: Config) -> dict[str, Any]:
    return normalization_dict(descriptor_ranges(cfg.descriptor)) | {
        "source": "App. A.1 defaults"}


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
    norm: Annotated[Path | None, typer.Option(
        "--norm", help="Normalisation file from `ucmesl normalize` (default: App. A.1).")
                    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """MAP-Elites + NEAT skill discovery (Alg. 1) into a versioned HDF5 archive."""
    if mode not in MODES:
        raise UcmeslError(f"unknown --mode {mode!r}; choose one of {', '.join(MODES)}")
    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if iters is not None and iters < 0:
        raise UcmeslError(f"--iters must be >= 0, got {iters}")
    if checkpoint_every is not None:
        check_positive(checkpoint_every, "--checkpoint-every")
    if workers is not None and workers < 0:
        raise UcmeslError(f"--workers must be >= 0, got {workers}")
    if ray_address and (backend or "") != "ray":
        raise UcmeslError("--ray-address needs --backend ray")

    if resume:
        if not output.exists():
            raise UcmeslError(f"nothing to resume: {output} does not exist")
        for flag, value in (("--config", config), ("--seed", seed), ("--norm", norm)):
            if value is not None:
                raise UcmeslError(f"{flag} cannot change a run being resumed: {output} keeps "
                                  "the settings it was started with")
        data = load_archive(output)
        cfg = config_from_json(data.config_json)
        if preset is not None and preset != cfg.preset:
            raise UcmeslError(f"{output} was made with preset {cfg.preset!r}, not {preset!r}")
        if data.loop_state.get("mode", "map-elites") != mode:
            raise UcmeslError(f"{output} holds a {data.loop_state.get('mode')!r} run, "
                              f"not {mode!r}")
        normalization = data.normalization
        seed = cfg.seed
        state = MapElites.state_from(data.loop_state, data.history)
        archive: SkillArchive | None = data.archive
    else:
        check_output(output, hint="pass --resume to continue it, or choose another -o")
        cfg = resolve_config(preset, config)
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
        seed = cfg.seed
        normalization = (load_normalization(norm).as_dict() | {"source": str(norm)}
                         if norm is not None else _default_norm(cfg))
        state, archive = None, None
    total = cfg.map_elites.iterations if iters is None else iters
    if resume and total < state.iteration:
        raise UcmeslError(f"--iters {total} is below the {state.iteration} iterations "
                          f"already in {output}")
    every = checkpoint_every or cfg.map_elites.checkpoint_every
    be = backend or cfg.compute.backend
    nw = cfg.compute.workers if workers is None else workers

    console = Console(stderr=True)
    cfg_json = cfg.to_json()

    def checkpoint(loop: MapElites) -> None:
        ls = loop.loop_state() | {"target_iterations": total}
        save_archive(output, loop.archive, cfg_json, normalization, loop.state.history, ls)

    with make_executor(be, nw, ray_address) as executor, StopRequest() as stop:
        evaluator = GenomeEvaluator(cfg, seed=seed, ranges=_ranges(normalization),
                                    executor=executor)
        loop = MapElites(cfg, evaluator, n_in=OBS_DIM, seed=seed, mode=mode,
                         archive=archive, state=state)
        start_steps, t0 = loop.state.robot_steps, time.perf_counter()
        columns = (TextColumn("[bold]evolve"), BarColumn(), TextColumn("{task.completed}/"
                   "{task.total}"), TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                   TimeRemainingColumn())
        with Progress(*columns, console=console, disable=json_out) as progress:
            task = progress.add_task("evolve", total=total, completed=loop.state.iteration,
                                     info="")

            def on_iteration(s: dict[str, Any]) -> None:
                rate = (s["robot_steps"] - start_steps) / max(time.perf_counter() - t0, 1e-9)
                progress.update(task, completed=s["iteration"], info=(
                    f"cov {s['coverage']:.1%}  QD {s['qd_score']:.1f}  "
                    f"best Q {s['max_q']:.2f}  {rate:,.0f} robot-steps/s"))

            summary = loop.run(total, on_iteration=on_iteration, checkpoint=checkpoint,
                               checkpoint_every=every, should_stop=lambda: stop.requested)
    summary = summary | {"output": str(output), "target_iterations": total,
                         "interrupted": bool(stop.requested), "mode": mode, "backend": be}
    if json_out:
        echo_json(summary)
    else:
        status = "stopped (checkpoint written)" if stop.requested else "done"
        console.print(f"{status}: {summary['iteration']}/{total} iterations, coverage "
                      f"{summary['coverage']:.1%}, QD-score {summary['qd_score']:.2f}, "
                      f"max Q {summary['max_q']:.3f} -> {output}")
    if stop.requested:
        raise typer.Exit(130)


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
    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    check_output(output, force)
    cfg = resolve_config(preset, config)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    n = cfg.descriptor.pilot_episodes if episodes is None else episodes
    check_positive(n, "--episodes")
    be = backend or cfg.compute.backend
    nw = cfg.compute.workers if workers is None else workers
    console = Console(stderr=True)
    with make_executor(be, nw) as executor, Progress(console=console,
                                                      disable=json_out) as progress:
        task = progress.add_task("pilot episodes", total=n)
        raw = pilot_descriptors(cfg, seed=cfg.seed, episodes=n, executor=executor,
                                progress=lambda done: progress.update(task, completed=done))
    pct = percentile_ranges(raw)  # (3, 2)
    defaults = descriptor_ranges(cfg.descriptor)
    degenerate = ~(pct[:, 1] > pct[:, 0])
    if degenerate.any():
        # Too few pilot episodes saw any spread (e.g. no hazard reached): keep App. A.1 there.
        names = [n for n, d in zip(("rho", "eta", "kappa"), degenerate, strict=True) if d]
        console.print(f"note: no spread in {', '.join(names)} over {n} pilot episodes; "
                      "keeping the App. A.1 range for it")
        pct[degenerate] = defaults[degenerate]
    save_normalization(output, pct, cfg.to_json(), n, samples=raw)
    result = {"output": str(output), "episodes": n, **normalization_dict(pct)}
    if json_out:
        echo_json(result)
    else:
        for name, (lo, hi) in zip(("rho", "eta", "kappa"), pct, strict=True):
            console.print(f"{name}: p1 {lo:.4f}  p99 {hi:.4f}")
        console.print(f"-> {output}")


__all__ = ["evolve", "normalize", "METRIC_NAMES"]
