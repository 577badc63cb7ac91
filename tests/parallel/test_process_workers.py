"""The process backend as a user runs it: ``ucmesl evolve`` in its own interpreter."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.proc_helpers import in_session
from tests.selectors.learned_helpers import save_crafted
from ucmesl_cli.storage.archive_file import check_archive

SCRIPT = """import sys
from ucmesl_cli.cli.main import entry
if __name__ == "__main__":
    sys.exit(entry())
"""
"""What pip writes as the ``ucmesl`` console script. Its top-level import matters: spawned
workers re-import the parent's main module, so they import numba before anything else."""


def _cli(tmp_path: Path, *args: str) -> list[str]:
    installed = Path(sys.executable).with_name("ucmesl")
    if installed.exists():
        return [sys.executable, str(installed), *args]
    script = tmp_path / "ucmesl"
    script.write_text(SCRIPT)
    return [sys.executable, str(script), *args]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow  # compiles every kernel in each process; .ci/run runs this job on every run
def test_default_backend_runs_with_an_empty_numba_cache(tmp_path):
    # A fresh install has no compiled numba cache: every worker compiles on its first chunk.
    env = os.environ | {"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    env.pop("NUMBA_NUM_THREADS", None)
    out = tmp_path / "skills.h5"
    res = subprocess.run(_cli(tmp_path, "evolve", "--preset", "smoke", "--iters", "2", "-o", str(out)),
                         env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert check_archive(out).iterations == 2


def _kill_when(argv: list[str], helpers: int, out: Path | None = None) -> list[int]:
    """Run ``argv`` in a session of its own; once at least ``helpers`` processes run beside
    it (and ``out``, if given, holds its first checkpoint: the helpers have done real work),
    kill -9 it. Returns the processes still alive in its session 10 s later (killed on the
    way out)."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not (
                (out is None or (out.exists() and out.stat().st_size > 0))
                and len(in_session(proc.pid)) > helpers):
            assert proc.poll() is None, f"exited early: {proc.stderr.read().decode()[-2000:]}"
            time.sleep(0.2)
        assert len(in_session(proc.pid)) > helpers, "no helper processes started"
        if out is None:  # nothing to wait for: let the helpers get to work
            time.sleep(3.0)
            assert proc.poll() is None, f"exited early: {proc.stderr.read().decode()[-2000:]}"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and in_session(proc.pid):
        time.sleep(0.2)
    left = in_session(proc.pid)
    for pid in left:  # do not leave them behind on a failure
        os.kill(pid, signal.SIGKILL)
    return left


# Every command that starts processes with the default (process) backend, killed mid-run:
# its pool workers, the pool's resource tracker, ablate's manager and bench memory's fresh
# interpreter must all be gone 10 s later. train-selector and train-baseline start none.


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    # Two pool workers and the resource tracker.
    out = tmp_path / "k.h5"
    left = _kill_when(_cli(tmp_path, "evolve", "--preset", "smoke", "--iters", "1000",
                           "--backend", "process", "--workers", "2", "--norm", "paper",
                           "--checkpoint-every", "1", "-o", str(out)), helpers=3, out=out)
    assert not left, f"processes {left} outlived evolve"


def test_reproduce_leaves_no_process_behind_when_killed(tmp_path):
    # The whole study in one process: killed in its first stage, evolve's, once the
    # archive holds a checkpoint.
    study = tmp_path / "study"
    left = _kill_when(_cli(tmp_path, "reproduce", "--preset", "smoke", "--norm", "paper",
                           "--backend", "process", "--workers", "2", "-o", str(study)),
                      helpers=3, out=study / "skills.h5")
    assert not left, f"processes {left} outlived reproduce"


def test_normalize_leaves_no_process_behind_when_killed(tmp_path):
    # normalize writes only at the end: killed while its two workers run pilot episodes.
    left = _kill_when(_cli(tmp_path, "normalize", "--preset", "smoke", "--episodes", "400",
                           "--backend", "process", "--workers", "2", "-o",
                           str(tmp_path / "norm.h5")), helpers=3)
    assert not left, f"processes {left} outlived normalize"


def test_ablate_leaves_no_process_behind_when_killed(tmp_path):
    # Two selector trainings in two pool workers, fed through a multiprocessing manager;
    # beside them the resource tracker: four helpers, none of which may outlive ablate.
    archive = save_crafted(tmp_path / "skills.h5")
    toml = tmp_path / "long.toml"
    toml.write_text("[selector]\ntotal_steps = 100000\n")
    out = tmp_path / "ablate.h5"
    left = _kill_when(_cli(tmp_path, "ablate", str(archive), "--preset", "smoke", "--config",
                           str(toml), "--variants", "no-semantics", "--backend", "process",
                           "--workers", "2", "-o", str(out)), helpers=3, out=out)
    assert not left, f"processes {left} outlived ablate"


def test_evaluate_leaves_no_process_behind_when_killed(tmp_path):
    archive = save_crafted(tmp_path / "skills.h5")
    toml = tmp_path / "one.toml"
    toml.write_text("[evaluation]\nt_max = 2.0\n[compute]\nbatch = 1\n")
    out = tmp_path / "results.h5"
    left = _kill_when(_cli(tmp_path, "evaluate", "--archive", str(archive), "--preset",
                           "smoke", "--config", str(toml), "--methods",
                           "best-elite,random-elite", "--seeds", "40", "--backend",
                           "process", "--workers", "2", "-o", str(out)), helpers=2, out=out)
    assert not left, f"processes {left} outlived evaluate"


@pytest.mark.parametrize("argv", [
    pytest.param(("bench", "sim", "--preset", "smoke", "--family", "rubble", "--batch", "4",
                  "--steps", "100000", "--workers", "2", "--json"), id="bench-sim"),
    pytest.param(("bench", "evolve", "--preset", "smoke", "--iters", "50", "--backend",
                  "process", "--workers", "2", "--json"), id="bench-evolve")])
def test_bench_leaves_no_process_behind_when_killed(tmp_path, argv):
    left = _kill_when(_cli(tmp_path, *argv), helpers=3)
    assert not left, f"processes {left} outlived bench {argv[1]}"


def test_bench_memory_leaves_no_run_behind_when_killed(tmp_path):
    # Each batch size runs in a fresh interpreter of its own, which must not finish its run
    # alone once bench memory is gone.
    left = _kill_when(_cli(tmp_path, "bench", "memory", "--preset", "smoke", "--steps",
                           "5000", "--json"), helpers=1)
    assert not left, f"processes {left} outlived bench memory"
