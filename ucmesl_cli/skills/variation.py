"""NEAT variation (Sec. 5.3, Alg. 1 line 9, App. A.4): mutations, crossover, genome checks.

Every operator returns a new :class:`~ucmesl_cli.skills.genome.Genome` and leaves its inputs
untouched. Networks stay feed-forward: no connection gene, enabled or disabled, may close a
cycle, so a disabled gene can be re-enabled by crossover without creating one.

Hidden nodes are kept only while they have at least one incoming and one outgoing connection
gene: :func:`mutate_delete_connection` (and crossover repair) drop hidden nodes left without
either, with their remaining genes. Such a node contributes nothing to the outputs (its node
bias is 0 for every node these operators create), so pruning never changes the network
function beyond the deleted connection, and the hidden-node count stays meaningful.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ucmesl_cli.config import NeatConfig
from ucmesl_cli.skills.genome import (
    ACT_ELU,
    ACT_IDENTITY,
    ACT_TANH,
    CONN_DTYPE,
    NODE_BIAS,
    NODE_DTYPE,
    NODE_HIDDEN,
    NODE_INPUT,
    NODE_OUTPUT,
    Genome,
)
from ucmesl_cli.skills.innovation import InnovationTracker

ACTIVATIONS: dict[str, int] = {"tanh": ACT_TANH, "elu": ACT_ELU}
"""Names accepted for ``NeatConfig.activation`` and their genome codes (Sec. 5.1: tanh or ELU)."""


def activation_code(name: str) -> int:
    """The genome activation code of ``name`` ("tanh" or "elu"); raises ValueError otherwise."""
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(
            f"unknown activation {name!r}; choose one of {', '.join(ACTIVATIONS)}") from None


# --- checks ----------------------------------------------------------------------------------


def topological_order(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Kahn order of positions ``0..n-1`` under edges ``src -> dst``; None if there is a cycle."""
    indeg = np.bincount(dst, minlength=n).tolist()
    by_src = np.argsort(src, kind="stable")
    ptr = np.searchsorted(src[by_src], np.arange(n + 1)).tolist()
    children = dst[by_src].tolist()
    stack = [i for i in range(n) if indeg[i] == 0]
    order = []
    while stack:
        i = stack.pop()
        order.append(i)
        for c in children[ptr[i]:ptr[i + 1]]:
            indeg[c] -= 1
            if indeg[c] == 0:
                stack.append(c)
    return np.array(order, dtype=np.int64) if len(order) == n else None


def _positions(genome: Genome) -> tuple[np.ndarray, np.ndarray]:
    """Positions in ``genome.nodes`` of every connection's src and dst (nodes sorted by id)."""
    ids = genome.nodes["id"]
    return np.searchsorted(ids, genome.conns["src"]), np.searchsorted(ids, genome.conns["dst"])


def is_acyclic(genome: Genome) -> bool:
    """Whether the connection genes (enabled and disabled) form no cycle."""
    ids = np.sort(genome.nodes["id"])
    src = np.searchsorted(ids, genome.conns["src"])
    dst = np.searchsorted(ids, genome.conns["dst"])
    if np.any(src >= len(ids)) or np.any(dst >= len(ids)):
        raise ValueError("is_acyclic: a connection refers to a node that does not exist")
    return topological_order(len(ids), src, dst) is not None


def validate_genome(genome: Genome) -> None:
    """Check that ``genome`` is a well-formed feed-forward NEAT genome.

    Raises:
        ValueError: naming the first problem found: wrong dtypes, duplicate node ids, missing or
            misplaced input/bias/output nodes, bad kinds or activations, duplicate innovations
            or connections, unsorted genes, dangling endpoints, connections into an input or
            the bias, non-finite values, or a cycle.
    """
    nodes, conns, n_in, n_out = genome.nodes, genome.conns, genome.n_in, genome.n_out
    if nodes.dtype != NODE_DTYPE or conns.dtype != CONN_DTYPE:
        raise ValueError("genome tables must use NODE_DTYPE and CONN_DTYPE")
    if n_in < 1 or n_out < 1:
        raise ValueError(f"genome needs n_in >= 1 and n_out >= 1, got {n_in}, {n_out}")
    ids, kinds = nodes["id"], nodes["kind"]
    uniq, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"duplicate node ids {uniq[counts > 1].tolist()}")
    if np.any(np.diff(ids) <= 0):
        raise ValueError("node genes must be sorted by id")
    bad_kind = ~np.isin(kinds, (NODE_INPUT, NODE_BIAS, NODE_OUTPUT, NODE_HIDDEN))
    if np.any(bad_kind):
        raise ValueError(f"bad kinds at ids {ids[bad_kind].tolist()}")
    bad_act = ~np.isin(nodes["activation"], (ACT_TANH, ACT_ELU, ACT_IDENTITY))
    if np.any(bad_act):
        raise ValueError(f"bad activations at ids {ids[bad_act].tolist()}")
    n_fixed = n_in + 1 + n_out
    expected = np.concatenate([np.full(n_in, NODE_INPUT), [NODE_BIAS], np.full(n_out, NODE_OUTPUT)])
    if len(ids) < n_fixed or not np.array_equal(ids[:n_fixed], np.arange(n_fixed)):
        raise ValueError(f"node ids 0..{n_fixed - 1} must be the {n_in} inputs, the bias and "
                         f"the {n_out} outputs")
    if not np.array_equal(kinds[:n_fixed], expected):
        raise ValueError("bad kinds: ids 0..n_in-1 must be inputs, n_in the bias, then outputs")
    if np.any(kinds[n_fixed:] != NODE_HIDDEN):
        raise ValueError(f"bad kinds: ids above {n_fixed - 1} must be hidden nodes")
    # Sec. 5.1 scales a tanh output layer onto the action box.
    if np.any(nodes["activation"][n_in + 1:n_fixed] != ACT_TANH):
        raise ValueError("output nodes must use the tanh activation (Sec. 5.1)")
    if not np.all(np.isfinite(nodes["bias"])) or not np.all(np.isfinite(conns["weight"])):
        raise ValueError("non-finite node bias or connection weight")
    innov = conns["innovation"]
    if np.any(innov < 0):
        raise ValueError("negative innovation numbers")
    if np.any(np.diff(innov) == 0):
        raise ValueError(f"duplicate innovations {np.unique(innov[1:][np.diff(innov) == 0]).tolist()}")
    if np.any(np.diff(innov) < 0):
        raise ValueError("connection genes must be sorted by innovation")
    dangling = ~np.isin(conns["src"], ids) | ~np.isin(conns["dst"], ids)
    if np.any(dangling):
        raise ValueError(f"dangling endpoints in connections {innov[dangling].tolist()}")
    pairs = conns["src"] * (int(ids.max()) + 1) + conns["dst"]
    if len(np.unique(pairs)) != len(pairs):
        raise ValueError("duplicate connections: two genes join the same (src, dst)")
    into_fixed_in = conns["dst"] <= n_in
    if np.any(into_fixed_in):
        raise ValueError(f"connections {innov[into_fixed_in].tolist()} lead into an input or the bias")
    src, dst = _positions(genome)
    if topological_order(len(ids), src, dst) is None:
        raise ValueError("cycle: the connection genes are not feed-forward")


# --- construction ----------------------------------------------------------------------------


def _fixed_nodes(n_in: int, n_out: int) -> np.ndarray:
    nodes = np.zeros(n_in + 1 + n_out, dtype=NODE_DTYPE)
    nodes["id"] = np.arange(len(nodes))
    nodes["kind"][:n_in] = NODE_INPUT
    nodes["kind"][n_in] = NODE_BIAS
    nodes["kind"][n_in + 1:] = NODE_OUTPUT
    nodes["activation"][:n_in + 1] = ACT_IDENTITY
    nodes["activation"][n_in + 1:] = ACT_TANH
    return nodes


def _genome(nodes: np.ndarray, conns: np.ndarray, like: Genome) -> Genome:
    """A genome with node genes sorted by id and connection genes sorted by innovation."""
    nodes = nodes[np.argsort(nodes["id"], kind="stable")]
    conns = conns[np.argsort(conns["innovation"], kind="stable")]
    return Genome(nodes, conns, like.n_in, like.n_out)


def _conn_rows(tracker: InnovationTracker, pairs: Sequence[tuple[int, int]],
               weights: Sequence[float]) -> np.ndarray:
    rows = np.zeros(len(pairs), dtype=CONN_DTYPE)
    for k, ((s, d), w) in enumerate(zip(pairs, weights, strict=True)):
        rows[k] = (tracker.connection(s, d), s, d, w, True)
    return rows


def minimal_genome(n_in: int, n_out: int, tracker: InnovationTracker, rng: np.random.Generator,
                   weight_std: float, connection_fraction: float = 1.0) -> Genome:
    """The App. A.4 initial genome: inputs and bias connected to the outputs, no hidden.

    Args:
        n_in: observation inputs (``OBS_DIM`` for skills).
        n_out: outputs (2: v and omega).
        tracker: innovation tracker of the run (every minimal genome shares its numbers).
        rng: source of the initial weights (and of the connections kept).
        weight_std: std of the N(0, weight_std) initial weights (``NeatConfig.init_weight_std``).
        connection_fraction: share of the input -> output pairs connected, drawn at random
            for this genome (``NeatConfig.init_connection_fraction``; 1 is App. A.4's fully
            connected start). The bias -> output connections are always there.

    Returns:
        A genome with ``round(connection_fraction * n_in) * n_out + n_out`` enabled
        connections (``(n_in + 1) * n_out`` when fully connected).
    """
    if tracker.n_in != n_in or tracker.n_out != n_out:
        raise ValueError(f"tracker is for n_in={tracker.n_in}, n_out={tracker.n_out}, "
                         f"not {n_in}, {n_out}")
    if not 0.0 < connection_fraction <= 1.0:
        raise ValueError(f"connection_fraction must be in (0, 1], got {connection_fraction}")
    nodes = _fixed_nodes(n_in, n_out)
    if connection_fraction >= 1.0:
        pairs = [(s, n_in + 1 + o) for o in range(n_out) for s in range(n_in + 1)]
    else:
        k = max(1, int(round(connection_fraction * n_in)))
        pairs = []
        for o in range(n_out):
            chosen = np.sort(rng.choice(n_in, size=k, replace=False))
            pairs += [(int(s), n_in + 1 + o) for s in chosen] + [(n_in, n_in + 1 + o)]
    conns = _conn_rows(tracker, pairs, rng.normal(0.0, weight_std, len(pairs)))
    return _genome(nodes, conns, Genome(nodes, conns, n_in, n_out))


# --- mutations -------------------------------------------------------------------------------


def mutate_weights(genome: Genome, rng: np.random.Generator, sigma: float) -> Genome:
    """Perturb every connection weight: theta <- theta + N(0, sigma) (Alg. 1 line 9)."""
    child = genome.copy()
    child.conns["weight"] += rng.normal(0.0, sigma, len(child.conns))
    return child


def split_connection(genome: Genome, innovation: int, tracker: InnovationTracker, *,
                     activation: int = ACT_TANH) -> Genome:
    """Split enabled connection ``innovation`` s -> d into s -> h -> d (NEAT add-node).

    The old gene is disabled; s -> h gets weight 1 and h -> d the old weight, so the network
    function changes only by the hidden activation (exactly preserved with ACT_IDENTITY).
    """
    row = np.flatnonzero(genome.conns["innovation"] == innovation)
    if len(row) != 1 or not genome.conns["enabled"][row[0]]:
        raise ValueError(f"no enabled connection with innovation {innovation} to split")
    old = genome.conns[row[0]]
    s, d = int(old["src"]), int(old["dst"])
    h = tracker.split_node(innovation, taken=genome.nodes["id"])
    conns = genome.conns.copy()
    conns["enabled"][row[0]] = False
    new = _conn_rows(tracker, [(s, h), (h, d)], [1.0, float(old["weight"])])
    node = np.array([(h, NODE_HIDDEN, activation, 0.0)], dtype=NODE_DTYPE)
    return _genome(np.concatenate([genome.nodes, node]), np.concatenate([conns, new]), genome)


def mutate_add_node(genome: Genome, tracker: InnovationTracker, rng: np.random.Generator, *,
                    activation: int = ACT_TANH) -> Genome:
    """Split a uniformly chosen enabled connection (see :func:`split_connection`)."""
    enabled = np.flatnonzero(genome.conns["enabled"])
    if len(enabled) == 0:
        return genome.copy()
    pick = enabled[rng.integers(len(enabled))]
    return split_connection(genome, int(genome.conns["innovation"][pick]), tracker,
                            activation=activation)


def _reachability(genome: Genome) -> np.ndarray:
    """(n, n) bool: ``reach[i, j]`` when node position j is reachable from i (or j == i)."""
    n = len(genome.nodes)
    src, dst = _positions(genome)
    order = topological_order(n, src, dst)
    if order is None:
        raise ValueError("cycle: the connection genes are not feed-forward")
    reach = np.eye(n, dtype=bool)
    by_src = np.argsort(src, kind="stable")
    ptr = np.searchsorted(src[by_src], np.arange(n + 1))
    children = dst[by_src]
    for i in order[::-1]:
        kids = children[ptr[i]:ptr[i + 1]]
        if len(kids):
            reach[i] |= reach[kids].any(axis=0)
    return reach


def add_connection(genome: Genome, src: int, dst: int, weight: float,
                   tracker: InnovationTracker) -> Genome:
    """Add the enabled connection ``src -> dst``; raises ValueError if it is not allowed."""
    ids = genome.nodes["id"]
    if src not in ids or dst not in ids:
        raise ValueError(f"connection {src} -> {dst} names a node that does not exist")
    if dst <= genome.n_in:
        raise ValueError(f"connection {src} -> {dst} leads into an input or the bias")
    if np.any((genome.conns["src"] == src) & (genome.conns["dst"] == dst)):
        raise ValueError(f"connection {src} -> {dst} already exists")
    ps, pd = np.searchsorted(ids, [src, dst])
    if _reachability(genome)[pd, ps]:
        raise ValueError(f"connection {src} -> {dst} would close a cycle")
    new = _conn_rows(tracker, [(int(src), int(dst))], [float(weight)])
    return _genome(genome.nodes.copy(), np.concatenate([genome.conns, new]), genome)


def mutate_add_connection(genome: Genome, tracker: InnovationTracker,
                          rng: np.random.Generator, *, weight_std: float) -> Genome:
    """Add a connection between two nodes not yet connected, uniformly over the allowed pairs.

    Allowed: any source, a hidden or output destination, no existing gene for the pair, and no
    path from the destination back to the source (so no cycle, including output -> hidden).
    The new weight is N(0, weight_std). A genome with no allowed pair is returned unchanged.
    """
    kinds = genome.nodes["kind"]
    targets = np.flatnonzero((kinds == NODE_HIDDEN) | (kinds == NODE_OUTPUT))
    reach = _reachability(genome)
    src, dst = _positions(genome)
    adj = np.zeros_like(reach)
    adj[src, dst] = True
    allowed = ~reach[targets] & ~adj[:, targets].T
    flat = np.flatnonzero(allowed)
    if len(flat) == 0:
        return genome.copy()
    t, s = divmod(int(flat[rng.integers(len(flat))]), len(genome.nodes))
    ids = genome.nodes["id"]
    new = _conn_rows(tracker, [(int(ids[s]), int(ids[targets[t]]))],
                     [rng.normal(0.0, weight_std)])
    return _genome(genome.nodes.copy(), np.concatenate([genome.conns, new]), genome)


def _prune_hidden(nodes: np.ndarray, conns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop hidden nodes without an incoming or an outgoing gene, until none is left."""
    while True:
        hidden = nodes["id"][nodes["kind"] == NODE_HIDDEN]
        dead = hidden[~np.isin(hidden, conns["dst"]) | ~np.isin(hidden, conns["src"])]
        if len(dead) == 0:
            return nodes, conns
        nodes = nodes[~np.isin(nodes["id"], dead)]
        conns = conns[~np.isin(conns["src"], dead) & ~np.isin(conns["dst"], dead)]


def mutate_delete_connection(genome: Genome, rng: np.random.Generator) -> Genome:
    """Delete a uniformly chosen enabled connection gene, then prune orphaned hidden nodes."""
    enabled = np.flatnonzero(genome.conns["enabled"])
    if len(enabled) == 0:
        return genome.copy()
    keep = np.ones(len(genome.conns), dtype=bool)
    keep[enabled[rng.integers(len(enabled))]] = False
    nodes, conns = _prune_hidden(genome.nodes.copy(), genome.conns[keep])
    return _genome(nodes, conns, genome)


# --- crossover -------------------------------------------------------------------------------


def _drop_cycles(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Keep mask: add edges in order and drop each one that would close a cycle."""
    children: list[list[int]] = [[] for _ in range(n)]
    keep = np.ones(len(src), dtype=bool)
    for k, (s, d) in enumerate(zip(src.tolist(), dst.tolist(), strict=True)):
        seen, stack = {d}, [d]
        while stack and s not in seen:
            for c in children[stack.pop()]:
                if c not in seen:
                    seen.add(c)
                    stack.append(c)
        if s in seen:
            keep[k] = False
        else:
            children[s].append(d)
    return keep


def crossover(a: Genome, b: Genome, fitness_a: float, fitness_b: float,
              rng: np.random.Generator) -> Genome:
    """NEAT crossover aligned by innovation number.

    Matching genes (same innovation) come from either parent with probability 1/2, weight and
    enabled flag together; disjoint and excess genes come from the fitter parent. On equal
    fitness they come from both, and any gene that would then close a cycle is dropped (older
    innovations win), followed by the same hidden-node pruning as deletion.

    Returns:
        The child genome (valid and acyclic when both parents are).
    """
    if (a.n_in, a.n_out) != (b.n_in, b.n_out):
        raise ValueError("crossover parents differ in n_in or n_out")
    if fitness_b > fitness_a:
        a, b = b, a
    tie = fitness_a == fitness_b
    _, ia, ib = np.intersect1d(a.conns["innovation"], b.conns["innovation"],
                               return_indices=True)
    if np.any(a.conns["src"][ia] != b.conns["src"][ib]) or \
            np.any(a.conns["dst"][ia] != b.conns["dst"][ib]):
        raise ValueError("crossover parents use one innovation for different connections; "
                         "they must come from the same InnovationTracker")
    conns = a.conns.copy()
    from_b = rng.random(len(ia)) < 0.5
    conns[ia[from_b]] = b.conns[ib[from_b]]
    _, na, nb = np.intersect1d(a.nodes["id"], b.nodes["id"], return_indices=True)
    nodes = a.nodes.copy()
    node_from_b = rng.random(len(na)) < 0.5
    nodes[na[node_from_b]] = b.nodes[nb[node_from_b]]
    if not tie:
        return _genome(nodes, conns, a)
    conns = np.concatenate([conns, b.conns[~np.isin(b.conns["innovation"], a.conns["innovation"])]])
    nodes = np.concatenate([nodes, b.nodes[~np.isin(b.nodes["id"], a.nodes["id"])]])
    child = _genome(nodes, conns, a)
    src, dst = _positions(child)
    keep = _drop_cycles(len(child.nodes), src, dst)
    if np.all(keep):
        return child
    nodes, conns = _prune_hidden(child.nodes, child.conns[keep])
    return _genome(nodes, conns, a)


# --- Alg. 1 line 9 ---------------------------------------------------------------------------


def selection_probabilities(quality: np.ndarray, temperature: float | None) -> np.ndarray:
    """Parent probabilities: uniform (``temperature`` None, Alg. 1) or softmax(Q / tau)."""
    quality = np.asarray(quality, dtype=np.float64)
    if temperature is None:
        return np.full(len(quality), 1.0 / len(quality))
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    # Sec. 5.3: sampling "proportional to quality with temperature tau", read as softmax(Q / tau).
    z = (quality - quality.max()) / temperature
    p = np.exp(z)
    return p / p.sum()


def reproduce(parents: list[Genome], parent_quality: Sequence[float] | np.ndarray,
              n_offspring: int, cfg: NeatConfig, tracker: InnovationTracker,
              rng: np.random.Generator, *, temperature: float | None = None,
              lineage: list[tuple[int, int]] | None = None) -> list[Genome]:
    """Generate offspring by NEAT variation (Alg. 1 line 9, App. A.4 probabilities).

    For each offspring: draw a parent; with ``cfg.p_crossover`` draw a second, different parent
    and cross them (:func:`crossover` with their qualities); then, each independently, mutate
    the weights with ``cfg.p_weight``, add a node with ``cfg.p_add_node``, add a connection
    with ``cfg.p_add_conn`` and delete one with ``cfg.p_del_conn``.

    Args:
        parents: candidate parents (the filled archive cells, or the initial population).
        parent_quality: (len(parents),) quality Q of each parent.
        n_offspring: number of offspring N_p.
        cfg: NEAT configuration.
        tracker: innovation tracker of the run (updated in place).
        rng: the only source of randomness.
        temperature: None draws parents uniformly (Alg. 1 line 7); a value tau draws them with
            probability softmax(Q / tau) (Sec. 5.3).
        lineage: if given, one ``(i, j)`` per offspring is appended: the indices of its
            parents in ``parents`` (``j == i`` without crossover).

    Returns:
        ``n_offspring`` new genomes; the parents are not modified.
    """
    quality = np.asarray(parent_quality, dtype=np.float64).reshape(-1)
    if len(parents) == 0:
        raise ValueError("reproduce needs at least one parent")
    if len(quality) != len(parents):
        raise ValueError(f"{len(parents)} parents but {len(quality)} qualities")
    if temperature is not None and not np.all(np.isfinite(quality)):
        raise ValueError("quality-proportional selection needs finite parent qualities")
    hidden_act = activation_code(cfg.activation)
    p = selection_probabilities(quality, temperature)
    offspring = []
    for _ in range(n_offspring):
        i = int(rng.choice(len(parents), p=p))
        if len(parents) > 1 and rng.random() < cfg.p_crossover:
            p_mate = p.copy()
            p_mate[i] = 0.0
            if p_mate.sum() <= 0.0:  # the softmax put all its mass on parent i
                p_mate = np.ones(len(parents))
                p_mate[i] = 0.0
            j = int(rng.choice(len(parents), p=p_mate / p_mate.sum()))
            child = crossover(parents[i], parents[j], quality[i], quality[j], rng)
        else:
            j = i
            child = parents[i].copy()
        if lineage is not None:
            lineage.append((i, j))
        if rng.random() < cfg.p_weight:
            child = mutate_weights(child, rng, cfg.sigma_weight)
        if rng.random() < cfg.p_add_node:
            child = mutate_add_node(child, tracker, rng, activation=hidden_act)
        if rng.random() < cfg.p_add_conn:
            child = mutate_add_connection(child, tracker, rng, weight_std=cfg.init_weight_std)
        if rng.random() < cfg.p_del_conn:
            child = mutate_delete_connection(child, rng)
        offspring.append(child)
    return offspring
