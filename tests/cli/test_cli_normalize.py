"""``ucmesl normalize`` and ``ucmesl evolve --norm`` end to end: the numbers, not just "ran".

The percentiles must be numpy's 1st/99th percentiles of the pilot samples stored in the file
(App. A.1), and an evolve run given that file must normalise with exactly those ranges:
each elite's descriptor is the mean over its episodes of clip((raw - p1) / (p99 - p1), 0, 1)
(Eq. A1-A3; per-episode normalisation, see docs/deviations.md), recomputed here from the
raw per-episode descriptors of the episodes really run.
"""

from __future__ import annotations

import json
from collections import defaultdict

import h5py
import numpy as np
import pytest

import ucmesl_cli.mission.runner as runner
from ucmesl_cli.cli.main import main
from ucmesl_cli.storage.archive_file import load_archive

APP_A1 = np.array([[0.003, 0.52], [0.041, 0.89], [1.02, 8.74]])
"""App. A.1 percentiles, kept by normalize for a descriptor without spread."""


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def norm_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("norm") / "norm.h5"
    code = main(["normalize", "--preset", "smoke", "--backend", "serial", "--episodes", "6",
                 "-o", str(path), "--json"])
    assert code == 0
    return path


def test_percentiles_are_numpy_percentiles_of_the_stored_samples(norm_file):
    with h5py.File(norm_file, "r") as f:
        samples = f["samples"][()]
        stored = f["percentiles"][()]
        assert f.attrs["n_episodes"] == 6
    assert samples.shape == (6, 3) and np.all(np.isfinite(samples))
    expected = np.stack([np.percentile(samples, 1, axis=0),
                         np.percentile(samples, 99, axis=0)], axis=1)
    spread = expected[:, 1] > expected[:, 0]
    assert spread[1] and spread[2]  # eta and kappa always vary between episodes
    np.testing.assert_array_equal(stored[spread], expected[spread])
    np.testing.assert_array_equal(stored[~spread], APP_A1[~spread])


def test_evolve_with_norm_uses_exactly_those_ranges(norm_file, tmp_path, capsys, monkeypatch):
    with h5py.File(norm_file, "r") as f:
        pct = f["percentiles"][()]
    real = runner.run_chunk
    ranges_seen = []
    episodes = defaultdict(list)  # genome bytes -> per evaluation, (E, 3) raw descriptors

    def recording(chunk):
        out = real(chunk)
        ranges_seen.append(np.array(chunk.ranges))
        raw = np.column_stack([out["rho"], out["eta"], out["kappa"]])
        rows = np.asarray(chunk.controller.rows)
        for local, g in enumerate(chunk.controller.genomes):
            episodes[g.nodes.tobytes() + g.conns.tobytes()].append(raw[rows == local])
        return out

    monkeypatch.setattr(runner, "run_chunk", recording)
    path = tmp_path / "s.h5"
    code, _, err = run(["evolve", "--preset", "smoke", "--backend", "serial", "--iters", "2",
                        "--norm", str(norm_file), "-o", str(path)], capsys)
    assert code == 0, err
    with h5py.File(path, "r") as f:
        stored = json.loads(f.attrs["normalization"])
    for i, name in enumerate(("rho", "eta", "kappa")):
        assert stored[name] == pct[i].tolist()  # bit for bit
    assert stored["source"] == str(norm_file)
    assert ranges_seen and all(np.array_equal(r, pct) for r in ranges_seen)

    data = load_archive(path)
    e = json.loads(data.config_json)["map_elites"]["episodes_per_eval"]
    lo, hi = pct[:, 0], pct[:, 1]
    elites = list(data.elites())
    assert elites
    for elite in elites:
        runs = episodes[elite.genome.nodes.tobytes() + elite.genome.conns.tobytes()]
        assert runs and all(r.shape == (e, 3) for r in runs)
        # Eq. A1-A3 per episode, then the mean over the elite's episodes.
        candidates = [np.clip((r - lo) / (hi - lo), 0.0, 1.0).mean(axis=0) for r in runs]
        match = [np.allclose(elite.descriptor, c, rtol=0, atol=1e-12) for c in candidates]
        assert any(match), (elite.descriptor, candidates)
        raw = runs[match.index(True)].mean(axis=0)
        np.testing.assert_allclose([elite.metrics["rho_raw"], elite.metrics["eta_raw"],
                                    elite.metrics["kappa_raw"]], raw, rtol=0, atol=1e-12)
