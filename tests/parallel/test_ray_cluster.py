"""``ucmesl evolve --backend ray --ray-address`` against a Ray head of its own."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from ucmesl_cli.storage.archive_file import load_archive

RAY = Path(sys.executable).with_name("ray")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from ucmesl_cli.cli.main import entry; "
            "sys.argv = ['ucmesl'] + sys.argv[1:]; entry()", *args]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_mentioning(text: str) -> list[int]:
    """Pids whose command line contains ``text`` (this head's own temp dir)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if text in (entry / "cmdline").read_bytes().decode(errors="replace"):
                    out.append(int(entry.name))
            except OSError:
                pass
    return out


@pytest.fixture
def ray_head():
    """A one-node Ray cluster with 2 CPUs, as `ray start --head` brings it up."""
    if not RAY.exists():
        pytest.skip("no ray command next to the interpreter")
    # A short root: Ray's socket paths live under it and must stay below 108 bytes.
    temp = tempfile.mkdtemp(prefix="ucmesl-ray-")
    port = _free_port()
    head = subprocess.Popen([str(RAY), "start", "--head", "--port", str(port), "--num-cpus",
                             "2", "--include-dashboard=false", "--disable-usage-stats",
                             "--temp-dir", temp, "--block"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        address = f"127.0.0.1:{port}"
        deadline = time.time() + 120
        while time.time() < deadline:
            if head.poll() is not None:
                pytest.fail(f"ray start failed: {head.stderr.read()}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        else:
            pytest.fail("the Ray head did not come up")
        yield address
    finally:
        # Not `ray stop`: it stops every Ray instance of this user on the machine. A blocking
        # `ray start` takes its cluster down on SIGTERM; anything left is found by temp dir.
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
        for pid in _processes_mentioning(temp):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_evolve_on_an_existing_ray_cluster_equals_serial(tmp_path, ray_head):
    common = ["evolve", "--preset", "smoke", "--iters", "2", "--seed", "6", "--norm", "paper"]
    serial, clustered = tmp_path / "serial.h5", tmp_path / "ray.h5"
    res = subprocess.run(_cli(*common, "--backend", "serial", "-o", str(serial)),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    res = subprocess.run(_cli(*common, "--backend", "ray", "--ray-address", ray_head, "-o",
                              str(clustered), "--json"),
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    a, b = load_archive(serial).as_arrays(), load_archive(clustered).as_arrays()
    assert len(a["index"]) > 0
    for key in ("index", "quality", "descriptor"):
        assert np.array_equal(a[key], b[key])
