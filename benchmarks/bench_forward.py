"""Throughput of the batched NEAT forward pass (genome-steps/s).

64 different genomes of a typical evolved size (the minimal (OBS_DIM + 1) x 2 connections, then
20 add-node and 80 add-connection mutations: 20 hidden nodes, ~120 connections added) are
compiled into one NetworkBatch; ``forward`` is timed for N = 64 rows (one genome each) and
N = 1024 rows (16 robots per genome), on one thread and over the numba threads, median of
``--calls`` calls after a warm-up.

If neat-python is installed (``pip install neat-python``; optional), the same 64 networks
are also built as ``neat.nn.FeedForwardNetwork`` objects (each node's links, bias and
activation as compiled here, the bias node fed as an extra input of 1.0) and
``activate`` is timed on the same 64 rows in the same run. neat-python's own ``tanh``
activation scales its input by 2.5, so the plain ``math.tanh`` is passed to it instead, and
its actions are checked against the kernel's.

Two floors of the kernel are printed too: one ``math.tanh`` per hidden and output node, timed
alone in a compiled loop over as many values; and the kernel itself on the same 64 rows with
every activation the identity, i.e. what the connections' sums alone cost.

Run: ``python benchmarks/bench_forward.py [--calls 50] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import copy
import math
import time

import numba
import numpy as np

from ucmesl_cli.config import NeatConfig, RobotConfig
from ucmesl_cli.experiments.bench import median_seconds
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.skills.genome import ACT_ELU, ACT_IDENTITY, ACT_TANH
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.network import NetworkBatch, forward_reference
from ucmesl_cli.skills.variation import minimal_genome, mutate_add_connection, mutate_add_node


def typical_genomes(n: int, seed: int = 0) -> list:
    """``n`` genomes with 20 hidden nodes and ~120 connections beyond the minimal ones."""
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


def neat_python_networks(batch: NetworkBatch) -> list | None:
    """The compiled genomes as neat-python ``FeedForwardNetwork`` objects (None without it)."""
    try:
        from neat.nn import FeedForwardNetwork
    except ImportError:
        return None
    acts = {ACT_TANH: math.tanh, ACT_ELU: lambda x: x if x > 0.0 else math.expm1(x)}
    nets = []
    for g in range(batch.n_genomes):
        base, end = batch.node_offset[g], batch.node_offset[g + 1]
        evals = []
        for k in range(batch.n_in + 1, end - base):
            e0, e1 = batch.edge_ptr[base + k], batch.edge_ptr[base + k + 1]
            links = [(int(s), float(w)) for s, w in zip(batch.edge_src[e0:e1],
                                                        batch.edge_weight[e0:e1], strict=True)]
            evals.append((k, acts.get(int(batch.node_act[base + k]), lambda x: x), sum,
                          float(batch.node_bias[base + k]), 1.0, links))
        nets.append(FeedForwardNetwork(list(range(batch.n_in + 1)),
                                       [int(i) for i in batch.out_local[g]], evals))
    return nets


@numba.njit(cache=True)
def _tanh_loop(x, out):  # pragma: no cover
    for i in range(x.shape[0]):
        out[i] = math.tanh(x[i])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=50, help="timed calls per case (>= 20)")
    parser.add_argument("--threads", type=int, default=None, help="numba threads")
    args = parser.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    robot = RobotConfig()
    genomes = typical_genomes(64)
    t0 = time.perf_counter()
    batch = NetworkBatch.from_genomes(genomes, v_max=robot.v_max, omega_max=robot.omega_max)
    build = time.perf_counter() - t0
    print(f"genomes: 64, hidden {genomes[0].n_hidden}, enabled connections "
          f"{np.mean([g.n_enabled for g in genomes]):.0f}, genes "
          f"{np.mean([len(g.conns) for g in genomes]):.0f}; numba threads "
          f"{numba.get_num_threads()}; build {build * 1e3:.1f} ms")
    rng = np.random.default_rng(1)
    for n in (64, 1024):
        obs = rng.random((n, OBS_DIM)).astype(np.float32)
        index = np.arange(n, dtype=np.int64) % 64
        for parallel in (False, True):
            batch.forward(obs, index, parallel=parallel)  # compile / load the cache
            sec = median_seconds(
                lambda o=obs, i=index, p=parallel: batch.forward(o, i, parallel=p), args.calls)
            kind = "parallel" if parallel else "serial  "
            print(f"forward N={n:5d} {kind}: median {sec * 1e6:8.1f} us/call over "
                  f"{args.calls} calls, {n / sec:12,.0f} genome-steps/s")
    n_act = sum(int(batch.node_offset[g + 1] - batch.node_offset[g]) - OBS_DIM - 1
                for g in range(64))
    xs, ys = rng.normal(0.0, 2.0, n_act), np.empty(n_act)
    sec = median_seconds(lambda: _tanh_loop(xs, ys), args.calls)
    print(f"math.tanh alone, {n_act} calls (one per hidden/output node of the 64 rows): "
          f"{sec * 1e6:.1f} us, a floor of {64 / sec:,.0f} genome-steps/s")
    # The same kernel with every node's activation the identity: what the sums alone cost.
    linear = copy.copy(batch)
    linear.node_act = np.full_like(batch.node_act, ACT_IDENTITY)
    obs = rng.random((64, OBS_DIM))
    index = np.arange(64, dtype=np.int64)
    linear.forward(obs, index, parallel=False)
    sec_lin = median_seconds(lambda: linear.forward(obs, index, parallel=False), args.calls)
    sec_act = median_seconds(lambda: batch.forward(obs, index, parallel=False), args.calls)
    print(f"the kernel with identity activations, N=64 serial: {sec_lin * 1e6:.1f} us/call, "
          f"{64 / sec_lin:,.0f} genome-steps/s (with them, in the same run: "
          f"{64 / sec_act:,.0f}; {int(batch.edge_ptr[-1]) / 64:.0f} "
          f"connections per genome)")
    nets = neat_python_networks(batch)
    if nets is None:
        print("neat-python: not installed (pip install neat-python), comparison skipped")
    else:
        obs = rng.random((64, OBS_DIM))
        rows = [[*map(float, o), 1.0] for o in obs]
        ref = batch.forward(obs, np.arange(64))

        def activate_all():
            return [net.activate(row) for net, row in zip(nets, rows, strict=True)]

        y = np.array(activate_all())
        act = np.column_stack([0.5 * (y[:, 0] + 1.0) * robot.v_max, y[:, 1] * robot.omega_max])
        sec_np = median_seconds(activate_all, max(5, args.calls // 10))
        sec_k = median_seconds(lambda: batch.forward(obs, np.arange(64)), args.calls)
        print(f"neat-python activate, 64 rows of 64 genomes: {sec_np * 1e3:.2f} ms/step, "
              f"{64 / sec_np:,.0f} genome-steps/s; kernel {64 / sec_k:,.0f} "
              f"(x{sec_np / sec_k:,.0f}); max |action difference| "
              f"{np.abs(act - ref).max():.1e}")
    obs = rng.random(OBS_DIM)
    sec = median_seconds(lambda: forward_reference(genomes[0], obs, v_max=robot.v_max,
                                                    omega_max=robot.omega_max), 20)
    print(f"forward_reference: median {sec * 1e3:.2f} ms/genome-step over 20 calls")


if __name__ == "__main__":
    main()
