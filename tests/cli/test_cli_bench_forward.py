"""``ucmesl bench forward``: the JSON shape, sane numbers, and the actions' agreement with the
reference and neat-python (no timing assertions)."""

from __future__ import annotations

import builtins
import json
import math

import pytest

from ucmesl_cli.cli.main import main
from ucmesl_cli.experiments import bench_forward as bf

NEAT_ATOL = 5e-7
"""Kernel against neat-python (math.tanh, plain sums): see tests/skills/test_network.py."""


def _bench(capsys, *extra):
    rc = main(["bench", "forward", "--calls", "5", "--rows", "128", "--json", *extra])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


def _rate(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_bench_forward_json(capsys):
    r = _bench(capsys, "--threads", "1")
    assert r["benchmark"] == "forward" and r["genomes"] == 64 and r["rows"] == 128
    assert r["hidden_nodes_mean"] == 20 and 300 < r["connections_mean"] < 400
    assert _rate(r["genome_steps_per_s"]) and _rate(r["us_per_call"])
    assert r["genome_steps_per_s"] == pytest.approx(64 / r["us_per_call"] * 1e6)
    for kind in ("rows_serial", "rows_parallel"):
        assert _rate(r[kind]["genome_steps_per_s"]) and _rate(r[kind]["us_per_call"])
    assert r["numba_threads"] == 1
    assert _rate(r["tanh_alone"]["us"]) and _rate(r["identity_activations_genome_steps_per_s"])
    assert r["max_abs_diff_vs_reference"] == 0.0  # the reference sums in the kernel's order
    if r["neat_python"] is None:
        assert "not installed" in r["neat_python_note"]
    else:
        assert _rate(r["neat_python"]["genome_steps_per_s"])
        assert _rate(r["speedup_vs_neat_python"])
        assert 0.0 <= r["max_abs_diff_vs_neat_python"] <= NEAT_ATOL


def test_bench_forward_without_neat_python(monkeypatch, capsys):
    real_import = builtins.__import__

    def no_neat(name, *args, **kwargs):
        if name == "neat" or name.startswith("neat."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_neat)
    r = _bench(capsys)
    assert r["neat_python"] is None and r["speedup_vs_neat_python"] is None
    assert r["max_abs_diff_vs_neat_python"] is None
    assert r["neat_python_note"] == bf.NEAT_PYTHON_NOTE
    assert _rate(r["genome_steps_per_s"])


def test_bench_forward_table_and_bad_options(capsys):
    assert main(["bench", "forward", "--calls", "3", "--rows", "64"]) == 0
    out = capsys.readouterr().out
    assert "64 rows, one thread" in out and "max |action - reference|: 0.0e+00" in out
    assert main(["bench", "forward", "--calls", "0"]) == 1
    assert "--calls" in capsys.readouterr().err


def test_bench_forward_more_threads_than_the_pool_is_a_one_line_error(capsys):
    import numba

    most = int(numba.config.NUMBA_NUM_THREADS)
    before = numba.get_num_threads()
    assert main(["bench", "forward", "--calls", "3", "--threads", str(most + 1)]) == 1
    err = capsys.readouterr().err
    assert f"--threads must be between 1 and {most}" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert numba.get_num_threads() == before
