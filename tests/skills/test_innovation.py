"""Tests of the NEAT innovation tracker."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import add_connection, minimal_genome, split_connection

N_IN, N_OUT = 6, 2


def test_same_connection_gets_same_innovation():
    tracker = InnovationTracker(N_IN, N_OUT)
    a = tracker.connection(3, 9)
    b = tracker.connection(4, 9)
    assert a != b
    assert tracker.connection(3, 9) == a
    assert tracker.connection(9, 3) not in (a, b)
    assert tracker.n_connections == 3


def test_first_hidden_id_follows_fixed_nodes():
    tracker = InnovationTracker(N_IN, N_OUT)
    assert tracker.split_node(0) == N_IN + N_OUT + 1
    assert tracker.split_node(0) == N_IN + N_OUT + 1
    assert tracker.split_node(1) == N_IN + N_OUT + 2


def test_split_node_skips_ids_the_genome_holds():
    tracker = InnovationTracker(N_IN, N_OUT)
    first = tracker.split_node(5)
    second = tracker.split_node(5, taken=[first])
    assert second != first
    # The second occurrence is itself shared between genomes.
    assert tracker.split_node(5, taken=[first]) == second


def test_same_mutation_in_two_genomes_gets_same_numbers():
    tracker = InnovationTracker(N_IN, N_OUT)
    rng = np.random.default_rng(0)
    g1 = minimal_genome(N_IN, N_OUT, tracker, rng, 0.5)
    g2 = minimal_genome(N_IN, N_OUT, tracker, rng, 0.5)
    assert not np.array_equal(g1.conns["weight"], g2.conns["weight"])
    np.testing.assert_array_equal(g1.conns["innovation"], g2.conns["innovation"])
    innov = int(g1.conns["innovation"][2])
    s1 = split_connection(g1, innov, tracker)
    s2 = split_connection(g2, innov, tracker)
    np.testing.assert_array_equal(s1.nodes["id"], s2.nodes["id"])
    np.testing.assert_array_equal(s1.conns["innovation"], s2.conns["innovation"])
    hidden = int(s1.nodes["id"][-1])
    c1 = add_connection(s1, 0, hidden, 0.3, tracker)
    c2 = add_connection(s2, 0, hidden, -0.7, tracker)
    new1 = np.setdiff1d(c1.conns["innovation"], s1.conns["innovation"])
    new2 = np.setdiff1d(c2.conns["innovation"], s2.conns["innovation"])
    assert len(new1) == 1
    np.testing.assert_array_equal(new1, new2)


def _exercise(tracker: InnovationTracker, seed: int) -> list[int]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(40):
        s, d = rng.integers(0, 30, 2)
        out.append(tracker.connection(int(s), int(d)))
        out.append(tracker.split_node(int(rng.integers(0, 20)), taken=rng.integers(0, 40, 5)))
    return out


def test_state_round_trips_through_hdf5(tmp_path):
    tracker = InnovationTracker(N_IN, N_OUT)
    _exercise(tracker, 1)
    path = tmp_path / "tracker.h5"
    with h5py.File(path, "w") as f:
        group = f.create_group("innovation")
        for key, value in tracker.state().items():
            if isinstance(value, np.ndarray):
                group.create_dataset(key, data=value)
            else:
                group.attrs[key] = value
    with h5py.File(path, "r") as f:
        group = f["innovation"]
        state = {k: group[k][()] for k in group} | dict(group.attrs)
    resumed = InnovationTracker.from_state(state)
    assert resumed.n_connections == tracker.n_connections
    assert resumed.n_splits == tracker.n_splits
    # Resuming continues with exactly the numbers the original would hand out.
    assert _exercise(resumed, 2) == _exercise(tracker, 2)
    for key, value in resumed.state().items():
        np.testing.assert_array_equal(value, tracker.state()[key])


def test_empty_state_round_trips():
    tracker = InnovationTracker(N_IN, N_OUT)
    resumed = InnovationTracker.from_state(tracker.state())
    assert resumed.connection(1, 8) == tracker.connection(1, 8) == 0


def test_from_state_rejects_bad_state():
    tracker = InnovationTracker(N_IN, N_OUT)
    tracker.connection(0, 7)
    state = tracker.state()
    with pytest.raises(ValueError, match="lacks"):
        InnovationTracker.from_state({k: v for k, v in state.items() if k != "split_node"})
    with pytest.raises(ValueError, match="next_innovation"):
        InnovationTracker.from_state(state | {"next_innovation": 0})
