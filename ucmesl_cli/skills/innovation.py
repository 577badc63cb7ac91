"""Global innovation numbers for NEAT structural mutations (Sec. 5.3, App. A.4).

NEAT aligns two genomes by the historical origin of their genes [Stanley & Miikkulainen 2002]:
the same structural change must get the same numbers wherever it happens. The tracker keeps

* one innovation number per connection ``(src, dst)``: asking twice, from any genome, returns the
  same number;
* one hidden node id per split: splitting connection ``innovation`` gives the same new node id
  in every genome. A genome can hold a split's node already (crossover may re-enable a split
  connection next to the node that replaced it), so splits are keyed by ``(innovation,
  occurrence)`` and the next occurrence is used when the first id is taken.

The mapping is kept for the whole run, not reset every iteration as in the original NEAT: the
same mutation found in different MAP-Elites iterations then still aligns in crossover. The
tracker is plain integers, so :meth:`InnovationTracker.state` can be written to HDF5 and
:meth:`InnovationTracker.from_state` resumes a run with exactly the same numbering.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np


class InnovationTracker:
    """Hands out connection innovation numbers and hidden node ids.

    Args:
        n_in: observation inputs of every genome (bias excluded).
        n_out: outputs of every genome.

    Node ids ``0 .. n_in + n_out`` are the inputs, the bias and the outputs (see
    ``ucmesl_cli.skills.genome``); hidden ids start at ``n_in + n_out + 1``.
    """

    def __init__(self, n_in: int, n_out: int) -> None:
        if n_in < 1 or n_out < 1:
            raise ValueError(f"n_in and n_out must be >= 1, got n_in={n_in}, n_out={n_out}")
        self.n_in = int(n_in)
        self.n_out = int(n_out)
        self.next_innovation = 0
        self.next_node_id = self.n_in + self.n_out + 1
        self._conn: dict[tuple[int, int], int] = {}
        self._split: dict[tuple[int, int], int] = {}

    @property
    def n_connections(self) -> int:
        """Number of distinct connections ``(src, dst)`` seen so far."""
        return len(self._conn)

    @property
    def n_splits(self) -> int:
        """Number of distinct ``(innovation, occurrence)`` splits seen so far."""
        return len(self._split)

    def connection(self, src: int, dst: int) -> int:
        """The innovation number of connection ``src -> dst``, new if never seen."""
        key = (int(src), int(dst))
        innov = self._conn.get(key)
        if innov is None:
            innov = self.next_innovation
            self._conn[key] = innov
            self.next_innovation += 1
        return innov

    def split_node(self, innovation: int, taken: Iterable[int] = ()) -> int:
        """The hidden node id that replaces connection ``innovation`` when it is split.

        Args:
            innovation: innovation number of the connection being split.
            taken: node ids already in the genome; the first occurrence whose id is not taken
                is returned, so a genome never gets a duplicate node.

        Returns:
            The node id (the same in every genome that makes this split).
        """
        taken = set(int(t) for t in taken)
        occurrence = 0
        while True:
            key = (int(innovation), occurrence)
            node = self._split.get(key)
            if node is None:
                node = self.next_node_id
                self._split[key] = node
                self.next_node_id += 1
            if node not in taken:
                return node
            occurrence += 1

    def state(self) -> dict[str, Any]:
        """Everything needed to resume: plain ints and int64 arrays (HDF5-friendly).

        Returns:
            Dict with ``n_in``, ``n_out``, ``next_innovation``, ``next_node_id`` (ints),
            ``conn_keys`` (M, 2) src/dst, ``conn_innovation`` (M,), ``split_keys`` (S, 2)
            innovation/occurrence and ``split_node`` (S,).
        """
        conn_keys = np.array(list(self._conn.keys()), dtype=np.int64).reshape(-1, 2)
        conn_innov = np.array(list(self._conn.values()), dtype=np.int64)
        split_keys = np.array(list(self._split.keys()), dtype=np.int64).reshape(-1, 2)
        split_node = np.array(list(self._split.values()), dtype=np.int64)
        return {
            "n_in": self.n_in,
            "n_out": self.n_out,
            "next_innovation": self.next_innovation,
            "next_node_id": self.next_node_id,
            "conn_keys": conn_keys,
            "conn_innovation": conn_innov,
            "split_keys": split_keys,
            "split_node": split_node,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> InnovationTracker:
        """Rebuild a tracker from :meth:`state` (values may be numpy scalars or h5py data).

        Raises:
            ValueError: if a key is missing or the tables are inconsistent.
        """
        required = ("n_in", "n_out", "next_innovation", "next_node_id", "conn_keys",
                    "conn_innovation", "split_keys", "split_node")
        missing = [k for k in required if k not in state]
        if missing:
            raise ValueError(f"innovation tracker state lacks {', '.join(missing)}")
        tracker = cls(int(state["n_in"]), int(state["n_out"]))
        tracker.next_innovation = int(state["next_innovation"])
        tracker.next_node_id = int(state["next_node_id"])
        conn_keys = np.asarray(state["conn_keys"], dtype=np.int64).reshape(-1, 2)
        conn_innov = np.asarray(state["conn_innovation"], dtype=np.int64).reshape(-1)
        split_keys = np.asarray(state["split_keys"], dtype=np.int64).reshape(-1, 2)
        split_node = np.asarray(state["split_node"], dtype=np.int64).reshape(-1)
        if len(conn_keys) != len(conn_innov) or len(split_keys) != len(split_node):
            raise ValueError("innovation tracker state: key and value tables differ in length")
        if len(conn_innov) and conn_innov.max() >= tracker.next_innovation:
            raise ValueError("innovation tracker state: next_innovation is not past every number")
        if len(split_node) and split_node.max() >= tracker.next_node_id:
            raise ValueError("innovation tracker state: next_node_id is not past every node id")
        tracker._conn = {(int(s), int(d)): int(i)
                         for (s, d), i in zip(conn_keys, conn_innov, strict=True)}
        tracker._split = {(int(i), int(k)): int(n)
                          for (i, k), n in zip(split_keys, split_node, strict=True)}
        return tracker
