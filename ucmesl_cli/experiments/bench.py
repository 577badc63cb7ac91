"""Throughput benchmarks behind ``ucmesl bench``.

Every number comes from repeated runs in one process (medians), and ratios are taken between
runs made in the same invocation, so that a noisy shared machine affects both sides alike.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ucmesl_cli._version import __version__
from ucmesl_cli.config import Config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.parallel.executors import ProcessExecutor
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world

COMPONENTS = ("world", "physics", "lidar", "sensors")
ESTIMATION = ("slam", "occupancy", "semantic", "victims", "hazard_map", "features")


def median_seconds(fn: Callable[[], Any], calls: int) -> float:
    """Median wall time of ``calls`` calls of ``fn``, after one untimed warm-up call."""
    fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times))


def _random_actions(rng: np.random.Generator, n: int, cfg: Config) -> np.ndarray:
    """Uniform random policy actions (the pilot policy of App. A.1)."""
    v = rng.uniform(0.0, cfg.robot.v_max, n)
    w = rng.uniform(-cfg.robot.omega_max, cfg.robot.omega_max, n)
    return np.stack([v, w], axis=1)


def make_sim(cfg: Config, family: str, batch: int, *, level: str, seed: int,
             lidar_backend: str = "kernel") -> BatchSim:
    """A BatchSim over ``batch`` freshly generated worlds of ``family``."""
    worlds = [generate_world(family, seed * 100_003 + i, cfg) for i in range(batch)]
    return BatchSim(cfg, worlds, sensing=Sensing.for_level(cfg, worlds, level), seed=seed,
                    lidar_backend=lidar_backend)


def _no_early_termination(cfg: Config) -> Config:
    """Throughput is measured with every robot running for the whole benchmark."""
    ep = dataclasses.replace(cfg.episode, t_max=1e9, collision_window=-1.0, stuck_time=1e9,
                             hazard_budget=float("inf"))
    robot = dataclasses.replace(cfg.robot, battery_capacity=float("inf"))
    return dataclasses.replace(cfg, episode=ep, robot=robot)


def _run_sim(cfg: Config, family: str, batch: int, steps: int, level: str, seed: int,
             lidar_backend: str, full: bool = False) -> dict[str, Any]:
    """Time ``steps`` steps of one BatchSim (after a warm-up that compiles the kernels).

    With ``full`` the robot's onboard estimation (SLAM, maps, o_t and g_t) runs too.
    """
    cfg = _no_early_termination(cfg)
    sim = make_sim(cfg, family, batch, level=level, seed=seed, lidar_backend=lidar_backend)
    robot = None
    if full:
        from ucmesl_cli.estimation.onboard import OnboardEstimator, episode_specs

        robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=seed)
    rng = np.random.default_rng(seed)
    active = np.ones(batch, dtype=bool)

    def one_step(frame):
        if robot is not None:
            robot.features(frame)
        frame = sim.step(_random_actions(rng, batch, cfg))
        if robot is not None:
            robot.update(frame, active)
        return frame

    frame = sim.reset()
    for _ in range(max(3, cfg.maps.infogain_every)):
        frame = one_step(frame)
    timers = [sim.timings] + ([robot.timings] if robot is not None else [])
    for timer in timers:
        for k in timer:
            timer[k] = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        frame = one_step(frame)
    wall = time.perf_counter() - t0
    timings = {k: v for timer in timers for k, v in timer.items()}
    return {"wall": wall, "timings": timings, "robot_steps": batch * steps}


def _worker(args: tuple) -> dict[str, Any]:
    cfg_json, family, batch, steps, level, seed, backend, full = args
    from ucmesl_cli.config import config_from_json

    return _run_sim(config_from_json(cfg_json), family, batch, steps, level, seed, backend,
                    full)


def bench_sim(cfg: Config, *, family: str, batch: int, steps: int, level: str = "low",
              repeats: int = 3, workers: int = 1, reference: str | None = None,
              seed: int = 0, full: bool = False) -> dict[str, Any]:
    """Robot-steps per second of world + physics + sensors (issue "Foundation").

    Args:
        cfg: resolved config.
        family: environment family.
        batch: episodes in lockstep (split over ``workers`` processes when > 1).
        steps: control steps per repeat.
        level: degradation level.
        repeats: timed repeats; the median is reported.
        workers: processes, each simulating ``batch / workers`` episodes at the same time.
        reference: ``"pymunk-rays"`` to also time the same work with pymunk segment queries.
        seed: world and sensor seed.
        full: also run the onboard estimation (SLAM, maps, features) every step.

    Returns:
        A JSON-ready dict: ``robot_steps_per_s`` (median), per-repeat values, the per-component
        breakdown (seconds per batch step and fraction), and with a reference its speed and
        the ratio measured in this run.
    """
    def one_round(backend: str) -> list[dict[str, Any]]:
        runs = []
        for r in range(repeats):
            if workers <= 1:
                runs.append(_run_sim(cfg, family, batch, steps, level, seed + r, backend,
                                     full))
            else:
                per = [batch // workers + (1 if i < batch % workers else 0)
                       for i in range(workers)]
                jobs = [(cfg.to_json(), family, p, steps, level, seed + r + 7919 * i, backend,
                         full) for i, p in enumerate(per)]
                with ProcessExecutor(workers) as pool:
                    parts = pool.map(_worker, jobs)
                # The slowest worker bounds the batch: each steps its share in lockstep.
                wall = max(p["wall"] for p in parts)
                timings = {k: max(p["timings"][k] for p in parts) for k in parts[0]["timings"]}
                runs.append({"wall": wall, "timings": timings, "robot_steps": batch * steps})
        return runs

    def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
        rates = [r["robot_steps"] / r["wall"] for r in runs]
        med = statistics.median(rates)
        per_step = {k: statistics.median(r["timings"][k] / steps for r in runs)
                    for k in runs[0]["timings"]}
        walls = statistics.median(r["wall"] / steps for r in runs)
        per_step["other"] = max(0.0, walls - sum(per_step.values()))
        return {
            "robot_steps_per_s": med,
            "robot_steps_per_s_runs": rates,
            "seconds_per_batch_step": walls,
            "breakdown_s_per_step": per_step,
            "breakdown_fraction": {k: v / walls for k, v in per_step.items()},
        }

    out: dict[str, Any] = {
        "benchmark": "sim-full" if full else "sim",
        "early_termination": "disabled (every robot runs every step)",
        "family": family,
        "batch": batch,
        "steps": steps,
        "repeats": repeats,
        "workers": workers,
        "degradation": level,
        "lidar_rays": cfg.lidar.n_rays,
        "numba_threads": _numba_threads() if workers <= 1 else 1,
        "ucmesl_version": __version__,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }
    out.update(summarise(one_round("kernel")))
    if reference is not None:
        if reference != "pymunk-rays":
            raise ValueError(f"unknown reference {reference!r}; the only one is 'pymunk-rays'")
        ref = summarise(one_round("pymunk"))
        out["reference"] = {"name": reference, **ref}
        out["speedup_vs_reference"] = out["robot_steps_per_s"] / ref["robot_steps_per_s"]
        out["lidar_speedup_vs_reference"] = (ref["breakdown_s_per_step"]["lidar"]
                                             / max(out["breakdown_s_per_step"]["lidar"], 1e-12))
    return out


def _numba_threads() -> int:
    import numba

    return int(numba.get_num_threads())


def evolution_budget(cfg: Config) -> int:
    """Robot-steps of ``cfg``'s whole evolution with full-length episodes (an upper bound):
    every iteration's offspring and re-evaluated elites, each on ``episodes_per_eval``
    episodes of the skill-episode length (``map_elites.episode_t_max`` where set)."""
    from ucmesl_cli.qd.evaluator import skill_episode_config

    me = cfg.map_elites
    return (me.iterations * (cfg.neat.population + me.reevaluations) * me.episodes_per_eval
            * skill_episode_config(cfg).steps_per_episode)


def bench_evolve(cfg: Config, *, iters: int, workers: int = 0, backend: str = "process",
                 seed: int = 0, forward_calls: int = 200) -> dict[str, Any]:
    """Seconds per MAP-Elites iteration, robot-steps/s, and the NEAT forward pass alone.

    The first iteration (worker start-up, compilation) is run and timed apart; the medians
    are over the ``iters`` iterations after it. Budget projections assume full-length
    episodes and throughput proportional to the number of cores.
    """
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.qd.evaluator import GenomeEvaluator
    from ucmesl_cli.qd.map_elites import MapElites
    from ucmesl_cli.skills.network import NetworkBatch

    ranges = descriptor_ranges(cfg.descriptor)
    per_iter, rates = [], []
    with make_executor(backend, workers) as executor:
        loop = MapElites(cfg, GenomeEvaluator(cfg, seed=seed, ranges=ranges,
                                              executor=executor), n_in=OBS_DIM, seed=seed)
        t0 = time.perf_counter()
        loop.step()
        warmup = time.perf_counter() - t0
        for _ in range(iters):
            steps0, t0 = loop.state.robot_steps, time.perf_counter()
            loop.step()
            dt = time.perf_counter() - t0
            per_iter.append(dt)
            rates.append((loop.state.robot_steps - steps0) / dt)
        n_workers = executor.workers
        genomes = loop.state.population[:64]

    net = NetworkBatch.from_genomes(genomes, v_max=cfg.robot.v_max,
                                    omega_max=cfg.robot.omega_max)
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (64, OBS_DIM))
    idx = np.arange(64) % len(genomes)
    fwd = 64 / median_seconds(lambda: net.forward(obs, idx), forward_calls)

    rate = statistics.median(rates)
    cores = os.cpu_count() or 1

    from ucmesl_cli.config import load_config

    projections = {}
    for name in ("quick", "lab", "paper"):
        steps = evolution_budget(load_config(name))
        projections[name] = {
            "robot_steps": steps,
            "hours_here": steps / rate / 3600,
            "hours_32_cores": steps / (rate * 32 / max(n_workers, 1)) / 3600,
        }
    return {
        "benchmark": "evolve",
        "preset": cfg.preset,
        "iterations_timed": iters,
        "backend": backend,
        "workers": n_workers,
        "cpu_count": cores,
        "warmup_iteration_s": warmup,
        "seconds_per_iteration": statistics.median(per_iter),
        "seconds_per_iteration_runs": per_iter,
        "robot_steps_per_s": rate,
        "robot_steps_per_s_runs": rates,
        "forward_genome_steps_per_s": fwd,
        "forward_rows": 64,
        "projection_full_length_episodes": projections,
        "ucmesl_version": __version__,
    }


# ----------------------------------------------------------------------- runtime latency

PAPER_SELECTOR_MS = 0.5
"""Sec. 7.11: skill selection from g_t "requires < 0.5 ms"."""
PAPER_SKILL_MS = 1.2
"""Sec. 7.11: a NEAT skill forward pass "requires ~1.2 ms per timestep"."""
GENERATED_ELITES = 460
"""Elites of the generated archive: the paper's K ~ 460 filled cells (Sec. 5.4.3)."""


def latency_ms(fn: Callable[[int], Any], calls: int, warmup: int) -> dict[str, float]:
    """Median and 99th percentile of ``calls`` timed calls ``fn(i)``, in ms, after
    ``warmup`` untimed ones (compilation, caches)."""
    for i in range(warmup):
        fn(i)
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn(i)
        times[i] = time.perf_counter_ns() - t0
    return {"median": float(np.median(times) / 1e6), "p99": float(np.percentile(times, 99) / 1e6),
            "calls": int(calls)}


def generated_library(cfg: Config, k: int = GENERATED_ELITES, seed: int = 0) -> Any:
    """A :class:`~ucmesl_cli.selectors.rule.SkillLibrary` of ``k`` random genomes of
    realistic size: fully connected o_t -> (v, omega) starts ((OBS_DIM + 1) x 2 = 266
    genes, as many as the quick archive's elites carry on average; Sec. 7.5 reports 118.7)
    with random weights, in distinct random cells."""
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.selectors.rule import SkillLibrary
    from ucmesl_cli.skills.innovation import InnovationTracker
    from ucmesl_cli.skills.variation import minimal_genome

    rng = np.random.default_rng(seed)
    tracker = InnovationTracker(OBS_DIM, 2)
    grid = np.asarray(cfg.descriptor.grid)
    k = min(int(k), int(np.prod(grid)))
    flat = rng.choice(int(np.prod(grid)), size=k, replace=False)
    cells = np.stack(np.unravel_index(flat, grid), axis=1)
    return SkillLibrary(cells=cells, descriptors=(cells + rng.uniform(0, 1, (k, 3))) / grid,
                        quality=rng.normal(0, 1, k),
                        metrics={"S_energy": rng.uniform(0.05, 0.5, k)}, grid=tuple(grid),
                        genomes=[minimal_genome(OBS_DIM, 2, tracker, rng, 1.0)
                                 for _ in range(k)])


def _random_selector_weights(k: int, hidden: tuple[int, ...], rng: np.random.Generator) -> Any:
    from ucmesl_cli.layout import G_DIM
    from ucmesl_cli.selectors.learned import SelectorWeights

    sizes = (G_DIM, *hidden, k)
    return SelectorWeights([(rng.normal(0, 1 / np.sqrt(a), (b, a)), np.zeros(b))
                            for a, b in zip(sizes[:-1], sizes[1:], strict=True)])


def bench_runtime(cfg: Config, *, archive: str | os.PathLike | None = None, batches: tuple[int, ...] | None = None,
                  calls: int = 2000, warmup: int = 200, seed: int = 0) -> dict[str, Any]:
    """Per-step latency of what Alg. 2 runs on every control step (Sec. 7.11).

    (a) the selector decision, ``selector.select(g_t, current)`` as
    :class:`~ucmesl_cli.selectors.switching.SwitchingController` calls it, for the rule
    selector and the learned selector; (b) the skill forward pass, the compiled
    ``NetworkBatch.forward`` over every elite of the archive (each robot on its own skill).
    Each at batch 1 (one robot) and at ``batches`` (default: ``cfg.compute.batch``), numba
    on one thread as in the worker processes. Inputs cycle through a pool of random g_t,
    skills and o_t so that every rule path is taken.

    Args:
        cfg: resolved config (selector thresholds, speed limits).
        archive: an archive file (None: a generated archive of ``GENERATED_ELITES`` random
            genomes, :func:`generated_library`); its trained selector, if it has a fitting
            one, gives the learned selector's weights (else random ones of the same shape).
        batches: robots per call besides 1.
        calls: timed calls per measurement.
        warmup: untimed calls before them.
        seed: seed of the inputs (and of the generated archive).
    """
    from ucmesl_cli.layout import G_DIM, OBS_DIM
    from ucmesl_cli.parallel.threads import restore_threads, single_threaded
    from ucmesl_cli.selectors.learned import LearnedSelector, SelectorWeights
    from ucmesl_cli.selectors.rule import RuleSelector, SkillLibrary
    from ucmesl_cli.skills.network import NetworkBatch

    rng = np.random.default_rng(seed)
    learned_source = "random weights"
    weights = None
    if archive is None:
        library = generated_library(cfg, seed=seed)
        source = (f"generated: {len(library)} random genomes of "
                  f"{len(library.genomes[0].conns)} connections")
    else:
        from ucmesl_cli.storage.archive_file import load_archive
        from ucmesl_cli.storage.selector_file import (
            StaleSelectorError,
            load_selector,
            read_selector,
        )

        data = load_archive(archive)
        if not len(data):
            raise UcmeslError(f"{archive}: the archive holds no elites")
        library = SkillLibrary.from_elites(data.elites(), data.grid)
        source = str(archive)
        if read_selector(archive) is not None:
            try:
                model = load_selector(archive, data)
            except StaleSelectorError:  # timed with random weights of the same shape
                model = None
            if model is not None:
                weights = SelectorWeights.from_named(model.weights, tuple(model.hidden))
                learned_source = "the archive's trained selector"
    if weights is None:
        weights = _random_selector_weights(len(library), tuple(cfg.selector.hidden), rng)
    selectors = {"rule": RuleSelector(cfg.selector, library),
                 "learned": LearnedSelector(cfg.selector, library, weights)}
    net = NetworkBatch.from_genomes(library.genomes, v_max=cfg.robot.v_max,
                                    omega_max=cfg.robot.omega_max)
    sizes = tuple(dict.fromkeys((1, *(batches or (cfg.compute.batch,)))))
    pool = 64
    threads = single_threaded()
    per_batch = []
    try:
        for b in sizes:
            gs = rng.uniform(0, 1, (pool, b, G_DIM))
            cur = rng.integers(0, len(library), (pool, b))
            obs = rng.uniform(-1, 1, (pool, b, OBS_DIM))
            entry: dict[str, Any] = {"batch": int(b), "selector_ms": {}}
            for name, sel in selectors.items():
                sel.reset(b)
                entry["selector_ms"][name] = latency_ms(
                    lambda i, s=sel, g=gs, k=cur: s.select(g[i % pool], k[i % pool]),
                    calls, warmup)
            entry["skill_ms"] = latency_ms(
                lambda i, o=obs, k=cur: net.forward(o[i % pool], k[i % pool]), calls, warmup)
            per_batch.append(entry)
    finally:
        restore_threads(threads)
    one = per_batch[0]
    return {
        "benchmark": "runtime",
        "selector_ms": {"median": one["selector_ms"]["learned"]["median"],
                        "p99": one["selector_ms"]["learned"]["p99"],
                        "rule": one["selector_ms"]["rule"],
                        "learned": one["selector_ms"]["learned"]},
        "skill_ms": {"median": one["skill_ms"]["median"], "p99": one["skill_ms"]["p99"]},
        "batches": per_batch,
        "paper_ms": {"selector": PAPER_SELECTOR_MS, "skill": PAPER_SKILL_MS},
        "archive": source,
        "learned_weights": learned_source,
        "elites": len(library),
        "connections_mean": float(np.mean([len(g.conns) for g in library.genomes])),
        "calls": int(calls),
        "warmup": int(warmup),
        "cpu": platform.processor() or platform.machine(),
        "blas_threads": _blas_threads(),
        "ucmesl_version": __version__,
    }


def _blas_threads() -> int | None:
    """Threads of numpy's BLAS in this process (the learned selector's matrix products)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - installed with scipy and pyribs
        return None
    counts = [i["num_threads"] for i in threadpool_info() if i.get("user_api") == "blas"]
    return max(counts) if counts else None


# ------------------------------------------------------------------------------ memory

MEMORY_BATCHES = (8, 32)
"""Episodes in flight of the two runs whose peak RSS difference gives the per-episode cost."""


def _peak_rss_mb() -> float:
    """Peak resident set size of this process image so far, in MB.

    Linux's ``VmHWM`` starts afresh at ``exec``; ``ru_maxrss`` does not (a child started by
    a large parent reports at least the parent's size), so it is only the fallback.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    import resource  # pragma: no cover

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # pragma: no cover


def _memory_child(cfg_json: str, family: str, batch: int, steps: int, level: str,
                  seed: int) -> dict[str, float]:
    """Peak RSS of one full-pipeline Mission of ``batch`` episodes (run in a fresh process).

    The mission is the product's: simulator, safety layer, SLAM, maps, o_t / g_t, under the
    random pilot policy, early terminations off so that every episode stays in flight.
    """
    from ucmesl_cli.config import config_from_json
    from ucmesl_cli.mission.mission import Mission

    cfg = _no_early_termination(config_from_json(cfg_json))
    imports = _peak_rss_mb()
    worlds = [generate_world(family, seed * 100_003 + i, cfg) for i in range(batch)]
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, level), seed=seed)
    rng = np.random.default_rng(seed)
    mission.reset()
    for _ in range(steps):
        mission.step(_random_actions(rng, batch, cfg))
    return {"imports_mb": imports, "peak_mb": _peak_rss_mb()}


_MEMORY_SCRIPT = """
import json, sys
from ucmesl_cli.parallel.executors import exit_with_parent
exit_with_parent(int(sys.argv[1]))  # a killed bench memory leaves no run behind
from ucmesl_cli.experiments.bench import _memory_child
args = json.load(sys.stdin)
print(json.dumps(_memory_child(**args)))
"""


def _run_memory_child(cfg: Config, family: str, batch: int, steps: int, level: str,
                      seed: int) -> dict[str, float]:
    import json
    import subprocess
    import sys

    from ucmesl_cli.parallel.executors import WORKER_ENV

    args = {"cfg_json": cfg.to_json(), "family": family, "batch": batch, "steps": steps,
            "level": level, "seed": seed}
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(os.getpid())],
                          input=json.dumps(args),
                          capture_output=True, text=True, env={**os.environ, **WORKER_ENV},
                          check=False)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise UcmeslError(f"memory run ({family}, B={batch}) failed: {last}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_memory(cfg: Config, *, families: tuple[str, ...],
                 batches: tuple[int, int] = MEMORY_BATCHES, steps: int = 100,
                 level: str = "low", seed: int = 0) -> dict[str, Any]:
    """Peak resident memory per episode in flight, per family.

    Each (family, batch) runs in a fresh interpreter (one numba and BLAS thread, as a
    worker), after an untimed short run that leaves every kernel in numba's cache, so every
    peak includes the imported stack and the loaded kernels but no compilation; the slope
    between the two batches is what one more episode in flight costs.

    Returns:
        A JSON-ready dict; per family the peak RSS of each batch in MB, ``per_episode_mb``
        (the slope) and ``fixed_mb`` (the peak extrapolated to no episode).
    """
    lo, hi = (int(b) for b in batches)
    if not 0 < lo < hi:
        raise UcmeslError(f"memory batches must be two increasing positive sizes, got {batches}")
    out: dict[str, Any] = {"benchmark": "memory", "batches": [lo, hi], "steps": steps,
                           "degradation": level, "controller": "random pilot policy",
                           "early_termination": "disabled (every episode stays in flight)",
                           "numba_threads": 1, "families": {},
                           "ucmesl_version": __version__, "python": platform.python_version()}
    for family in families:
        # A first, short run fills numba's on-disk cache: a kernel compiled in a measured run
        # would add the compiler's memory to that run's peak only.
        _run_memory_child(cfg, family, lo, min(steps, 3), level, seed)
        runs = {b: _run_memory_child(cfg, family, b, steps, level, seed) for b in (lo, hi)}
        slope = (runs[hi]["peak_mb"] - runs[lo]["peak_mb"]) / (hi - lo)
        out["families"][family] = {
            "peak_mb": {str(b): runs[b]["peak_mb"] for b in (lo, hi)},
            "imports_mb": runs[lo]["imports_mb"],
            "per_episode_mb": slope,
            "fixed_mb": runs[lo]["peak_mb"] - slope * lo,
        }
    return out
