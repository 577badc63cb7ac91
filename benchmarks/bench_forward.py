"""Throughput of the batched NEAT forward pass (genome-steps/s).

64 different genomes of a typical evolved size (the minimal (OBS_DIM + 1) x 2 connections, then
20 add-node and 80 add-connection mutations: 20 hidden nodes, ~120 connections added) are
compiled into one NetworkBatch; ``forward`` is timed for N = 64 rows (one genome each) and
N = 1024 rows (16 robots per genome), on one thread and over the numba threads, median of
``--calls`` calls after a warm-up.

Run: ``python benchmarks/bench_forward.py [--calls 50] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from ucmesl_cli.bench import median_seconds
from ucmesl_cli.config import NeatConfig, RobotConfig
from ucmesl_cli.layout import OBS_DIM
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
    obs = rng.random(OBS_DIM)
    sec = median_seconds(lambda: forward_reference(genomes[0], obs, v_max=robot.v_max,
                                                    omega_max=robot.omega_max), 20)
    print(f"forward_reference: median {sec * 1e3:.2f} ms/genome-step over 20 calls")


if __name__ == "__main__":
    main()
