"""The process backend as a user runs it: ``ucmesl evolve`` in its own interpreter."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (read from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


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


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    path = tmp_path / "k.h5"
    proc = subprocess.Popen(_cli(tmp_path, "evolve", "--preset", "smoke", "--iters", "1000",
                                 "--backend", "process", "--workers", "2", "--norm", "paper",
                                 "--checkpoint-every", "1", "-o", str(path)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # Mid-run: the first checkpoint is on disk, so the workers have done real work.
        deadline = time.time() + 300
        while time.time() < deadline and not (path.exists() and path.stat().st_size > 0):
            assert proc.poll() is None, "evolve exited early"
            time.sleep(0.2)
        workers = _children(proc.pid)
        assert len(workers) >= 2, f"no worker processes: {workers}"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    left = [w for w in workers if _alive(w)]
    for w in left:  # do not leave them behind on a failure
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent"
