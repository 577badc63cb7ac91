"""The skill archive: the Sec. 5.2.3 update rule on pyribs, QD-score, coverage, parents."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.storage.elites import cell_index

CFG = load_config("smoke")
GRID = CFG.descriptor.grid
METRICS = ("victims", "ttfv")


def _archive() -> SkillArchive:
    return SkillArchive.from_config(CFG, metric_names=METRICS)


def _m(n: int, value: float = 0.0) -> dict[str, np.ndarray]:
    return {m: np.full(n, value) for m in METRICS}


def _cell_center(cell) -> np.ndarray:
    return (np.asarray(cell, dtype=float) + 0.5) / np.asarray(GRID)


def test_update_rule_empty_better_equal_worse():
    a = _archive()
    b = _cell_center((3, 4, 5))[None]
    assert a.add(["first"], b, np.array([1.0]), _m(1, 1.0)).tolist() == [2]  # empty -> insert
    assert a.add(["worse"], b, np.array([0.5]), _m(1, 2.0)).tolist() == [0]  # worse -> keep
    assert a.add(["equal"], b, np.array([1.0]), _m(1, 3.0)).tolist() == [0]  # equal -> keep
    elite = a.elite_at((3, 4, 5))
    assert elite.genome == "first" and elite.metrics["victims"] == 1.0
    assert a.add(["better"], b, np.array([1.5]), _m(1, 4.0)).tolist() == [1]  # better -> replace
    elite = a.elite_at((3, 4, 5))
    assert elite.genome == "better" and elite.quality == 1.5 and elite.metrics["victims"] == 4.0
    np.testing.assert_allclose(elite.descriptor, b[0])
    assert len(a) == 1 and a.elite_at((0, 0, 0)) is None


def test_batch_add_equals_sequential_rule():
    """pyribs' batch add (threshold -inf, learning rate 1) = inserting one by one."""
    rng = np.random.default_rng(3)
    cells = rng.integers(0, 3, size=(300, 3))  # few cells: many collisions and ties
    b = (cells + rng.uniform(0, 1, size=cells.shape)) / np.asarray(GRID)
    q = rng.integers(0, 5, size=300).astype(float)
    ids = list(range(300))
    for chunk in (1, 7, 300):
        a = _archive()
        for s in range(0, 300, chunk):
            a.add(ids[s:s + chunk], b[s:s + chunk], q[s:s + chunk], _m(len(ids[s:s + chunk])))
        ref: dict[tuple, tuple[float, int]] = {}
        for i in range(300):
            c = tuple(cell_index(b[i:i + 1], GRID)[0])
            if c not in ref or q[i] > ref[c][0]:
                ref[c] = (q[i], i)
        got = {e.cell: (e.quality, e.genome) for e in a.elites()}
        assert got == ref


def test_archive_cells_are_floor_b_times_n():
    a = _archive()
    b = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.1, 0.3, 0.125], [0.7, 0.29999, 0.5]])
    a.add(list("abcd"), b, np.arange(4.0), _m(4))
    expected = {tuple(c) for c in cell_index(b, GRID).tolist()}
    assert {tuple(c) for c in a.filled_cells().tolist()} == expected


def test_qd_score_is_plain_sum_and_coverage():
    a = _archive()
    rng = np.random.default_rng(0)
    cells = np.unique(rng.integers(0, 8, size=(40, 3)), axis=0)
    q = rng.normal(-1.0, 2.0, size=len(cells))  # negative Q included
    a.add(list(range(len(cells))), _cell_center(cells), q, _m(len(cells)))
    assert a.qd_score() == pytest.approx(q.sum())
    assert a.coverage() == pytest.approx(len(cells) / 800)
    assert a.cells == 800
    s = a.summary()
    assert s["max_q"] == pytest.approx(q.max()) and s["mean_q"] == pytest.approx(q.mean())
    np.testing.assert_allclose(np.sort(a.qualities()), np.sort(q))


def test_bad_inputs_are_refused():
    a = _archive()
    with pytest.raises(ValueError, match="normalised"):
        a.add(["x"], np.array([[1.2, 0.0, 0.0]]), np.array([1.0]), _m(1))
    with pytest.raises(ValueError, match="keys"):
        a.add(["x"], np.array([[0.2, 0.0, 0.0]]), np.array([1.0]), {"victims": np.ones(1)})
    with pytest.raises(ValueError, match="finite"):
        a.add(["x"], np.array([[0.2, 0.0, 0.0]]), np.array([np.nan]), _m(1))
    with pytest.raises(ValueError):
        SkillArchive(grid=GRID, metric_names=("objective",))


def _four_cell_archive(order) -> SkillArchive:
    a = _archive()
    cells = np.array([[0, 0, 0], [1, 2, 3], [9, 9, 7], [5, 0, 2]])
    q = np.array([0.0, 1.0, 2.0, 4.0])
    for i in order:
        a.add([f"g{i}"], _cell_center(cells[i:i + 1]), q[i:i + 1], _m(1))
    return a


def test_parent_list_is_independent_of_insertion_order():
    """The loop draws parents from ``elites()``: flat cell order, not insertion order.

    Flat indices: (0,0,0) -> 0, (1,2,3) -> 99, (5,0,2) -> 402, (9,9,7) -> 799.
    """
    a = _four_cell_archive([0, 1, 2, 3])
    b = _four_cell_archive([3, 1, 0, 2])
    ea, eb = list(a.elites()), list(b.elites())
    assert [e.genome for e in ea] == [e.genome for e in eb] == ["g0", "g1", "g3", "g2"]
    assert [e.quality for e in ea] == [e.quality for e in eb] == [0.0, 1.0, 4.0, 2.0]


def test_elites_iterate_in_cell_order_with_metrics():
    a = _four_cell_archive([2, 0, 3, 1])
    elites = list(a.elites())
    assert [e.index for e in elites] == sorted(e.index for e in elites)
    assert elites[0].cell == (0, 0, 0) and elites[0].genome == "g0"
    assert set(elites[0].metrics) == set(METRICS)
    arr = a.as_arrays()
    assert arr["index"].shape == (4, 3) and arr["genomes"] == [e.genome for e in elites]


def test_importing_the_module_does_not_load_pyribs():
    """pyribs is imported when an archive is built, not by ``import`` (``ucmesl --version``)."""
    import subprocess
    import sys

    code = "import sys, ucmesl_cli.qd.archive; print('ribs' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"
    assert _archive().ribs_archive is not None


def test_update_replaces_estimates_and_moves_an_elite_whose_descriptor_left_its_cell():
    from ucmesl_cli.config import load_config
    from ucmesl_cli.qd.archive import SkillArchive

    archive = SkillArchive.from_config(load_config("smoke"), ("m",))
    d = np.array([[0.05, 0.05, 0.05], [0.55, 0.55, 0.55], [0.95, 0.95, 0.95]])
    archive.add(["a", "b", "c"], d, np.array([1.0, 2.0, 3.0]), {"m": np.zeros(3)})
    cells = {e.genome: e.index for e in archive.elites()}
    # "a" is re-estimated in place; "b" moved onto "c"'s cell with a lower Q (loses, its
    # old cell empties); "c" untouched
    archive.update([cells["a"], cells["b"]], ["a", "b"],
                   np.array([[0.06, 0.06, 0.06], [0.95, 0.95, 0.95]]),
                   np.array([0.5, 2.5]), {"m": np.array([7.0, 8.0])})
    got = {e.genome: e for e in archive.elites()}
    assert set(got) == {"a", "c"}
    assert got["a"].quality == 0.5 and got["a"].metrics["m"] == 7.0
    assert got["a"].index == cells["a"]
    assert got["c"].quality == 3.0
    with pytest.raises(ValueError, match="holds no elite"):
        archive.update([cells["b"]], ["b"], d[1:2], np.array([1.0]), {"m": np.zeros(1)})
