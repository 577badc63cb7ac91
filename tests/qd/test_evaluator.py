"""GenomeEvaluator: each genome's result is the mean over its own E episodes (Alg. 1 l. 12-13).

The chunks' per-episode results are crafted so that every genome has clearly different
values: a genome-major / episode-major mix-up, a chunk boundary falling inside a genome, or a
mean taken over the wrong axis all give wrong numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ucmesl_cli.mission.runner as runner
from ucmesl_cli.config import load_config
from ucmesl_cli.qd.evaluator import GenomeEvaluator, scenario_seeds
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome

E, N_GENOMES, SEED, ITERATION = 3, 5, 7, 4


class _InOrder:
    """An executor that runs the chunks here, in order (what every backend returns)."""

    workers = 1

    def map(self, fn, chunks):
        return [fn(c) for c in chunks]


def _setup(monkeypatch):
    base = load_config("smoke")
    cfg = dataclasses.replace(
        base, map_elites=dataclasses.replace(base.map_elites, episodes_per_eval=E),
        compute=dataclasses.replace(base.compute, batch=4))  # 15 rows: chunks of 4, 4, 4, 3
    rng = np.random.default_rng(0)
    tracker = InnovationTracker(8, 2)
    genomes = [minimal_genome(8, 2, tracker, rng, 0.5) for _ in range(N_GENOMES)]
    number = {id(g): k for k, g in enumerate(genomes)}
    seeds = scenario_seeds(cfg, SEED, ITERATION, E)
    assert len(set(seeds)) == E
    rows_seen = []

    def fake_chunk(chunk):
        """Episode e of genome k: Q = 100 k + e, and other keys built from (k, e)."""
        k = np.array([number[id(chunk.controller.genomes[i])] for i in chunk.controller.rows], dtype=float)
        e = np.array([seeds.index(s) for s in chunk.scenarios.seeds], dtype=float)
        rows_seen.extend(zip(k.astype(int).tolist(), e.astype(int).tolist(), strict=True))
        out = {key: np.zeros(len(k)) for key in runner.EPISODE_KEYS}
        out["Q"] = 100.0 * k + e
        out["rho"] = k + 0.1 * e
        out["eta"] = 2.0 * k - e
        out["kappa"] = 1.0 + k * e
        out["rho_norm"] = 0.1 * k + 0.02 * e
        out["eta_norm"] = 0.9 - 0.1 * k - 0.05 * e
        out["kappa_norm"] = 0.15 * k + 0.1 * e  # 0.15 * 4 + 0.2 = 0.8 stays inside [0, 1]
        out["victims"] = k * (e + 1.0)
        out["mean_speed"] = 0.01 * k + 0.001 * e
        # time to first victim: none found by genome 0; genome k finds in episodes 1 and 2
        out["ttfv"] = np.where((k == 0) | (e == 0), np.nan, 10.0 * k + e)
        out["robot_steps"] = 10 * len(k)
        return out

    monkeypatch.setattr(runner, "run_chunk", fake_chunk)
    ev = GenomeEvaluator(cfg, seed=SEED, ranges=np.array([[0.0, 1.0]] * 3), executor=_InOrder())
    return ev, genomes, rows_seen


def test_each_genome_gets_the_mean_of_its_own_episodes(monkeypatch):
    ev, genomes, rows_seen = _setup(monkeypatch)
    assert len(ev.chunks(genomes, ITERATION)) == 4
    result = ev(genomes, ITERATION)
    # every (genome, episode) pair was run exactly once
    assert sorted(rows_seen) == [(k, e) for k in range(N_GENOMES) for e in range(E)]
    k = np.arange(N_GENOMES, dtype=float)
    # episode means written out: mean(e) = 1, mean(e + 1) = 2, mean(k * e) = k
    np.testing.assert_allclose(result.quality, 100.0 * k + 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.metrics["rho_raw"], k + 0.1, atol=1e-12)
    np.testing.assert_allclose(result.metrics["eta_raw"], 2.0 * k - 1.0, atol=1e-12)
    np.testing.assert_allclose(result.metrics["kappa_raw"], 1.0 + k, atol=1e-12)
    np.testing.assert_allclose(result.metrics["victims"], 2.0 * k, atol=1e-12)
    np.testing.assert_allclose(result.metrics["mean_speed"], 0.01 * k + 0.001, atol=1e-12)
    np.testing.assert_allclose(result.descriptors, np.column_stack(
        [0.1 * k + 0.02, 0.9 - 0.1 * k - 0.05, 0.15 * k + 0.1]), atol=1e-12)
    # ttfv averages the episodes that found a victim (1 and 2): 10 k + 1.5; NaN for none
    assert np.isnan(result.metrics["ttfv"][0])
    np.testing.assert_allclose(result.metrics["ttfv"][1:], 10.0 * k[1:] + 1.5, atol=1e-12)
    assert result.robot_steps == 10 * N_GENOMES * E


def test_episode_major_order_would_be_caught(monkeypatch):
    """The crafted values separate the two orders: an episode-major reading differs."""
    ev, genomes, _ = _setup(monkeypatch)
    per_row = np.concatenate([runner.run_chunk(c)["Q"]
                              for c in ev.chunks(genomes, ITERATION)])
    right = per_row.reshape(N_GENOMES, E).mean(axis=1)
    wrong = per_row.reshape(E, N_GENOMES).mean(axis=0)
    np.testing.assert_allclose(ev(genomes, ITERATION).quality, right)
    assert np.abs(right - wrong).max() > 10.0
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(ev(genomes, ITERATION).quality, wrong)
