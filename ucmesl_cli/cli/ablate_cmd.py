"""``ucmesl ablate``: Table 3 (Sec. 7.8), UC-MESL (learned) with one component removed."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ucmesl_cli.cli.common import (
    BackendOpt,
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    SeedOffsetOpt,
    StopRequest,
    WorkersOpt,
    check_family,
    check_h5_output,
    check_level,
    check_positive,
    echo_json,
    resolve_config,
    table_console,
)
from ucmesl_cli.cli.progress import CliProgress
from ucmesl_cli.config import config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.names import ABLATION_VARIANTS
from ucmesl_cli.parallel.executors import BACKENDS, local_workers

if TYPE_CHECKING:
    from ucmesl_cli.storage.selector_group import SelectorModel

def _cached(output: Path, archive: Path, sha: str, cfg_json: str
            ) -> tuple[dict[str, Any], dict[str, Any], dict[str, SelectorModel]]:
    """Rows, meta and selectors of an earlier run into ``output``; a one-line error if the
    file is not one made from this archive with this config (the file is left alone)."""
    from ucmesl_cli.storage.ablation_file import load_ablation
    from ucmesl_cli.storage.hdf5 import ArchiveError

    if not output.exists():
        return {}, {}, {}
    if output.is_dir():
        raise UcmeslError(f"output path is a directory: {output}")
    if output.samefile(archive):
        raise UcmeslError(f"-o {output} is the archive; choose another output")
    try:
        data, selectors = load_ablation(output)
    except ArchiveError as exc:
        raise UcmeslError(f"-o {output} exists and is not an ablation output to resume "
                          f"({str(exc).split(': ', 1)[-1]}); choose another -o") from None
    made_from = data.meta.get("models", {}).get("archive", {}).get("sha256")
    if made_from != sha:
        raise UcmeslError(f"-o {output} was made with another archive than {archive}; "
                          "choose another -o")
    if data.config_json != cfg_json:
        raise UcmeslError(f"-o {output} was made with another config; run with the same "
                          "--preset/--config or choose another -o")
    return data.rows, data.meta, selectors


def ablate(
    archive: Annotated[Path, typer.Argument(help="MAP-Elites skill archive (skills.h5).")],
    family: Annotated[str, typer.Option("--family", help="rubble, flood or urban.")
                      ] = "rubble",
    degradation: Annotated[str, typer.Option(
        "--degradation", help="none, low, medium or high.")] = "low",
    seeds: Annotated[int | None, typer.Option(
        "--seeds", help="Evaluation scenarios (default: evaluation.seeds).")] = None,
    seed_offset: SeedOffsetOpt = 0,
    variants: Annotated[str | None, typer.Option(
        "--variants", help=f"Comma-separated variants beside full UC-MESL (default: all of "
        f"{', '.join(ABLATION_VARIANTS)}).")] = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    backend: BackendOpt = None,
    workers: WorkersOpt = None,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Results file; an earlier output of the same command is "
        "resumed (its trained selectors and finished variants are reused).")
                      ] = Path("ablate.h5"),
    json_out: JsonOpt = False,
) -> None:
    """Table 3: full UC-MESL (learned) against its ablations on one family and level.

    Variants whose inputs differ from full UC-MESL's (no-semantics, no-uncertainty) get their
    own selector, trained with the same budget on the blanked inputs and cached in the output;
    with the process backend the trainings run side by side, one per worker, to the same
    models. Without --preset/--config the preset is the one the archive was evolved with. Ctrl-C
    keeps the selectors trained so far and the finished variants (exit 130).
    """
    from ucmesl_cli.experiments import ablation as ab
    from ucmesl_cli.experiments.evaluate import check_selection
    from ucmesl_cli.storage.lock import output_lock

    if backend is not None and backend not in BACKENDS:
        raise UcmeslError(f"unknown --backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 0:
        raise UcmeslError(f"--workers must be >= 0, got {workers}")
    if seed_offset < 0:
        raise UcmeslError(f"--seed-offset must be >= 0, got {seed_offset}")
    check_family(family)
    check_level(degradation)
    names = (list(ab.VARIANTS) if variants is None else check_selection(
        [v.strip() for v in variants.split(",") if v.strip()], tuple(ab.VARIANTS), "variant"))
    names = ab.with_reference(names)
    if not archive.exists():
        raise UcmeslError(f"no such file: {archive}")
    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        _ablate(archive, family, degradation, seeds, seed_offset, names, preset, config,
                backend, workers, output, json_out)


def _ablate(archive: Path, family: str, degradation: str, seeds: int | None,
            seed_offset: int, names: list[str], preset: str | None, config: Path | None,
            backend: str | None, workers: int | None, output: Path, json_out: bool) -> None:
    import numpy as np

    from ucmesl_cli.experiments import ablation as ab
    from ucmesl_cli.experiments.evaluate import TEST_NAME, previous_run, run_evaluation
    from ucmesl_cli.experiments.methods import MODEL_FILES, sha256_file
    from ucmesl_cli.experiments.tables import comparison_table, switching_table, table1
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.storage.ablation_file import save_ablation

    data = MODEL_FILES["archive"].load(archive)
    sha = sha256_file(archive)
    if preset is None and config is None:
        preset = config_from_json(data.config_json).preset
    cfg = resolve_config(preset, config)
    if tuple(cfg.descriptor.grid) != tuple(data.archive.grid):
        raise UcmeslError(f"the config's descriptor grid {tuple(cfg.descriptor.grid)} is not "
                          f"the archive's {tuple(data.archive.grid)}")
    n = cfg.evaluation.seeds if seeds is None else check_positive(seeds, "--seeds")
    cfg_json = cfg.to_json()
    old_rows, old_meta, cached = _cached(output, archive, sha, cfg_json)
    if not output.exists():
        parent = output.parent if str(output.parent) else Path(".")
        if not parent.is_dir():
            raise UcmeslError(f"output folder does not exist: {parent}")

    console = Console(stderr=True)
    sources = ab.find_selectors(ab.needed_selectors(names), archive, data, cfg, cached)
    for s in sources.values():
        console.print(f"note: {s.note}", soft_wrap=True)
    selectors: dict[str, SelectorModel] = {k: s.model for k, s in sources.items()
                                           if s.model is not None and not s.needs_training}
    identity = {"path": str(archive), "sha256": sha}
    plan = ab.ablation_plan(cfg, data, identity, names, selectors, family=family,
                            level=degradation, episodes=n, seed_offset=seed_offset)
    kept = old_rows if old_rows and len(old_rows["method"]) else _empty_rows()
    if len(kept["method"]):
        mismatch = ab.group_mismatch(old_meta, plan)
        if mismatch:  # its rows would be lost: refuse, leave the file alone
            raise UcmeslError(f"-o {output} {mismatch}; choose another -o")
    # A variant is one group of n episodes; fewer rows are a checkpoint of an unfinished one.
    done = [v for v in names if int((kept["method"] == v).sum()) == n]
    if done:
        console.print(f"note: reusing the finished rows of {', '.join(done)} from {output}",
                      soft_wrap=True)
    partial = [v for v in names if v not in done and (kept["method"] == v).any()]
    if partial:
        console.print(f"note: continuing {', '.join(partial)} from the finished episodes in "
                      f"{output}", soft_wrap=True)

    def cache_of() -> dict[str, SelectorModel]:
        # the output keeps the selectors it trained (never the archive's own)
        out = {k: m for k, m in cached.items() if k not in sources}
        out.update({k: m for k, m in selectors.items() if sources[k].origin != "archive"})
        return out

    def write(rows: dict[str, Any], complete: bool) -> None:
        # the file keeps every variant it holds, also those this run did not ask for
        present = set(rows["method"].tolist()) | set(names)
        held = [v for v in ab.VARIANTS if v in present]
        save_ablation(output, rows, cfg_json, ab.ablation_meta(plan, held, complete, sources),
                      cache_of())

    todo = [v for v in names if v not in done]
    train = [s for s in sources.values() if s.needs_training
             and any(ab.VARIANTS[v].selector == s.key for v in todo)]
    budget = cfg.selector.total_steps
    columns = (TextColumn("[bold]{task.description}"), BarColumn(),
               TextColumn("{task.completed}/{task.total} {task.fields[unit]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    be = backend or cfg.compute.backend
    nw = cfg.compute.workers if workers is None else workers
    run = None
    with StopRequest() as stop, CliProgress(*columns, console=console,
                                            disable=json_out) as progress:
        tasks = {s.key: progress.add_task(
            f"selector {s.key}", total=budget, unit="steps",
            completed=s.model.trained_steps if s.model is not None else 0) for s in train}

        def checkpoint(key: str, model: SelectorModel) -> None:
            selectors[key] = model
            write(kept, False)

        # Each training runs on one core: with the process backend they run side by side.
        processes = local_workers(nw) if be == "process" else 1
        selectors.update(ab.train_variant_selectors(
            cfg, data, train, processes=processes, checkpoint=checkpoint,
            on_progress=lambda key, steps: progress.update(tasks[key],
                                                           completed=min(steps, budget)),
            should_stop=lambda: stop.requested))
        if not stop.requested and todo:
            plan = ab.ablation_plan(cfg, data, identity, todo, selectors, family=family,
                                    level=degradation, episodes=n, seed_offset=seed_offset)
            task = progress.add_task("ablate", total=n * len(todo), unit="episodes")
            earlier = {k: np.asarray(v)[np.isin(kept["method"], todo)]
                       for k, v in kept.items()}
            with make_executor(be, nw) as executor:
                run = run_evaluation(
                    plan, executor, progress=lambda d: progress.update(task, completed=d),
                    should_stop=lambda: stop.requested, previous=previous_run(earlier, None),
                    checkpoint=lambda part: write(
                        ab.merge_rows(kept, part.rows, list(ab.VARIANTS)), False))
    plan = ab.ablation_plan(cfg, data, identity, names, selectors, family=family,
                            level=degradation, episodes=n, seed_offset=seed_offset)
    rows = ab.merge_rows(kept, run.rows, list(ab.VARIANTS)) if run is not None else kept
    finished = [v for v in names if int((rows["method"] == v).sum()) == n]
    complete = not stop.requested and set(finished) == set(names)
    if len(rows["method"]) or cache_of():
        write(rows, complete)
    summary = ab.summarize_ablation(rows, plan.t_max, names) if finished else {
        "results": [], "comparisons": []}
    if json_out:
        echo_json({**ab.as_variants(summary), "variants": names, "family": family,
                   "degradation": degradation, "episodes": n, "seed_offset": seed_offset,
                   "t_max": plan.t_max, "reference": ab.REFERENCE, "test": TEST_NAME,
                   "selectors": {k: {"origin": s.origin, "note": s.note}
                                 for k, s in sources.items()},
                   "models": {"archive": identity}, "complete": complete,
                   "output": str(output)})
    else:
        out, compact = table_console()
        for table in table1(summary["results"], degradation, plan.t_max, labels=ab.LABELS,
                            title="Ablation (Table 3)", underline=ab.REFERENCE,
                            compact=compact):
            out.print(table)
        switching = switching_table(summary["results"], labels=ab.LABELS)
        if switching is not None:
            out.print(switching)
        if summary["comparisons"]:
            out.print(comparison_table(summary["comparisons"], degradation,
                                       against="full UC-MESL (learned)", labels=ab.LABELS))
        console.print(f"{len(rows['method'])} episodes -> {output}")
    if not complete:
        missing = [v for v in names if v not in finished]
        console.print(f"stopped: {len(finished)} of {len(names)} variants finished, trained "
                      f"selectors kept in {output}; run the same command to continue "
                      f"({', '.join(missing)} left)", soft_wrap=True)
        raise typer.Exit(130)


def _empty_rows() -> dict[str, Any]:
    import numpy as np

    from ucmesl_cli.storage.results_file import EPISODE_KEYS, SWITCHING_KEYS

    rows: dict[str, Any] = {k: np.zeros(0, dtype=object) for k in ("method", "family",
                                                                    "degradation")}
    rows.update({k: np.zeros(0, dtype=np.int64) for k in ("seed", "episode", "episode_seed")})
    rows.update({k: np.zeros(0) for k in (*EPISODE_KEYS, *SWITCHING_KEYS)})
    return rows
