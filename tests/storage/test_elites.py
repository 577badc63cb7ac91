"""The grid of elites an archive file holds (``storage/elites.py``): cells, reads, and the
run's archive continuing from a loaded one."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.storage.elites import EliteGrid, cell_index

CFG = load_config("smoke")


def test_cell_index_floor_with_top_edge_in_last_bin():
    grid = CFG.descriptor.grid
    b = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.1, 0.55, 0.125], [0.0999, 0.95, 0.999]])
    idx = cell_index(b, grid)
    np.testing.assert_array_equal(idx[0], [0, 0, 0])
    np.testing.assert_array_equal(idx[1], np.asarray(grid) - 1)
    np.testing.assert_array_equal(idx[2], [1, 5, 1])
    np.testing.assert_array_equal(idx[3], [0, 9, 7])
    with pytest.raises(ValueError):
        cell_index(np.array([[np.nan, 0, 0]]), grid)


def _run_archive() -> SkillArchive:
    archive = SkillArchive.from_config(CFG, ("m",))
    d = np.array([[0.05, 0.05, 0.05], [0.55, 0.55, 0.55], [0.95, 0.95, 0.95]])
    archive.add(["a", "b", "c"], d, np.array([1.0, 2.0, 3.0]), {"m": np.arange(3.0)})
    return archive


def _rows(grid: EliteGrid) -> dict:
    a = grid.as_arrays()
    return {"index": a["index"].tolist(), "descriptor": a["descriptor"].tolist(),
            "quality": a["quality"].tolist(), "m": a["metrics"]["m"].tolist(),
            "genomes": a["genomes"]}


def test_a_grid_of_rows_reads_as_the_archive_it_came_from():
    run = _run_archive()
    a = run.as_arrays()
    grid = EliteGrid.from_rows(grid=run.grid, metric_names=run.metric_names, cells=a["index"],
                               genomes=a["genomes"], descriptors=a["descriptor"],
                               quality=a["quality"], metrics=a["metrics"])
    assert type(grid) is EliteGrid and not hasattr(grid, "add")
    assert _rows(grid) == _rows(run)
    assert grid.summary() == run.summary() and grid.qd_score() == run.qd_score()
    assert [e.genome for e in grid.elites()] == ["a", "b", "c"]
    assert grid.elite_at(tuple(a["index"][1])).genome == "b"


def test_a_run_continues_from_a_loaded_grid_exactly():
    run = _run_archive()
    a = run.as_arrays()
    loaded = EliteGrid.from_rows(grid=run.grid, metric_names=run.metric_names,
                                 cells=a["index"], genomes=a["genomes"],
                                 descriptors=a["descriptor"], quality=a["quality"],
                                 metrics=a["metrics"])
    resumed = SkillArchive.of(loaded)
    assert isinstance(resumed, SkillArchive) and _rows(resumed) == _rows(run)
    offer = (["d", "e"], np.array([[0.05, 0.06, 0.05], [0.3, 0.3, 0.3]]), np.array([5.0, 1.0]),
             {"m": np.array([9.0, 8.0])})
    assert run.add(*offer).tolist() == resumed.add(*offer).tolist()
    assert _rows(resumed) == _rows(run)
    assert _rows(loaded) != _rows(run)  # the loaded rows are copied, never changed
