"""The shell scripts in examples/, run as a CI job would run them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ucmesl_cli.storage.archive_file import check_archive, load_archive

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _run(script: str, out: Path, **env: str) -> subprocess.CompletedProcess:
    # The interpreter's own bin directory first: its `ucmesl` and `python3` are the ones a
    # user with this environment activated gets.
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    return subprocess.run(["bash", str(EXAMPLES / script), str(out)], capture_output=True,
                          text=True, timeout=900,
                          env=os.environ | {"PATH": path, "PRESET": "smoke"} | env)



def test_every_example_is_tested():
    assert {p.name for p in EXAMPLES.glob("*.sh")} == {
        "evolve-and-check.sh", "normalize-then-evolve.sh", "resume-after-interruption.sh",
        "full-study.sh"}


@pytest.mark.slow
def test_evolve_and_check(tmp_path):
    res = _run("evolve-and-check.sh", tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok: 3 iterations")
    assert check_archive(tmp_path / "skills.h5").iterations == 3


@pytest.mark.parametrize("report, message", [
    ('{"coverage": 0.5, "filled": 4}', "lacks"),
    ('{"coverage": 0.0, "filled": 0, "qd_score": 0, "iterations": 3, "max_q": 0, '
     '"normalization": {}}', "empty archive"),
])
def test_evolve_and_check_fails_the_job_on_a_bad_report(tmp_path, report, message):
    # A stand-in `ucmesl` whose archive report is bad: the script must fail, not pass.
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "ucmesl").write_text(
        "#!/usr/bin/env bash\n"
        f"if [ \"$1\" = inspect-archive ]; then echo '{report}'; fi\n")
    (fake / "ucmesl").chmod(0o755)
    res = _run("evolve-and-check.sh", tmp_path / "out", PATH=f"{fake}{os.pathsep}"
               f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    assert res.returncode != 0 and message in res.stderr
    assert "ok:" not in res.stdout


@pytest.mark.slow
def test_normalize_then_evolve(tmp_path):
    res = _run("normalize-then-evolve.sh", tmp_path)
    assert res.returncode == 0, res.stderr
    assert load_archive(tmp_path / "skills.h5").normalization["source"] == str(
        tmp_path / "norm.h5")


@pytest.mark.slow
def test_resume_after_interruption(tmp_path):
    res = _run("resume-after-interruption.sh", tmp_path, ITERS="12")
    assert res.returncode == 0, res.stderr
    stopped = int(res.stdout.split("stopped after ")[1].split()[0])
    assert 1 <= stopped < 12, res.stdout + res.stderr  # really interrupted, then continued
    assert "ok: 12 of 12 iterations" in res.stdout
    assert check_archive(tmp_path / "skills.h5").iterations == 12


@pytest.mark.slow
def test_full_study_runs_every_stage_and_a_second_run_continues(tmp_path):
    import json

    from ucmesl_cli.storage.selector_file import read_selector

    res = _run("full-study.sh", tmp_path, WORKERS="1")
    assert res.returncode == 0, res.stderr
    for name in ("skills.h5", "single.h5", "ppo.h5", "sac.h5", "all.h5", "ablate.h5"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert read_selector(tmp_path / "skills.h5").trained_steps > 0
    table1 = json.loads((tmp_path / "all.json").read_text())
    assert table1 and (tmp_path / "ablate.json").read_text().strip()
    # the same figures and report as `ucmesl reproduce` writes
    from ucmesl_cli.experiments.study import STAGES  # noqa: F401 (the study job exists)
    for name in ("archive", "growth", "results", "ablation", "training",
                 "skill-usage-learned", "skill-usage-rule"):
        assert (tmp_path / "figures" / f"{name}.png").stat().st_size > 10_000, name
    assert "### Table 3" in (tmp_path / "report" / "REPORT.md").read_text()
    before = (tmp_path / "all.h5").stat().st_mtime_ns
    again = _run("full-study.sh", tmp_path, WORKERS="1")
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "all.h5").stat().st_mtime_ns == before  # a finished stage is skipped
    assert check_archive(tmp_path / "skills.h5").iterations == 3


TWO_CORES = pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                               reason="on one core the script trains one model after the other")


@pytest.mark.slow
@TWO_CORES
def test_full_study_trains_the_baselines_beside_the_selector(tmp_path):
    res = _run("full-study.sh", tmp_path, WORKERS="2")
    assert res.returncode == 0, res.stderr
    assert "ppo and sac beside the selector" in res.stdout
    log = (tmp_path / "baselines.log").read_text()
    assert "] ppo" in log and "] sac" in log
    for name in ("ppo.h5", "sac.h5", "all.h5", "ablate.h5"):
        assert (tmp_path / name).stat().st_size > 0, name


@TWO_CORES
def test_full_study_stops_the_baselines_when_the_selector_fails(tmp_path):
    # Stand-in `ucmesl`: the baseline's training runs until it is signalled; the selector's
    # fails once that training has started. The script must fail, and only after it has
    # asked the baseline to stop and waited for it.
    fake, mark = tmp_path / "bin", tmp_path / "mark"
    fake.mkdir()
    (fake / "ucmesl").write_text(
        "#!/usr/bin/env bash\n"
        "case \"$1\" in\n"
        "  inspect-archive) echo '{}' ;;\n"
        "  train-selector) while [ ! -e \"$MARK.started\" ]; do sleep 0.05; done; exit 3 ;;\n"
        "  train-baseline)\n"
        "    trap 'kill \"$pid\"; echo stopped >> \"$MARK\"; exit 130' TERM\n"
        "    sleep 60 & pid=$!; touch \"$MARK.started\"; wait \"$pid\" ;;\n"
        "esac\n")
    (fake / "ucmesl").chmod(0o755)
    path = f"{fake}{os.pathsep}{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    res = _run("full-study.sh", tmp_path / "out", WORKERS="2", PATH=path, MARK=str(mark))
    assert res.returncode != 0
    assert mark.read_text() == "stopped\n"
    assert "Tables 1-2" not in res.stdout

