"""A failing write (a full disk, a file-size limit) is a one-line error, the old file intact."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np

from ucmesl_cli.storage.hdf5 import atomic_write

LIMITED = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from ucmesl_cli.storage.hdf5 import atomic_write

    # Ignored, SIGXFSZ would kill us; then write() returns EFBIG, as ENOSPC on a full disk.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    limit = int(sys.argv[2])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    data = np.random.default_rng(0).uniform(size=200_000)
    try:
        atomic_write(sys.argv[1], lambda h5: h5.create_dataset("x", data=data))
    except Exception as exc:
        print(type(exc).__name__, exc, sep=": ")
    else:
        print("written")
""")


def test_a_write_past_a_file_size_limit_is_a_one_line_error(tmp_path):
    target = tmp_path / "out.h5"
    atomic_write(target, lambda h5: h5.create_dataset("x", data=np.arange(3.0)))
    before = target.read_bytes()
    res = subprocess.run([sys.executable, "-c", LIMITED, str(target), "100000"],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stderr == ""
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1, res.stdout
    assert lines[0].startswith("WriteError: cannot write ") and "File too large" in lines[0]
    assert "previous file is unchanged" in lines[0]
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]  # no temporary, no lock
