"""Where evaluation chunks run: in-process, a local process pool, or Ray.

Every backend maps one picklable function over a list of chunks and returns the results in
chunk order. The work is split into chunks the same way whatever the backend or worker
count, and every episode draws from random streams of its own, so all backends give the same
results.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import multiprocessing.context
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from multiprocessing.managers import SyncManager
from typing import Any

from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.machine import pinned_environment

BACKENDS = ("serial", "process", "ray")


class Executor:
    """Maps ``fn`` over chunks; subclasses decide where."""

    workers: int = 1

    def map(self, fn: Callable[[Any], Any], chunks: Sequence[Any]) -> list[Any]:
        """Results of ``fn(chunk)`` for every chunk, in order."""
        raise NotImplementedError

    def close(self) -> None:
        """Release workers."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialExecutor(Executor):
    """Runs every chunk in this process."""

    def map(self, fn: Callable[[Any], Any], chunks: Sequence[Any]) -> list[Any]:
        return [fn(c) for c in chunks]


WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
              "MKL_NUM_THREADS": "1"}
"""Environment every local worker process starts with: one process per core, so numba's and
the BLAS library's own threads would only fight over the same cores (a spinning BLAS pool
made the learned selector's p99 decision time 30-44 ms instead of ~4 ms, docs/performance.md). It has to be in place when the worker's
interpreter starts: the worker imports numba (through the parent's main module) before any
initializer runs, and numba refuses a changed thread count once its threads are running."""
WATCHDOG_PERIOD = 0.5
"""Seconds between a worker's checks that its parent is still alive."""


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    previous = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in previous.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _WorkerProcess(mp.context.SpawnProcess):
    """A spawned process whose interpreter starts with ``WORKER_ENV``."""

    def start(self) -> None:
        with _environment(WORKER_ENV):
            super().start()


class _WorkerContext(mp.context.SpawnContext):
    Process = _WorkerProcess


def _watch_parent(parent_pid: int, period: float) -> None:
    while True:
        if os.getppid() != parent_pid:  # re-parented: the parent is gone (even by kill -9)
            os._exit(1)
        time.sleep(period)


def exit_with_parent(parent_pid: int) -> None:
    """End this process within ``WATCHDOG_PERIOD`` seconds of ``parent_pid`` ceasing to be
    its parent (it died, even by ``kill -9``), from a daemon thread. Pass the pid the
    parent had when it started this process: if it died already, the process ends at once."""
    threading.Thread(target=_watch_parent, args=(parent_pid, WATCHDOG_PERIOD),
                     name="ucmesl-parent-watchdog", daemon=True).start()


def _init_worker() -> None:
    # Ctrl-C reaches the whole process group: the parent checkpoints and stops, so the
    # workers must not die mid-chunk.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker whose parent died would otherwise sit idle, holding its memory, for ever.
    parent = mp.parent_process()
    if parent is not None and parent.pid is not None:
        exit_with_parent(parent.pid)


def run_task(fn: Callable[[Any], Any], chunk: Any, freeze: bool = False) -> Any:
    """``fn(chunk)``, then a full garbage collection (and with ``freeze``, the first time,
    a ``gc.freeze``).

    The physics of a finished chunk is cyclic garbage (every pymunk ``Body`` and ``Shape``
    holds a cffi handle to itself, and the collision callbacks tie the ``Space`` to its
    :class:`~ucmesl_cli.sim.physics.BatchPhysics`), so only the cyclic collector frees the
    space, its C-side shapes and the worlds it references. A worker allocates too few
    containers for the oldest generation to be collected often (once in 8-12 ``quick``
    chunks), so without this it kept every finished chunk's physics until then and grew by
    2-11 MB per chunk (docs/performance.md, "Evolve worker growth"). Results are untouched:
    the collection runs after ``fn`` returns.

    A worker process (:func:`run_worker_task`) freezes what survives its first task
    (imported modules, compiled kernels, caches: a few hundred thousand objects) with
    ``gc.freeze``, so each later collection traverses only what was allocated since: a few
    milliseconds instead of tens to hundreds (docs/performance.md, ninth pass). A frozen
    object is never collected as cyclic garbage, so what that can hold back is bounded by
    the survivors of one task; the worlds a worker caches are freed by reference counting.
    """
    try:
        return fn(chunk)
    finally:
        gc.collect()
        if freeze and gc.get_freeze_count() == 0:  # the first task of this process
            gc.freeze()


def run_worker_task(fn: Callable[[Any], Any], chunk: Any) -> Any:
    """:func:`run_task` in a worker process (of the process pool or of Ray): it freezes its
    heap after its first task."""
    return run_task(fn, chunk, freeze=True)


def local_workers(workers: int = 0) -> int:
    """The number of local worker processes that ``workers`` asks for: 0 means every core."""
    return workers or os.cpu_count() or 1


def worker_context() -> mp.context.SpawnContext:
    """The multiprocessing context of the worker processes (spawned, with ``WORKER_ENV``)."""
    return _WorkerContext()


def worker_manager() -> SyncManager:
    """A started multiprocessing manager (e.g. for queues a :func:`worker_pool`'s tasks
    receive) whose server process is spawned as the workers are, is deaf to Ctrl-C and exits
    by itself within a second of its parent's death.

    ``multiprocessing.Manager()`` starts a server without that watchdog: after a ``kill -9``
    of its parent it stayed alive, and with it the resource tracker it holds open."""
    manager = SyncManager(ctx=_WorkerContext())
    manager.start(initializer=_init_worker)
    return manager


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` local processes as :class:`ProcessExecutor` runs them: spawned,
    started with ``WORKER_ENV``, deaf to Ctrl-C (the caller stops them) and gone within a
    second of their parent."""
    # The pool starts its processes lazily, on submit: the context makes each of them start
    # with WORKER_ENV whenever that happens.
    return ProcessPoolExecutor(workers, mp_context=_WorkerContext(), initializer=_init_worker)


class ProcessExecutor(Executor):
    """A pool of ``workers`` local processes (every core by default).

    Worker processes are spawned (no numba thread pool is forked), start with ``WORKER_ENV``
    and exit by themselves within a second of their parent's death.
    """

    def __init__(self, workers: int = 0) -> None:
        self.workers = local_workers(workers)
        self._pool: ProcessPoolExecutor | None = None

    def _ensure(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = worker_pool(self.workers)
        return self._pool

    def map(self, fn: Callable[[Any], Any], chunks: Sequence[Any]) -> list[Any]:
        if len(chunks) <= 1:
            return [fn(c) for c in chunks]
        return list(self._ensure().map(run_worker_task, [fn] * len(chunks), chunks))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


_RAY_REAPER = """
import os, signal, sys, time
driver, session = int(sys.argv[1]), sys.argv[2]
while os.getppid() == driver:
    time.sleep(0.5)
time.sleep(2.0)  # let Ray's own processes go first


def mentions(pid):
    try:
        if session in open(f"/proc/{pid}/cmdline", "rb").read().decode(errors="replace"):
            return True
        return any(session in os.readlink(f"/proc/{pid}/fd/{fd}")
                   for fd in os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return False


for sig in (signal.SIGTERM, signal.SIGKILL):
    pids = [int(p) for p in os.listdir("/proc") if p.isdigit() and int(p) != os.getpid()
            and mentions(int(p))]
    for pid in pids:
        try:
            os.kill(pid, sig)
        except OSError:
            pass
    if not pids:
        break
    time.sleep(2.0)
"""
"""Run beside a driver that started a local Ray instance: when the driver dies without
shutting Ray down (kill -9), it ends the processes of that instance that Ray leaves behind
(its dashboard and runtime-env agents), found by the session directory they hold open."""


def _start_ray_reaper(ray: Any) -> subprocess.Popen | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        session = ray._private.worker._global_node.get_session_dir_path()
    except AttributeError:  # pragma: no cover - a Ray without this private API
        return None
    return subprocess.Popen([sys.executable, "-c", _RAY_REAPER, str(os.getpid()), session],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


class RayExecutor(Executor):
    """The same chunks as Ray tasks; a local ``ray.init`` when no address is given.

    A local instance is shut down on :meth:`close`; on Linux a small reaper process also ends
    it if this process is killed before it can.
    """

    def __init__(self, workers: int = 0, address: str | None = None) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is a declared dependency
            raise UcmeslError(f"the ray backend needs ray installed: {exc}") from None
        self._ray = ray
        self._owns = False
        self._reaper: subprocess.Popen | None = None
        if not ray.is_initialized():
            env = {"NUMBA_NUM_THREADS": "1", **pinned_environment()}
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "runtime_env": {"env_vars": env}}
            if address:
                kwargs["address"] = address
            else:
                kwargs["num_cpus"] = local_workers(workers)
            try:
                ray.init(**kwargs)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise UcmeslError(f"cannot start or reach ray"
                                  f"{' at ' + address if address else ''}: {exc}") from None
            self._owns = True
            if not address:
                self._reaper = _start_ray_reaper(ray)
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._task: Any = None
        """``run_worker_task`` as a Ray remote function (made on first use)."""

    def map(self, fn: Callable[[Any], Any], chunks: Sequence[Any]) -> list[Any]:
        if self._task is None:
            self._task = self._ray.remote(num_cpus=1)(run_worker_task)
        return self._ray.get([self._task.remote(fn, c) for c in chunks])

    def close(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
            self._owns = False
        if self._reaper is not None:
            self._reaper.kill()
            self._reaper.wait()
            self._reaper = None


def make_executor(backend: str, workers: int = 0, address: str | None = None) -> Executor:
    """The executor for ``backend`` (serial, process or ray)."""
    if backend == "serial":
        return SerialExecutor()
    if backend == "process":
        return ProcessExecutor(workers)
    if backend == "ray":
        return RayExecutor(workers, address)
    raise UcmeslError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
