"""Progress bars that also leave lines in a log.

On a terminal, :class:`CliProgress` is rich's ``Progress``. When stderr is not a terminal (a
CI job, ``cmd > log 2>&1``, ``nohup``), rich draws nothing until the work ends, so an hour of
evolution would leave an empty log; there each task also writes a plain line, at most every
``LINE_EVERY`` seconds::

    evolve 30/160 cov 25.1%  QD -3172.8  best Q 1.24  14,950 robot-steps/s  0:12:01 elapsed, 0:52:07 left

rich prints the finished bars once at the end, as it does for any file.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.progress import Progress, ProgressColumn, Task, TaskID

LINE_EVERY = 30.0
"""Seconds between two plain progress lines of one task when stderr is not a terminal."""


def _clock(seconds: float | None) -> str:
    s = int(seconds or 0.0)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _count(x: float | None) -> str:
    if x is None:
        return "?"
    return f"{int(x):,}" if float(x).is_integer() else f"{x:,.1f}"


def progress_line(task: Task) -> str:
    """The plain line of ``task``: what, how far, its ``info`` field, elapsed and left."""
    parts = [str(task.description), f"{_count(task.completed)}/{_count(task.total)}"]
    if task.fields.get("unit"):
        parts.append(str(task.fields["unit"]))
    if task.fields.get("info"):
        parts.append(str(task.fields["info"]))
    when = f"{_clock(task.elapsed)} elapsed"
    if task.time_remaining is not None:
        when += f", {_clock(task.time_remaining)} left"
    parts.append(when)
    return " ".join(parts)


class CliProgress(Progress):
    """rich's ``Progress``; on a console that is not a terminal it also logs plain lines."""

    def __init__(self, *columns: str | ProgressColumn, console: Console,
                 disable: bool = False, **kwargs: Any) -> None:
        super().__init__(*columns, console=console, disable=disable, **kwargs)
        self._log_lines = not disable and not console.is_terminal and not console.is_jupyter
        self._last_line: dict[TaskID, float] = {}

    def add_task(self, description: str, *args: Any, **kwargs: Any) -> TaskID:
        task_id = super().add_task(description, *args, **kwargs)
        self._last_line[task_id] = time.monotonic()
        return task_id

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        super().update(task_id, **kwargs)
        self._maybe_line(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._maybe_line(task_id)

    def _maybe_line(self, task_id: TaskID) -> None:
        if not self._log_lines:
            return
        now = time.monotonic()
        if now - self._last_line.get(task_id, now) < LINE_EVERY:
            return
        self._last_line[task_id] = now
        with self._lock:
            task = self._tasks[task_id]
        if task.finished:
            return  # rich prints the finished bar itself
        self.console.print(progress_line(task), markup=False, highlight=False,
                           soft_wrap=True)


class JobBars:
    """The ``progress`` hook a command hands a job (``ucmesl_cli.experiments.jobs``): its
    notes become unwrapped lines on ``console``, its groups of tasks :class:`CliProgress`
    bars. ``columns`` maps a group's name to its bars' columns, or to a function returning
    them (called for each group opened, so no two groups share column objects; ``"*"``: any
    other group; rich's own columns where neither is given). A context manager: leaving it
    closes a group a failed job left open."""

    def __init__(self, console: Console,
                 columns: dict[str, tuple[Any, ...] | Callable[[], tuple[Any, ...]]]
                 | None = None, *, disable: bool = False) -> None:
        self.console = console
        self.columns = columns or {}
        self.disable = disable
        self._progress: CliProgress | None = None
        self._tasks: dict[str, TaskID] = {}

    def __call__(self, event: Any) -> None:
        if event.kind == "note":
            self.console.print(event.text, soft_wrap=True, markup=False, highlight=False)
        elif event.kind == "open":
            self.close()
            columns = self.columns.get(event.task, self.columns.get("*", ()))
            if callable(columns):
                columns = columns()
            self._progress = CliProgress(*columns, console=self.console, disable=self.disable)
            self._progress.__enter__()
        elif event.kind == "start" and self._progress is not None:
            self._tasks[event.task] = self._progress.add_task(
                event.task, total=event.total, completed=event.completed,
                info=event.info or "", unit=event.unit)
        elif event.kind == "update" and self._progress is not None:
            fields: dict[str, Any] = {"completed": event.completed}
            if event.info is not None:
                fields["info"] = event.info
            if event.total is not None:
                fields["total"] = event.total
            self._progress.update(self._tasks[event.task], **fields)
        elif event.kind == "close":
            self.close()

    def close(self) -> None:
        """End the open group of bars, if any."""
        progress, self._progress, self._tasks = self._progress, None, {}
        if progress is not None:
            progress.__exit__(None, None, None)

    def __enter__(self) -> JobBars:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["LINE_EVERY", "CliProgress", "JobBars", "progress_line"]
