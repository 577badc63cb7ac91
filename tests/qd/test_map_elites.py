"""The MAP-Elites loop on a cheap synthetic evaluator, and on real episodes (smoke)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.parallel.executors import ProcessExecutor, RayExecutor, SerialExecutor
from ucmesl_cli.qd.evaluator import GenomeEvaluator
from ucmesl_cli.qd.map_elites import METRIC_NAMES, Evaluation, MapElites
from ucmesl_cli.storage.archive_file import load_archive, save_archive


def _synthetic(genomes, iteration):
    """A deterministic stand-in: descriptors and Q from the genome's weights."""
    d, q = [], []
    for g in genomes:
        w = g.conns["weight"][g.conns["enabled"]]
        d.append([1 / (1 + np.exp(-w[:40].sum())), 1 / (1 + np.exp(-w[40:80].sum())),
                  1 / (1 + np.exp(-w[80:].sum()))])
        q.append(-np.abs(w).mean() + 0.1 * g.n_hidden)
    n = len(genomes)
    return Evaluation(np.array(d), np.array(q), {k: np.zeros(n) for k in METRIC_NAMES}, 10 * n)


def _cfg(**me):
    cfg = load_config("smoke")
    return dataclasses.replace(
        cfg, map_elites=dataclasses.replace(cfg.map_elites, **me),
        neat=dataclasses.replace(cfg.neat, population=16))


def test_loop_fills_archive_and_logs_history():
    cfg = _cfg(log_every=5)
    loop = MapElites(cfg, _synthetic, n_in=132, seed=0)
    loop.run(20)
    s = loop.summary()
    assert s["iteration"] == 20 and s["evaluations"] == 320
    assert s["filled"] > 5 and s["coverage"] == pytest.approx(s["filled"] / 800)
    h = loop.state.history
    assert list(h["iteration"]) == [1, 5, 10, 15, 20]
    assert np.all(np.diff(h["coverage"]) >= 0)  # cells never empty


@pytest.mark.parametrize("selection,revisits", [("uniform", 0), ("quality", 0),
                                                ("uniform", 4)])
def test_resume_through_a_file_equals_uninterrupted(tmp_path, selection, revisits):
    cfg = _cfg(parent_selection=selection, reevaluations=revisits)
    norm = {"rho": [0, 1], "eta": [0, 1], "kappa": [0, 1]}
    straight = MapElites(cfg, _synthetic, n_in=132, seed=3)
    straight.run(12)
    first = MapElites(cfg, _synthetic, n_in=132, seed=3)
    first.run(5)
    path = tmp_path / "a.h5"
    save_archive(path, first.archive, cfg.to_json(), norm, first.state.history,
                 first.loop_state())
    data = load_archive(path)
    resumed = MapElites(cfg, _synthetic, n_in=132, seed=3, archive=data.elite_grid,
                        state=MapElites.state_from(data.loop_state, data.history))
    resumed.run(12)
    a, b = straight.archive.as_arrays(), resumed.archive.as_arrays()
    assert np.array_equal(a["index"], b["index"])
    assert np.array_equal(a["quality"], b["quality"])
    assert straight.state.tracker.state()["next_innovation"] == \
        resumed.state.tracker.state()["next_innovation"]


def _noisy(genomes, iteration):
    """Q = a genome's true value (its first weight) + noise that depends on the iteration's
    worlds only; descriptors fixed per genome, so every genome keeps its cell."""
    n = len(genomes)
    true = np.array([g.conns["weight"][0] for g in genomes])
    noise = np.random.default_rng(1000 + iteration).normal(0.0, 1.0)
    d = np.array([[(abs(g.conns["weight"][1]) * 7) % 1, (abs(g.conns["weight"][2]) * 7) % 1,
                   0.5] for g in genomes])
    metrics = {k: np.zeros(n) for k in METRIC_NAMES}
    metrics["victims"] = true + noise
    return Evaluation(d, true + noise, metrics, 10 * n)


def test_reevaluated_elites_hold_the_running_mean_of_their_evaluations():
    cfg = _cfg(reevaluations=4, log_every=1)
    loop = MapElites(cfg, _noisy, n_in=8, seed=2)
    loop.run(1)
    first = {e.index: e for e in loop.archive.elites()}
    loop.run(2)
    s = loop.summary()
    assert loop.state.history["reevaluated"][-1] == 4
    assert s["evaluations"] == 16 + 16 + 4
    e = cfg.map_elites.episodes_per_eval
    noise = [np.random.default_rng(1000 + i).normal(0.0, 1.0) for i in (0, 1)]
    twice = [el for el in loop.archive.elites() if el.metrics["episodes"] == 2 * e]
    # the 4 revisited elites (an offspring of the same iteration may have taken a cell)
    assert 1 <= len(twice) <= 4
    for el in twice:
        true = el.genome.conns["weight"][0]
        assert el.index in first  # re-evaluated in place (its descriptor did not move)
        assert el.quality == pytest.approx(true + np.mean(noise))
        assert el.metrics["victims"] == pytest.approx(true + np.mean(noise))
        assert el.metrics["generation"] == first[el.index].metrics["generation"]
    # offspring of the second iteration are one generation older than their parents
    gens = loop.archive.as_arrays()["metrics"]["generation"]
    assert set(np.unique(gens)) <= {1.0, 2.0} and 2.0 in gens


def test_without_reevaluation_a_lucky_elite_keeps_its_first_score():
    cfg = _cfg(reevaluations=0)
    loop = MapElites(cfg, _noisy, n_in=8, seed=2)
    loop.run(3)
    assert all(el.metrics["episodes"] == cfg.map_elites.episodes_per_eval
               for el in loop.archive.elites())


def test_single_mode_keeps_the_best_population():
    cfg = _cfg()
    loop = MapElites(cfg, _synthetic, n_in=132, seed=1, mode="single")
    loop.run(8)
    q = loop.state.population_q
    assert len(loop.state.population) == 16
    assert np.all(np.diff(q) <= 0)  # sorted best first
    assert q[0] == pytest.approx(loop.archive.qualities().max())


def test_real_evaluation_is_backend_independent():
    """Serial, process-pool and Ray evaluation give the same archive for the same seed."""
    cfg = load_config("smoke")
    d = cfg.descriptor
    ranges = np.array([d.rho_range, d.eta_range, d.kappa_range])
    results = []
    executors = [SerialExecutor(), ProcessExecutor(2), RayExecutor(workers=2)]
    try:
        for ex in executors:
            loop = MapElites(cfg, GenomeEvaluator(cfg, seed=5, ranges=ranges, executor=ex),
                             n_in=132, seed=5)
            loop.run(2)
            results.append(loop.archive.as_arrays())
    finally:
        for ex in executors:
            ex.close()
    for other in results[1:]:
        assert np.array_equal(results[0]["index"], other["index"])
        assert np.array_equal(results[0]["quality"], other["quality"])
        assert np.array_equal(results[0]["descriptor"], other["descriptor"])


def test_stop_in_the_last_iteration_still_checkpoints():
    cfg = _cfg()
    loop = MapElites(cfg, _synthetic, n_in=132, seed=0)
    saved = []
    loop.run(3, checkpoint=lambda lp: saved.append(lp.state.iteration), checkpoint_every=2,
             should_stop=lambda: loop.state.iteration == 3)
    assert saved[-1] == 3


def _target(genomes, iteration):
    """Q peaks at weights 0.3 on every connection; descriptors spread with the weights."""
    d, q = [], []
    for g in genomes:
        w = g.conns["weight"][g.conns["enabled"]]
        d.append([1 / (1 + np.exp(-4 * w[:40].mean())), 1 / (1 + np.exp(-4 * w[40:80].mean())),
                  1 / (1 + np.exp(-4 * w[80:].mean()))])
        q.append(-np.mean((w - 0.3) ** 2))
    n = len(genomes)
    return Evaluation(np.array(d), np.array(q), {k: np.zeros(n) for k in METRIC_NAMES}, 10 * n)


def test_cma_me_offspring_are_minimal_genomes_drawn_around_the_emitters_means():
    cfg = _cfg(emitter="cma-me", es_emitters=2, es_sigma0=0.2, log_every=1)
    loop = MapElites(cfg, _target, n_in=132, seed=0)
    offspring, generation = loop.es.ask()
    assert len(offspring) == cfg.neat.population and np.all(generation == 1)
    assert all(g.n_hidden == 0 and g.n_enabled == 133 * 2 for g in offspring)
    w = np.array([g.conns["weight"] for g in offspring])
    assert abs(w.mean()) < 0.05 and 0.15 < w.std() < 0.25  # N(0, sigma0) around x0 = 0
    loop.es._asked = []
    loop.run(1)
    # The first generation fills empty cells, so every emitter moves its mean toward the
    # offspring it ranked best.
    assert all(np.abs(em._opt.mean).max() > 0 for em in loop.es.emitters)
    loop.run(30)
    arrays = loop.archive.as_arrays()
    assert all(g.n_hidden == 0 and g.n_enabled == 133 * 2 for g in arrays["genomes"])
    assert loop.state.evaluations == 30 * cfg.neat.population
    assert loop.state.history["coverage"][-1] > loop.state.history["coverage"][0]
    # Generations count the ES updates behind each offspring since the emitter's restart.
    assert arrays["metrics"]["generation"].max() > 1


def test_cma_me_differs_from_neat_variation_and_is_deterministic():
    cfg_es = _cfg(emitter="cma-me")
    a = MapElites(cfg_es, _target, n_in=132, seed=5)
    a.run(6)
    b = MapElites(cfg_es, _target, n_in=132, seed=5)
    b.run(6)
    c = MapElites(_cfg(), _target, n_in=132, seed=5)
    c.run(6)
    qa, qb, qc = (x.archive.as_arrays()["quality"] for x in (a, b, c))
    assert np.array_equal(qa, qb)
    assert not (len(qa) == len(qc) and np.array_equal(qa, qc))


def test_cma_me_resume_through_a_file_equals_uninterrupted(tmp_path):
    cfg = _cfg(emitter="cma-me", reevaluations=3)
    norm = {"rho": [0, 1], "eta": [0, 1], "kappa": [0, 1]}
    straight = MapElites(cfg, _target, n_in=132, seed=2)
    straight.run(10)
    first = MapElites(cfg, _target, n_in=132, seed=2)
    first.run(4)
    path = tmp_path / "es.h5"
    save_archive(path, first.archive, cfg.to_json(), norm, first.state.history,
                 first.loop_state())
    data = load_archive(path)
    resumed = MapElites(cfg, _target, n_in=132, seed=2, archive=data.elite_grid,
                        state=MapElites.state_from(data.loop_state, data.history))
    resumed.run(10)
    a, b = straight.archive.as_arrays(), resumed.archive.as_arrays()
    assert np.array_equal(a["index"], b["index"])
    assert np.array_equal(a["quality"], b["quality"])
    # A cma-me archive is not continued with NEAT variation.
    with pytest.raises(UcmeslError, match="cma-me"):
        MapElites(_cfg(), _target, n_in=132, seed=2, archive=data.elite_grid,
                  state=MapElites.state_from(data.loop_state, data.history))


def test_cma_me_config_is_checked():
    from ucmesl_cli.config import ConfigError, validate
    with pytest.raises(ConfigError, match="emitter"):
        validate(_cfg(emitter="cmaes"))
    with pytest.raises(ConfigError, match="es_emitters"):
        validate(_cfg(emitter="cma-me", es_emitters=0))
