"""Requests that would silently do the wrong thing are refused with a one-line error."""

from __future__ import annotations

from ucmesl_cli.cli.main import main


def test_evaluate_without_any_model_file_is_an_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no skills.h5 here
    assert main(["evaluate", "--preset", "smoke", "--seeds", "1", "-o",
                 str(tmp_path / "r.h5")]) == 1
    err = capsys.readouterr().err
    assert "no model file found" in err and "--methods frontier-pid" in err
    assert not (tmp_path / "r.h5").exists()


def test_evolve_refuses_zero_iterations(tmp_path, capsys):
    assert main(["evolve", "--preset", "smoke", "--iters", "0", "--norm", "paper", "-o",
                 str(tmp_path / "s.h5")]) == 1
    assert "--iters must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "s.h5").exists()
