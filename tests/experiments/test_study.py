"""``experiments.study.reproduce``, the library job behind ``ucmesl reproduce``: its checks,
its events and a stop. The whole study runs in ``tests/cli/test_cli_reproduce.py``."""

from __future__ import annotations

import pytest

from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments import study


@pytest.mark.parametrize(("options", "needle"), [
    ({"preset": "huge"}, "unknown preset 'huge'"),
    ({"backend": "gpu"}, "unknown --backend 'gpu'"),
    ({"families": ["rubble", "moon"]}, "unknown family 'moon'"),
    ({"stages": ["skills", "dance"]}, "unknown stage 'dance'"),
])
def test_bad_options_are_errors_before_any_work(tmp_path, options, needle):
    with pytest.raises(UcmeslError, match=needle):
        study.reproduce(tmp_path / "s", **options)
    assert not (tmp_path / "s").exists()


def test_a_stop_before_a_stage_ends_the_study_there(tmp_path):
    events = []
    result = study.reproduce(tmp_path / "s", preset="smoke", on_event=events.append,
                             should_stop=lambda: True)
    assert result.interrupted and result.stopped_stage == "skills" and result.stages == []
    assert [e.kind for e in events] == ["note"]
    assert events[0].task == "skills" and events[0].text == (
        "reproduce [1/9] skills (MAP-Elites): stopped; what it finished is kept; run the "
        "same command to continue")
    assert not list((tmp_path / "s").glob("*.h5"))


def test_the_stages_run_in_study_order_and_report_their_lines(tmp_path, monkeypatch):
    ran = []

    def fake(state, stage):
        ran.append(stage)
        return "skipped: complete (nothing to do)"

    for name in study.STAGES:
        monkeypatch.setitem(study.RUNNERS, name, fake)
    events = []
    result = study.reproduce(tmp_path / "s", preset="smoke", stages=["report", "ppo"],
                             on_event=events.append)
    assert ran == ["ppo", "report"] and not result.interrupted
    assert [r["stage"] for r in result.stages] == ["ppo", "report"]
    assert {r["status"] for r in result.stages} == {"skipped"}
    lines = [e.text for e in events]
    assert lines[0] == "reproduce [1/2] PPO: skipped: complete (nothing to do)"
    assert lines[-1].startswith("reproduce: done in ")
    report = result.report()
    assert report["output"] == str(tmp_path / "s") and report["stages"] == result.stages
    assert report["outputs"]["skills"] == str(tmp_path / "s" / "skills.h5")
