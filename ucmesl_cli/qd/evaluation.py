"""Evaluating genomes (and pilot random policies) on batches of rescue episodes.

Work is cut into chunks of at most ``compute.batch`` episodes, in a fixed order that does not
depend on the backend or the number of workers, and each chunk seeds its own draws from
(run seed, iteration, chunk index). Serial, process and Ray backends therefore give the same
numbers. Chunks carry scenario *seeds*, not worlds: a worker regenerates (and caches) the
worlds, which is cheaper than shipping them.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.parallel.executors import Executor
from ucmesl_cli.qd.descriptors import descriptor_ranges
from ucmesl_cli.qd.map_elites import METRIC_NAMES, Evaluation
from ucmesl_cli.runtime.episode import random_policy, run_episodes
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.lidar_noise import sample_training_sensing
from ucmesl_cli.sim.world import World
from ucmesl_cli.skills.genome import Genome
from ucmesl_cli.skills.network import NetworkBatch

SEED_SPAN = 1_000_000_000
"""Width of each disjoint scenario-seed range (App. A.6: training, selector, evaluation)."""
PILOT_STREAM = 0xA1A1A1
"""Iteration slot of the pilot episodes' chunk seeds (never an evolution iteration)."""
_SENSING_KEYS = ("dropout", "noise", "max_range", "fp_scale", "outage_rate")
_EPISODE_KEYS = ("rho", "eta", "kappa", "rho_norm", "eta_norm", "kappa_norm", "Q", "S_victim",
                 "S_coverage", "S_energy", "S_collision", "victims", "collisions",
                 "near_misses", "steps", "ttfv", "mean_speed", "false_confirmations")


@dataclass
class Chunk:
    """One batch of episodes for one worker."""

    cfg_json: str
    family: str
    scenario_seeds: list[int]
    sensing: dict[str, np.ndarray]
    seed: int
    ranges: np.ndarray
    genomes: list[Genome] = field(default_factory=list)
    genome_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Row -> genome; empty for the random pilot policy."""


def training_world_config(cfg: Config) -> Config:
    """``cfg`` with the training family's heat, plumes and water from the Sec. 5.3 ranges."""
    name, me = cfg.map_elites.train_family, cfg.map_elites
    fam = dataclasses.replace(cfg.scenarios.family(name),
                              heat_intensity=tuple(me.train_heat_intensity),
                              plume_sources=tuple(me.train_plume_sources),
                              water_depth=tuple(me.train_water_depth))
    return dataclasses.replace(cfg, scenarios=dataclasses.replace(cfg.scenarios,
                                                                  **{name: fam}))


_CONFIGS: dict[str, tuple[Config, Config]] = {}
_WORLDS: OrderedDict[tuple[str, str, int], World] = OrderedDict()
_WORLD_CACHE = 64


def _world(cfg_json: str, cfg: Config, family: str, seed: int) -> World:
    key = (cfg_json, family, seed)
    w = _WORLDS.get(key)
    if w is None:
        w = generate_world(family, seed, cfg)
        _WORLDS[key] = w
        if len(_WORLDS) > _WORLD_CACHE:
            _WORLDS.popitem(last=False)
    return w


def evaluate_chunk(chunk: Chunk) -> dict[str, Any]:
    """Run one chunk's episodes; per-episode metrics (``_EPISODE_KEYS``) and robot-steps."""
    if chunk.cfg_json not in _CONFIGS:
        base = config_from_json(chunk.cfg_json)
        _CONFIGS[chunk.cfg_json] = (base, training_world_config(base))
    cfg, world_cfg = _CONFIGS[chunk.cfg_json]
    worlds = [_world(chunk.cfg_json, world_cfg, chunk.family, s)
              for s in chunk.scenario_seeds]
    n = len(worlds)
    fam = cfg.scenarios.family(chunk.family)
    sensing = Sensing(
        dropout=chunk.sensing["dropout"], noise=chunk.sensing["noise"],
        max_range=chunk.sensing["max_range"], fp_scale=chunk.sensing["fp_scale"],
        outage_rate=chunk.sensing["outage_rate"],
        comms_enabled=np.full(n, bool(fam.comms_outages or cfg.map_elites.randomize_sensing)),
        drift=np.array([fam.odometry_drift] * n, dtype=object))
    if chunk.genomes:
        net = NetworkBatch.from_genomes(chunk.genomes, v_max=cfg.robot.v_max,
                                        omega_max=cfg.robot.omega_max)
        rows = np.asarray(chunk.genome_index, dtype=np.int64)

        def policy(obs, g, frame):
            return net.forward(obs, rows)
    else:
        policy = random_policy(cfg, chunk.seed)
    res = run_episodes(cfg, worlds, sensing, policy, seed=chunk.seed, ranges=chunk.ranges)
    out = {k: np.asarray(res.metrics[k], dtype=np.float64) for k in _EPISODE_KEYS}
    out["robot_steps"] = res.robot_steps
    return out


def scenario_seeds(cfg: Config, seed: int, iteration: int, count: int,
                   base: int | None = None) -> list[int]:
    """``count`` scenario seeds of an iteration inside the training range (App. A.6)."""
    base = cfg.evaluation.train_seed_base if base is None else base
    start = (int(seed) * 1_000_003 + int(iteration) * count) % SEED_SPAN
    return [base + (start + e) % SEED_SPAN for e in range(count)]


def _chunk_seed(seed: int, iteration: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(iteration), int(index)])
               .generate_state(1)[0])


def training_sensing(cfg: Config, seed: int, iteration: int, count: int) -> dict[str, np.ndarray]:
    """The Sec. 5.3 sensing draws of an iteration's episodes (shared by all its genomes)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(iteration), 0x5E45]))
    return sample_training_sensing(cfg, count, rng)


class GenomeEvaluator:
    """Alg. 1 lines 10-13: every offspring on the same E episodes of its iteration.

    Args:
        cfg: resolved config.
        seed: run seed.
        ranges: (3, 2) descriptor p1/p99 used for normalisation.
        executor: where chunks run.
    """

    def __init__(self, cfg: Config, *, seed: int, ranges: np.ndarray,
                 executor: Executor) -> None:
        self.cfg = cfg
        self.cfg_json = cfg.to_json()
        self.seed = int(seed)
        self.ranges = np.asarray(ranges, dtype=np.float64)
        self.executor = executor

    def chunks(self, genomes: list[Genome], iteration: int) -> list[Chunk]:
        """The iteration's work, genome-major, cut into batches."""
        cfg = self.cfg
        e = cfg.map_elites.episodes_per_eval
        seeds = scenario_seeds(cfg, self.seed, iteration, e)
        sensing = training_sensing(cfg, self.seed, iteration, e)
        rows_g = np.repeat(np.arange(len(genomes)), e)
        rows_e = np.tile(np.arange(e), len(genomes))
        out = []
        b = cfg.compute.batch
        for k, lo in enumerate(range(0, len(rows_g), b)):
            g_idx, e_idx = rows_g[lo: lo + b], rows_e[lo: lo + b]
            used, local = np.unique(g_idx, return_inverse=True)
            out.append(Chunk(
                cfg_json=self.cfg_json, family=cfg.map_elites.train_family,
                scenario_seeds=[seeds[i] for i in e_idx],
                sensing={key: np.asarray(sensing[key])[e_idx] for key in _SENSING_KEYS},
                seed=_chunk_seed(self.seed, iteration, k), ranges=self.ranges,
                genomes=[genomes[i] for i in used], genome_index=local.astype(np.int64)))
        return out

    def __call__(self, genomes: list[Genome], iteration: int) -> Evaluation:
        chunks = self.chunks(genomes, iteration)
        results = self.executor.map(evaluate_chunk, chunks)
        per = {k: np.concatenate([r[k] for r in results]) for k in _EPISODE_KEYS}
        e = self.cfg.map_elites.episodes_per_eval
        n = len(genomes)

        def mean(key: str) -> np.ndarray:
            return per[key].reshape(n, e).mean(axis=1)

        ttfv = per["ttfv"].reshape(n, e)
        found = np.isfinite(ttfv)
        ttfv_mean = np.where(found.any(axis=1),
                             np.where(found, ttfv, 0.0).sum(axis=1) / np.maximum(
                                 found.sum(axis=1), 1), np.nan)
        metrics = {
            "S_victim": mean("S_victim"), "S_coverage": mean("S_coverage"),
            "S_energy": mean("S_energy"), "S_collision": mean("S_collision"),
            "rho_raw": mean("rho"), "eta_raw": mean("eta"), "kappa_raw": mean("kappa"),
            "victims": mean("victims"), "collisions": mean("collisions"),
            "near_misses": mean("near_misses"), "steps": mean("steps"), "ttfv": ttfv_mean,
            "mean_speed": mean("mean_speed"),
        }
        assert set(metrics) == set(METRIC_NAMES)
        descriptors = np.clip(np.column_stack(
            [mean("rho_norm"), mean("eta_norm"), mean("kappa_norm")]), 0.0, 1.0)
        return Evaluation(descriptors=descriptors, quality=mean("Q"), metrics=metrics,
                          robot_steps=int(sum(r["robot_steps"] for r in results)))


def pilot_descriptors(cfg: Config, *, seed: int, episodes: int,
                      executor: Executor, progress=None) -> np.ndarray:
    """Raw (rho, eta, kappa) of ``episodes`` uniform-random-policy episodes (App. A.1).

    Returns:
        (episodes, 3) raw descriptors.
    """
    cfg_json = cfg.to_json()
    b = cfg.compute.batch
    # Scenarios of their own, apart from those of every evolution iteration.
    seeds = scenario_seeds(cfg, seed, PILOT_STREAM, episodes)
    sensing = training_sensing(cfg, seed, PILOT_STREAM, episodes)
    ranges = descriptor_ranges(cfg.descriptor)
    chunks = [Chunk(cfg_json=cfg_json, family=cfg.map_elites.train_family,
                    scenario_seeds=seeds[lo: lo + b],
                    sensing={k: np.asarray(sensing[k])[lo: lo + b] for k in _SENSING_KEYS},
                    seed=_chunk_seed(seed, PILOT_STREAM, k), ranges=ranges)
              for k, lo in enumerate(range(0, episodes, b))]
    raw = []
    for start in range(0, len(chunks), max(1, executor.workers)):
        part = executor.map(evaluate_chunk, chunks[start: start + max(1, executor.workers)])
        raw += [np.column_stack([r["rho"], r["eta"], r["kappa"]]) for r in part]
        if progress is not None:
            progress(sum(len(r) for r in raw))
    return np.vstack(raw)
