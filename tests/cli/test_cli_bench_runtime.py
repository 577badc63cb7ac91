"""``ucmesl bench runtime``: the JSON shape and sane numbers (no timing assertions)."""

from __future__ import annotations

import json
import math

from tests.selectors.learned_helpers import save_crafted
from tests.selectors.skill_helpers import ROWS
from ucmesl_cli.cli.main import main
from ucmesl_cli.config import load_config
from ucmesl_cli.experiments.bench import GENERATED_ELITES, generated_library
from ucmesl_cli.layout import OBS_DIM


def _bench(capsys, *extra):
    rc = main(["bench", "runtime", "--preset", "smoke", "--calls", "20", "--json", *extra])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


def _positive(d):
    return all(isinstance(d[k], float) and math.isfinite(d[k]) and d[k] > 0
               for k in ("median", "p99")) and d["p99"] >= d["median"]


def test_bench_runtime_json_on_a_generated_archive(capsys):
    r = _bench(capsys, "--batch", "3")
    assert set(r["selector_ms"]) >= {"median", "p99", "rule", "learned"}
    assert _positive(r["selector_ms"]) and _positive(r["skill_ms"])
    assert _positive(r["selector_ms"]["rule"]) and _positive(r["selector_ms"]["learned"])
    assert r["selector_ms"]["median"] == r["selector_ms"]["learned"]["median"]
    assert [b["batch"] for b in r["batches"]] == [1, 3]
    for b in r["batches"]:
        assert _positive(b["skill_ms"]) and all(_positive(v) for v in b["selector_ms"].values())
    assert r["elites"] == GENERATED_ELITES and r["archive"].startswith("generated")
    assert r["learned_weights"] == "random weights"
    assert r["paper_ms"] == {"selector": 0.5, "skill": 1.2}
    assert r["connections_mean"] == (OBS_DIM + 1) * 2  # fully connected o_t -> 2 starts


def test_bench_runtime_on_an_archive_file(tmp_path, capsys):
    path = save_crafted(tmp_path / "skills.h5")
    r = _bench(capsys, "--archive", str(path))
    assert r["elites"] == len(ROWS) and r["archive"] == str(path)
    assert [b["batch"] for b in r["batches"]] == [1, load_config("smoke").compute.batch]
    assert _positive(r["selector_ms"]) and _positive(r["skill_ms"])
    rc = main(["bench", "runtime", "--archive", str(tmp_path / "none.h5")])
    assert rc == 1 and "no such file" in capsys.readouterr().err


def test_generated_library_has_distinct_cells_and_genomes_of_the_observation():
    lib = generated_library(load_config("smoke"), k=50)
    assert len({tuple(c) for c in lib.cells.tolist()}) == 50
    assert all(g.n_in == OBS_DIM for g in lib.genomes)
    assert ((lib.descriptors >= 0) & (lib.descriptors <= 1)).all()
