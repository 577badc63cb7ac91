"""Compiled batched forward pass of many NEAT networks at once (Sec. 5.1).

:class:`NetworkBatch` compiles a list of genomes into flat arrays: for each genome its nodes
in topological-level order (inputs, then the bias, then hidden and output nodes by depth),
and its enabled connections grouped by destination node, in that order (CSR), each node's
sorted by the source's position. All genomes are concatenated with offsets, so one numba
kernel, parallel over rows, evaluates rows that each use a different topology (in evolution,
a batch of robots may run as many genomes). Small batches run the same row kernel on one
thread (``PARALLEL_MIN_ROWS``).

A node's weighted sum runs in :data:`CHAINS` independent partial sums: its j-th incoming edge
(in the stored order) goes to chain ``j % 4``, chain 0 starts from the node's bias, and the
chains are combined as ``(c0 + c1) + (c2 + c3)``. The order is fixed by the genome alone, so
a row's result does not depend on the batch, the other rows or the threads; for a node with
at most three connections it is the plain sequential sum. ``tanh`` is :func:`tanh_rational`,
a rational approximation (relative error < 3.8e-8), not libm's.

The action of Sec. 5.1 comes from the two tanh outputs y_v, y_omega (output ids in order):
``v = (y_v + 1) / 2 * v_max`` in [0, v_max] and ``omega = y_omega * omega_max`` in
[-omega_max, omega_max].

:func:`forward_reference` is the slow, obvious per-node evaluation the kernel is tested
against: the same summation order and the same ``tanh``, so the same bits.
"""

from __future__ import annotations

import math

import numpy as np
from numba import uint64

from ucmesl_cli._jit import njit, prange
from ucmesl_cli.skills.genome import (
    ACT_ELU,
    ACT_IDENTITY,
    ACT_TANH,
    NODE_BIAS,
    NODE_INPUT,
    NODE_OUTPUT,
    Genome,
)
from ucmesl_cli.skills.variation import topological_order, validate_genome

N_ACTIONS = 2
"""Outputs of a skill network: v and omega (Sec. 5.1)."""

PARALLEL_MIN_ROWS = 256
"""Batches with fewer rows run on one thread: a 64-row batch takes tens of microseconds, less
than waking the thread pool costs on a busy machine; see ``ucmesl bench forward``."""


CHAINS = 4
"""Independent partial sums per node: edge j of a node goes to chain ``j % CHAINS``."""

TANH_CLAMP = 9.0
"""|x| beyond which :func:`tanh_rational` returns its value at the clamp, 1 - 3.71e-8."""


def tanh_rational(x: float) -> float:
    """tanh(x) as ``x * P(x^2) / Q(x^2)`` on [-9, 9], clamped outside: relative error < 3.8e-8.

    P has degree 6 and Q degree 3 in ``y = x^2`` (a least-squares fit of tanh(x)/x, weighted
    towards the relative error); both are evaluated by Estrin's scheme, whose dependent chain
    is shorter than Horner's. On [-9, 9] the relative error against tanh is at most 6.7e-9;
    beyond, the clamped value 1 - 3.71e-8 is at most 3.71e-8 from tanh, and |result| < 1
    everywhere (the action box holds). It is monotone up to |x| = 8.9; the fit's last ripple
    before the clamp dips by 3.1e-9. Plain Python floats here and the compiled copy
    ``_tanh`` do the same IEEE operations in the same order (numba contracts no multiply-add
    without fastmath): the same bits.
    """
    x = min(max(x, -TANH_CLAMP), TANH_CLAMP)
    y = x * x
    y2 = y * y
    p = (((0.9999999934638863 + 0.13084027195038295 * y)
          + (0.00310397490554156 + 1.1154492788942465e-05 * y) * y2)
         + ((-2.0225909739114702e-08 + 5.27824399920819e-11 * y)
            + -8.489388144244582e-14 * y2) * (y2 * y2))
    q = (1.0 + 0.46417354319626924 * y) + (0.024495253932357342
                                           + 0.00025461717888875814 * y) * y2
    return x * p / q


_tanh = njit(cache=True, inline="always")(tanh_rational)


@njit(cache=True, inline="always")
def _activate(code: int, x: float) -> float:
    if code == ACT_TANH:
        return _tanh(x)
    if code == ACT_ELU:
        return x if x > 0.0 else math.expm1(x)
    return x


@njit(cache=True, inline="always")  # LLVM kept it a call; inlined, the pass is 10-15% faster
def _forward_row(r, obs, genome_index, node_offset, node_act, node_bias, edge_ptr, edge_src,
                 edge_weight, out_local, v_max, omega_max, scratch, out):
    n_in = obs.shape[1]
    g = genome_index[r]
    # Unsigned node and edge positions and sources: numba guards every signed index against
    # a negative value (wraparound), a compare and select per gather that these skip.
    base = uint64(node_offset[g])
    n_nodes = uint64(node_offset[g + 1]) - base
    val = scratch[r]
    for i in range(n_in):
        val[i] = obs[r, i]
    val[n_in] = 1.0
    one, two, three, four = uint64(1), uint64(2), uint64(3), uint64(4)
    k = uint64(n_in + 1)
    while k < n_nodes:
        gk = base + k
        # CHAINS = 4 partial sums, edge j into chain j % 4, chain 0 from the bias: four
        # independent adds in flight instead of one dependent chain.
        c0 = node_bias[gk]
        c1 = 0.0
        c2 = 0.0
        c3 = 0.0
        e, e_end = uint64(edge_ptr[gk]), uint64(edge_ptr[gk + one])
        while e + four <= e_end:
            c0 += edge_weight[e] * val[edge_src[e]]
            c1 += edge_weight[e + one] * val[edge_src[e + one]]
            c2 += edge_weight[e + two] * val[edge_src[e + two]]
            c3 += edge_weight[e + three] * val[edge_src[e + three]]
            e += four
        if e < e_end:
            c0 += edge_weight[e] * val[edge_src[e]]
            if e + one < e_end:
                c1 += edge_weight[e + one] * val[edge_src[e + one]]
                if e + two < e_end:
                    c2 += edge_weight[e + two] * val[edge_src[e + two]]
        val[k] = _activate(node_act[gk], (c0 + c1) + (c2 + c3))
        k += one
    # Sec. 5.1: tanh outputs scaled onto [0, v_max] x [-omega_max, omega_max].
    out[r, 0] = 0.5 * (val[out_local[g, 0]] + 1.0) * v_max
    out[r, 1] = val[out_local[g, 1]] * omega_max


# error_model="numpy": no ZeroDivisionError check on tanh_rational's division (its
# denominator is >= 1), a compare and branch per node on the chain; x1.4 on 64 rows.
@njit(cache=True, parallel=True, error_model="numpy")
def _forward_parallel(obs, genome_index, node_offset, node_act, node_bias, edge_ptr, edge_src,
                      edge_weight, out_local, v_max, omega_max, scratch, out):
    for r in prange(obs.shape[0]):
        _forward_row(r, obs, genome_index, node_offset, node_act, node_bias, edge_ptr, edge_src,
                     edge_weight, out_local, v_max, omega_max, scratch, out)


@njit(cache=True, error_model="numpy")
def _forward_serial(obs, genome_index, node_offset, node_act, node_bias, edge_ptr, edge_src,
                    edge_weight, out_local, v_max, omega_max, scratch, out):
    for r in range(obs.shape[0]):
        _forward_row(r, obs, genome_index, node_offset, node_act, node_bias, edge_ptr, edge_src,
                     edge_weight, out_local, v_max, omega_max, scratch, out)


@njit(cache=True)
def _index_in_range(genome_index, n_genomes):  # pragma: no cover
    for i in range(genome_index.shape[0]):
        if genome_index[i] < 0 or genome_index[i] >= n_genomes:
            return False
    return True


def _levels(genome: Genome) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth level of every node over enabled edges, and enabled edges as node positions."""
    ids = genome.nodes["id"]
    on = genome.conns[genome.conns["enabled"]]
    src = np.searchsorted(ids, on["src"])
    dst = np.searchsorted(ids, on["dst"])
    order = topological_order(len(ids), src, dst)
    if order is None:
        raise ValueError("cycle: the connection genes are not feed-forward")
    level = np.zeros(len(ids), dtype=np.int64)
    by_src = np.argsort(src, kind="stable")
    ptr = np.searchsorted(src[by_src], np.arange(len(ids) + 1))
    children = dst[by_src]
    for i in order:
        kids = children[ptr[i]:ptr[i + 1]]
        level[kids] = np.maximum(level[kids], level[i] + 1)
    return level, src, dst


class NetworkBatch:
    """Many NEAT networks compiled into one flat, level-ordered CSR structure.

    Build with :meth:`from_genomes`; evaluate with :meth:`forward`.

    Attributes:
        n_genomes: number of compiled genomes G.
        n_in: observation size shared by every genome.
        node_offset: (G + 1,) start of each genome's nodes in the flat node arrays.
        node_id: (total_nodes,) genome node id of each flat node (for inspection).
        node_level: (total_nodes,) depth level; inputs and the bias are level 0.
        node_act: (total_nodes,) activation code of each flat node.
        node_bias: (total_nodes,) node bias added before the activation.
        edge_ptr: (total_nodes + 1,) incoming-edge range of each flat node.
        edge_src: (total_edges,) uint32 local (within-genome) position of each edge's source.
        edge_weight: (total_edges,) weights of the enabled connections.
        out_local: (G, 2) local positions of the v and omega outputs.
        max_nodes: nodes of the largest genome (row scratch size).
    """

    def __init__(self, *, node_offset: np.ndarray, node_id: np.ndarray, node_level: np.ndarray,
                 node_act: np.ndarray, node_bias: np.ndarray, edge_ptr: np.ndarray,
                 edge_src: np.ndarray, edge_weight: np.ndarray, out_local: np.ndarray,
                 n_in: int, v_max: float, omega_max: float) -> None:
        self.node_offset = node_offset
        self.node_id = node_id
        self.node_level = node_level
        self.node_act = node_act
        self.node_bias = node_bias
        self.edge_ptr = edge_ptr
        self.edge_src = edge_src
        self.edge_weight = edge_weight
        self.out_local = out_local
        self.n_in = int(n_in)
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)
        self.n_genomes = len(node_offset) - 1
        self.max_nodes = int(np.diff(node_offset).max()) if self.n_genomes else 0
        self._scratch = np.empty((0, self.max_nodes), dtype=np.float64)

    @classmethod
    def from_genomes(cls, genomes: list[Genome], *, v_max: float,
                     omega_max: float) -> NetworkBatch:
        """Compile ``genomes`` (validated first).

        Args:
            genomes: G genomes with the same ``n_in`` and ``n_out == 2``.
            v_max: maximum linear speed (``cfg.robot.v_max``).
            omega_max: maximum angular speed (``cfg.robot.omega_max``).

        Raises:
            ValueError: if the list is empty, a genome is invalid, or the sizes differ.
        """
        if len(genomes) == 0:
            raise ValueError("NetworkBatch needs at least one genome")
        n_in = genomes[0].n_in
        offsets, ids, levels, acts, biases, n_edges, srcs, weights, outs = \
            [0], [], [], [], [], [], [], [], []
        for k, genome in enumerate(genomes):
            validate_genome(genome)
            if genome.n_in != n_in or genome.n_out != N_ACTIONS:
                raise ValueError(f"genome {k}: n_in={genome.n_in}, n_out={genome.n_out}; "
                                 f"expected {n_in} and {N_ACTIONS}")
            level, src, dst = _levels(genome)
            kinds = genome.nodes["kind"]
            fixed_in = (kinds == NODE_INPUT) | (kinds == NODE_BIAS)
            # Inputs and the bias keep their ids as positions; the rest follow by depth.
            rest = np.flatnonzero(~fixed_in)
            rest = rest[np.lexsort((genome.nodes["id"][rest], level[rest]))]
            order = np.concatenate([np.arange(n_in + 1), rest])
            local = np.empty(len(order), dtype=np.int64)
            local[order] = np.arange(len(order))
            edge_order = np.lexsort((local[src], local[dst]))
            on = genome.conns[genome.conns["enabled"]]
            offsets.append(offsets[-1] + len(order))
            ids.append(genome.nodes["id"][order])
            levels.append(level[order])
            acts.append(genome.nodes["activation"][order].astype(np.int64))
            biases.append(genome.nodes["bias"][order])
            n_edges.append(np.bincount(local[dst], minlength=len(order)))
            srcs.append(local[src][edge_order])
            weights.append(on["weight"][edge_order])
            outs.append(local[np.flatnonzero(kinds == NODE_OUTPUT)])
        edge_ptr = np.concatenate([[0], np.cumsum(np.concatenate(n_edges))]).astype(np.int64)
        return cls(
            node_offset=np.asarray(offsets, dtype=np.int64), node_id=np.concatenate(ids),
            node_level=np.concatenate(levels), node_act=np.concatenate(acts),
            node_bias=np.concatenate(biases).astype(np.float64), edge_ptr=edge_ptr,
            edge_src=np.concatenate(srcs).astype(np.uint32),
            edge_weight=np.concatenate(weights).astype(np.float64),
            out_local=np.stack(outs).astype(np.int64), n_in=n_in, v_max=v_max,
            omega_max=omega_max)

    def forward(self, obs: np.ndarray, genome_index: np.ndarray, *,
                parallel: bool | None = None) -> np.ndarray:
        """Actions of N robots, row ``r`` using genome ``genome_index[r]``.

        Args:
            obs: (N, n_in) float32 or float64 observations o_t (computed in float64).
            genome_index: (N,) int index into the compiled genomes.
            parallel: spread rows over the numba threads; None does so from
                ``PARALLEL_MIN_ROWS`` rows on. Both paths give identical results.

        Returns:
            (N, 2) float64 actions (v, omega), already scaled to the action box (Sec. 5.1).
        """
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        genome_index = np.ascontiguousarray(genome_index, dtype=np.int64)
        if obs.ndim != 2 or obs.shape[1] != self.n_in:
            raise ValueError(f"obs must be (N, {self.n_in}), got {obs.shape}")
        n = obs.shape[0]
        if genome_index.shape != (n,):
            raise ValueError(f"genome_index must be ({n},), got {genome_index.shape}")
        if not _index_in_range(genome_index, self.n_genomes):
            raise ValueError(f"genome_index must lie in [0, {self.n_genomes})")
        # Node values are scratch (every entry a row reads is written first in that call):
        # one buffer is kept and grown, not allocated per call.
        if self._scratch.shape[0] < n:
            self._scratch = np.empty((n, self.max_nodes), dtype=np.float64)
        scratch = self._scratch
        out = np.empty((n, N_ACTIONS), dtype=np.float64)
        if parallel is None:
            parallel = obs.shape[0] >= PARALLEL_MIN_ROWS
        kernel = _forward_parallel if parallel else _forward_serial
        kernel(obs, genome_index, self.node_offset, self.node_act, self.node_bias, self.edge_ptr,
               self.edge_src, self.edge_weight, self.out_local, self.v_max, self.omega_max,
               scratch, out)
        return out


def forward_reference(genome: Genome, obs: np.ndarray, *, v_max: float,
                      omega_max: float) -> np.ndarray:
    """Slow per-node evaluation of one genome by recursion over dicts (test reference).

    Each node's sum is the kernel's: its incoming edges ordered by the source's position
    (inputs and the bias by id, then the other nodes by depth, then id), edge j added to
    chain ``j % CHAINS``, chain 0 starting from the bias, the chains combined as
    ``(c0 + c1) + (c2 + c3)``; ``tanh`` is :func:`tanh_rational`.

    Args:
        genome: a valid genome with two outputs.
        obs: (n_in,) observation.
        v_max: maximum linear speed.
        omega_max: maximum angular speed.

    Returns:
        (2,) action (v, omega).
    """
    obs = np.asarray(obs, dtype=np.float64)
    node = {int(n["id"]): n for n in genome.nodes}
    incoming: dict[int, list[tuple[int, float]]] = {i: [] for i in node}
    for c in genome.conns:
        if c["enabled"]:
            incoming[int(c["dst"])].append((int(c["src"]), float(c["weight"])))
    depth: dict[int, int] = {}

    def level(i: int) -> int:  # the longest path of enabled edges into node i
        if i not in depth:
            depth[i] = max((level(j) + 1 for j, _ in incoming[i]), default=0)
        return depth[i]

    def position(i: int) -> tuple[int, int, int]:
        if node[i]["kind"] in (NODE_INPUT, NODE_BIAS):
            return (0, 0, i)
        return (1, level(i), i)

    value: dict[int, float] = {}

    def evaluate(i: int) -> float:
        if i not in value:
            kind = node[i]["kind"]
            if kind == NODE_INPUT:
                value[i] = float(obs[i])
            elif kind == NODE_BIAS:
                value[i] = 1.0
            else:
                chains = [float(node[i]["bias"])] + [0.0] * (CHAINS - 1)
                edges = sorted(incoming[i], key=lambda edge: position(edge[0]))
                for j, (src, w) in enumerate(edges):
                    chains[j % CHAINS] += w * evaluate(src)
                s = (chains[0] + chains[1]) + (chains[2] + chains[3])
                act = node[i]["activation"]
                if act == ACT_TANH:
                    value[i] = tanh_rational(s)
                elif act == ACT_ELU:
                    value[i] = s if s > 0.0 else math.expm1(s)
                elif act == ACT_IDENTITY:
                    value[i] = s
        return value[i]

    y_v, y_omega = (evaluate(int(i)) for i in sorted(
        int(n["id"]) for n in genome.nodes if n["kind"] == NODE_OUTPUT))
    return np.array([0.5 * (y_v + 1.0) * v_max, y_omega * omega_max])
