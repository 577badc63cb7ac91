"""``ucmesl reproduce``: the whole study in one command; a second run skips every stage."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.plots.figure_checks import check_png
from ucmesl_cli.cli.main import main
from ucmesl_cli.experiments import study
from ucmesl_cli.storage.ablation_file import load_ablation
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.policy_file import load_policy_file
from ucmesl_cli.storage.results_file import load_results
from ucmesl_cli.storage.selector_file import read_selector

TINY = """\
[evaluation]
seeds = 1
t_max = 1.0

[map_elites]
iterations = 1

[descriptor]
pilot_episodes = 2

[selector]
total_steps = 16
n_steps = 8
checkpoint_every = 8

[baselines]
ppo_steps = 32
sac_steps = 32
sac_learning_starts = 16
checkpoint_every = 32
"""
"""The smoke preset cut further: one iteration, one 1 s episode per group, a few steps of
each training; every stage still runs its real code."""
REPORT_TABLES = ("table1-none", "table1-low", "table1-medium", "table1-high", "table2",
                 "table3", "sec75", "switching")
FIGURES = ("ablation.png", "archive.png", "growth.png", "results.png",
           "skill-usage-learned.png", "skill-usage-rule.png", "training.png")
METHODS = {"learned", "rule", "single-neat", "ppo", "sac", "best-elite", "random-elite"}


def run(args: list[str]) -> tuple[int, str, str]:
    """``ucmesl ARGS`` in this process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def reproduce(out: Path, *extra: str) -> tuple[dict, str]:
    code, stdout, stderr = run(["reproduce", "--preset", "smoke", "--backend", "serial",
                                "-o", str(out), "--json", *extra])
    assert code == 0, stderr
    return json.loads(stdout), stderr


def mtimes(folder: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file() and not p.name.endswith(".lock")}


def statuses(report: dict) -> dict[str, str]:
    return {s["stage"]: s["status"] for s in report["stages"]}


def check_study(out: Path, report: dict, families: list[str]) -> None:
    """Every output of a first ``reproduce`` run exists and reads back."""
    assert list(statuses(report)) == list(study.STAGES)
    assert set(statuses(report).values()) == {"done"}
    skills = load_archive(out / "skills.h5")
    assert len(skills.elite_grid) > 0 and skills.loop_state["mode"] == "map-elites"
    assert load_archive(out / "single.h5").loop_state["mode"] == "single"
    model = read_selector(out / "skills.h5")
    assert model is not None and model.trained_steps >= model.target_steps > 0
    for algo in ("ppo", "sac"):
        policy = load_policy_file(out / f"{algo}.h5")
        assert policy.algo == algo and policy.num_timesteps >= policy.target_steps > 0
    results = load_results(out / "all.h5")
    assert results.meta["complete"] and results.meta["families"] == families
    assert results.meta["levels"] == ["none", "low", "medium", "high"]
    assert METHODS <= set(results.meta["methods"])
    assert results.traces is not None and "elite" in results.traces[0]
    ablation, selectors = load_ablation(out / "ablate.h5")
    assert ablation.meta["complete"] and ablation.meta["families"] == families[:1]
    assert {"full", "no-semantics", "no-dwell"} <= set(ablation.meta["methods"])
    # all.json is what `evaluate --json` shows of the file, ablate.json every variant's row
    shown = run(["evaluate", "--preset", "smoke", *(["--config", report["config"]]
                                                    if report.get("config") else []),
                 "--archive", str(out / "skills.h5"), "--single", str(out / "single.h5"),
                 "--ppo", str(out / "ppo.h5"), "--sac", str(out / "sac.h5"),
                 "--families", ",".join(families), "--degradation", "all", "--trace",
                 "-o", str(out / "all.h5"), "--json"])
    assert shown[0] == 0, shown[2]
    assert json.loads((out / "all.json").read_text()) == json.loads(shown[1])
    variants = json.loads((out / "ablate.json").read_text())
    assert {r["variant"] for r in variants["results"]} == set(ablation.meta["methods"])
    assert variants["complete"] is True
    for name in FIGURES:
        check_png(out / "figures" / name, min_width=1000)
    md = (out / "report" / "REPORT.md").read_text()
    for heading in ("### Table 1 at degradation 'low'", "### Table 2", "### Table 3",
                    "### Sec. 7.5", "### Sec. 7.9"):
        assert heading in md, heading
    for name in REPORT_TABLES:
        lines = (out / "report" / "tables" / f"{name}.csv").read_text().splitlines()
        assert len(lines) >= 2, name  # a header and rows
    assert (out / "report" / "report.html").stat().st_size > 10_000
    listed = report["outputs"]
    assert listed["skills"] == str(out / "skills.h5")
    assert sorted(listed["figures"]) == sorted(str(out / "figures" / f) for f in FIGURES)
    for paths in listed.values():
        for p in [paths] if isinstance(paths, str) else paths:
            assert Path(p).is_file(), p


def check_skipped(out: Path, again: dict, err: str, before: dict[Path, int]) -> None:
    """A second run of a finished study runs nothing and rewrites nothing."""
    assert set(statuses(again).values()) == {"skipped"}, statuses(again)
    for stage in study.TITLES.values():
        assert f"{stage}: skipped: complete" in err
    assert mtimes(out) == before


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny study on rubble, then the same command again."""
    d = tmp_path_factory.mktemp("reproduce")
    config = d / "tiny.toml"
    config.write_text(TINY)
    out = d / "study"
    options = ("--config", str(config), "--families", "rubble")
    first, _ = reproduce(out, *options)
    first["config"] = str(config)
    before = mtimes(out)
    again, err = reproduce(out, *options)
    return {"out": out, "first": first, "again": again, "err": err, "before": before,
            "options": options}


def test_a_study_writes_every_output(tiny):
    check_study(tiny["out"], tiny["first"], ["rubble"])


def test_running_it_again_skips_every_stage(tiny):
    check_skipped(tiny["out"], tiny["again"], tiny["err"], tiny["before"])


@pytest.mark.slow  # it redraws every figure and the report: a minute on 2 busy cores
def test_an_unfinished_evaluation_is_continued_and_what_follows_redone(tiny):
    """A results file left unfinished (as by Ctrl-C) is continued by the same command; the
    figures and the report are then redrawn from it, the trainings are left alone."""
    out = tiny["out"]
    rows = load_results(out / "all.h5").rows
    figures = {f: (out / "figures" / f).stat().st_mtime_ns for f in FIGURES}
    with h5py.File(out / "all.h5", "a") as h5:
        h5.attrs["complete"] = "false"
    report, err = reproduce(out, *tiny["options"])
    got = statuses(report)
    assert [s for s, v in got.items() if v == "done"] == ["evaluate", "figures", "report"]
    assert "evaluate): continuing" in err
    # the figures drawn from all.h5 are drawn again, the others are current
    redrawn = {f for f, t in figures.items() if (out / "figures" / f).stat().st_mtime_ns != t}
    assert redrawn == {"results.png", "skill-usage-learned.png", "skill-usage-rule.png"}
    again = load_results(out / "all.h5")
    assert again.meta["complete"] is True
    for key in ("seed", "episode_seed", "victims", "coverage"):
        np.testing.assert_array_equal(again.rows[key], rows[key])


def test_a_stopped_stage_stops_the_study_with_its_exit_code(tmp_path, monkeypatch):
    def stopped(state, stage):
        raise study.StageStopped

    monkeypatch.setitem(study.RUNNERS, "skills", stopped)
    code, stdout, err = run(["reproduce", "--preset", "smoke", "-o", str(tmp_path / "s")])
    assert code == 130 and stdout == ""
    assert "skills (MAP-Elites): stopped" in err and "run the same command" in err


@pytest.mark.parametrize(("args", "needle"), [
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--backend", "gpu"], "unknown --backend 'gpu'"),
    (["--workers", "-1"], "--workers must be >= 0"),
    (["--families", "rubble,moon"], "unknown family 'moon'"),
    (["--config", "absent.toml"], "absent.toml: no such file"),
])
def test_bad_options_are_one_line_errors(tmp_path, args, needle):
    code, _, err = run(["reproduce", "-o", str(tmp_path / "s"), *args])
    assert code == 1 and err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert needle in err, err
    assert not (tmp_path / "s").exists()


def test_an_output_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "s").write_text("x")
    code, _, err = run(["reproduce", "--preset", "smoke", "-o", str(tmp_path / "s")])
    assert code == 1 and "is a file" in err and len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The smoke preset as it is, every family, then the same command again."""
    out = tmp_path_factory.mktemp("reproduce-smoke") / "study"
    first, _ = reproduce(out)
    before = mtimes(out)
    again, err = reproduce(out)
    return {"out": out, "first": first, "again": again, "err": err, "before": before}


@pytest.mark.slow
def test_the_smoke_study_writes_every_output(smoke):
    check_study(smoke["out"], smoke["first"], ["rubble", "flood", "urban"])


@pytest.mark.slow
def test_the_smoke_study_run_again_skips_every_stage(smoke):
    check_skipped(smoke["out"], smoke["again"], smoke["err"], smoke["before"])
