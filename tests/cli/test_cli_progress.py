"""Progress in a log: plain lines when stderr is not a terminal (``ucmesl_cli/cli/progress.py``)."""

from __future__ import annotations

import io
import re

from rich.console import Console

from ucmesl_cli.cli import progress as progress_mod
from ucmesl_cli.cli.main import main
from ucmesl_cli.cli.progress import CliProgress


def _lines(console_kwargs, monkeypatch, *, every=0.0, disable=False):
    monkeypatch.setattr(progress_mod, "LINE_EVERY", every)
    buf = io.StringIO()
    console = Console(file=buf, width=200, **console_kwargs)
    with CliProgress(console=console, disable=disable) as bar:
        task = bar.add_task("train", total=10, info="", unit="steps")
        for i in range(1, 10):
            bar.update(task, completed=i, info=f"reward {i / 2:.1f}")
        bar.advance(task)
    return buf.getvalue()


def test_a_log_gets_a_line_per_update_with_what_how_far_and_the_task_info(monkeypatch):
    text = _lines({}, monkeypatch)
    lines = [ln for ln in text.splitlines() if " elapsed" in ln]
    assert lines[0] == "train 1/10 steps reward 0.5 0:00:00 elapsed"
    assert lines[-1].startswith("train 9/10 steps reward 4.5 0:00:00 elapsed, ")
    assert lines[-1].endswith(" left")
    # One line per unfinished update; the finished task is left to rich's final bar.
    assert len(lines) == 9 and "100%" in text


def test_lines_are_spaced_and_not_written_to_a_terminal_or_when_disabled(monkeypatch):
    assert "elapsed" not in _lines({}, monkeypatch, every=3600.0)
    assert "elapsed" not in _lines({"force_terminal": True}, monkeypatch)
    assert _lines({}, monkeypatch, disable=True) == ""


def test_evolve_writes_progress_lines_into_a_log(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress_mod, "LINE_EVERY", 0.0)
    code = main(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "3",
                 "-o", str(tmp_path / "a.h5")])
    err = capsys.readouterr().err
    assert code == 0
    # capsys's stderr is no terminal: each unfinished iteration leaves its line.
    lines = re.findall(r"^evolve (\d)/3 cov [\d.]+%  QD .* robot-steps/s .*elapsed", err,
                       re.MULTILINE)
    assert lines == ["1", "2"], err
    assert re.search(r"^pilot episodes \d/8 .*elapsed", err, re.MULTILINE), err
