"""Tests of the NEAT variation operators and genome checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ucmesl_cli.config import NeatConfig
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.skills.genome import (
    ACT_ELU,
    ACT_IDENTITY,
    CONN_DTYPE,
    NODE_DTYPE,
    NODE_HIDDEN,
    NODE_OUTPUT,
    Genome,
)
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.network import forward_reference
from ucmesl_cli.skills.variation import (
    activation_code,
    add_connection,
    crossover,
    is_acyclic,
    minimal_genome,
    mutate_add_connection,
    mutate_add_node,
    mutate_delete_connection,
    mutate_weights,
    reproduce,
    split_connection,
    validate_genome,
)

V_MAX, OMEGA_MAX = 0.5, 1.0


def _hidden_ok(g: Genome) -> bool:
    hidden = g.nodes["id"][g.nodes["kind"] == NODE_HIDDEN]
    return bool(np.all(np.isin(hidden, g.conns["src"]) & np.isin(hidden, g.conns["dst"])))


def _random_step(g: Genome, pool: list[Genome], tracker: InnovationTracker,
                 rng: np.random.Generator) -> Genome:
    op = rng.integers(6)
    if op == 0:
        return mutate_weights(g, rng, 0.1)
    if op == 1:
        return mutate_add_node(g, tracker, rng, activation=int(rng.choice([0, 1])))
    if op in (2, 3):
        return mutate_add_connection(g, tracker, rng, weight_std=0.5)
    if op == 4:
        return mutate_delete_connection(g, rng)
    mate = pool[rng.integers(len(pool))]
    # Integer fitnesses make ties common, which exercises the cycle repair.
    return crossover(g, mate, float(rng.integers(3)), float(rng.integers(3)), rng)


def test_random_mutation_sequences_stay_valid_and_acyclic():
    rng = np.random.default_rng(0)
    n_in = 4
    tracker = InnovationTracker(n_in, 2)
    pool = [minimal_genome(n_in, 2, tracker, rng, 0.5) for _ in range(300)]
    for _ in range(50):
        for k in range(len(pool)):
            pool[k] = _random_step(pool[k], pool, tracker, rng)
            validate_genome(pool[k])
            assert is_acyclic(pool[k])
            assert _hidden_ok(pool[k])
    assert max(g.n_hidden for g in pool) >= 3
    kinds = {(int(c["src"]), int(c["dst"])) for g in pool for c in g.conns}
    assert any(s in (n_in + 1, n_in + 2) for s, _ in kinds)  # output-sourced edges happened


def test_mutation_sequences_at_observation_size():
    rng = np.random.default_rng(1)
    tracker = InnovationTracker(OBS_DIM, 2)
    pool = [minimal_genome(OBS_DIM, 2, tracker, rng, 0.5) for _ in range(40)]
    for _ in range(30):
        for k in range(len(pool)):
            pool[k] = _random_step(pool[k], pool, tracker, rng)
            validate_genome(pool[k])


def test_minimal_genome_is_fully_connected():
    tracker = InnovationTracker(OBS_DIM, 2)
    g = minimal_genome(OBS_DIM, 2, tracker, np.random.default_rng(0), 0.5)
    validate_genome(g)
    assert g.n_hidden == 0
    assert g.n_enabled == (OBS_DIM + 1) * 2
    pairs = set(zip(g.conns["src"].tolist(), g.conns["dst"].tolist(), strict=True))
    assert pairs == {(s, d) for s in range(OBS_DIM + 1) for d in (OBS_DIM + 1, OBS_DIM + 2)}
    with pytest.raises(ValueError, match="tracker"):
        minimal_genome(OBS_DIM + 1, 2, tracker, np.random.default_rng(0), 0.5)


def test_mutate_weights_changes_only_weights():
    tracker = InnovationTracker(5, 2)
    g = minimal_genome(5, 2, tracker, np.random.default_rng(0), 0.5)
    m = mutate_weights(g, np.random.default_rng(1), 0.02)
    assert np.all(m.conns["weight"] != g.conns["weight"])
    assert np.abs(m.conns["weight"] - g.conns["weight"]).max() < 0.2
    for field in ("innovation", "src", "dst", "enabled"):
        np.testing.assert_array_equal(m.conns[field], g.conns[field])


def test_split_keeps_weights_and_identity_function():
    rng = np.random.default_rng(2)
    tracker = InnovationTracker(8, 2)
    g = mutate_weights(minimal_genome(8, 2, tracker, rng, 0.5), rng, 0.3)
    for innov in g.conns["innovation"][::3]:
        s = split_connection(g, int(innov), tracker, activation=ACT_IDENTITY)
        validate_genome(s)
        old = g.conns[g.conns["innovation"] == innov][0]
        h = int(s.nodes["id"][-1])
        into = s.conns[(s.conns["src"] == old["src"]) & (s.conns["dst"] == h)]
        out = s.conns[(s.conns["src"] == h) & (s.conns["dst"] == old["dst"])]
        assert into["weight"][0] == 1.0 and out["weight"][0] == old["weight"]
        assert not s.conns[s.conns["innovation"] == innov]["enabled"][0]
        for obs in rng.normal(size=(5, 8)):
            np.testing.assert_allclose(
                forward_reference(s, obs, v_max=V_MAX, omega_max=OMEGA_MAX),
                forward_reference(g, obs, v_max=V_MAX, omega_max=OMEGA_MAX), atol=1e-12)


def test_add_node_approximately_preserves_tanh_network():
    rng = np.random.default_rng(3)
    tracker = InnovationTracker(8, 2)
    g = minimal_genome(8, 2, tracker, rng, 0.5)
    obs = rng.uniform(-0.05, 0.05, size=(20, 8))
    for _ in range(6):
        # Small pre-activations: only |tanh(x) - x| <= |x|^3 / 3 differs. (Splitting a bias
        # connection, x = 1, changes the function more; it is left out here.)
        candidates = g.conns[g.conns["enabled"] & (g.conns["src"] != 8)]["innovation"]
        s = split_connection(g, int(rng.choice(candidates)), tracker)
        for o in obs:
            np.testing.assert_allclose(
                forward_reference(s, o, v_max=V_MAX, omega_max=OMEGA_MAX),
                forward_reference(g, o, v_max=V_MAX, omega_max=OMEGA_MAX), atol=1e-4)
        g = s
    assert g.n_hidden == 6
    # mutate_add_node splits an enabled gene the same way.
    m = mutate_add_node(g, tracker, rng)
    assert m.n_hidden == 7 and m.n_enabled == g.n_enabled + 1


def test_add_connection_rules():
    tracker = InnovationTracker(2, 2)
    rng = np.random.default_rng(4)
    g = minimal_genome(2, 2, tracker, rng, 0.5)
    with pytest.raises(ValueError, match="input or the bias"):
        add_connection(g, 3, 1, 0.1, tracker)
    with pytest.raises(ValueError, match="already exists"):
        add_connection(g, 0, 3, 0.1, tracker)
    with pytest.raises(ValueError, match="does not exist"):
        add_connection(g, 0, 99, 0.1, tracker)
    # Only output -> output pairs are free; after one the other would close a cycle.
    g1 = mutate_add_connection(g, tracker, rng, weight_std=0.5)
    assert len(g1.conns) == len(g.conns) + 1
    new = g1.conns[~np.isin(g1.conns["innovation"], g.conns["innovation"])][0]
    assert {int(new["src"]), int(new["dst"])} == {3, 4}
    with pytest.raises(ValueError, match="cycle"):
        add_connection(g1, int(new["dst"]), int(new["src"]), 0.1, tracker)
    g2 = mutate_add_connection(g1, tracker, rng, weight_std=0.5)
    np.testing.assert_array_equal(g2.conns, g1.conns)


def test_add_connection_never_duplicates_or_cycles():
    rng = np.random.default_rng(5)
    tracker = InnovationTracker(3, 2)
    g = minimal_genome(3, 2, tracker, rng, 0.5)
    for _ in range(4):
        g = mutate_add_node(g, tracker, rng)
    for _ in range(60):
        before = set(zip(g.conns["src"].tolist(), g.conns["dst"].tolist(), strict=True))
        g2 = mutate_add_connection(g, tracker, rng, weight_std=0.5)
        after = set(zip(g2.conns["src"].tolist(), g2.conns["dst"].tolist(), strict=True))
        added = after - before
        assert len(added) <= 1 and len(after) == len(g2.conns)
        for s, d in added:
            assert (d, s) not in before and d > 3
        validate_genome(g2)
        g = g2
    # Saturated: every remaining pair would close a cycle.
    assert len(mutate_add_connection(g, tracker, rng, weight_std=0.5).conns) == len(g.conns)


def test_delete_connection_prunes_orphaned_hidden_nodes():
    tracker = InnovationTracker(2, 2)
    base = minimal_genome(2, 2, tracker, np.random.default_rng(0), 0.5)
    g = split_connection(base, int(base.conns["innovation"][0]), tracker)
    h = int(g.nodes["id"][-1])
    hit = kept = 0
    for seed in range(60):
        d = mutate_delete_connection(g, np.random.default_rng(seed))
        validate_genome(d)
        assert d.n_enabled < g.n_enabled
        if h in d.nodes["id"]:
            kept += 1
            assert len(d.conns) == len(g.conns) - 1
        else:
            hit += 1
            assert not np.any((d.conns["src"] == h) | (d.conns["dst"] == h))
            assert len(d.conns) == len(g.conns) - 2
    assert hit > 0 and kept > 0


def _two_lineages(seed: int) -> tuple[Genome, Genome, InnovationTracker]:
    rng = np.random.default_rng(seed)
    tracker = InnovationTracker(5, 2)
    anc = minimal_genome(5, 2, tracker, rng, 0.5)
    anc = mutate_add_node(anc, tracker, rng)
    a, b = anc, anc
    for _ in range(4):
        a = mutate_add_connection(mutate_add_node(a, tracker, rng), tracker, rng, weight_std=0.5)
        b = mutate_add_connection(mutate_add_node(b, tracker, rng), tracker, rng, weight_std=0.5)
    return mutate_weights(a, rng, 0.3), mutate_weights(b, rng, 0.3), tracker


def test_crossover_aligns_innovations():
    from_a = from_b = 0
    for seed in range(10):
        a, b, _ = _two_lineages(seed)
        rng = np.random.default_rng(100 + seed)
        for fitter, other, fa, fb in ((a, b, 2.0, 1.0), (b, a, 1.0, 2.0)):
            child = crossover(a, b, fa, fb, rng)
            validate_genome(child)
            np.testing.assert_array_equal(child.conns["innovation"], fitter.conns["innovation"])
            for gene in child.conns:
                mine = fitter.conns[fitter.conns["innovation"] == gene["innovation"]][0]
                theirs = other.conns[other.conns["innovation"] == gene["innovation"]]
                if len(theirs) == 0:
                    assert gene == mine  # disjoint or excess: from the fitter parent
                else:
                    assert gene == mine or gene == theirs[0]
                    if mine["weight"] != theirs[0]["weight"]:
                        from_a += gene == mine
                        from_b += gene == theirs[0]
    assert from_a > 20 and from_b > 20


def test_crossover_on_tie_inherits_both_and_repairs_cycles():
    rng = np.random.default_rng(6)
    tracker = InnovationTracker(3, 2)
    anc = minimal_genome(3, 2, tracker, rng, 0.5)
    anc = split_connection(anc, int(anc.conns["innovation"][0]), tracker)
    anc = split_connection(anc, int(anc.conns["innovation"][5]), tracker)
    h1, h2 = (int(i) for i in anc.nodes["id"][-2:])
    a = add_connection(anc, h1, h2, 0.4, tracker)
    b = add_connection(anc, h2, h1, -0.4, tracker)
    b = add_connection(b, 2, h1, 0.2, tracker)
    child = crossover(a, b, 1.0, 1.0, rng)
    validate_genome(child)
    pairs = set(zip(child.conns["src"].tolist(), child.conns["dst"].tolist(), strict=True))
    assert (h1, h2) in pairs and (h2, h1) not in pairs  # the older innovation wins
    union = set(a.conns["innovation"]) | set(b.conns["innovation"])
    assert set(child.conns["innovation"]) <= union
    only_b = np.setdiff1d(b.conns["innovation"], a.conns["innovation"])
    assert len(only_b) == 2
    assert set(only_b.tolist()) - set(child.conns["innovation"].tolist()) == {int(only_b[0])}
    assert (2, h1) in pairs


def test_crossover_rejects_foreign_innovations():
    rng = np.random.default_rng(7)
    a = minimal_genome(3, 2, InnovationTracker(3, 2), rng, 0.5)
    other = InnovationTracker(3, 2)
    other.connection(4, 5)
    b = minimal_genome(3, 2, other, rng, 0.5)
    with pytest.raises(ValueError, match="same InnovationTracker"):
        crossover(a, b, 1.0, 0.0, rng)


def _cfg(**kw: float) -> NeatConfig:
    return dataclasses.replace(NeatConfig(), **kw)


def test_reproduce_is_deterministic_and_leaves_parents_alone():
    def run() -> tuple[list[Genome], list[Genome], dict]:
        rng = np.random.default_rng(8)
        tracker = InnovationTracker(6, 2)
        parents = [minimal_genome(6, 2, tracker, rng, 0.5) for _ in range(5)]
        snapshot = [p.copy() for p in parents]
        cfg = _cfg(p_add_node=0.5, p_add_conn=0.5, p_del_conn=0.2, p_crossover=0.5)
        kids = reproduce(parents, np.arange(5.0), 40, cfg, tracker, rng)
        for p, s in zip(parents, snapshot, strict=True):
            np.testing.assert_array_equal(p.conns, s.conns)
            np.testing.assert_array_equal(p.nodes, s.nodes)
        return kids, parents, tracker.state()

    k1, _, s1 = run()
    k2, _, s2 = run()
    assert len(k1) == 40
    for x, y in zip(k1, k2, strict=True):
        validate_genome(x)
        np.testing.assert_array_equal(x.conns, y.conns)
        np.testing.assert_array_equal(x.nodes, y.nodes)
    for key in s1:
        np.testing.assert_array_equal(s1[key], s2[key])


def test_reproduce_applies_structural_mutations_with_their_probabilities():
    rng = np.random.default_rng(9)
    tracker = InnovationTracker(6, 2)
    parents = [minimal_genome(6, 2, tracker, rng, 0.5)]
    always = _cfg(p_weight=1.0, p_add_node=1.0, p_add_conn=1.0, p_del_conn=0.0,
                  p_crossover=0.0, activation="elu")
    for kid in reproduce(parents, [0.0], 10, always, tracker, rng):
        assert kid.n_hidden == 1
        assert len(kid.conns) == len(parents[0].conns) + 3
        assert kid.nodes["activation"][kid.nodes["kind"] == NODE_HIDDEN][0] == ACT_ELU
    never = _cfg(p_weight=0.0, p_add_node=0.0, p_add_conn=0.0, p_del_conn=0.0)
    for kid in reproduce(parents, [0.0], 5, never, tracker, rng):
        np.testing.assert_array_equal(kid.conns, parents[0].conns)


def test_reproduce_parent_selection_and_crossover():
    rng = np.random.default_rng(10)
    tracker = InnovationTracker(6, 2)
    parents = [minimal_genome(6, 2, tracker, rng, 0.5) for _ in range(2)]
    copy_only = _cfg(p_weight=0.0, p_add_node=0.0, p_add_conn=0.0, p_del_conn=0.0,
                     p_crossover=0.0)
    uniform = reproduce(parents, [0.0, 10.0], 40, copy_only, tracker, rng)
    picked = [int(np.array_equal(k.conns, parents[1].conns)) for k in uniform]
    assert 0 < sum(picked) < 40
    greedy = reproduce(parents, [0.0, 10.0], 20, copy_only, tracker, rng, temperature=0.01)
    assert all(np.array_equal(k.conns, parents[1].conns) for k in greedy)
    cross = reproduce(parents, [0.0, 10.0], 10, dataclasses.replace(copy_only, p_crossover=1.0),
                      tracker, rng)
    for kid in cross:
        w = kid.conns["weight"]
        assert np.all((w == parents[0].conns["weight"]) | (w == parents[1].conns["weight"]))
        assert np.any(w == parents[0].conns["weight"]) and np.any(w == parents[1].conns["weight"])


def _marked_parents(n: int) -> tuple[list[Genome], InnovationTracker]:
    """n minimal genomes whose first weight is the parent's number, so a copy names it."""
    rng = np.random.default_rng(20)
    tracker = InnovationTracker(4, 2)
    parents = [minimal_genome(4, 2, tracker, rng, 0.5) for _ in range(n)]
    for i, p in enumerate(parents):
        p.conns["weight"][0] = float(i)
    return parents, tracker


_COPY_ONLY = _cfg(p_weight=0.0, p_add_node=0.0, p_add_conn=0.0, p_del_conn=0.0,
                  p_crossover=0.0)


def _parent_counts(temperature: float | None, quality: list[float], draws: int,
                   seed: int) -> np.ndarray:
    parents, tracker = _marked_parents(len(quality))
    kids = reproduce(parents, quality, draws, _COPY_ONLY, tracker, np.random.default_rng(seed),
                     temperature=temperature)
    return np.bincount([int(k.conns["weight"][0]) for k in kids], minlength=len(quality))


def test_quality_parent_draw_follows_softmax_q_over_tau():
    """Sec. 5.3: P(parent i) = exp(Q_i / tau) / sum_j exp(Q_j / tau), tau = 1.5."""
    from scipy.stats import chisquare

    q, tau, draws = [0.0, 1.0, 2.0, 4.0], 1.5, 20_000
    weights = [math.exp(x / tau) for x in q]
    expected = [w / sum(weights) for w in weights]
    # by hand: exp(0, 2/3, 4/3, 8/3) = 1, 1.9477, 3.7937, 14.392, sum 21.133
    np.testing.assert_allclose(expected, [0.04732, 0.09216, 0.17951, 0.68101], atol=5e-5)
    counts = _parent_counts(tau, q, draws, seed=12)
    assert chisquare(counts, np.array(expected) * draws).pvalue > 1e-3
    # The test has the power to tell the rule apart from uniform and from softmax(Q).
    assert chisquare(counts, np.full(4, draws / 4)).pvalue < 1e-12
    untempered = [math.exp(x) for x in q]
    untempered = [w / sum(untempered) for w in untempered]
    assert chisquare(counts, np.array(untempered) * draws).pvalue < 1e-12


def test_uniform_parent_draw_ignores_quality():
    """Alg. 1 line 7: every filled cell is equally likely, whatever its Q."""
    from scipy.stats import chisquare

    counts = _parent_counts(None, [0.0, 1.0, 2.0, 40.0], 20_000, seed=11)
    assert chisquare(counts, np.full(4, 5_000.0)).pvalue > 1e-3


def test_loop_draws_parents_through_reproduce(monkeypatch):
    """The MAP-Elites loop passes the filled cells, their Q and tau to ``reproduce``."""
    import ucmesl_cli.qd.map_elites as me
    from ucmesl_cli.config import load_config
    from ucmesl_cli.qd.map_elites import METRIC_NAMES, Evaluation, MapElites

    def evaluate(genomes, iteration):
        n = len(genomes)
        rng = np.random.default_rng(iteration)
        return Evaluation(rng.uniform(0, 1, (n, 3)), rng.normal(size=n),
                          {m: np.zeros(n) for m in METRIC_NAMES}, n)

    seen = []
    real = me.reproduce

    def spy(parents, quality, n, cfg, tracker, rng, *, temperature=None, lineage=None):
        seen.append((len(parents), np.asarray(quality, dtype=float).copy(), temperature))
        return real(parents, quality, n, cfg, tracker, rng, temperature=temperature,
                    lineage=lineage)

    monkeypatch.setattr(me, "reproduce", spy)
    base = load_config("smoke")
    for selection, tau in (("quality", 1.5), ("uniform", None)):
        seen.clear()
        cfg = dataclasses.replace(base, map_elites=dataclasses.replace(
            base.map_elites, parent_selection=selection, temperature=1.5))
        loop = MapElites(cfg, evaluate, n_in=8, seed=0)
        loop.step()
        before = list(loop.archive.elites())
        loop.step()
        assert seen[0][2] is None  # the first iteration seeds from the initial population
        n_parents, quality, temperature = seen[1]
        assert temperature == tau
        assert n_parents == len(before) > 1
        np.testing.assert_array_equal(quality, [e.quality for e in before])


def test_reproduce_rejects_bad_arguments():
    rng = np.random.default_rng(11)
    tracker = InnovationTracker(3, 2)
    parents = [minimal_genome(3, 2, tracker, rng, 0.5)]
    with pytest.raises(ValueError, match="qualities"):
        reproduce(parents, [0.0, 1.0], 2, NeatConfig(), tracker, rng)
    with pytest.raises(ValueError, match="activation"):
        reproduce(parents, [0.0], 2, _cfg(activation="relu"), tracker, rng)
    with pytest.raises(ValueError, match="temperature"):
        reproduce(parents, [0.0], 2, NeatConfig(), tracker, rng, temperature=0.0)
    assert activation_code("tanh") == 0


def _valid() -> Genome:
    tracker = InnovationTracker(3, 2)
    rng = np.random.default_rng(12)
    g = minimal_genome(3, 2, tracker, rng, 0.5)
    g = split_connection(g, 0, tracker)
    return split_connection(g, 4, tracker)


def _with(g: Genome, nodes: np.ndarray | None = None, conns: np.ndarray | None = None) -> Genome:
    return Genome(g.nodes if nodes is None else nodes, g.conns if conns is None else conns,
                  g.n_in, g.n_out)


@pytest.mark.parametrize("problem, match", [
    ("duplicate_node", "duplicate node ids"),
    ("dangling", "dangling endpoints"),
    ("cycle", "cycle"),
    ("bad_kind", "bad kinds"),
    ("bad_activation", "bad activations"),
    ("hidden_as_output", "bad kinds"),
    ("into_input", "input or the bias"),
    ("duplicate_innovation", "duplicate innovations"),
    ("duplicate_pair", "duplicate connections"),
    ("unsorted", "sorted by innovation"),
    ("elu_output", "tanh"),
    ("nan_weight", "non-finite"),
    ("dtype", "NODE_DTYPE"),
])
def test_validate_genome_names_the_problem(problem, match):
    g = _valid()
    validate_genome(g)
    nodes, conns = g.nodes.copy(), g.conns.copy()
    h1, h2 = (int(i) for i in nodes["id"][-2:])
    next_innov = int(conns["innovation"].max()) + 1
    extra = np.zeros(1, dtype=CONN_DTYPE)
    if problem == "duplicate_node":
        nodes = np.concatenate([nodes, nodes[-1:]])
    elif problem == "dangling":
        extra[0] = (next_innov, 0, 99, 0.1, True)
        conns = np.concatenate([conns, extra])
    elif problem == "cycle":
        two = np.zeros(2, dtype=CONN_DTYPE)
        two[0] = (next_innov, h1, h2, 0.1, False)
        two[1] = (next_innov + 1, h2, h1, 0.1, True)
        conns = np.concatenate([conns, two])
    elif problem == "bad_kind":
        nodes["kind"][-1] = 7
    elif problem == "bad_activation":
        nodes["activation"][-1] = 9
    elif problem == "hidden_as_output":
        nodes["kind"][-1] = NODE_OUTPUT
    elif problem == "into_input":
        extra[0] = (next_innov, h1, 1, 0.1, True)
        conns = np.concatenate([conns, extra])
    elif problem == "duplicate_innovation":
        conns["innovation"][1] = conns["innovation"][0]
    elif problem == "duplicate_pair":
        extra[0] = (next_innov, conns["src"][0], conns["dst"][0], 0.1, True)
        conns = np.concatenate([conns, extra])
    elif problem == "unsorted":
        conns = conns[::-1].copy()
    elif problem == "elu_output":
        nodes["activation"][4] = ACT_ELU
    elif problem == "nan_weight":
        conns["weight"][2] = np.nan
    elif problem == "dtype":
        nodes = nodes.astype([(n, "f8") for n in NODE_DTYPE.names])
    with pytest.raises(ValueError, match=match):
        validate_genome(_with(g, nodes, conns))
    if problem == "cycle":
        assert not is_acyclic(_with(g, nodes, conns))


def test_node_dtype_is_the_shared_one():
    assert _valid().nodes.dtype == NODE_DTYPE and _valid().conns.dtype == CONN_DTYPE
