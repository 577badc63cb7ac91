"""``ucmesl evolve`` / ``normalize`` / ``render episode`` end to end at the smoke preset."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from ucmesl_cli.cli.main import main
from ucmesl_cli.storage.archive_file import check_archive, load_archive


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from ucmesl_cli.cli.main import entry; "
            "sys.argv = ['ucmesl'] + sys.argv[1:]; entry()", *args]


def test_evolve_resume_equals_uninterrupted(tmp_path, capsys):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    code, out, _ = run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "3",
                        "-o", str(a), "--json"], capsys)
    assert code == 0 and json.loads(out)["iteration"] == 3
    assert run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "1", "-o",
                str(b), "--json"], capsys)[0] == 0
    code, out, _ = run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "3",
                        "-o", str(b), "--resume", "--json"], capsys)
    assert code == 0
    da, db = load_archive(a).as_arrays(), load_archive(b).as_arrays()
    assert (da["index"] == db["index"]).all() and (da["quality"] == db["quality"]).all()
    # Resuming a finished run runs nothing and leaves the file byte for byte as it was.
    before = b.read_bytes()
    code, out, _ = run(["evolve", "--iters", "3", "-o", str(b), "--resume", "--json"], capsys)
    assert code == 0 and json.loads(out)["already_complete"] is True
    assert b.read_bytes() == before
    info = check_archive(b)
    assert info.iterations == 3 and info.history_rows >= 1


def test_evolve_refuses_to_overwrite_and_bad_options(tmp_path, capsys):
    target = tmp_path / "skills.h5"
    target.write_bytes(b"precious")
    code, _, err = run(["evolve", "--preset", "smoke", "-o", str(target)], capsys)
    assert code == 1 and "exists" in err and target.read_bytes() == b"precious"
    code, _, err = run(["evolve", "--preset", "smoke", "--resume", "-o", str(target)], capsys)
    assert code == 1 and err.startswith("error: ") and len(err.strip().splitlines()) == 1
    code, _, err = run(["evolve", "--mode", "diverse", "-o", str(tmp_path / "x.h5")], capsys)
    assert code == 1 and "unknown --mode" in err
    code, _, err = run(["evolve", "--backend", "gpu", "-o", str(tmp_path / "x.h5")], capsys)
    assert code == 1 and "unknown --backend" in err


def test_single_mode_archive(tmp_path, capsys):
    path = tmp_path / "single.h5"
    code, _, _ = run(["evolve", "--preset", "smoke", "--backend", "serial", "--mode", "single",
                      "-o", str(path), "--json"], capsys)
    assert code == 0
    code, out, _ = run(["inspect-archive", str(path), "--json"], capsys)
    assert code == 0 and json.loads(out)["mode"] == "single"


def test_normalize_then_evolve_with_it(tmp_path, capsys):
    norm = tmp_path / "norm.h5"
    code, out, _ = run(["normalize", "--preset", "smoke", "--backend", "serial", "--episodes",
                        "4", "-o", str(norm), "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["episodes"] == 4 and data["kappa"][1] > data["kappa"][0]
    path = tmp_path / "s.h5"
    code, _, _ = run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "1",
                      "--norm", str(norm), "-o", str(path)], capsys)
    assert code == 0
    assert load_archive(path).normalization["kappa"] == pytest.approx(data["kappa"])


def _wait_for_checkpoint(path, proc, timeout=300.0):
    start = time.time()
    while time.time() - start < timeout:
        if path.exists() and path.stat().st_size > 0:
            try:
                if check_archive(path).iterations >= 1:
                    return
            except ValueError:
                pass
        if proc.poll() is not None:
            raise AssertionError(f"evolve exited early: {proc.communicate()}")
        time.sleep(0.2)
    raise AssertionError("no checkpoint appeared")


def test_sigterm_writes_a_checkpoint_and_resume_continues(tmp_path):
    path = tmp_path / "t.h5"
    proc = subprocess.Popen(_cli("evolve", "--preset", "smoke", "--backend", "serial",
                                 "--iters", "500", "--checkpoint-every", "1", "--norm",
                                 "paper", "-o", str(path)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _wait_for_checkpoint(path, proc)  # past start-up: the loop is running
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    done = check_archive(path).iterations
    assert 1 <= done < 500
    res = subprocess.run(_cli("evolve", "--resume", "--backend", "serial", "--iters",
                              str(done + 1), "-o", str(path)), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert check_archive(path).iterations == done + 1


def test_kill_9_leaves_the_last_checkpoint_readable(tmp_path):
    path = tmp_path / "k.h5"
    proc = subprocess.Popen(_cli("evolve", "--preset", "smoke", "--backend", "serial",
                                 "--iters", "500", "--checkpoint-every", "1", "--norm", "paper",
                                 "-o", str(path)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for_checkpoint(path, proc)
    time.sleep(1.5)  # kill it somewhere in the middle of later checkpoints
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert check_archive(path).iterations >= 1
    leftovers = [p for p in tmp_path.iterdir() if p.name != "k.h5"]
    assert all(p.suffix != ".h5" for p in leftovers)


def test_render_episode(tmp_path, capsys):
    out = tmp_path / "ep.png"
    code, _, _ = run(["render", "episode", "--preset", "smoke", "--family", "flood", "--seed",
                      "2", "-o", str(out)], capsys)
    assert code == 0 and out.stat().st_size > 20_000
    code, _, err = run(["render", "episode", "--preset", "smoke", "--policy", "skill", "-o",
                        str(tmp_path / "x.png")], capsys)
    assert code == 1 and "--archive" in err


def test_resume_refuses_new_settings_and_json_is_strict(tmp_path, capsys):
    path = tmp_path / "r.h5"
    code, out, _ = run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "1",
                        "--seed", "7", "-o", str(path), "--json"], capsys)
    assert code == 0
    json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert json.loads(load_archive(path).config_json)["seed"] == 7
    code, _, err = run(["evolve", "--resume", "--seed", "8", "--iters", "2", "-o", str(path)],
                       capsys)
    assert code == 1 and "--seed 7" in err and "--seed 8" in err
    assert check_archive(path).iterations == 1
    code, out, _ = run(["inspect-archive", str(path), "--json"], capsys)
    json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_image_outputs_need_an_image_suffix(tmp_path, capsys):
    code, _, err = run(["render", "world", "-o", str(tmp_path / "world.xyz")], capsys)
    assert code == 1 and "must end in one of" in err
    assert not (tmp_path / "world.xyz").exists()


PAPER_RANGES = {"rho": [0.003, 0.52], "eta": [0.041, 0.89], "kappa": [1.02, 8.74]}
"""App. A.1's published p1/p99 percentiles."""


def _elites(path):
    d = load_archive(path).as_arrays()
    order = d["index"].argsort()
    return d["index"][order], d["quality"][order]


def test_resume_on_a_missing_file_starts_and_the_same_command_continues(tmp_path):
    # One command for a pre-emptible job: it starts the run, and after a SIGTERM the very
    # same command continues it to the archive an uninterrupted run gives.
    job = tmp_path / "k.h5"
    command = _cli("evolve", "--preset", "smoke", "--iters", "6", "--seed", "4", "--backend",
                   "serial", "--norm", "paper", "--checkpoint-every", "1", "-o", str(job),
                   "--resume")
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    _wait_for_checkpoint(job, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert "does not exist yet" in err and "starting a new run" in err
    assert proc.returncode in (0, 130)
    done = check_archive(job).iterations
    assert 1 <= done <= 6
    res = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "cannot change" not in res.stderr and "does not exist" not in res.stderr
    assert check_archive(job).iterations == 6

    whole = tmp_path / "whole.h5"
    res = subprocess.run(_cli("evolve", "--preset", "smoke", "--iters", "6", "--seed", "4",
                              "--backend", "serial", "--norm", "paper", "-o", str(whole)),
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (ia, qa), (ib, qb) = _elites(job), _elites(whole)
    assert len(ia) > 0 and (ia == ib).all() and (qa == qb).all()


def test_resume_accepts_the_stored_options_and_names_a_real_difference(tmp_path, capsys):
    toml = tmp_path / "run.toml"
    toml.write_text("[episode]\nt_max = 20.0\n")
    path = tmp_path / "r.h5"
    base = ["evolve", "--preset", "smoke", "--config", str(toml), "--seed", "3", "--backend",
            "serial", "--norm", "paper", "-o", str(path)]
    assert run(base + ["--iters", "1"], capsys)[0] == 0
    code, _, err = run(base + ["--iters", "2", "--resume"], capsys)
    assert code == 0, err
    assert check_archive(path).iterations == 2
    toml.write_text("[episode]\nt_max = 25.0\n")
    code, _, err = run(base + ["--iters", "3", "--resume"], capsys)
    assert code == 1 and "episode.t_max" in err and "20.0" in err and "25.0" in err
    code, _, err = run(["evolve", "--resume", "--preset", "quick", "--iters", "3", "-o",
                        str(path)], capsys)
    assert code == 1 and "smoke" in err and "quick" in err
    code, _, err = run(["evolve", "--resume", "--iters", "3", "--norm", str(tmp_path / "n.h5"),
                        "-o", str(path)], capsys)
    assert code == 1 and err.startswith("error: ")
    assert check_archive(path).iterations == 2


def test_evolve_normalises_with_a_pilot_unless_told_paper(tmp_path, capsys):
    norm = tmp_path / "norm.h5"
    code, out, _ = run(["normalize", "--preset", "smoke", "--seed", "5", "--backend", "serial",
                        "-o", str(norm), "--json"], capsys)
    assert code == 0
    measured = json.loads(out)
    pilot = tmp_path / "pilot.h5"
    code, _, err = run(["evolve", "--preset", "smoke", "--seed", "5", "--backend", "serial",
                        "--iters", "1", "-o", str(pilot)], capsys)
    assert code == 0
    assert "pilot episodes" in err
    stored = load_archive(pilot).normalization
    assert stored["source"].startswith("pilot")
    for name in ("rho", "eta", "kappa"):
        assert stored[name] == pytest.approx(measured[name], rel=1e-12, abs=0.0)
    assert any(stored[k] != pytest.approx(v) for k, v in PAPER_RANGES.items())
    # Resuming reuses what is stored: no second pilot.
    code, _, err = run(["evolve", "--resume", "--backend", "serial", "--iters", "2", "-o",
                        str(pilot)], capsys)
    assert code == 0 and "pilot episodes" not in err
    assert load_archive(pilot).normalization == stored

    paper = tmp_path / "paper.h5"
    code, _, err = run(["evolve", "--preset", "smoke", "--seed", "5", "--backend", "serial",
                        "--iters", "1", "--norm", "paper", "-o", str(paper)], capsys)
    assert code == 0 and "pilot episodes" not in err
    stored = load_archive(paper).normalization
    for name, value in PAPER_RANGES.items():
        assert stored[name] == pytest.approx(value)


def test_sigterm_during_the_pilot_stops_without_writing(tmp_path):
    toml = tmp_path / "long-pilot.toml"
    toml.write_text("[descriptor]\npilot_episodes = 400\n")
    path = tmp_path / "p.h5"
    proc = subprocess.Popen(_cli("evolve", "--preset", "smoke", "--config", str(toml),
                                 "--backend", "serial", "-o", str(path)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        if line.startswith("normalisation: 400 pilot episodes"):
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    err = proc.stderr.read()
    proc.wait(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped during the pilot episodes" in err
    assert not path.exists()
