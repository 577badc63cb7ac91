"""``ucmesl reproduce``: the whole study in one command, resumable stage by stage.

The stages are those of ``examples/full-study.sh`` and write the same files into the output
folder, run in this process through the commands' own functions:

====================  =====================================================================
stage                 output
====================  =====================================================================
``skills``            ``skills.h5``: MAP-Elites (``evolve``; its App. A.1 pilot normalises)
``single``            ``single.h5``: the Single NEAT baseline (``evolve --mode single``)
``selector``          the learned selector, inside ``skills.h5`` (``train-selector``)
``ppo``, ``sac``      ``ppo.h5``, ``sac.h5`` (``train-baseline``)
``evaluate``          ``all.h5`` (``evaluate --degradation all --trace``) and ``all.json``
``ablate``            ``ablate.h5`` and ``ablate.json`` (Table 3)
``figures``           ``figures/*.png``: every ``ucmesl plot`` figure of the files above
``report``            ``report/`` (``ucmesl report`` of every file above)
====================  =====================================================================

A stage whose output is complete is skipped; one whose output is partial (an interrupted
run) is continued from its checkpoint; so the same command continues an interrupted study.
A stage whose inputs changed is brought up to date: ``evaluate`` and ``ablate`` start
again when the model files they were made from changed (their sha256), a selector trained
on other elites is trained again, a figure or the report older than a file it is drawn from
is drawn again.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import typer

from ucmesl_cli.cli.common import (
    BackendOpt,
    ConfigOpt,
    WorkersOpt,
    _json_safe,
    echo_json,
)
from ucmesl_cli.config import FAMILIES, PRESETS
from ucmesl_cli.errors import UcmeslError

STAGES = ("skills", "single", "selector", "ppo", "sac", "evaluate", "ablate", "figures",
          "report")
"""The stages in the order they run."""
FILES = {"skills": "skills.h5", "single": "single.h5", "ppo": "ppo.h5", "sac": "sac.h5",
         "evaluate": "all.h5", "ablate": "ablate.h5"}
"""Output file of each stage that writes one (the selector goes into ``skills.h5``)."""
ABLATION_LEVEL = "low"
"""Degradation level of Table 3 (Sec. 7.8), ``ablate``'s default."""


@dataclass
class Study:
    """What every stage needs: the folder, the options passed on, and what ran so far."""

    out: Path
    preset: str
    config: Path | None
    backend: str | None
    workers: int | None
    norm: str | None
    families: list[str]
    quiet: bool
    """``--json``: the stages' progress bars off, as with their own ``--json``."""
    records: list[dict[str, Any]] = field(default_factory=list)
    step: str = ""
    """The running stage as ``[i/n] title``, the prefix of its lines."""

    def path(self, stage: str) -> Path:
        return self.out / FILES[stage]

    def say(self, text: str) -> None:
        """One progress line on stderr."""
        typer.echo(f"reproduce {self.step}: {text}" if self.step else f"reproduce: {text}",
                   err=True)


def _quietly(run: Callable[[], Any]) -> str:
    """Call ``run`` with its stdout (tables, JSON, output paths) captured; returns it."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        run()
    return buffer.getvalue()


def _write_json(path: Path, obj: Any) -> None:
    """``obj`` as the JSON a command's ``--json`` prints, written atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_json_safe(obj), indent=2, sort_keys=True, allow_nan=False)
                   + "\n")
    os.replace(tmp, path)


# ----------------------------------------------------------------------- the stages' state


def _evolve_state(path: Path, mode: str) -> tuple[str, str]:
    from ucmesl_cli.storage.archive_file import load_archive

    if not path.exists():
        return "missing", "not started"
    data = load_archive(path)
    held = data.loop_state.get("mode", "map-elites")
    if held != mode:
        raise UcmeslError(f"{path} holds a {held!r} run, not {mode!r}; choose another -o")
    done = int(data.loop_state.get("iteration", 0))
    target = int(data.loop_state.get("target_iterations") or 0)
    if target and done >= target:
        return "complete", f"{done}/{target} iterations"
    return "partial", f"{done}/{target or '?'} iterations"


def _selector_state(archive: Path) -> tuple[str, str]:
    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.selector_file import read_selector, staleness

    model = read_selector(archive)
    if model is None:
        return "missing", "no selector in skills.h5"
    stale = staleness(model, load_archive(archive))
    if stale:
        return "stale", stale
    if model.trained_steps >= model.target_steps:
        return "complete", f"{model.trained_steps}/{model.target_steps} steps"
    return "partial", f"{model.trained_steps}/{model.target_steps} steps"


def _policy_state(path: Path) -> tuple[str, str]:
    from ucmesl_cli.storage.policy_file import load_policy_file

    if not path.exists():
        return "missing", "not started"
    data = load_policy_file(path)
    if data.target_steps and data.num_timesteps >= data.target_steps:
        return "complete", f"{data.num_timesteps:,}/{data.target_steps:,} steps"
    return "partial", f"{data.num_timesteps:,}/{data.target_steps:,} steps"


def _made_from(models: dict[str, Any], files: dict[str, Path]) -> str | None:
    """Which model file differs from the one a results file records (None: all match)."""
    from ucmesl_cli.experiments.methods import sha256_file

    for key, path in files.items():
        held = (models.get(key) or {}).get("sha256")
        if path.exists() and held is not None and held != sha256_file(path):
            return path.name
    return None


# ----------------------------------------------------------------------------- the stages


def _evolve(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.evolve_cmd import evolve

    mode = "map-elites" if stage == "skills" else "single"
    path = study.path(stage)
    state, detail = _evolve_state(path, mode)
    if state == "complete":
        return f"skipped: complete ({detail})"
    study.say(f"{'continuing' if state == 'partial' else 'starting'} ({detail}) "
              f"-> {path}")
    _quietly(lambda: evolve(preset=study.preset, config=study.config, output=path,
                            resume=True, workers=study.workers, backend=study.backend,
                            mode=mode, norm=study.norm, json_out=study.quiet))
    return f"done ({_evolve_state(path, mode)[1]})"


def _selector(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.selector_cmd import train_selector

    archive = study.path("skills")
    state, detail = _selector_state(archive)
    if state == "complete":
        return f"skipped: complete ({detail})"
    if state == "stale":
        study.say(f"the selector in {archive} was {detail}; training it again")
    else:
        study.say(f"{'continuing' if state == 'partial' else 'starting'} "
                  f"({detail}) -> {archive}")
    _quietly(lambda: train_selector(archive, preset=None if state == "partial" else
                                    study.preset, config=None if state == "partial" else
                                    study.config, resume=state != "stale",
                                    force=state == "stale", json_out=study.quiet))
    return f"done ({_selector_state(archive)[1]})"


def _policy(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.train_cmd import train_baseline

    path = study.path(stage)
    state, detail = _policy_state(path)
    if state == "complete":
        return f"skipped: complete ({detail})"
    study.say(f"{'continuing' if state == 'partial' else 'starting'} ({detail}) "
              f"-> {path}")
    if state == "partial":  # a resumed run keeps the settings it was started with
        _quietly(lambda: train_baseline(stage, resume=True, output=path,
                                        json_out=study.quiet))
    else:
        _quietly(lambda: train_baseline(stage, preset=study.preset, config=study.config,
                                        output=path, json_out=study.quiet))
    return f"done ({_policy_state(path)[1]})"


def evaluation_json(path: Path) -> dict[str, Any]:
    """What ``ucmesl evaluate --json`` prints for the results file ``path``."""
    from ucmesl_cli.experiments.evaluate import report, summarize_results
    from ucmesl_cli.storage.results_file import load_results

    data = load_results(path)
    summary = summarize_results(data.rows, float(data.meta["t_max"]), data.meta["methods"])
    return report(data.meta, summary) | {"output": str(path)}


def ablation_json(path: Path) -> dict[str, Any]:
    """What ``ucmesl ablate --json`` prints for the ablation file ``path`` (every variant)."""
    from ucmesl_cli.experiments.jobs import AblateResult

    return AblateResult.from_file(path).report()


def _models(study: Study) -> dict[str, Path]:
    return {"archive": study.path("skills"), "single": study.path("single"),
            "ppo": study.path("ppo"), "sac": study.path("sac")}


def _evaluate(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.evaluate_cmd import evaluate
    from ucmesl_cli.storage.results_file import load_results

    path, summary = study.path(stage), study.out / "all.json"
    force, state = False, "starting"
    if path.exists():
        data = load_results(path)
        other = _made_from(data.meta.get("models", {}), _models(study))
        if other is not None:
            study.say(f"{path} was made from another {other}; evaluating again")
            force = True
        elif data.meta.get("complete") and summary.exists():
            return f"skipped: complete ({len(data)} episodes)"
        else:
            state = "continuing" if not data.meta.get("complete") else "summarising"
    if state != "summarising":
        study.say(f"{state} (every method, every degradation level, traces) "
                  f"-> {path}")
        m = _models(study)
        _quietly(lambda: evaluate(
            archive=m["archive"], single=m["single"], ppo=m["ppo"], sac=m["sac"],
            families=",".join(study.families), degradation="all", preset=study.preset,
            config=study.config, backend=study.backend, workers=study.workers, trace=True,
            force=force, output=path, json_out=study.quiet))
        _write_json(summary, evaluation_json(path))
    return f"done ({len(load_results(path))} episodes; {summary.name})"


def _ablate(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.ablate_cmd import ablate
    from ucmesl_cli.storage.ablation_file import load_ablation

    path, summary = study.path(stage), study.out / "ablate.json"
    state = "starting"
    if path.exists():
        data, _ = load_ablation(path)
        if _made_from(data.meta.get("models", {}), {"archive": study.path("skills")}):
            study.say(f"{path} was made from another skills.h5; starting it again")
            path.unlink()
        elif data.meta.get("complete") and summary.exists():
            return f"skipped: complete ({len(data)} episodes)"
        else:
            state = "continuing" if not data.meta.get("complete") else "summarising"
    if state != "summarising":
        study.say(f"{state} (Table 3 on {study.families[0]}, {ABLATION_LEVEL}) "
                  f"-> {path}")
        _quietly(lambda: ablate(study.path("skills"), family=study.families[0],
                                degradation=ABLATION_LEVEL, preset=study.preset,
                                config=study.config, backend=study.backend,
                                workers=study.workers, output=path, json_out=study.quiet))
        _write_json(summary, ablation_json(path))
    return f"done ({len(load_ablation(path)[0])} episodes; {summary.name})"


def _current(target: Path, inputs: list[Path]) -> bool:
    """``target`` exists and is newer than every file it is drawn from."""
    if not target.exists():
        return False
    made = target.stat().st_mtime_ns
    return all(p.stat().st_mtime_ns <= made for p in inputs if p.exists())


def figure_jobs(study: Study) -> list[tuple[str, list[Path], Callable[[Path], Any]]]:
    """(file name, the files it is drawn from, draw(path)) of every figure of the study
    (``ucmesl plot``)."""
    from ucmesl_cli.cli import plot_cmd

    s = study.path
    histories = [s("skills"), s("ppo"), s("sac"), s("ablate")]
    jobs: list[tuple[str, list[Path], Callable[[Path], Any]]] = [
        ("archive.png", [s("skills")],
         lambda p: plot_cmd.archive(s("skills"), output=p, force=True)),
        ("growth.png", [s("skills")],
         lambda p: plot_cmd.growth([s("skills")], output=p, force=True)),
        ("results.png", [s("evaluate")],
         lambda p: plot_cmd.results(s("evaluate"), output=p, force=True)),
        ("ablation.png", [s("ablate")],
         lambda p: plot_cmd.ablation(s("ablate"), output=p, force=True)),
        ("training.png", histories,
         lambda p: plot_cmd.training(histories, output=p, force=True))]
    for method in ("learned", "rule"):
        jobs.append((f"skill-usage-{method}.png", [s("evaluate")],
                     lambda p, m=method: plot_cmd.skill_usage(
                         s("evaluate"), method=m, episode=0, family=study.families[0],
                         degradation=ABLATION_LEVEL, output=p, force=True)))
    return jobs


def _figures(study: Study, stage: str) -> str:
    folder = study.out / "figures"
    folder.mkdir(exist_ok=True)
    drawn = 0
    for name, inputs, draw in figure_jobs(study):
        target = folder / name
        if _current(target, inputs):
            continue
        _quietly(lambda d=draw, t=target: d(t))
        drawn += 1
    if not drawn:
        return f"skipped: complete ({folder}/)"
    return f"done ({drawn} figures in {folder}/)"


REPORT_INPUTS = ("evaluate", "ablate", "skills", "ppo", "sac")
"""The files of the report (single.h5 is a model of the results, not an archive of skills:
Sec. 7.5 leaves it out)."""


def _report(study: Study, stage: str) -> str:
    from ucmesl_cli.cli.report_cmd import report

    folder = study.out / "report"
    files = [study.path(k) for k in REPORT_INPUTS]
    if _current(folder / "REPORT.md", files):
        return f"skipped: complete ({folder}/REPORT.md)"
    _quietly(lambda: report(files, output=folder, force=True))
    return f"done ({folder}/REPORT.md, report.html)"


RUNNERS: dict[str, Callable[[Study, str], str]] = {
    "skills": _evolve, "single": _evolve, "selector": _selector, "ppo": _policy,
    "sac": _policy, "evaluate": _evaluate, "ablate": _ablate, "figures": _figures,
    "report": _report}
TITLES = {"skills": "skills (MAP-Elites)", "single": "Single NEAT", "selector":
          "learned selector", "ppo": "PPO", "sac": "SAC", "evaluate":
          "Tables 1-2 (evaluate)", "ablate": "Table 3 (ablate)", "figures": "figures",
          "report": "report"}


def outputs(out: Path) -> dict[str, Any]:
    """Every output of a study in ``out``: stage -> path(s)."""
    figures = out / "figures"
    return {"skills": str(out / "skills.h5"), "single": str(out / "single.h5"),
            "selector": str(out / "skills.h5"), "ppo": str(out / "ppo.h5"),
            "sac": str(out / "sac.h5"), "evaluate": [str(out / "all.h5"),
                                                     str(out / "all.json")],
            "ablate": [str(out / "ablate.h5"), str(out / "ablate.json")],
            "figures": sorted(str(p) for p in figures.glob("*.png")) if figures.is_dir()
            else [],
            "report": [str(out / "report" / "REPORT.md"), str(out / "report" / "report.html")]}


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
    from ucmesl_cli.cli.common import check_choice, check_run_options
    from ucmesl_cli.experiments.evaluate import check_selection
    from ucmesl_cli.storage.lock import output_lock

    check_choice(preset, tuple(PRESETS), "preset")
    check_run_options(backend=backend, workers=workers)
    if config is not None and not config.is_file():
        raise UcmeslError(f"--config {config}: no such file")
    fams = check_selection([f.strip() for f in (families or ",".join(FAMILIES)).split(",")
                            if f.strip()], FAMILIES, "family")
    if output.exists() and not output.is_dir():
        raise UcmeslError(f"-o {output} is a file; it names the study folder")
    parent = output.parent if str(output.parent) else Path(".")
    if not parent.is_dir():
        raise UcmeslError(f"output folder's parent does not exist: {parent}")
    output.mkdir(exist_ok=True)
    study = Study(out=output, preset=preset, config=config, backend=backend, workers=workers,
                  norm=norm, families=fams, quiet=json_out)
    t0 = time.perf_counter()
    with output_lock(output / "study"):  # one reproduce per folder
        for i, stage in enumerate(STAGES, 1):
            study.step = f"[{i}/{len(STAGES)}] {TITLES[stage]}"
            started = time.perf_counter()
            try:
                result = RUNNERS[stage](study, stage)
            except typer.Exit as stop:
                if stop.exit_code:
                    study.say("stopped; what it finished is kept; run the same command to "
                              "continue")
                raise
            study.say(result)
            study.records.append({"stage": stage, "status": result.split(":")[0].split(" ")[0],
                                  "result": result,
                                  "seconds": round(time.perf_counter() - started, 1)})
    elapsed = time.perf_counter() - t0
    study.step = ""
    study.say(f"done in {elapsed / 60:.1f} min -> {output}/report/REPORT.md")
    if json_out:
        echo_json({"output": str(output), "preset": preset, "families": fams,
                   "stages": study.records, "outputs": outputs(output),
                   "seconds": round(elapsed, 1)})
    else:
        typer.echo(str(output / "report" / "REPORT.md"))


__all__ = ["STAGES", "ablation_json", "evaluation_json", "outputs", "reproduce"]
