"""The whole study as one job (``ucmesl reproduce``), resumable stage by stage.

:func:`reproduce` runs the stages of ``examples/full-study.sh`` in this process, through the
jobs of :mod:`ucmesl_cli.experiments.jobs`, and writes the same files into one folder:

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
run) is continued from its checkpoint; so the same call continues an interrupted study.
A stage whose inputs changed is brought up to date: ``evaluate`` and ``ablate`` start
again when the model files they were made from changed (their sha256), a selector trained
on other elites is trained again, a figure or the report older than a file it is drawn from
is drawn again.

Progress comes as the jobs' :class:`~ucmesl_cli.experiments.jobs.JobEvent`: the study's own
lines are notes (``reproduce [i/n] <stage>: ...``, ``task`` the stage), every job's notes
and bars pass through as the job sends them, and when a job ends the study sends a
``"result"`` event (``task`` the stage, ``data["result"]`` what the job returned), from
which ``ucmesl reproduce`` prints the line the job's own command ends with. The figures are
drawn with :mod:`ucmesl_cli.plots` (the same layer), as ``ucmesl plot`` draws them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ucmesl_cli.config import FAMILIES, PRESETS
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments import jobs
from ucmesl_cli.experiments.checks import check_choice, check_run_options

STAGES = ("skills", "single", "selector", "ppo", "sac", "evaluate", "ablate", "figures",
          "report")
"""The stages in the order they run."""
FILES = {"skills": "skills.h5", "single": "single.h5", "ppo": "ppo.h5", "sac": "sac.h5",
         "evaluate": "all.h5", "ablate": "ablate.h5"}
"""Output file of each stage that writes one (the selector goes into ``skills.h5``)."""
ABLATION_LEVEL = "low"
"""Degradation level of Table 3 (Sec. 7.8), ``ablate``'s default."""
TITLES = {"skills": "skills (MAP-Elites)", "single": "Single NEAT", "selector":
          "learned selector", "ppo": "PPO", "sac": "SAC", "evaluate":
          "Tables 1-2 (evaluate)", "ablate": "Table 3 (ablate)", "figures": "figures",
          "report": "report"}
"""The title of each stage in the study's lines."""
REPORT_INPUTS = ("evaluate", "ablate", "skills", "ppo", "sac")
"""The files of the report (single.h5 is a model of the results, not an archive of skills:
Sec. 7.5 leaves it out)."""


class StageStopped(Exception):
    """``should_stop`` turned true: the running stage kept what it finished."""


@dataclass
class Study:
    """What every stage needs: the folder, the options passed on, the hooks."""

    out: Path
    preset: str
    config: Path | None
    backend: str | None
    workers: int | None
    norm: str | None
    families: list[str]
    on_event: jobs.Progress | None = None
    should_stop: Callable[[], bool] | None = None
    step: str = ""
    """The running stage as ``[i/n] title``, the prefix of its lines."""
    stage: str = ""

    def path(self, stage: str) -> Path:
        return self.out / FILES[stage]

    def event(self, kind: str, **kw: Any) -> None:
        if self.on_event is not None:
            self.on_event(jobs.JobEvent(kind, **kw))

    def note(self, text: str) -> None:
        self.event("note", task=self.stage, text=text)

    def say(self, text: str) -> None:
        """One line of the study."""
        self.note(f"reproduce {self.step}: {text}" if self.step else f"reproduce: {text}")

    def stopped(self) -> bool:
        return bool(self.should_stop()) if self.should_stop is not None else False

    def ended(self, result: Any, stopped: bool) -> None:
        """A job of the running stage returned ``result``; stop the study if it was
        stopped."""
        self.event("result", task=self.stage, data={"result": result})
        if stopped:
            raise StageStopped


def _write_json(path: Path, obj: Any) -> None:
    """``obj`` as the JSON a command's ``--json`` prints, written atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(jobs.json_text(obj) + "\n")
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
    mode = "map-elites" if stage == "skills" else "single"
    path = study.path(stage)
    state, detail = _evolve_state(path, mode)
    if state == "complete":
        return f"skipped: complete ({detail})"
    study.say(f"{'continuing' if state == 'partial' else 'starting'} ({detail}) "
              f"-> {path}")
    result = jobs.evolve(study.preset, path, config=study.config, resume=True,
                         workers=study.workers, backend=study.backend, mode=mode,
                         norm=study.norm, progress=study.on_event,
                         should_stop=study.should_stop)
    study.ended(result, result.interrupted)
    return f"done ({_evolve_state(path, mode)[1]})"


def _selector(study: Study, stage: str) -> str:
    archive = study.path("skills")
    state, detail = _selector_state(archive)
    if state == "complete":
        return f"skipped: complete ({detail})"
    if state == "stale":
        study.say(f"the selector in {archive} was {detail}; training it again")
    else:
        study.say(f"{'continuing' if state == 'partial' else 'starting'} "
                  f"({detail}) -> {archive}")
    partial = state == "partial"  # a resumed training keeps the settings it was started with
    result = jobs.train_selector(archive, None if partial else study.preset,
                                 config=None if partial else study.config,
                                 resume=state != "stale", force=state == "stale",
                                 progress=study.on_event, should_stop=study.should_stop)
    study.ended(result, result.interrupted)
    return f"done ({_selector_state(archive)[1]})"


def _policy(study: Study, stage: str) -> str:
    path = study.path(stage)
    state, detail = _policy_state(path)
    if state == "complete":
        return f"skipped: complete ({detail})"
    study.say(f"{'continuing' if state == 'partial' else 'starting'} ({detail}) "
              f"-> {path}")
    hooks = {"progress": study.on_event, "should_stop": study.should_stop}
    if state == "partial":  # a resumed run keeps the settings it was started with
        result = jobs.train_baseline(stage, path, resume=True, **hooks)
    else:
        result = jobs.train_baseline(stage, path, study.preset, config=study.config, **hooks)
    study.ended(result, result.interrupted)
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
    return jobs.AblateResult.from_file(path).report()


def _models(study: Study) -> dict[str, Path]:
    return {"archive": study.path("skills"), "single": study.path("single"),
            "ppo": study.path("ppo"), "sac": study.path("sac")}


def _evaluate(study: Study, stage: str) -> str:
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
        result = jobs.evaluate(
            path, archive=m["archive"], single=m["single"], ppo=m["ppo"], sac=m["sac"],
            families=study.families, degradation="all", cfg=study.preset,
            config=study.config, backend=study.backend, workers=study.workers, trace=True,
            force=force, progress=study.on_event, should_stop=study.should_stop)
        study.ended(result, not result.complete)
        _write_json(summary, evaluation_json(path))
    return f"done ({len(load_results(path))} episodes; {summary.name})"


def _ablate(study: Study, stage: str) -> str:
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
        result = jobs.ablate(study.path("skills"), path, family=study.families[0],
                             degradation=ABLATION_LEVEL, cfg=study.preset,
                             config=study.config, backend=study.backend,
                             workers=study.workers, progress=study.on_event,
                             should_stop=study.should_stop)
        study.ended(result, not result.complete)
        _write_json(summary, ablation_json(path))
    return f"done ({len(load_ablation(path)[0])} episodes; {summary.name})"


def _current(target: Path, inputs: list[Path]) -> bool:
    """``target`` exists and is newer than every file it is drawn from."""
    if not target.exists():
        return False
    made = target.stat().st_mtime_ns
    return all(p.stat().st_mtime_ns <= made for p in inputs if p.exists())


def _training(paths: list[Path], output: Path) -> Path:
    from ucmesl_cli.experiments.report import training_histories
    from ucmesl_cli.plots.results import render_training

    runs = [run for p in paths for run in training_histories(p)]
    if not runs:
        raise UcmeslError("none of the files holds a training history")
    return render_training(runs, output)


def _skill_usage(path: Path, method: str, family: str, output: Path) -> Path:
    from ucmesl_cli.config import config_from_json
    from ucmesl_cli.plots.skill_usage import render_skill_usage, results_episode
    from ucmesl_cli.storage.results_file import load_results

    data = load_results(path)
    trace, confirmations, title = results_episode(data, path, method=method, episode=0,
                                                  family=family, level=ABLATION_LEVEL)
    h_crit = config_from_json(data.config_json).selector.h_crit
    return render_skill_usage(trace, output, h_crit=h_crit, confirmations=confirmations,
                              title=title)


def figure_jobs(study: Study) -> list[tuple[str, list[Path], Callable[[Path], Any]]]:
    """(file name, the files it is drawn from, draw(path)) of every figure of the study,
    each as ``ucmesl plot`` draws it with its defaults."""
    from ucmesl_cli.experiments.ablation import LABELS
    from ucmesl_cli.plots.archive import render_archive, render_growth
    from ucmesl_cli.plots.results import render_ablation, render_results
    from ucmesl_cli.storage.ablation_file import load_ablation
    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.results_file import load_results

    s = study.path
    histories = [s("skills"), s("ppo"), s("sac"), s("ablate")]
    figures: list[tuple[str, list[Path], Callable[[Path], Any]]] = [
        ("archive.png", [s("skills")], lambda p: render_archive(load_archive(s("skills")), p)),
        ("growth.png", [s("skills")],
         lambda p: render_growth([(s("skills").stem, load_archive(s("skills")))], p)),
        ("results.png", [s("evaluate")],
         lambda p: render_results(load_results(s("evaluate")), p)),
        ("ablation.png", [s("ablate")],
         lambda p: render_ablation(load_ablation(s("ablate"))[0], p, labels=LABELS)),
        ("training.png", histories, lambda p: _training(histories, p))]
    for method in ("learned", "rule"):
        figures.append((f"skill-usage-{method}.png", [s("evaluate")],
                        lambda p, m=method: _skill_usage(s("evaluate"), m, study.families[0],
                                                         p)))
    return figures


def _figures(study: Study, stage: str) -> str:
    folder = study.out / "figures"
    folder.mkdir(exist_ok=True)
    drawn = 0
    for name, inputs, draw in figure_jobs(study):
        target = folder / name
        if _current(target, inputs):
            continue
        if study.stopped():
            raise StageStopped
        draw(target)
        drawn += 1
    if not drawn:
        return f"skipped: complete ({folder}/)"
    return f"done ({drawn} figures in {folder}/)"


def _report(study: Study, stage: str) -> str:
    from ucmesl_cli.experiments.report import build_report
    from ucmesl_cli.plots.study import study_figures

    folder = study.out / "report"
    files = [study.path(k) for k in REPORT_INPUTS]
    if _current(folder / "REPORT.md", files):
        return f"skipped: complete ({folder}/REPORT.md)"
    if folder.exists() and not folder.is_dir():
        raise UcmeslError(f"output {folder} is a file; -o names a folder")
    result = build_report(files, folder, figures=study_figures,
                          progress=lambda line: study.note(f"report: {line}"))
    study.note(result.claims_line())
    return f"done ({folder}/REPORT.md, report.html)"


RUNNERS: dict[str, Callable[[Study, str], str]] = {
    "skills": _evolve, "single": _evolve, "selector": _selector, "ppo": _policy,
    "sac": _policy, "evaluate": _evaluate, "ablate": _ablate, "figures": _figures,
    "report": _report}
"""Each stage's runner: ``runner(study, stage)`` brings the stage's output up to date and
returns its line (``done (...)`` or ``skipped: ...``); it raises :class:`StageStopped` when
stopped."""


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


@dataclass(frozen=True)
class ReproduceResult:
    """What :func:`reproduce` did: one record per stage that ran (``stage``, ``status``
    ``"done"`` or ``"skipped"``, its ``result`` line, ``seconds``), in order.

    ``interrupted``: stopped through ``should_stop`` during ``stopped_stage`` (or before it
    started); what the stages finished is kept and the same call continues the study."""

    output: Path
    preset: str
    families: list[str]
    stages: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False
    stopped_stage: str | None = None

    @property
    def markdown(self) -> Path:
        """The report's ``REPORT.md``."""
        return self.output / "report" / "REPORT.md"

    def report(self) -> dict[str, Any]:
        """The JSON object ``ucmesl reproduce --json`` prints."""
        return {"output": str(self.output), "preset": self.preset, "families": self.families,
                "stages": self.stages, "outputs": outputs(self.output),
                "seconds": round(self.seconds, 1)}


def reproduce(out: Path, *, preset: str = "lab", config: Path | None = None,
              workers: int | None = None, backend: str | None = None,
              norm: str | None = None, families: Sequence[str] | None = None,
              stages: Sequence[str] | None = None, on_event: jobs.Progress | None = None,
              should_stop: Callable[[], bool] | None = None) -> ReproduceResult:
    """The whole study into the folder ``out`` (created): MAP-Elites, Single NEAT, the
    learned selector, PPO, SAC, evaluate (every method, every degradation level, traces),
    ablate, every figure and the report (see the module's docstring).

    ``preset`` (and the TOML file ``config`` over it), ``workers`` and ``backend`` are
    passed to every stage, ``norm`` to evolve; ``families`` are evaluated (default all),
    Table 3 runs on the first. ``stages`` runs only those of :data:`STAGES` (in study
    order; the files of the others must be there). ``on_event`` receives every
    :class:`~ucmesl_cli.experiments.jobs.JobEvent`; ``should_stop`` is polled by the jobs
    and between stages and figures: when it turns true the running stage keeps what it
    finished and the result is ``interrupted``. Call it again to continue: complete stages
    are skipped, partial ones continue from their checkpoints.
    """
    from ucmesl_cli.experiments.evaluate import check_selection
    from ucmesl_cli.storage.lock import output_lock

    out = Path(out)
    check_choice(preset, tuple(PRESETS), "preset")
    check_run_options(backend=backend, workers=workers)
    if config is not None and not Path(config).is_file():
        raise UcmeslError(f"--config {config}: no such file")
    fams = check_selection([f.strip() for f in (families or FAMILIES) if f.strip()],
                           FAMILIES, "family")
    chosen = check_selection(list(STAGES if stages is None else stages), STAGES, "stage")
    names = [s for s in STAGES if s in chosen]
    if out.exists() and not out.is_dir():
        raise UcmeslError(f"-o {out} is a file; it names the study folder")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UcmeslError(f"output folder's parent does not exist: {parent}")
    out.mkdir(exist_ok=True)
    study = Study(out=out, preset=preset, config=None if config is None else Path(config),
                  backend=backend, workers=workers, norm=norm, families=fams,
                  on_event=on_event, should_stop=should_stop)
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with output_lock(out / "study"):  # one reproduce per folder
        for i, stage in enumerate(names, 1):
            study.step, study.stage = f"[{i}/{len(names)}] {TITLES[stage]}", stage
            started = time.perf_counter()
            try:
                if study.stopped():
                    raise StageStopped
                line = RUNNERS[stage](study, stage)
            except StageStopped:
                study.say("stopped; what it finished is kept; run the same command to "
                          "continue")
                return ReproduceResult(output=out, preset=preset, families=fams,
                                       stages=records, seconds=time.perf_counter() - t0,
                                       interrupted=True, stopped_stage=stage)
            study.say(line)
            records.append({"stage": stage, "status": line.split(":")[0].split(" ")[0],
                            "result": line, "seconds": round(time.perf_counter() - started, 1)})
    elapsed = time.perf_counter() - t0
    study.step, study.stage = "", ""
    study.say(f"done in {elapsed / 60:.1f} min -> {out}/report/REPORT.md")
    return ReproduceResult(output=out, preset=preset, families=fams, stages=records,
                           seconds=elapsed)


__all__ = ["ABLATION_LEVEL", "FILES", "REPORT_INPUTS", "RUNNERS", "STAGES", "TITLES",
           "ReproduceResult", "StageStopped", "Study", "ablation_json", "evaluation_json",
           "figure_jobs", "outputs", "reproduce"]
