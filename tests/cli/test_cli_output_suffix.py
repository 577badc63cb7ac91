"""Commands that write an HDF5 file refuse an output named otherwise, in one line, before any
work and without leaving anything beside it."""

from __future__ import annotations

from pathlib import Path

import pytest

from ucmesl_cli.cli.common import H5_SUFFIXES, check_h5_output
from ucmesl_cli.cli.main import main
from ucmesl_cli.errors import UcmeslError

COMMANDS = {
    "evolve": ["evolve", "--preset", "smoke", "--norm", "paper"],
    "normalize": ["normalize", "--preset", "smoke"],
    "evaluate": ["evaluate", "--preset", "smoke", "--methods", "frontier-pid"],
    "train-baseline": ["train-baseline", "ppo", "--preset", "smoke"],
    "ablate": ["ablate", "{archive}"],
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
@pytest.mark.parametrize("suffix", [".txt", ".csv", ""])
def test_a_non_hdf5_output_is_refused_before_any_work(name, suffix, tmp_path, capsys):
    archive = tmp_path / "skills.h5"
    archive.write_bytes(b"not read before the output is checked")
    output = tmp_path / f"out{suffix}"
    args = [a.replace("{archive}", str(archive)) for a in COMMANDS[name]]
    assert main([*args, "-o", str(output)]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"error: -o {output}") and ".h5 or .hdf5" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["skills.h5"]


def test_hdf5_suffixes_in_any_case_pass():
    for name in ("a.h5", "b.hdf5", "C.H5", "d.HDF5"):
        assert check_h5_output(Path(name)) == Path(name)
    assert H5_SUFFIXES == (".h5", ".hdf5")
    with pytest.raises(UcmeslError, match=r"\(e\.g\. e\.h5\)$"):
        check_h5_output(Path("e.h5.txt"))
    with pytest.raises(UcmeslError, match=r"\(e\.g\. out\.h5\)$"):
        check_h5_output(Path("out.csv"))
