"""NEAT genomes (Sec. 5.1, App. A.4): node and connection genes as plain numpy tables.

A genome is two structured arrays, so it can be stored in HDF5 as tables (never pickled):

* ``nodes``: one row per node, fields ``id`` (int64), ``kind`` (int8: NODE_INPUT, NODE_BIAS,
  NODE_OUTPUT, NODE_HIDDEN), ``activation`` (int8: ACT_TANH, ACT_ELU, ACT_IDENTITY),
  ``bias`` (float64). Input node ids are ``0 .. n_in-1``, the bias node is ``n_in``, output ids
  are ``n_in+1 .. n_in+n_out``; hidden ids are larger and come from the innovation tracker.
* ``conns``: one row per connection gene, fields ``innovation`` (int64, global), ``src``,
  ``dst`` (int64 node ids), ``weight`` (float64), ``enabled`` (bool).

Networks are feed-forward: no enabled or disabled connection may close a cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NODE_INPUT = 0
NODE_BIAS = 1
NODE_OUTPUT = 2
NODE_HIDDEN = 3

ACT_TANH = 0
ACT_ELU = 1
ACT_IDENTITY = 2

NODE_DTYPE = np.dtype([("id", np.int64), ("kind", np.int8), ("activation", np.int8),
                       ("bias", np.float64)])
CONN_DTYPE = np.dtype([("innovation", np.int64), ("src", np.int64), ("dst", np.int64),
                       ("weight", np.float64), ("enabled", np.bool_)])


@dataclass
class Genome:
    """A NEAT genome: node genes and connection genes."""

    nodes: np.ndarray
    """Structured array of NODE_DTYPE."""
    conns: np.ndarray
    """Structured array of CONN_DTYPE, sorted by innovation."""
    n_in: int
    """Number of observation inputs (excluding the bias node)."""
    n_out: int
    """Number of outputs (2: v and omega)."""

    @property
    def n_hidden(self) -> int:
        """Number of hidden nodes."""
        return int(np.count_nonzero(self.nodes["kind"] == NODE_HIDDEN))

    @property
    def n_enabled(self) -> int:
        """Number of enabled connections."""
        return int(np.count_nonzero(self.conns["enabled"]))

    def copy(self) -> Genome:
        """A deep copy."""
        return Genome(self.nodes.copy(), self.conns.copy(), self.n_in, self.n_out)
