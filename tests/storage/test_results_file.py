"""The results file: round trip, traces, and one-line errors for foreign or damaged files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.storage.archive_file import save_normalization
from ucmesl_cli.storage.hdf5 import ArchiveError
from ucmesl_cli.storage.results_file import (
    COLUMNS,
    EPISODE_KEYS,
    RESULTS_VERSION,
    load_results,
    save_results,
)

META = {"methods": ["best-elite", "random-elite"], "missing": {"single-neat": "needs --single"},
        "models": {"archive": {"path": "skills.h5", "sha256": "ab" * 32}},
        "families": ["rubble"], "levels": ["low"], "episodes": 2, "seed_offset": 0,
        "t_max": 600.0, "complete": True, "ttfv_censoring": "t_max"}


def _rows(n: int = 4) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    rows = {k: rng.uniform(0, 3, n) for k in EPISODE_KEYS}
    rows["ttfv"][1] = np.nan
    rows["method"] = np.array(["best-elite"] * (n // 2) + ["random-elite"] * (n - n // 2),
                              dtype=object)
    rows["family"] = np.array(["rubble"] * n, dtype=object)
    rows["degradation"] = np.array(["low"] * n, dtype=object)
    rows["seed"] = np.arange(n) + 2_000_000_000
    rows["episode"] = np.arange(n) % 2
    rows["episode_seed"] = np.full(n, 12345)
    return rows


def test_round_trip_with_traces(tmp_path):
    rows = _rows()
    traces = [{"true_pose": np.full((t, 3), t, dtype=np.float32),
               "emergency_stop": np.zeros(t, dtype=bool)} for t in (3, 1, 5, 2)]
    path = save_results(tmp_path / "r.h5", rows, load_config("smoke").to_json(), META, traces)
    data = load_results(path)
    assert len(data) == 4
    for c in COLUMNS:
        if c in ("method", "family", "degradation"):
            assert data.rows[c].tolist() == rows[c].tolist()
        else:
            np.testing.assert_array_equal(data.rows[c], rows[c])
    assert data.meta == META
    assert data.header["format"] == "ucmesl-results" and data.header["format_version"] == RESULTS_VERSION == 3
    assert [len(t["true_pose"]) for t in data.traces] == [3, 1, 5, 2]
    assert data.traces[2]["true_pose"][0, 0] == 5.0


def test_no_traces_and_no_rows(tmp_path):
    rows = {k: v[:0] for k, v in _rows().items()}
    data = load_results(save_results(tmp_path / "r.h5", rows, "{}", META))
    assert len(data) == 0 and data.traces is None


def test_save_refuses_incomplete_input(tmp_path):
    rows = _rows()
    del rows["victims"]
    with pytest.raises(ValueError, match="victims"):
        save_results(tmp_path / "r.h5", rows, "{}", META)
    with pytest.raises(ValueError, match="meta"):
        save_results(tmp_path / "r.h5", _rows(), "{}", {"methods": []})
    assert not (tmp_path / "r.h5").exists()


def test_foreign_and_damaged_files(tmp_path):
    norm = tmp_path / "norm.h5"
    save_normalization(norm, np.array([[0, 1], [0, 1], [1, 2]], dtype=float), "{}", 3)
    with pytest.raises(ArchiveError, match="ucmesl-normalization"):
        load_results(norm)
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    with pytest.raises(ArchiveError, match="not an HDF5 file"):
        load_results(text)
    good = save_results(tmp_path / "r.h5", _rows(), "{}", META)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(ArchiveError):
        load_results(cut)
    with pytest.raises(ArchiveError, match="no such file"):
        load_results(tmp_path / "absent.h5")


def test_inconsistent_contents(tmp_path):
    path = save_results(tmp_path / "r.h5", _rows(), "{}", META)
    with h5py.File(path, "a") as h5:
        del h5["episodes/victims"]
    with pytest.raises(ArchiveError, match="/episodes/victims"):
        load_results(path)
    rows = _rows()
    rows["family"] = np.array(["moon"] * 4, dtype=object)
    bad = save_results(tmp_path / "b.h5", rows, "{}", META)
    with pytest.raises(ArchiveError, match="moon"):
        load_results(bad)


def test_switching_columns_and_extra_meta_round_trip(tmp_path):
    rows = _rows()
    rows["switches"] = np.array([3.0, 0.0, np.nan, np.nan])
    rows["switch_cooccurrence"] = np.array([2 / 3, np.nan, np.nan, np.nan])
    meta = {**META, "kind": "ablation", "reference": "full"}
    data = load_results(save_results(tmp_path / "r.h5", rows, "{}", meta))
    np.testing.assert_array_equal(data.rows["switches"], rows["switches"])
    np.testing.assert_array_equal(data.rows["switch_cooccurrence"],
                                  rows["switch_cooccurrence"])
    assert data.meta == meta
    with h5py.File(tmp_path / "r.h5", "r") as h5:
        assert "switch_cooccurrence" in h5["episodes"].attrs["columns"]


def test_a_file_without_the_switching_columns_reads_them_as_nan(tmp_path):
    """Files written before the Sec. 7.9 columns: the same version, NaN columns."""
    path = save_results(tmp_path / "r.h5", _rows(), "{}", META)
    with h5py.File(path, "r") as h5:
        assert "switches" not in h5["episodes"]
    data = load_results(path)
    assert np.isnan(data.rows["switches"]).all() and len(data.rows["switches"]) == 4
    assert np.isnan(data.rows["switch_cooccurrence"]).all()
    assert data.header["format_version"] == RESULTS_VERSION == 3
