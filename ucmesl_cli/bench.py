"""Throughput benchmarks behind ``ucmesl bench``.

Every number comes from repeated runs in one process (medians), and ratios are taken between
runs made in the same invocation, so that a noisy shared machine affects both sides alike.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from ucmesl_cli import __version__
from ucmesl_cli.config import Config
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world

COMPONENTS = ("world", "physics", "lidar", "sensors")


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


def _run_sim(cfg: Config, family: str, batch: int, steps: int, level: str, seed: int,
             lidar_backend: str, step_hook: Callable[[BatchSim], Any] | None = None,
             ) -> dict[str, Any]:
    """Time ``steps`` steps of one BatchSim (after a warm-up that compiles the kernels)."""
    sim = make_sim(cfg, family, batch, level=level, seed=seed, lidar_backend=lidar_backend)
    rng = np.random.default_rng(seed)
    sim.reset()
    for _ in range(3):
        sim.step(_random_actions(rng, batch, cfg))
    for k in sim.timings:
        sim.timings[k] = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(_random_actions(rng, batch, cfg))
        if step_hook is not None:
            step_hook(sim)
    wall = time.perf_counter() - t0
    return {"wall": wall, "timings": dict(sim.timings), "robot_steps": batch * steps}


def _worker(args: tuple) -> dict[str, Any]:
    cfg_json, family, batch, steps, level, seed, backend = args
    from ucmesl_cli.config import config_from_json

    return _run_sim(config_from_json(cfg_json), family, batch, steps, level, seed, backend)


def bench_sim(cfg: Config, *, family: str, batch: int, steps: int, level: str = "low",
              repeats: int = 3, workers: int = 1, reference: str | None = None,
              seed: int = 0) -> dict[str, Any]:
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

    Returns:
        A JSON-ready dict: ``robot_steps_per_s`` (median), per-repeat values, the per-component
        breakdown (seconds per batch step and fraction), and with a reference its speed and
        the ratio measured in this run.
    """
    def one_round(backend: str) -> list[dict[str, Any]]:
        runs = []
        for r in range(repeats):
            if workers <= 1:
                runs.append(_run_sim(cfg, family, batch, steps, level, seed + r, backend))
            else:
                per = [batch // workers + (1 if i < batch % workers else 0)
                       for i in range(workers)]
                jobs = [(cfg.to_json(), family, p, steps, level, seed + r + 7919 * i, backend)
                        for i, p in enumerate(per)]
                t0 = time.perf_counter()
                with ProcessPoolExecutor(workers) as pool:
                    parts = list(pool.map(_worker, jobs))
                # Throughput of the slowest worker bounds the batch (lockstep per worker).
                wall = max(p["wall"] for p in parts)
                del t0
                timings = {k: max(p["timings"][k] for p in parts) for k in COMPONENTS}
                runs.append({"wall": wall, "timings": timings, "robot_steps": batch * steps})
        return runs

    def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
        rates = [r["robot_steps"] / r["wall"] for r in runs]
        med = statistics.median(rates)
        per_step = {k: statistics.median(r["timings"][k] / steps for r in runs)
                    for k in COMPONENTS}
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
        "benchmark": "sim",
        "family": family,
        "batch": batch,
        "steps": steps,
        "repeats": repeats,
        "workers": workers,
        "degradation": level,
        "lidar_rays": cfg.lidar.n_rays,
        "numba_threads": _numba_threads(),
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
