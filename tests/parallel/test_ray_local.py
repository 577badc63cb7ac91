"""A local Ray instance started by ``evolve --backend ray`` does not outlive a killed run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest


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


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_local_ray_processes_go_when_evolve_is_killed(tmp_path):
    path = tmp_path / "r.h5"
    proc = subprocess.Popen(_cli("evolve", "--preset", "smoke", "--iters", "1000", "--backend",
                                 "ray", "--norm", "paper", "--checkpoint-every", "1", "-o",
                                 str(path)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    root = Path(os.environ.get("RAY_TMPDIR", tempfile.gettempdir())) / "ray"
    session = None
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not (path.exists() and path.stat().st_size > 0):
            assert proc.poll() is None, "evolve exited early"
            time.sleep(0.5)
        found = sorted(root.glob(f"session_*_{proc.pid}"))
        assert found, "no Ray session of this run"
        session = str(found[-1])
        assert len(_holders(session)) >= 3  # driver, raylet, GCS, agents, workers
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 20
    while time.time() < deadline and _holders(session):
        time.sleep(0.5)
    left = _holders(session)
    for pid in left:  # do not leave them behind on a failure
        os.kill(pid, signal.SIGKILL)
    assert not left, f"processes of the killed run's Ray instance remain: {left}"
