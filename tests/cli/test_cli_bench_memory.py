"""``ucmesl bench memory``: the JSON shape and sane numbers (no timing assertions)."""

from __future__ import annotations

import json
import math

from ucmesl_cli.cli.main import main


def test_bench_memory_json_at_smoke(capsys):
    rc = main(["bench", "memory", "--preset", "smoke", "--family", "rubble", "--batches", "2,4",
               "--steps", "3", "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    r = json.loads(out.out)
    assert r["benchmark"] == "memory" and r["batches"] == [2, 4] and r["steps"] == 3
    assert list(r["families"]) == ["rubble"]
    fam = r["families"]["rubble"]
    assert set(fam) == {"peak_mb", "imports_mb", "per_episode_mb", "fixed_mb"}
    peaks = fam["peak_mb"]
    assert set(peaks) == {"2", "4"}
    # A fresh interpreter with numpy, numba, gtsam and pymunk loaded holds well over 50 MB;
    # running a mission only adds to what the imports took.
    assert 50.0 < fam["imports_mb"] < min(peaks.values()) < 4096.0
    assert math.isfinite(fam["per_episode_mb"]) and abs(fam["per_episode_mb"]) < 100.0
    assert math.isclose(fam["per_episode_mb"], (peaks["4"] - peaks["2"]) / 2)
    assert math.isclose(fam["fixed_mb"], peaks["2"] - 2 * fam["per_episode_mb"])


def test_bench_memory_rejects_bad_batches(capsys):
    for bad in ("8", "32,8", "0,4", "a,b"):
        rc = main(["bench", "memory", "--preset", "smoke", "--batches", bad])
        err = capsys.readouterr().err
        assert rc != 0 and "--batches" in err and err.strip().count("\n") == 0, (bad, err)
