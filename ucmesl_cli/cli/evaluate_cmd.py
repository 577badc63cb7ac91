"""``ucmesl evaluate``: every method on the same evaluation scenarios (Tables 1-2, Sec. 7.6-7.7)."""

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
    check_h5_output,
    check_output,
    check_positive,
    compile_note,
    echo_json,
    resolve_config,
    table_console,
)
from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.methods import METHODS, resolve_methods
from ucmesl_cli.parallel.executors import BACKENDS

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
    from ucmesl_cli.experiments.evaluate import check_selection
    from ucmesl_cli.storage.lock import output_lock

    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 0:
        raise UcmeslError(f"--workers must be >= 0, got {workers}")
    if seed_offset < 0:
        raise UcmeslError(f"--seed-offset must be >= 0, got {seed_offset}")
    fams = check_selection(_split(families) or list(FAMILIES), FAMILIES, "family")
    method_list = _split(methods)
    if method_list is not None:
        method_list = check_selection(method_list, tuple(METHODS), "method")
    if degradation is not None and degradation != "all":
        check_selection([degradation], (*DEGRADATION_LEVELS, "all"), "degradation level")
    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        _evaluate(archive, single, ppo, sac, method_list, fams, degradation, seeds,
                  seed_offset, preset, config, backend, workers, trace, force, output,
                  json_out)


def _evaluate(archive: Path, single: Path | None, ppo: Path | None, sac: Path | None,
              method_list: list[str] | None, fams: list[str], degradation: str | None,
              seeds: int | None, seed_offset: int, preset: str | None, config: Path | None,
              backend: str | None, workers: int | None, trace: bool, force: bool,
              output: Path, json_out: bool) -> None:
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from ucmesl_cli.cli.progress import CliProgress
    from ucmesl_cli.experiments.evaluate import (
        EvaluationPlan,
        EvaluationRun,
        previous_run,
        results_meta,
        resume_problem,
        run_evaluation,
    )
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.storage.hdf5 import ArchiveError
    from ucmesl_cli.storage.policy_file import is_zip
    from ucmesl_cli.storage.results_file import load_results, save_results

    for option, model in (("--ppo", ppo), ("--sac", sac)):
        if model is not None and is_zip(model):
            raise UcmeslError(f"{option} {model}: evaluate reads ucmesl's own .h5 policy files, "
                              "not a Stable-Baselines3 zip (its pickles can run code); make "
                              f"one with `ucmesl train-baseline {option[2:]} --from-sb3 "
                              f"{model} --trust`")
    for model in (archive, single, ppo, sac):
        if model is not None and output.exists() and model.exists() and output.samefile(model):
            raise UcmeslError(f"-o {output} is the model file {model}; choose another output")
    earlier = None
    if output.exists() and not output.is_dir() and not force:
        try:
            earlier = load_results(output)
        except ArchiveError:
            earlier = None
        if earlier is not None and earlier.meta.get("kind") is not None:
            earlier = None  # another command's output (ablate)
    if earlier is None:
        check_output(output, force, hint="pass --force to overwrite; an unfinished output "
                     "of the same evaluation is continued")
    resolved = resolve_methods(method_list, {"archive": archive, "single": single,
                                             "ppo": ppo, "sac": sac})
    if method_list is None and not resolved.models:
        # Without any model file only the model-free baseline would run, at the config's
        # full length: almost always a mistyped or missing --archive.
        raise UcmeslError(f"no model file found (no {archive}, and no --single, --ppo or "
                          "--sac): pass --archive FILE, or --methods frontier-pid to run the "
                          "baseline alone")

    source = resolved.models.get("archive") or resolved.models.get("single")
    if preset is None and config is None and source is not None:
        preset = config_from_json(source.config_json).preset
    cfg = resolve_config(preset, config)
    levels = (list(DEGRADATION_LEVELS) if degradation == "all"
              else [degradation or cfg.evaluation.degradation])
    n = cfg.evaluation.seeds if seeds is None else check_positive(seeds, "--seeds")
    plan = EvaluationPlan(cfg=cfg, resolved=resolved, families=fams, levels=levels,
                          episodes=n, seed_offset=seed_offset, trace=trace)
    console = Console(stderr=True)
    previous = None
    if earlier is not None:
        planned = results_meta(plan, EvaluationRun(rows={}))
        problem = resume_problem(earlier.meta, earlier.config_json,
                                 earlier.traces is not None, plan, planned,
                                 trace_keys=set(earlier.traces[0]) if earlier.traces else None)
        if problem:
            raise UcmeslError(f"output file exists: {output} ({problem}; pass --force to "
                              "overwrite it, or choose another -o)")
        if earlier.meta.get("complete"):
            console.print(f"note: {output} already holds this evaluation, complete; showing "
                          "it (nothing run)", soft_wrap=True)
            _show(plan, earlier.meta, earlier.rows, output, json_out, levels)
            return
        previous = previous_run(earlier.rows, earlier.traces)
        console.print(f"note: continuing {output}: {len(earlier)} finished episodes kept",
                      soft_wrap=True)
    for method, reason in resolved.missing.items():
        console.print(f"note: {method} not evaluated: {reason}", soft_wrap=True)
    if {"ppo", "sac"} & set(resolved.methods):
        console.print("note: PPO/SAC act deterministically (the policy's mean action)")

    total = n * len(fams) * len(levels) * len(plan.methods)
    be = backend or cfg.compute.backend
    nw = cfg.compute.workers if workers is None else workers
    columns = (TextColumn("[bold]evaluate"), BarColumn(), TextColumn("{task.completed}/"
               "{task.total} episodes"), TimeElapsedColumn(), TimeRemainingColumn())
    cfg_json = cfg.to_json()

    def checkpoint(partial: EvaluationRun) -> None:
        save_results(output, partial.rows, cfg_json, results_meta(plan, partial),
                     partial.traces)

    compile_note()
    with (make_executor(be, nw) as executor, StopRequest() as stop,
          CliProgress(*columns, console=console, disable=json_out) as progress):
        task = progress.add_task("evaluate", total=total)
        run = run_evaluation(plan, executor,
                             progress=lambda done: progress.update(task, completed=done),
                             should_stop=lambda: stop.requested, previous=previous,
                             checkpoint=checkpoint)
    written = len(run.rows["method"]) > 0
    if written:
        checkpoint(run)
    _show(plan, results_meta(plan, run), run.rows, output if written else None, json_out,
          levels)
    if not run.complete:
        where = (f"{len(run.rows['method'])} of {total} episodes written to {output}; run the "
                 "same command to continue" if written else "nothing written")
        console.print(f"stopped: {where}", soft_wrap=True)
        raise typer.Exit(130)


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
        if output is not None:
            Console(stderr=True).print(f"{len(rows['method'])} episodes -> {output}")
