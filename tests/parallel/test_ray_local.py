"""A local Ray instance started by ``--backend ray`` does not outlive a killed command: the
driver's Ray processes (raylet, GCS, agents, workers) and the reaper started beside them are
all gone 10 s after a ``kill -9`` of the command, for every command with a Ray backend."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.selectors.learned_helpers import save_crafted
from ucmesl_cli.config import load_config
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.selector_file import elite_ids, write_selector
from ucmesl_cli.storage.selector_group import SelectorModel


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from ucmesl_cli.cli.main import entry; "
            "sys.argv = ['ucmesl'] + sys.argv[1:]; entry()", *args]


def _holders(session: str) -> list[int]:
    """Processes that name ``session`` on their command line or hold a file in it open."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if session in (entry / "cmdline").read_bytes().decode(errors="replace"):
                out.append(int(entry.name))
            elif any(session in os.readlink(fd) for fd in (entry / "fd").iterdir()):
                out.append(int(entry.name))
        except OSError:
            continue
    return out


def _running_task(pids: list[int]) -> bool:
    """One of ``pids`` is a Ray worker executing a chunk (its title is the task's name)."""
    for pid in pids:
        try:
            if b"run_worker_task" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return True
        except OSError:
            continue
    return False


def _kill_mid_run(argv: list[str], out: Path | None = None) -> list[int]:
    """Run ``argv``; once a Ray worker runs one of its chunks (and ``out``, if given, holds
    the first checkpoint), kill -9 it. Returns the processes of its Ray instance still
    alive 10 s later (killed on the way out)."""
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    root = Path(os.environ.get("RAY_TMPDIR", tempfile.gettempdir())) / "ray"
    session = None
    try:
        deadline = time.time() + 600
        while time.time() < deadline:
            assert proc.poll() is None, f"exited early: {proc.stderr.read().decode()[-2000:]}"
            found = sorted(root.glob(f"session_*_{proc.pid}"))
            if found:
                session = str(found[-1])
                if _running_task(_holders(session)) and (
                        out is None or (out.exists() and out.stat().st_size > 0)):
                    break
            time.sleep(0.5)
        assert session is not None, "no Ray session of this run"
        assert len(_holders(session)) >= 3  # driver, raylet, GCS, agents, workers
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and _holders(session):
        time.sleep(0.5)
    left = _holders(session)
    for pid in left:  # do not leave them behind on a failure
        os.kill(pid, signal.SIGKILL)
    return left


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_local_ray_processes_go_when_evolve_is_killed(tmp_path):
    path = tmp_path / "r.h5"
    left = _kill_mid_run(_cli("evolve", "--preset", "smoke", "--iters", "1000", "--backend",
                              "ray", "--norm", "paper", "--checkpoint-every", "1", "-o",
                              str(path)), out=path)
    assert not left, f"processes of the killed run's Ray instance remain: {left}"


def _evaluate(tmp_path: Path) -> tuple[list[str], Path]:
    archive = save_crafted(tmp_path / "skills.h5")
    toml = tmp_path / "one.toml"
    toml.write_text("[evaluation]\nt_max = 2.0\n[compute]\nbatch = 1\n")
    out = tmp_path / "results.h5"
    return ["evaluate", "--archive", str(archive), "--preset", "smoke", "--config", str(toml),
            "--methods", "best-elite,random-elite", "--seeds", "40", "--backend", "ray",
            "--workers", "2", "-o", str(out)], out


def _ablate(tmp_path: Path) -> tuple[list[str], Path]:
    # The archive's own complete selector serves full UC-MESL, so no training runs first
    # and the evaluation's Ray tasks start at once.
    archive = save_crafted(tmp_path / "skills.h5")
    data = load_archive(archive)
    rng = np.random.default_rng(0)
    sizes = (8, 64, 64, len(data))
    weights = {}
    for name, a, b in zip(("pi.0", "pi.1", "head"), sizes[:-1], sizes[1:], strict=True):
        weights[f"{name}.weight"] = rng.normal(size=(b, a))
        weights[f"{name}.bias"] = rng.normal(size=b)
    budget = load_config("smoke").selector.total_steps
    write_selector(archive, SelectorModel(
        weights=weights, hidden=(64, 64), config_json=data.config_json,
        elite_ids=elite_ids(data), trained_steps=budget, target_steps=budget, seed=0,
        extra={"blank": []}))
    toml = tmp_path / "one.toml"
    toml.write_text("[evaluation]\nt_max = 2.0\n[compute]\nbatch = 1\n")
    out = tmp_path / "ablate.h5"
    return ["ablate", str(archive), "--preset", "smoke", "--config", str(toml), "--variants",
            "fixed-best", "--seeds", "40", "--backend", "ray", "--workers", "2", "-o",
            str(out)], out


def _normalize(tmp_path: Path) -> tuple[list[str], None]:
    return ["normalize", "--preset", "smoke", "--episodes", "400", "--backend", "ray",
            "--workers", "2", "-o", str(tmp_path / "norm.h5")], None  # written at the end


def _bench_evolve(tmp_path: Path) -> tuple[list[str], None]:
    return ["bench", "evolve", "--preset", "smoke", "--iters", "50", "--backend", "ray",
            "--workers", "2", "--json"], None


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("command", [_normalize, _evaluate, _ablate, _bench_evolve],
                         ids=["normalize", "evaluate", "ablate", "bench-evolve"])
def test_local_ray_processes_go_when_a_command_is_killed(tmp_path, command):
    argv, out = command(tmp_path)
    left = _kill_mid_run(_cli(*argv), out=out)
    assert not left, f"processes of the killed {argv[0]}'s Ray instance remain: {left}"
