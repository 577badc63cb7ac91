"""Throughput of the batched NEAT forward pass (genome-steps/s): ``ucmesl bench forward``.

The benchmark lives in ``ucmesl_cli.experiments.bench_forward`` (64 paper-sized genomes, 64
and N rows, ``math.tanh`` alone, identity activations, neat-python's ``activate`` in the same
run if installed); this script runs that command with the same options.

Run: ``python benchmarks/bench_forward.py [--calls 200] [--rows 1024] [--threads 1] [--json]``.
"""

from __future__ import annotations

import sys

from ucmesl_cli.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", "forward", *sys.argv[1:]]))
