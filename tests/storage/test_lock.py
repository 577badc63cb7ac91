"""One writer per output: the sidecar lock, its release on death, and stale temporaries."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ucmesl_cli.storage.hdf5 import atomic_write
from ucmesl_cli.storage.lock import (
    OutputLockedError,
    holds_lock,
    lock_path,
    output_lock,
    remove_stale_temporaries,
)

HOLDER = textwrap.dedent("""
    import sys
    from ucmesl_cli.storage.lock import output_lock
    with output_lock(sys.argv[1]):
        print("locked", flush=True)
        sys.stdin.readline()
""")


def _holder(target):
    """A process holding the lock of ``target`` until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(target)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _write(path, value: float) -> None:
    atomic_write(path, lambda h5: h5.create_dataset("x", data=np.array([value])))


def test_a_second_writer_is_refused_naming_the_file_and_the_holder(tmp_path):
    target = tmp_path / "out.h5"
    _write(target, 1.0)
    before = target.read_bytes()
    holder = _holder(target)
    try:
        with pytest.raises(OutputLockedError) as info:
            with output_lock(target):
                pass
        message = str(info.value)
        assert str(target) in message and f"pid {holder.pid}" in message
        assert "\n" not in message
        with pytest.raises(OutputLockedError):  # a plain write is refused too
            _write(target, 2.0)
        assert target.read_bytes() == before
    finally:
        holder.communicate("")
    assert holder.returncode == 0
    assert not lock_path(target).exists()  # removed by its holder
    _write(target, 3.0)


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path):
    target = tmp_path / "out.h5"
    holder = _holder(target)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert lock_path(target).exists()  # left behind, but no longer locked
    with output_lock(target):
        assert lock_path(target).read_text().strip() == str(os.getpid())
        assert holds_lock(target)
    assert not holds_lock(target)


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    target = tmp_path / "out.h5"
    with output_lock(target):
        _write(target, 1.0)  # atomic_write takes the lock this process already holds
        with output_lock(target):
            assert holds_lock(target)
        assert holds_lock(target)
    assert not holds_lock(target) and target.exists()


def test_stale_temporaries_of_the_output_are_removed_and_nothing_else(tmp_path):
    target = tmp_path / "out.h5"
    stale = [tmp_path / ".out.h5.a1b2c3d4.tmp", tmp_path / ".out.h5.zz_9ZZ_9.tmp"]
    kept = [tmp_path / ".out.h5x.a1b2c3d4.tmp", tmp_path / ".other.h5.a1b2c3d4.tmp",
            tmp_path / "out.h5.a1b2c3d4.tmp", tmp_path / ".out.h5.short.tmp"]
    for p in stale + kept:
        p.write_bytes(b"x")
    with output_lock(target):
        pass
    assert not any(p.exists() for p in stale)
    assert all(p.exists() for p in kept)
    assert remove_stale_temporaries(target) == []


def test_a_missing_folder_is_a_one_line_error(tmp_path):
    with pytest.raises(Exception, match="output folder does not exist") as info:
        with output_lock(tmp_path / "nowhere" / "out.h5"):
            pass
    assert "\n" not in str(info.value)
