"""Resident memory of evolve's worker processes, iteration by iteration.

Runs MAP-Elites (Alg. 1) the way ``ucmesl evolve`` does, on the process backend, with the
App. A.1 descriptor ranges (no pilot), and after every iteration prints the resident set of
each worker process (``/proc/<pid>/statm``, read by the parent once the iteration's results
are back) and its peak (``VmHWM``). The chunks go through the product's executor and
``run_chunk``; a thin wrapper around ``run_chunk`` in the worker only measures (``end``: the
worker's resident set as the chunk returned; ``malloc``: the bytes the C allocator has handed
out and not got back, ``mallinfo2``; ``gen-2 gc``: the worker's full collections so far).

Options for finding what a worker keeps:

* ``--collect``: ``gc.collect()`` after each chunk, inside the measured wrapper; prints what
  it freed and its time (the collection the worker then runs, ``run_worker_task``'s, finds
  nothing left; from its second chunk on a worker collects with its heap frozen).
* ``--trim``: ``malloc_trim(0)`` after each chunk (after the ``--collect`` collection): what
  the C allocator kept of freed memory goes back to the system.
* ``--types``: live objects of a few types (pymunk spaces, bodies and shapes, worlds,
  missions, physics batches) after each chunk.
* ``--trace N``: ``tracemalloc`` in the workers; the N allocation sites that grew most since
  the previous chunk of that worker.
* ``--world-cache K``: the workers' world cache size (``_WORLD_CACHE``; 0 regenerates every
  world).

Usage::

    PYTHONPATH=. python benchmarks/worker_memory.py --iters 12 --workers 2
    PYTHONPATH=. python benchmarks/worker_memory.py --iters 12 --world-cache 0 --types
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

PAGE = os.sysconf("SC_PAGE_SIZE")
_STATE: dict[str, Any] = {}
"""Per worker: its chunk count, last tracemalloc snapshot."""


def rss_mb(pid: int | str = "self") -> float:
    """Resident set of process ``pid`` in MB."""
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def peak_mb(pid: int | str = "self") -> float:
    """Peak resident set (``VmHWM``) of process ``pid`` in MB."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _libc() -> Any:
    import ctypes

    return ctypes.CDLL("libc.so.6")


def malloc_in_use_mb() -> float:
    """Bytes the C allocator has handed out and not got back (``mallinfo2``), in MB."""
    import ctypes

    class Mallinfo2(ctypes.Structure):
        _fields_ = [(k, ctypes.c_size_t) for k in (
            "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
            "fordblks", "keepcost")]

    fn = _libc().mallinfo2
    fn.restype = Mallinfo2
    info = fn()
    return (info.uordblks + info.hblkhd) / 2**20


def live_types() -> dict[str, int]:
    """Counts of a few object types the cyclic collector tracks."""
    import pymunk

    from ucmesl_cli.mission.mission import Mission
    from ucmesl_cli.sim.physics import BatchPhysics
    from ucmesl_cli.sim.world import World

    kinds: dict[str, type] = {"Space": pymunk.Space, "Body": pymunk.Body,
                              "Shape": pymunk.Shape, "World": World, "Mission": Mission,
                              "BatchPhysics": BatchPhysics}
    out = dict.fromkeys(kinds, 0)
    for o in gc.get_objects():
        for k, t in kinds.items():
            if isinstance(o, t):
                out[k] += 1
    return out


def probe(job: tuple[dict[str, Any], Any]) -> dict[str, Any]:
    """``run_chunk(chunk)`` plus this worker's measurements under ``"probe"``."""
    import ucmesl_cli.mission.runner as ev

    opts, chunk = job
    if not _STATE:
        if opts["world_cache"] is not None:
            ev._WORLD_CACHE = opts["world_cache"]
        if opts["trace"]:
            import tracemalloc

            tracemalloc.start(opts["depth"])
        _STATE["chunks"] = 0
    out = ev.run_chunk(chunk)
    _STATE["chunks"] += 1
    info: dict[str, Any] = {"pid": os.getpid(), "chunks": _STATE["chunks"],
                            "gc_count": gc.get_count(),
                            "full_collections": gc.get_stats()[2]["collections"]}
    if opts["collect"]:
        t0 = time.perf_counter()
        info["collected"] = gc.collect()
        info["collect_s"] = round(time.perf_counter() - t0, 4)
    if opts["trim"]:
        _libc().malloc_trim(0)
    info["malloc_MB"] = round(malloc_in_use_mb(), 1)
    if opts["types"]:
        info["types"] = live_types()
    if opts["trace"]:
        import tracemalloc

        snap = tracemalloc.take_snapshot().filter_traces(
            (tracemalloc.Filter(False, tracemalloc.__file__),))
        prev = _STATE.get("snap")
        if prev is not None:
            top = snap.compare_to(prev, "traceback")[: opts["trace"]]
            info["grew"] = [{"KiB": round(s.size_diff / 1024, 1), "count": s.count_diff,
                             "where": [f"{fr.filename.rsplit('site-packages/', 1)[-1]}:"
                                       f"{fr.lineno}" for fr in s.traceback][-opts["depth"]:]}
                            for s in top]
        _STATE["snap"] = snap
        info["traced_MB"] = round(tracemalloc.get_traced_memory()[0] / 2**20, 2)
    info["rss_MB"] = round(rss_mb(), 1)
    out["probe"] = info
    return out


class ProbingExecutor:
    """A process executor whose workers run :func:`probe` instead of the mapped function."""

    def __init__(self, workers: int, opts: dict[str, Any]) -> None:
        from ucmesl_cli.parallel.executors import ProcessExecutor

        self.inner = ProcessExecutor(workers)
        self.workers = self.inner.workers
        self.opts = opts
        self.reports: list[dict[str, Any]] = []

    def map(self, fn: Callable[[Any], Any], chunks: Sequence[Any]) -> list[Any]:
        from ucmesl_cli.mission.runner import run_chunk

        assert fn is run_chunk
        jobs = [(self.opts, c) for c in chunks]
        assert len(jobs) > 1, "a single chunk would run in this process"
        res = self.inner.map(probe, jobs)
        self.reports = [r.pop("probe") for r in res]
        return res

    def close(self) -> None:
        self.inner.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--iters", type=int, default=12)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world-cache", type=int, default=None)
    ap.add_argument("--collect", action="store_true")
    ap.add_argument("--trim", action="store_true")
    ap.add_argument("--types", action="store_true")
    ap.add_argument("--trace", type=int, default=0)
    ap.add_argument("--depth", type=int, default=6, help="tracemalloc frames kept")
    ap.add_argument("--json", default=None, help="write every report to this file")
    args = ap.parse_args()

    import dataclasses

    from ucmesl_cli.config import load_config
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.qd.evaluator import GenomeEvaluator
    from ucmesl_cli.qd.map_elites import MapElites

    cfg = dataclasses.replace(load_config(args.preset), seed=args.seed)
    opts = {"world_cache": args.world_cache, "collect": args.collect, "trim": args.trim,
            "types": args.types,
            "trace": args.trace, "depth": args.depth}
    executor = ProbingExecutor(args.workers, opts)
    rows: list[dict[str, Any]] = []
    try:
        evaluator = GenomeEvaluator(cfg, seed=args.seed,
                                    ranges=descriptor_ranges(cfg.descriptor), executor=executor)
        loop = MapElites(cfg, evaluator, n_in=OBS_DIM, seed=args.seed)
        t0 = time.perf_counter()
        for it in range(1, args.iters + 1):
            loop.step()
            reports = sorted(executor.reports, key=lambda r: r["pid"])
            for r in reports:
                r["after_MB"], r["peak_MB"] = rss_mb(r["pid"]), peak_mb(r["pid"])
            rows.append({"iteration": it, "workers": reports})
            cells = "  ".join(f"pid {r['pid']} chunk {r['chunks']} {r['after_MB']:.1f} MB "
                              f"(end {r['rss_MB']:.1f}, peak {r['peak_MB']:.1f}, "
                              f"malloc {r['malloc_MB']:.1f}, "
                              f"gen-2 gc {r['full_collections']})"
                              + (f" (gc freed {r['collected']} in {r['collect_s']} s)"
                                 if "collected" in r else "") for r in reports)
            print(f"iter {it:3d}  {time.perf_counter() - t0:7.1f} s  main "
                  f"{rss_mb():.1f} MB  {cells}", flush=True)
            for r in reports:
                if "types" in r:
                    print(f"    {r['pid']} types {r['types']}  gc_count {r['gc_count']}",
                          flush=True)
                if "traced_MB" in r:
                    print(f"    {r['pid']} traced {r['traced_MB']} MB", flush=True)
                for g in r.get("grew", []):
                    print(f"      +{g['KiB']:9.1f} KiB {g['count']:+6d}  "
                          f"{' <- '.join(reversed(g['where']))}", flush=True)
    finally:
        executor.close()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
