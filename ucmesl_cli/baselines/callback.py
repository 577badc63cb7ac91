"""The SB3 callback of every training run: stop requests, progress reports, checkpoints.

Both SB3 trainers of ucmesl use it: the end-to-end PPO/SAC baselines (``baselines/rl.py``)
and the learned selector (``selectors/training.py``). On every environment step, in this
order:

1. the episodes that ended on the step are counted (:attr:`TrainingCallback.episodes`);
2. a stop request (``should_stop()`` True) ends training after the step;
3. with ``checkpoint_at="step"``, a due checkpoint is written;
4. a due progress report is made: ``on_progress(stats())`` every ``report_calls`` calls
   and/or at least ``report_s`` seconds after the last.

At the end of every rollout ``on_rollout_end(callback)`` runs (the selector logs its history
row there) and, with ``checkpoint_at="rollout"``, a due checkpoint is written.

A checkpoint is due once the step count reaches the next mark: the next multiple of
``every`` (``aligned=True``, the baselines) or ``every`` steps after the last checkpoint, or
after the run's start (``aligned=False``, the selector).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class TrainingCallback(BaseCallback):
    """Stop requests, progress reports and periodic checkpoints of an SB3 run.

    Args:
        stats: ``stats(callback) -> dict``, what a progress report says.
        on_progress: called with ``stats`` when a report is due.
        report_calls: report every this many calls (0: not by calls).
        report_s: report when at least this many seconds passed since the last (None: not by
            time).
        should_stop: polled every step; True ends training after this step.
        checkpoint: called with the model when a checkpoint is due.
        every: checkpoint every this many environment steps.
        checkpoint_at: ``"step"`` or ``"rollout"``: when checkpoints are looked at.
        aligned: the marks are multiples of ``every`` (else ``every`` after the last one).
        on_rollout_end: called with the callback at the end of every rollout.
    """

    def __init__(self, *, stats: Callable[[TrainingCallback], dict[str, Any]],
                 on_progress: Callable[[dict[str, Any]], None] | None = None,
                 report_calls: int = 0, report_s: float | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 checkpoint: Callable[[Any], None] | None = None, every: int = 0,
                 checkpoint_at: str = "step", aligned: bool = True,
                 on_rollout_end: Callable[[TrainingCallback], None] | None = None) -> None:
        super().__init__(verbose=0)
        if checkpoint_at not in ("step", "rollout"):
            raise ValueError(f"checkpoint_at is 'step' or 'rollout', got {checkpoint_at!r}")
        self._stats = stats
        self.on_progress = on_progress
        self.report_calls = int(report_calls)
        self.report_s = report_s
        self.should_stop = should_stop
        self.checkpoint = checkpoint
        self.every = int(every)
        self.checkpoint_at = checkpoint_at
        self.aligned = aligned
        self._rollout_hook = on_rollout_end  # (SB3's on_rollout_end is the method)
        self.episodes = 0
        """Episodes that ended during this run (from the vector env's ``dones``)."""
        self.stopped = False
        """Training ended on a stop request."""
        self.t0 = time.perf_counter()
        """When the run started (``perf_counter``)."""
        self.start_steps = 0
        """The model's step count when the run started."""
        self.next_checkpoint = 0
        """The step count at which the next checkpoint is due."""
        self._last_report = 0.0

    def _mark(self) -> int:
        n = int(self.num_timesteps)
        return (n // self.every + 1) * self.every if self.aligned else n + self.every

    def _on_training_start(self) -> None:
        self.t0 = time.perf_counter()
        self.start_steps = self.num_timesteps
        if self.checkpoint is not None and self.every > 0:
            self.next_checkpoint = self._mark()

    def stats(self) -> dict[str, Any]:
        """What a progress report says now."""
        return self._stats(self)

    def report(self) -> dict[str, Any]:
        """Make a progress report now; returns its stats."""
        info = self.stats()
        if self.on_progress is not None:
            self.on_progress(info)
        return info

    def _checkpoint_if_due(self) -> None:
        if self.checkpoint is not None and self.every > 0 \
                and self.num_timesteps >= self.next_checkpoint:
            self.checkpoint(self.model)
            self.next_checkpoint = self._mark()

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is not None:
            self.episodes += int(np.sum(dones))
        if self.should_stop is not None and self.should_stop():
            self.stopped = True
            return False
        if self.checkpoint_at == "step":
            self._checkpoint_if_due()
        due = self.report_calls > 0 and self.n_calls % self.report_calls == 0
        if self.report_s is not None:
            now = time.perf_counter()
            if now - self._last_report >= self.report_s:
                self._last_report = now
                due = True
        if due and self.on_progress is not None:
            self.report()
        return True

    def _on_rollout_end(self) -> None:
        if self._rollout_hook is not None:
            self._rollout_hook(self)
        if self.checkpoint_at == "rollout":
            self._checkpoint_if_due()


__all__ = ["TrainingCallback"]
