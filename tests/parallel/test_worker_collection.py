"""A worker frees a finished chunk's physics before it takes the next chunk.

A dropped :class:`BatchPhysics` is cyclic garbage (pymunk bodies and shapes hold cffi
handles to themselves; the collision callbacks tie the space to its owner), so only the
cyclic collector frees it. The automatic collector is switched off in these tests, which
makes "is it still alive" deterministic.
"""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from tests.sim.helpers import walled_room
from ucmesl_cli.config import RobotConfig
from ucmesl_cli.parallel.executors import ProcessExecutor, run_task
from ucmesl_cli.sim.physics import BatchPhysics

_LAST: list[weakref.ref] = []
"""Weak references to the spaces built by :func:`_drive` in this process."""


def _drive(episodes: int) -> int:
    """Build and step a physics batch of ``episodes`` rooms, keep only a weak reference."""
    ph = BatchPhysics([walled_room(start=(8.0, 5.0, 0.0)) for _ in range(episodes)],
                      robot=RobotConfig())
    hits = 0
    for k in range(40):  # into the wall: the collision callbacks run
        hits += int(ph.step(np.full(episodes, 0.5), np.zeros(episodes), 0.1 * k, 0.1).sum())
    _LAST.append(weakref.ref(ph.spaces[0]))
    return hits


def _worker_task(kind: str) -> bool | int:
    """``"build"``: automatic collection off, then a physics batch; ``"check"``: whether the
    last batch built in this worker is gone; ``"frozen"``: the objects this worker froze."""
    if kind == "build":
        gc.disable()
        return _drive(2)
    if kind == "frozen":
        return gc.get_freeze_count()
    return _LAST[-1]() is None


@pytest.fixture
def no_automatic_gc():
    was = gc.isenabled()
    gc.disable()
    yield
    if was:
        gc.enable()


def test_a_dropped_physics_batch_waits_for_the_cyclic_collector(no_automatic_gc):
    assert _drive(2) == 2
    space = _LAST[-1]
    assert space() is not None  # no reference count reaches zero: a cycle keeps it
    gc.collect()
    assert space() is None


def test_run_task_frees_the_chunks_physics(no_automatic_gc):
    assert run_task(_drive, 3) == 3
    assert _LAST[-1]() is None


def test_run_task_frees_it_when_the_chunk_fails(no_automatic_gc):
    def failing(n: int) -> None:
        _drive(n)
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        run_task(failing, 1)
    assert _LAST[-1]() is None


def test_a_process_worker_frees_the_previous_chunks_physics():
    # One worker runs both tasks, in order; its automatic collector is off after the first.
    with ProcessExecutor(1) as ex:
        hits, gone = ex.map(_worker_task, ["build", "check"])
    assert hits == 2
    assert gone is True


def test_run_task_in_this_process_freezes_nothing(no_automatic_gc):
    before = gc.get_freeze_count()
    assert run_task(_drive, 1) == 1
    assert gc.get_freeze_count() == before


def test_a_worker_freezes_its_heap_after_the_first_task_and_still_frees_later_chunks():
    # The first task sees nothing frozen; its survivors are frozen after it. A physics batch
    # built after that is still freed by the collection that follows its task.
    with ProcessExecutor(1) as ex:
        first, hits, gone, later = ex.map(_worker_task, ["frozen", "build", "check", "frozen"])
    assert first == 0
    assert later > 1000  # the imported modules at least
    assert hits == 2
    assert gone is True
