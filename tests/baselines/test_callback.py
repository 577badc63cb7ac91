"""The training callback both SB3 trainers share: checkpoint marks, reports, stop requests."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ucmesl_cli.baselines.callback import TrainingCallback


def _drive(cb: TrainingCallback, model: SimpleNamespace, steps: int, *, per_step: int = 4,
           rollout: int = 0, done_every: int = 0) -> bool:
    """Step ``cb`` as SB3 does: ``per_step`` env steps a call, a rollout end every ``rollout``
    calls. Returns whether training went on to the end."""
    cb.model = model
    cb.on_training_start({}, {})
    for call in range(1, steps + 1):
        model.num_timesteps += per_step
        dones = np.zeros(per_step, dtype=bool)
        if done_every and call % done_every == 0:
            dones[0] = True
        cb.locals = {"dones": dones}
        if not cb.on_step():
            return False
        if rollout and call % rollout == 0:
            cb.on_rollout_end()
    return True


def _stats(cb: TrainingCallback) -> dict:
    return {"steps": int(cb.num_timesteps), "episodes": cb.episodes}


def test_aligned_checkpoints_fall_on_multiples_of_every():
    seen = []
    cb = TrainingCallback(stats=_stats, checkpoint=lambda m: seen.append(m.num_timesteps),
                          every=10)
    assert _drive(cb, SimpleNamespace(num_timesteps=3), 10)
    assert seen == [11, 23, 31, 43]  # the first step count at or past 10, 20, 30, 40


def test_relative_checkpoints_come_every_steps_after_the_last_at_rollout_ends():
    seen, rows = [], []
    cb = TrainingCallback(stats=_stats, checkpoint=lambda m: seen.append(m.num_timesteps),
                          every=10, checkpoint_at="rollout", aligned=False,
                          on_rollout_end=lambda c: rows.append(c.num_timesteps))
    assert _drive(cb, SimpleNamespace(num_timesteps=3), 12, rollout=2)
    assert rows == [11, 19, 27, 35, 43, 51]
    assert seen == [19, 35, 51]  # 3 + 10 <= 19; 19 + 10 <= 35; 35 + 10 <= 51


def test_reports_by_calls_and_the_stop_request_ends_the_step_first():
    reports, stop_at = [], 6
    calls = {"n": 0}

    def should_stop() -> bool:
        calls["n"] += 1
        return calls["n"] >= stop_at

    cb = TrainingCallback(stats=_stats, on_progress=reports.append, report_calls=3,
                          should_stop=should_stop)
    assert not _drive(cb, SimpleNamespace(num_timesteps=0), 20, done_every=2)
    assert cb.stopped
    assert [r["steps"] for r in reports] == [12]  # call 3; call 6 stopped before its report
    assert cb.episodes == 3  # the stopping step's episodes still count
    assert cb.stats() == {"steps": 24, "episodes": 3}


def test_a_bad_checkpoint_place_is_refused():
    with pytest.raises(ValueError, match="checkpoint_at"):
        TrainingCallback(stats=_stats, checkpoint_at="never")
