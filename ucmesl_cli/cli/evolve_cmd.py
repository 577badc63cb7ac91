"""``ucmesl evolve`` and ``ucmesl normalize``: offline skill discovery (Alg. 1, App. A.1)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    RunSeedOpt,
    StopRequest,
    check_h5_output,
    check_output,
    check_positive,
    check_resume_options,
    compile_note,
    echo_json,
    resolve_config,
)
from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.parallel.executors import BACKENDS

if TYPE_CHECKING:  # the numerical stack loads when a command runs, not with ``--help``
    import numpy as np

    from ucmesl_cli.parallel.executors import Executor

MODES = ("map-elites", "single")


NORM_PAPER = "paper"
"""``--norm paper``: the published App. A.1 percentiles instead of a pilot in this simulator."""
PAPER_SOURCE = "App. A.1 defaults"
SPREAD_TOLERANCE = 1e-6
"""A pilot p99 - p1 below this fraction of the App. A.1 range counts as no spread."""


def _ranges(norm: dict[str, Any]) -> np.ndarray:
    import numpy as np

    return np.array([norm["rho"], norm["eta"], norm["kappa"]], dtype=np.float64)


def _paper_norm(cfg: Config) -> dict[str, Any]:
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.storage.archive_file import normalization_dict

    return normalization_dict(descriptor_ranges(cfg.descriptor)) | {"source": PAPER_SOURCE}


class _PilotStopped(Exception):
    """Ctrl-C or SIGTERM during the pilot episodes."""


def pilot_percentiles(cfg: Config, executor: Executor, console: Console, episodes: int, *,
                      show_progress: bool = True,
                      should_stop=None) -> tuple[np.ndarray, np.ndarray]:
    """App. A.1: ``episodes`` uniform-random-policy episodes -> descriptor p1/p99.

    A descriptor that shows no spread over the pilot (e.g. no hazard was ever reached) keeps
    its App. A.1 range, with a note on ``console``. ``should_stop`` is polled between
    batches; when it turns true the pilot is abandoned with ``_PilotStopped``.

    Returns:
        (3, 2) percentiles of raw rho, eta, kappa, and the (episodes, 3) raw samples.
    """
    from ucmesl_cli.cli.progress import CliProgress
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.qd.descriptors import percentile_ranges
    from ucmesl_cli.qd.evaluator import pilot_descriptors

    with CliProgress(console=console, disable=not show_progress) as progress:
        task = progress.add_task("pilot episodes", total=episodes)

        def done(count: int) -> None:
            progress.update(task, completed=count)
            if should_stop is not None and should_stop() and count < episodes:
                raise _PilotStopped

        raw = pilot_descriptors(cfg, seed=cfg.seed, episodes=episodes, executor=executor,
                                progress=done)
    pct = percentile_ranges(raw)  # (3, 2)
    paper = descriptor_ranges(cfg.descriptor)
    # "No spread" includes round-off: a p99 of 1e-10 over p1 = 0 is no range to bin into.
    degenerate = ~(pct[:, 1] - pct[:, 0] > SPREAD_TOLERANCE * (paper[:, 1] - paper[:, 0]))
    if degenerate.any():
        names = [n for n, d in zip(("rho", "eta", "kappa"), degenerate, strict=True) if d]
        _note(console, f"note: no spread in {', '.join(names)} over {episodes} pilot "
              "episodes; keeping the App. A.1 range for it")
        pct[degenerate] = paper[degenerate]
    return pct, raw


def _note(console: Console, text: str) -> None:
    """One unwrapped line on stderr, for logs and scripts."""
    console.print(text, soft_wrap=True, markup=False, highlight=False)


def _norm_from_option(norm: str, cfg: Config) -> dict[str, Any]:
    from ucmesl_cli.storage.archive_file import load_normalization

    if norm == NORM_PAPER:
        return _paper_norm(cfg)
    return load_normalization(Path(norm)).as_dict() | {"source": norm}


def _check_resume_norm(output: Path, stored: dict[str, Any], given: dict[str, Any],
                       option: str) -> None:
    import numpy as np

    for name in ("rho", "eta", "kappa"):
        if not np.allclose(stored[name], given[name], rtol=1e-12, atol=0.0):
            raise UcmeslError(
                f"{output} was started with the normalisation from "
                f"{stored.get('source', 'unknown')!r} ({name} {stored[name]}); --norm {option} "
                f"gives {name} {given[name]} and cannot change a run being resumed")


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
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from ucmesl_cli.cli.progress import CliProgress
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.qd.evaluator import GenomeEvaluator
    from ucmesl_cli.qd.map_elites import MapElites
    from ucmesl_cli.storage.archive_file import load_archive, normalization_dict, save_archive
    from ucmesl_cli.storage.elites import EliteGrid
    from ucmesl_cli.storage.lock import output_lock

    if mode not in MODES:
        raise UcmeslError(f"unknown --mode {mode!r}; choose one of {', '.join(MODES)}")
    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if iters is not None and iters < 1:
        raise UcmeslError(f"--iters must be >= 1, got {iters}")
    if checkpoint_every is not None:
        check_positive(checkpoint_every, "--checkpoint-every")
    if workers is not None and workers < 0:
        raise UcmeslError(f"--workers must be >= 0, got {workers}")
    if ray_address and (backend or "") != "ray":
        raise UcmeslError("--ray-address needs --backend ray")

    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        console = Console(stderr=True)
        if resume and not output.exists():
            _note(console, f"note: {output} does not exist yet; starting a new run in it")
            resume = False
        normalization: dict[str, Any] | None
        if resume:
            data = load_archive(output)
            cfg = config_from_json(data.config_json)
            check_resume_options(output, cfg, preset, config, seed)
            if data.loop_state.get("mode", "map-elites") != mode:
                raise UcmeslError(f"{output} holds a {data.loop_state.get('mode')!r} run, "
                                  f"not {mode!r}")
            normalization = data.normalization
            if norm is not None:
                _check_resume_norm(output, normalization, _norm_from_option(norm, cfg), norm)
            seed = cfg.seed
            state = MapElites.state_from(data.loop_state, data.history)
            archive: EliteGrid | None = data.archive
        else:
            check_output(output, hint="pass --resume to continue it, or choose another -o")
            cfg = resolve_config(preset, config)
            if seed is not None:
                cfg = dataclasses.replace(cfg, seed=seed)
            seed = cfg.seed
            normalization = None if norm is None else _norm_from_option(norm, cfg)
            state, archive = None, None
        total = cfg.map_elites.iterations if iters is None else iters
        if resume and total < state.iteration:
            raise UcmeslError(f"--iters {total} is below the {state.iteration} iterations "
                              f"already in {output}")
        if resume and state.iteration == total:
            # Nothing to run: the file is left as it is (a rewrite would change what later
            # stages recorded of it, e.g. an ablation's archive digest).
            if json_out:
                echo_json({"output": str(output), "iteration": state.iteration,
                           "target_iterations": total, "already_complete": True, "mode": mode})
            else:
                console.print(f"already complete: {output} holds {state.iteration}/{total} "
                              "iterations; nothing to do")
            return
        every = checkpoint_every or cfg.map_elites.checkpoint_every
        be = backend or cfg.compute.backend
        nw = cfg.compute.workers if workers is None else workers

        cfg_json = cfg.to_json()
        compile_note()

        with make_executor(be, nw, ray_address) as executor, StopRequest() as stop:
            if normalization is None:
                n = cfg.descriptor.pilot_episodes
                _note(console, f"normalisation: {n} pilot episodes of uniform random policies "
                      "(App. A.1) in this simulator; `--norm paper` would use the published "
                      "percentiles")
                try:
                    pct, _ = pilot_percentiles(cfg, executor, console, n,
                                               show_progress=not json_out,
                                               should_stop=lambda: stop.requested)
                except _PilotStopped:
                    _note(console, f"stopped during the pilot episodes; nothing written to {output}")
                    raise typer.Exit(130) from None
                normalization = normalization_dict(pct) | {
                    "source": f"pilot: {n} random-policy episodes, seed {cfg.seed}",
                    "episodes": n}
                _note(console, "normalisation p1/p99: " + ", ".join(
                    f"{k} [{lo:.4g}, {hi:.4g}]" for k, (lo, hi) in zip(
                        ("rho", "eta", "kappa"), pct, strict=True)) + f" -> stored in {output}")

            def checkpoint(loop) -> None:
                ls = loop.loop_state() | {"target_iterations": total}
                save_archive(output, loop.archive, cfg_json, normalization, loop.state.history,
                             ls)

            evaluator = GenomeEvaluator(cfg, seed=seed, ranges=_ranges(normalization),
                                        executor=executor)
            loop = MapElites(cfg, evaluator, n_in=OBS_DIM, seed=seed, mode=mode,
                             archive=archive, state=state)
            start_steps, t0 = loop.state.robot_steps, time.perf_counter()
            columns = (TextColumn("[bold]evolve"), BarColumn(), TextColumn("{task.completed}/"
                       "{task.total}"), TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                       TimeRemainingColumn())
            with CliProgress(*columns, console=console, disable=json_out) as progress:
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
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.storage.archive_file import normalization_dict, save_normalization
    from ucmesl_cli.storage.lock import output_lock

    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    check_h5_output(output)
    with output_lock(output):
        check_output(output, force)
        cfg = resolve_config(preset, config)
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
        n = cfg.descriptor.pilot_episodes if episodes is None else episodes
        check_positive(n, "--episodes")
        be = backend or cfg.compute.backend
        nw = cfg.compute.workers if workers is None else workers
        console = Console(stderr=True)
        with make_executor(be, nw) as executor:
            pct, raw = pilot_percentiles(cfg, executor, console, n, show_progress=not json_out)
        save_normalization(output, pct, cfg.to_json(), n, samples=raw)
        result = {"output": str(output), "episodes": n, **normalization_dict(pct)}
        if json_out:
            echo_json(result)
        else:
            for name, (lo, hi) in zip(("rho", "eta", "kappa"), pct, strict=True):
                console.print(f"{name}: p1 {lo:.4f}  p99 {hi:.4f}")
            console.print(f"-> {output}")


__all__ = ["evolve", "normalize"]
