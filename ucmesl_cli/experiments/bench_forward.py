"""``ucmesl bench forward``: throughput of the batched NEAT forward pass (genome-steps/s).

64 different genomes of a paper-sized evolved topology (the minimal (OBS_DIM + 1) x 2
connections, then 20 add-node and 80 add-connection mutations: 20 hidden nodes, ~366 enabled
connections) are compiled into one :class:`~ucmesl_cli.skills.network.NetworkBatch`.
``forward`` is timed on 64 rows (one genome each, the serial kernel: one thread) and on
``rows`` rows (``rows / 64`` robots per genome), serial and over the numba threads; each
figure is the median of ``calls`` calls after a warm-up.

If neat-python is installed (``pip install 'ucmesl-cli[bench]'``; import name ``neat``), the
same 64 networks are built as ``neat.nn.FeedForwardNetwork`` objects (each node's links, bias
and activation as compiled here, the bias node fed as an extra input of 1.0) and ``activate``
is timed on the same 64 rows in the same run. neat-python's own ``tanh`` activation scales
its input by 2.5, so the plain ``math.tanh`` is passed to it instead. Its actions, and those
of :func:`~ucmesl_cli.skills.network.forward_reference`, are compared with the kernel's.

Two floors of the kernel are reported too: ``math.tanh`` once per hidden and output node of
the 64 rows, timed alone in a compiled loop; and the kernel itself with every activation the
identity, i.e. what the connections' sums alone cost.
"""

from __future__ import annotations

import copy
import math
import platform
from typing import Any

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli._version import __version__
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.bench import median_seconds
from ucmesl_cli.skills.genome import ACT_ELU, ACT_IDENTITY, ACT_TANH, Genome
from ucmesl_cli.skills.network import NetworkBatch, forward_reference

GENOMES = 64
"""Genomes compiled into the benchmark's batch, and rows of the headline figure."""

NEAT_PYTHON_NOTE = "neat-python is not installed (pip install 'ucmesl-cli[bench]')"


def typical_genomes(n: int, seed: int = 0) -> list[Genome]:
    """``n`` genomes with 20 hidden nodes and ~120 connections beyond the minimal ones."""
    from ucmesl_cli.config import NeatConfig
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.skills.innovation import InnovationTracker
    from ucmesl_cli.skills.variation import (
        minimal_genome,
        mutate_add_connection,
        mutate_add_node,
    )

    rng = np.random.default_rng(seed)
    neat = NeatConfig()
    tracker = InnovationTracker(OBS_DIM, 2)
    genomes = []
    for _ in range(n):
        g = minimal_genome(OBS_DIM, 2, tracker, rng, neat.init_weight_std)
        for _ in range(20):
            g = mutate_add_node(g, tracker, rng)
        for _ in range(80):
            g = mutate_add_connection(g, tracker, rng, weight_std=neat.init_weight_std)
        genomes.append(g)
    return genomes


def _elu(x: float) -> float:
    return x if x > 0.0 else math.expm1(x)


def _identity(x: float) -> float:
    return x


def neat_python_networks(batch: NetworkBatch) -> list | None:
    """The compiled genomes as neat-python ``FeedForwardNetwork`` objects (None without it).

    Network ``g`` takes ``n_in + 1`` inputs (the observation, then 1.0 for the bias node)
    and returns the v and omega outputs' tanh values; see :func:`neat_python_actions`.
    """
    try:
        from neat.nn import FeedForwardNetwork
    except ImportError:
        return None
    acts = {ACT_TANH: math.tanh, ACT_ELU: _elu, ACT_IDENTITY: _identity}
    nets = []
    for g in range(batch.n_genomes):
        base, end = int(batch.node_offset[g]), int(batch.node_offset[g + 1])
        evals = []
        for k in range(batch.n_in + 1, end - base):
            e0, e1 = batch.edge_ptr[base + k], batch.edge_ptr[base + k + 1]
            links = [(int(s), float(w)) for s, w in zip(batch.edge_src[e0:e1],
                                                        batch.edge_weight[e0:e1], strict=True)]
            evals.append((k, acts[int(batch.node_act[base + k])], sum,
                          float(batch.node_bias[base + k]), 1.0, links))
        nets.append(FeedForwardNetwork(list(range(batch.n_in + 1)),
                                       [int(i) for i in batch.out_local[g]], evals))
    return nets


def neat_python_actions(nets: list, obs: np.ndarray, *, v_max: float,
                        omega_max: float) -> np.ndarray:
    """(N, 2) actions of ``nets[r]`` on ``obs[r]``, scaled as the kernel's (Sec. 5.1)."""
    y = np.array([net.activate([*map(float, o), 1.0]) for net, o in zip(nets, obs, strict=True)])
    return np.column_stack([0.5 * (y[:, 0] + 1.0) * v_max, y[:, 1] * omega_max])


@njit(cache=True)
def _tanh_loop(x, out):  # pragma: no cover
    for i in range(x.shape[0]):
        out[i] = math.tanh(x[i])


def _neat_python_version() -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("neat-python")
    except PackageNotFoundError:
        return None


def bench_forward(*, calls: int = 200, rows: int = 1024, threads: int | None = None,
                  seed: int = 0) -> dict[str, Any]:
    """Genome-steps/s of ``NetworkBatch.forward`` on 64 paper-sized genomes, and neat-python's.

    Args:
        calls: timed calls per figure (median); neat-python gets ``max(5, calls // 10)``.
        rows: rows of the second figure (a multiple of 64 is even over the genomes).
        threads: numba threads for the parallel figure (default: numba's setting).
        seed: seed of the genomes and the observations.

    Returns:
        The JSON object of ``ucmesl bench forward --json``.
    """
    import numba

    before = numba.get_num_threads()
    if threads:
        most = int(numba.config.NUMBA_NUM_THREADS)
        if not 1 <= threads <= most:
            raise UcmeslError(f"--threads must be between 1 and {most} (numba's thread pool), "
                              f"got {threads}")
        numba.set_num_threads(threads)
    try:
        return _bench_forward(calls=calls, rows=rows, seed=seed)
    finally:
        numba.set_num_threads(before)


def _bench_forward(*, calls: int, rows: int, seed: int) -> dict[str, Any]:
    import numba

    from ucmesl_cli.config import RobotConfig
    from ucmesl_cli.layout import OBS_DIM

    robot = RobotConfig()
    genomes = typical_genomes(GENOMES, seed=seed)
    batch = NetworkBatch.from_genomes(genomes, v_max=robot.v_max, omega_max=robot.omega_max)
    rng = np.random.default_rng(seed + 1)
    obs = rng.random((GENOMES, OBS_DIM))
    index = np.arange(GENOMES, dtype=np.int64)
    ours = batch.forward(obs, index, parallel=False)  # compile / load the cache
    sec64 = median_seconds(lambda: batch.forward(obs, index, parallel=False), calls)

    obs_n = rng.random((rows, OBS_DIM))
    index_n = np.arange(rows, dtype=np.int64) % GENOMES
    per_rows = {}
    for parallel in (False, True):
        batch.forward(obs_n, index_n, parallel=parallel)
        sec = median_seconds(lambda p=parallel: batch.forward(obs_n, index_n, parallel=p), calls)
        per_rows["parallel" if parallel else "serial"] = {
            "us_per_call": sec * 1e6, "genome_steps_per_s": rows / sec}

    n_act = int(batch.node_offset[-1]) - GENOMES * (OBS_DIM + 1)
    xs, ys = rng.normal(0.0, 2.0, n_act), np.empty(n_act)
    sec_tanh = median_seconds(lambda: _tanh_loop(xs, ys), calls)
    linear = copy.copy(batch)
    linear.node_act = np.full_like(batch.node_act, ACT_IDENTITY)
    linear._scratch = np.empty((0, batch.max_nodes))
    linear.forward(obs, index, parallel=False)
    sec_linear = median_seconds(lambda: linear.forward(obs, index, parallel=False), calls)

    reference = np.stack([forward_reference(g, o, v_max=robot.v_max, omega_max=robot.omega_max)
                          for g, o in zip(genomes, obs, strict=True)])
    result: dict[str, Any] = {
        "benchmark": "forward",
        "genomes": GENOMES,
        "hidden_nodes_mean": float(np.mean([g.n_hidden for g in genomes])),
        "connections_mean": float(np.mean([g.n_enabled for g in genomes])),
        "calls": calls,
        "genome_steps_per_s": GENOMES / sec64,
        "us_per_call": sec64 * 1e6,
        "rows": rows,
        "rows_serial": per_rows["serial"],
        "rows_parallel": per_rows["parallel"],
        "numba_threads": int(numba.get_num_threads()),
        "tanh_alone": {"calls": n_act, "us": sec_tanh * 1e6,
                       "genome_steps_per_s": GENOMES / sec_tanh},
        "identity_activations_genome_steps_per_s": GENOMES / sec_linear,
        "max_abs_diff_vs_reference": float(np.abs(ours - reference).max()),
        "neat_python": None,
        "speedup_vs_neat_python": None,
        "max_abs_diff_vs_neat_python": None,
        "ucmesl_version": __version__,
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
    }
    nets = neat_python_networks(batch)
    if nets is None:
        result["neat_python_note"] = NEAT_PYTHON_NOTE
        return result
    theirs = neat_python_actions(nets, obs, v_max=robot.v_max, omega_max=robot.omega_max)
    rows_in = [[*map(float, o), 1.0] for o in obs]

    def activate_all():
        return [net.activate(row) for net, row in zip(nets, rows_in, strict=True)]

    sec_np = median_seconds(activate_all, max(5, calls // 10))
    # The kernel again right after, so that the ratio compares runs of the same moment.
    sec_k = median_seconds(lambda: batch.forward(obs, index, parallel=False), calls)
    result["neat_python"] = {"version": _neat_python_version(),
                             "genome_steps_per_s": GENOMES / sec_np,
                             "us_per_call": sec_np * 1e6,
                             "kernel_genome_steps_per_s": GENOMES / sec_k}
    result["speedup_vs_neat_python"] = sec_np / sec_k
    result["max_abs_diff_vs_neat_python"] = float(np.abs(ours - theirs).max())
    return result
