"""Tests of the compiled batched NEAT forward pass against the per-node reference."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import RobotConfig
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.skills.genome import ACT_ELU, ACT_TANH, NODE_HIDDEN, Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.network import NetworkBatch, forward_reference
from ucmesl_cli.skills.variation import (
    crossover,
    minimal_genome,
    mutate_add_connection,
    mutate_add_node,
    mutate_delete_connection,
    mutate_weights,
    split_connection,
)

ROBOT = RobotConfig()


def _evolved(n: int, seed: int, n_in: int = OBS_DIM) -> list[Genome]:
    """``n`` genomes of varied evolved topologies, tanh and ELU hidden nodes mixed."""
    rng = np.random.default_rng(seed)
    tracker = InnovationTracker(n_in, 2)
    pool = [minimal_genome(n_in, 2, tracker, rng, 0.5) for _ in range(n)]
    for _ in range(25):
        for k in range(n):
            g, op = pool[k], rng.integers(6)
            if op == 0:
                g = mutate_add_node(g, tracker, rng, activation=int(rng.choice([ACT_TANH, ACT_ELU])))
            elif op in (1, 2):
                g = mutate_add_connection(g, tracker, rng, weight_std=1.0)
            elif op == 3:
                g = mutate_delete_connection(g, rng)
            elif op == 4:
                g = crossover(g, pool[rng.integers(n)], rng.random(), rng.random(), rng)
            pool[k] = mutate_weights(g, rng, 0.3)
    return pool


def _reference(genomes: list[Genome], obs: np.ndarray, index: np.ndarray) -> np.ndarray:
    return np.stack([forward_reference(genomes[i], o, v_max=ROBOT.v_max,
                                       omega_max=ROBOT.omega_max)
                     for o, i in zip(obs, index, strict=True)])


def test_batched_forward_matches_reference():
    genomes = _evolved(30, seed=0)
    assert max(g.n_hidden for g in genomes) >= 5
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(1)
    index = rng.integers(0, len(genomes), 300)
    obs = rng.normal(0.0, 1.0, size=(300, OBS_DIM))
    out = batch.forward(obs, index)
    assert out.shape == (300, 2) and out.dtype == np.float64
    np.testing.assert_allclose(out, _reference(genomes, obs, index), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(batch.forward(obs, index, parallel=False), out)
    np.testing.assert_array_equal(batch.forward(obs[:40], index[:40], parallel=True), out[:40])


def _sequential(batch: NetworkBatch, obs: np.ndarray, g: int) -> tuple[float, float]:
    """One row in plain Python floats: every node's sum over its edges in stored order."""
    import math

    base, end = batch.node_offset[g], batch.node_offset[g + 1]
    val = [float(x) for x in obs] + [1.0] + [0.0] * (end - base - OBS_DIM - 1)
    for k in range(OBS_DIM + 1, end - base):
        s = float(batch.node_bias[base + k])
        for e in range(batch.edge_ptr[base + k], batch.edge_ptr[base + k + 1]):
            s += float(batch.edge_weight[e]) * val[batch.edge_src[e]]
        act = batch.node_act[base + k]
        val[k] = math.tanh(s) if act == ACT_TANH else (s if s > 0 or act != ACT_ELU
                                                        else math.expm1(s))
    v_out, w_out = batch.out_local[g]
    return 0.5 * (val[v_out] + 1.0) * ROBOT.v_max, val[w_out] * ROBOT.omega_max


def test_actions_are_the_sequential_sums_bit_for_bit_alone_or_in_a_batch():
    """Each row's actions are the plain sums over every node's edges in stored order, bit for
    bit, serial or over the threads, alone or beside any other rows and genomes."""
    rng = np.random.default_rng(5)
    tracker = InnovationTracker(OBS_DIM, 2)
    simple = []
    for k in range(6):
        g = minimal_genome(OBS_DIM, 2, tracker, rng, 0.2 + 0.15 * k)
        for _ in range(k):  # the two outputs' edge counts differ, and differ by genome
            g = mutate_delete_connection(g, rng)
        simple.append(mutate_weights(g, rng, 0.5))
    hidden = [g for g in _evolved(30, seed=0) if g.n_hidden >= 2][:4]
    assert len(simple) >= 4 and len(hidden) >= 2
    genomes = simple + hidden
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(7)
    index = rng.integers(0, len(genomes), 41)  # odd: the last row runs alone
    obs = rng.normal(0.0, 2.0, size=(41, OBS_DIM))
    for parallel in (False, True):
        out = batch.forward(obs, index, parallel=parallel)
        for r in range(41):
            assert tuple(out[r]) == _sequential(batch, obs[r], int(index[r]))
            alone = batch.forward(obs[r:r + 1], index[r:r + 1], parallel=parallel)
            assert alone[0].tobytes() == out[r].tobytes()


def test_float32_observations_are_computed_in_float64():
    genomes = _evolved(8, seed=2)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(16, OBS_DIM)).astype(np.float32)
    index = np.arange(16) % 8
    out = batch.forward(obs, index)
    np.testing.assert_allclose(out, _reference(genomes, obs.astype(np.float64), index), atol=1e-9)


def test_actions_stay_inside_the_action_box():
    genomes = _evolved(12, seed=4)
    v_max, omega_max = 0.7, 1.3
    batch = NetworkBatch.from_genomes(genomes, v_max=v_max, omega_max=omega_max)
    rng = np.random.default_rng(5)
    obs = rng.normal(0.0, 50.0, size=(500, OBS_DIM))  # saturates the tanh outputs
    out = batch.forward(obs, rng.integers(0, 12, 500))
    assert np.all((out[:, 0] >= 0.0) & (out[:, 0] <= v_max))
    assert np.all(np.abs(out[:, 1]) <= omega_max)
    assert out[:, 0].max() > 0.9 * v_max and out[:, 0].min() < 0.1 * v_max


def test_minimal_genome_output_is_scaled_tanh():
    tracker = InnovationTracker(4, 2)
    g = minimal_genome(4, 2, tracker, np.random.default_rng(6), 0.5)
    obs = np.array([0.3, -1.0, 0.5, 2.0])
    w = g.conns["weight"].reshape(2, 5)  # rows: outputs; columns: 4 inputs then the bias
    y = np.tanh(w[:, :4] @ obs + w[:, 4])
    expected = [(y[0] + 1.0) / 2.0 * ROBOT.v_max, y[1] * ROBOT.omega_max]
    batch = NetworkBatch.from_genomes([g], v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    np.testing.assert_allclose(batch.forward(obs[None], np.zeros(1, np.int64))[0], expected,
                               atol=1e-12)
    np.testing.assert_allclose(forward_reference(g, obs, v_max=ROBOT.v_max,
                                                 omega_max=ROBOT.omega_max), expected, atol=1e-12)


def test_disabled_connections_are_ignored():
    tracker = InnovationTracker(4, 2)
    g = minimal_genome(4, 2, tracker, np.random.default_rng(7), 0.5)
    off = g.copy()
    off.conns["enabled"][:5] = False  # every connection into the v output
    batch = NetworkBatch.from_genomes([g, off], v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    out = batch.forward(np.ones((2, 4)), np.array([0, 1]))
    assert out[1, 0] == pytest.approx(ROBOT.v_max / 2)  # tanh(0) maps to the middle
    assert out[1, 1] == pytest.approx(out[0, 1])


def test_nodes_are_level_ordered_and_edges_grouped_by_destination():
    genomes = _evolved(10, seed=8)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    for k, g in enumerate(genomes):
        lo, hi = batch.node_offset[k], batch.node_offset[k + 1]
        assert hi - lo == len(g.nodes)
        np.testing.assert_array_equal(batch.node_id[lo:lo + OBS_DIM + 1], np.arange(OBS_DIM + 1))
        assert np.all(np.diff(batch.node_level[lo + OBS_DIM + 1:hi]) >= 0)
        assert batch.edge_ptr[hi] - batch.edge_ptr[lo] == g.n_enabled
        for node in range(lo, hi):
            srcs = batch.edge_src[batch.edge_ptr[node]:batch.edge_ptr[node + 1]]
            assert np.all(srcs < node - lo)  # every source is computed before its destination
            assert np.all(batch.node_level[lo + srcs] < batch.node_level[node])


def test_split_chain_deep_network():
    """A deep chain (many levels) still evaluates in order."""
    rng = np.random.default_rng(9)
    tracker = InnovationTracker(3, 2)
    g = minimal_genome(3, 2, tracker, rng, 0.5)
    for _ in range(30):
        # Always split the newest enabled gene into the v output: a chain 30 nodes deep.
        into_v = g.conns[g.conns["enabled"] & (g.conns["dst"] == 4)]
        g = split_connection(g, int(into_v["innovation"][-1]), tracker, activation=ACT_ELU)
    g = mutate_weights(g, rng, 0.5)
    assert np.count_nonzero(g.nodes["kind"] == NODE_HIDDEN) == 30
    batch = NetworkBatch.from_genomes([g], v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    assert batch.node_level.max() == 31
    obs = rng.normal(size=(5, 3))
    np.testing.assert_allclose(batch.forward(obs, np.zeros(5, np.int64)),
                               _reference([g], obs, np.zeros(5, np.int64)), atol=1e-9)


def test_forward_rejects_bad_input():
    genomes = _evolved(3, seed=10, n_in=5)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    with pytest.raises(ValueError, match="obs must be"):
        batch.forward(np.zeros((2, 4)), np.zeros(2, np.int64))
    with pytest.raises(ValueError, match="genome_index must be"):
        batch.forward(np.zeros((2, 5)), np.zeros(3, np.int64))
    with pytest.raises(ValueError, match="lie in"):
        batch.forward(np.zeros((2, 5)), np.array([0, 3]))
    with pytest.raises(ValueError, match="at least one"):
        NetworkBatch.from_genomes([], v_max=1.0, omega_max=1.0)
    other = minimal_genome(6, 2, InnovationTracker(6, 2), np.random.default_rng(0), 0.5)
    with pytest.raises(ValueError, match="expected 5"):
        NetworkBatch.from_genomes([genomes[0], other], v_max=1.0, omega_max=1.0)
    bad = genomes[0].copy()
    bad.nodes["kind"][0] = NODE_HIDDEN
    with pytest.raises(ValueError, match="kinds"):
        NetworkBatch.from_genomes([bad], v_max=1.0, omega_max=1.0)
