"""Every command's output: one writer at a time, and a full disk is a one-line error.

The full disk is a file-size limit (``RLIMIT_FSIZE``) in the command's own process, with
``SIGXFSZ`` ignored so that a write past it fails with ``EFBIG`` as one on a full
filesystem fails with ``ENOSPC``.
"""

from __future__ import annotations

import subprocess
import sys
import time
import zipfile

import pytest

from tests.selectors.learned_helpers import save_crafted
from ucmesl_cli.cli.main import main
from ucmesl_cli.config import config_from_json
from ucmesl_cli.storage.archive_file import check_archive, load_archive
from ucmesl_cli.storage.lock import lock_path
from ucmesl_cli.storage.selector_file import load_selector

LIMITED = """import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from ucmesl_cli.cli.main import entry
sys.argv = ["ucmesl"] + sys.argv[2:]
entry()
"""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from ucmesl_cli.cli.main import entry; "
            "sys.argv = ['ucmesl'] + sys.argv[1:]; entry()", *map(str, args)]


def _limited(limit: int, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LIMITED, str(limit), *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def _wait_for_lock(target, proc) -> None:
    """Until ``proc`` holds the lock of ``target`` (its pid is in the sidecar)."""
    sidecar = lock_path(target)
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if sidecar.read_text().strip() == str(proc.pid):
                return
        except OSError:
            pass
        assert proc.poll() is None, f"exited early: {proc.communicate()}"
        time.sleep(0.05)
    raise AssertionError("the first writer never took its lock")


def _second_is_refused(first: subprocess.Popen, target, argv: list[str], capsys) -> None:
    _wait_for_lock(target, first)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1, err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert f"{target} is being written by pid {first.pid}" in err
    _, first_err = first.communicate(timeout=600)
    assert first.returncode == 0, first_err


@pytest.mark.slow
def test_a_second_evolve_on_one_output_is_refused_and_the_first_completes(tmp_path, capsys):
    out = tmp_path / "two.h5"
    base = ["evolve", "--preset", "smoke", "--iters", "4", "--norm", "paper", "--backend",
            "serial", "-o", str(out)]
    first = subprocess.Popen(_cli(*base, "--seed", "1"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    _second_is_refused(first, out, [*base, "--seed", "2"], capsys)
    assert check_archive(out).iterations == 4
    assert config_from_json(load_archive(out).config_json).seed == 1
    assert not lock_path(out).exists()


def test_a_second_train_selector_on_one_archive_is_refused(tmp_path, capsys):
    archive = save_crafted(tmp_path / "skills.h5")
    first = subprocess.Popen(_cli("train-selector", archive, "--preset", "smoke", "--steps",
                                  "48"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    _second_is_refused(first, archive, ["train-selector", str(archive), "--preset", "smoke",
                                        "--steps", "16", "--force"], capsys)
    assert load_selector(archive).trained_steps == 48


def _evolved(tmp_path) -> list[str]:
    out = tmp_path / "skills.h5"
    assert main(["evolve", "--preset", "smoke", "--iters", "1", "--norm", "paper", "--backend",
                 "serial", "-o", str(out)]) == 0
    return ["evolve", "--resume", "--iters", "2", "--backend", "serial", "-o", str(out)]


def _selector(tmp_path) -> list[str]:
    archive = save_crafted(tmp_path / "skills.h5")
    return ["train-selector", str(archive), "--preset", "smoke", "--steps", "16"]


def _policy(tmp_path) -> list[str]:
    out = tmp_path / "ppo.h5"
    assert main(["train-baseline", "ppo", "--preset", "smoke", "--steps", "32", "-o",
                 str(out)]) == 0
    return ["train-baseline", "ppo", "--resume", "--steps", "128", "-o", str(out)]


@pytest.mark.parametrize("prepare", [
    pytest.param(_evolved, id="evolve", marks=pytest.mark.slow),
    pytest.param(_selector, id="train-selector", marks=pytest.mark.slow),
    pytest.param(_policy, id="train-baseline")])
def test_a_full_disk_is_a_one_line_error_and_the_file_is_kept(tmp_path, capsys, prepare):
    argv = prepare(tmp_path)
    capsys.readouterr()
    target = tmp_path / argv[argv.index("-o") + 1] if "-o" in argv else tmp_path / argv[1]
    before = target.read_bytes()
    res = _limited(4096, *argv)
    assert res.returncode == 1, res.stderr[-3000:]
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: cannot write {target}: File too large")
    assert "previous file is unchanged" in last
    assert "Traceback" not in res.stderr
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]  # no .tmp, no .lock


def test_a_full_disk_under_an_sb3_export_is_a_one_line_error_and_both_files_are_kept(tmp_path):
    # A trained policy with its export; --resume has nothing left to train, so the policy
    # file is not rewritten and the export is the only write, past a 4 KiB limit.
    policy, export = tmp_path / "ppo.h5", tmp_path / "model.zip"
    assert main(["train-baseline", "ppo", "--preset", "smoke", "--steps", "64", "-o",
                 str(policy), "--export-sb3", str(export)]) == 0
    before = policy.read_bytes(), export.read_bytes()
    for target, kept in ((export, "previous file is unchanged"),
                         (tmp_path / "new.zip", "nothing written")):
        res = _limited(4096, "train-baseline", "ppo", "--resume", "-o", policy,
                       "--export-sb3", target)
        assert res.returncode == 1, res.stderr[-3000:]
        assert "Traceback" not in res.stderr
        last = res.stderr.strip().splitlines()[-1]
        assert last.startswith(f"error: cannot write {target}: File too large"), last
        assert kept in last
        assert (policy.read_bytes(), export.read_bytes()) == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip", "ppo.h5"]
    with zipfile.ZipFile(export) as z:  # still SB3's own zip
        assert "policy.pth" in z.namelist() and z.testzip() is None


def test_a_full_disk_is_found_before_any_work(tmp_path):
    # A limit of one byte: not even the lock's pid fits; nothing trains, nothing is shown.
    argv = _selector(tmp_path)
    before = (tmp_path / "skills.h5").read_bytes()
    res = _limited(1, *argv)
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert lines[-1].startswith("error: cannot write to the output folder")
    assert "File too large" in lines[-1] and res.stdout == ""
    assert not any("train-selector" in line for line in lines)  # no progress: no work
    assert (tmp_path / "skills.h5").read_bytes() == before
