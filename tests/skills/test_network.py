"""Tests of the compiled batched NEAT forward pass against the per-node reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ucmesl_cli.config import RobotConfig
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.skills.genome import ACT_ELU, ACT_TANH, NODE_HIDDEN, Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.network import (
    TANH_CLAMP,
    NetworkBatch,
    _tanh,
    forward_reference,
    tanh_rational,
)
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

TANH_REL = 3.8e-8
"""Relative error bound of tanh_rational against tanh (docs/deviations.md)."""

SEQUENTIAL_ATOL = 5e-7
"""Bound on |action - the plain sequential sums with math.tanh| for the genomes here (the
largest seen is 7.4e-8: each tanh's error, carried by the weights into the outputs)."""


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
    # The reference sums in the kernel's chains and order, with the same tanh: the same bits.
    np.testing.assert_array_equal(out, _reference(genomes, obs, index))
    np.testing.assert_array_equal(batch.forward(obs, index, parallel=False), out)
    np.testing.assert_array_equal(batch.forward(obs[:40], index[:40], parallel=True), out[:40])


def _sequential(batch: NetworkBatch, obs: np.ndarray, g: int) -> tuple[float, float]:
    """One row in plain Python floats: every node's sum over its edges in stored order, one
    chain, and math.tanh (the forward pass before the chains and tanh_rational)."""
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


def _mixed_genomes() -> list[Genome]:
    """Minimal genomes with differing edge counts, and evolved ones with hidden nodes."""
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
    return simple + hidden


def test_actions_are_the_sequential_sums_within_the_tolerance():
    """The chains and tanh_rational move the actions off the plain sequential sums with
    math.tanh by at most SEQUENTIAL_ATOL, not by zero (the order did change)."""
    genomes = _mixed_genomes() + _evolved(20, seed=11)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(7)
    index = rng.integers(0, len(genomes), 200)
    obs = rng.normal(0.0, 2.0, size=(200, OBS_DIM))
    out = batch.forward(obs, index)
    seq = np.array([_sequential(batch, obs[r], int(index[r])) for r in range(200)])
    diff = np.abs(out - seq).max()
    assert 0.0 < diff <= SEQUENTIAL_ATOL


def test_a_row_is_the_same_alone_or_in_any_batch_serial_or_parallel():
    """Each row's actions are the same bits alone, beside any other rows and genomes, in any
    row order, serial or over the threads, and in the reference."""
    genomes = _mixed_genomes()
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(7)
    index = rng.integers(0, len(genomes), 41)  # odd: the last row runs alone
    obs = rng.normal(0.0, 2.0, size=(41, OBS_DIM))
    perm = rng.permutation(41)
    serial = batch.forward(obs, index, parallel=False)
    for parallel in (False, True):
        out = batch.forward(obs, index, parallel=parallel)
        assert out.tobytes() == serial.tobytes()
        shuffled = batch.forward(obs[perm], index[perm], parallel=parallel)
        assert shuffled.tobytes() == out[perm].tobytes()
        for r in range(41):
            alone = batch.forward(obs[r:r + 1], index[r:r + 1], parallel=parallel)
            assert alone[0].tobytes() == out[r].tobytes()
    np.testing.assert_array_equal(serial, _reference(genomes, obs, index))
    # A batch compiled from one genome alone gives that genome's rows the same bits.
    g = int(index[0])
    single = NetworkBatch.from_genomes([genomes[g]], v_max=ROBOT.v_max,
                                       omega_max=ROBOT.omega_max)
    rows = np.flatnonzero(index == g)
    assert single.forward(obs[rows], np.zeros(len(rows), np.int64)).tobytes() == \
        serial[rows].tobytes()


def test_forward_is_deterministic_across_calls_batches_and_threads():
    import numba

    genomes = _evolved(16, seed=12)
    rng = np.random.default_rng(13)
    index = rng.integers(0, 16, 600)  # over PARALLEL_MIN_ROWS: the threaded kernel
    obs = rng.normal(0.0, 1.0, size=(600, OBS_DIM))
    first = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    again = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    out = first.forward(obs, index)
    assert first.forward(obs, index).tobytes() == out.tobytes()
    assert again.forward(obs, index).tobytes() == out.tobytes()
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert first.forward(obs, index, parallel=True).tobytes() == out.tobytes()
    finally:
        numba.set_num_threads(threads)


def test_tanh_rational_accuracy_and_bits():
    xs = np.concatenate([np.linspace(-12.0, 12.0, 48_001), np.logspace(-300, 1, 601),
                         -np.logspace(-300, 1, 601), [TANH_CLAMP, 30.0, 1e300]])
    approx = np.array([tanh_rational(float(x)) for x in xs])
    exact = np.tanh(xs)
    nz = exact != 0.0
    assert np.max(np.abs(approx[nz] - exact[nz]) / np.abs(exact[nz])) < TANH_REL
    assert np.all(np.abs(approx) < 1.0)
    np.testing.assert_array_equal(approx, -np.array([tanh_rational(float(-x)) for x in xs]))
    # The compiled copy does the same operations: the same bits.
    assert all(_tanh(float(x)) == a for x, a in zip(xs[::7], approx[::7], strict=True))
    # Monotone up to |x| = 8.9; the fit's last ripple before the clamp dips by < 4e-9.
    grid = approx[:48_001]
    assert np.all(np.diff(grid[np.abs(xs[:48_001]) <= 8.9]) >= 0.0)
    assert grid.max() - tanh_rational(TANH_CLAMP) < 4e-9


def test_actions_agree_with_neat_python():
    """neat-python's FeedForwardNetwork.activate (math.tanh, its plain sum) on the same
    networks gives the kernel's actions within SEQUENTIAL_ATOL."""
    pytest.importorskip("neat")
    from ucmesl_cli.experiments.bench_forward import neat_python_actions, neat_python_networks

    genomes = _mixed_genomes() + _evolved(20, seed=14)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    nets = neat_python_networks(batch)
    rng = np.random.default_rng(15)
    obs = rng.normal(0.0, 1.0, size=(len(genomes), OBS_DIM))
    index = np.arange(len(genomes))
    ours = batch.forward(obs, index)
    theirs = neat_python_actions(nets, obs, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    assert np.abs(ours - theirs).max() <= SEQUENTIAL_ATOL


def test_float32_observations_are_computed_in_float64():
    genomes = _evolved(8, seed=2)
    batch = NetworkBatch.from_genomes(genomes, v_max=ROBOT.v_max, omega_max=ROBOT.omega_max)
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(16, OBS_DIM)).astype(np.float32)
    index = np.arange(16) % 8
    out = batch.forward(obs, index)
    np.testing.assert_array_equal(out, _reference(genomes, obs.astype(np.float64), index))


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
    atol = TANH_REL * max(ROBOT.v_max, ROBOT.omega_max)  # tanh_rational, not np.tanh
    np.testing.assert_allclose(batch.forward(obs[None], np.zeros(1, np.int64))[0], expected,
                               atol=atol)
    np.testing.assert_allclose(forward_reference(g, obs, v_max=ROBOT.v_max,
                                                 omega_max=ROBOT.omega_max), expected, atol=atol)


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
    np.testing.assert_array_equal(batch.forward(obs, np.zeros(5, np.int64)),
                                  _reference([g], obs, np.zeros(5, np.int64)))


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
