"""The Python API exported by ``ucmesl_cli``: archives, elites, skills, checks, config."""

from __future__ import annotations

import subprocess
import sys

import h5py
import numpy as np
import pytest

import ucmesl_cli
from tests.storage.skill_archives import OMEGA_MAX, V_MAX, write_skill_archive
from ucmesl_cli import (
    OBS_DIM,
    Archive,
    Skill,
    UcmeslError,
    check_archive,
    load_archive,
    load_config,
)
from ucmesl_cli.skills.network import forward_reference


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return write_skill_archive(tmp_path_factory.mktemp("api") / "skills.h5")


def _cell_order(written) -> np.ndarray:
    """Insertion rows sorted by flat cell index, computed from the cells put in."""
    grid = written["config"].descriptor.grid
    return np.argsort(np.ravel_multi_index(written["cells"].T, grid))


def test_import_is_cheap_and_all_is_explicit():
    code = ("import sys, ucmesl_cli; "
            "print(sorted(m for m in ('numpy', 'h5py', 'numba', 'ribs') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
    assert set(ucmesl_cli.__all__) >= {"load_archive", "check_archive", "load_config",
                                       "Archive", "Skill", "SkillSet", "Elite", "OBS_DIM"}
    for name in ucmesl_cli.__all__:
        assert getattr(ucmesl_cli, name) is not None
    with pytest.raises(AttributeError):
        ucmesl_cli.no_such_name  # noqa: B018


def test_archive_lists_elites_with_cell_descriptor_q_metrics(written):
    archive = load_archive(written["path"])
    assert isinstance(archive, Archive) and len(archive) == 9
    order = _cell_order(written)
    assert archive.grid == (10, 10, 8)
    np.testing.assert_array_equal(archive.cells, written["cells"][order])
    np.testing.assert_array_equal(archive.descriptors, written["descriptors"][order])
    np.testing.assert_array_equal(archive.quality, written["quality"][order])
    for name, values in written["metrics"].items():
        np.testing.assert_array_equal(archive.metrics[name], values[order])
    elites = archive.elites()
    for e, row in zip(elites, order, strict=True):
        assert e.cell == tuple(written["cells"][row])
        assert e.quality == written["quality"][row]
        np.testing.assert_array_equal(e.descriptor, written["descriptors"][row])
        assert e.metrics["victims"] == written["metrics"]["victims"][row]
    assert archive.best().quality == written["quality"].max()
    assert archive.config.robot.v_max == V_MAX and archive.mode == "map-elites"
    assert len(archive.skill_types()) == 9


def test_skill_actions_match_the_reference_network(written):
    archive = load_archive(written["path"])
    rng = np.random.default_rng(1)
    obs = rng.uniform(-2.0, 2.0, size=(64, OBS_DIM))
    for e in archive.elites():
        skill = archive.skill(e.cell)
        assert isinstance(skill, Skill) and skill.cell == e.cell
        act = skill.act(obs)
        assert act.shape == (64, 2) and act.dtype == np.float64
        ref = np.array([forward_reference(e.genome, o, v_max=V_MAX, omega_max=OMEGA_MAX)
                        for o in obs])
        np.testing.assert_allclose(act, ref, rtol=0, atol=1e-12)
        assert np.all((act[:, 0] >= 0) & (act[:, 0] <= V_MAX))
        assert np.all(np.abs(act[:, 1]) <= OMEGA_MAX)
        np.testing.assert_array_equal(skill.act(obs[3]), act[3])  # one (132,) observation
    # the actions vary with the observation (the network is not constant)
    assert np.ptp(act[:, 1]) > 0.1


def test_skill_set_runs_a_different_skill_per_row(written):
    archive = load_archive(written["path"])
    cells = archive.cells[[4, 0, 7]]
    skills = archive.skills(cells)
    assert len(skills) == 3
    np.testing.assert_array_equal(skills.cells, cells)
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(30, OBS_DIM))
    which = rng.integers(0, 3, size=30)
    act = skills.act(obs, which)
    for s in range(3):
        rows = which == s
        np.testing.assert_allclose(act[rows], archive.skill(cells[s]).act(obs[rows]),
                                   rtol=0, atol=1e-12)
    assert len(archive.skills()) == len(archive)


def test_bad_inputs_are_one_line_ucmesl_errors(written, tmp_path):
    archive = load_archive(written["path"])
    skill = archive.skill(archive.cells[0])
    for bad in (np.zeros((4, OBS_DIM - 1)), np.zeros((2, 3, OBS_DIM)),
                np.full((1, OBS_DIM), np.nan)):
        with pytest.raises(UcmeslError):
            skill.act(bad)
    filled = {tuple(c) for c in archive.cells.tolist()}
    empty = next(c for c in np.ndindex(*archive.grid) if c not in filled)
    with pytest.raises(UcmeslError, match="empty"):
        archive.skill(empty)
    with pytest.raises(UcmeslError, match="outside"):
        archive.elite((10, 0, 0))
    skills = archive.skills()
    with pytest.raises(UcmeslError, match="skill indices"):
        skills.act(np.zeros((2, OBS_DIM)), np.array([0, len(skills)]))
    with pytest.raises(UcmeslError):
        skills.act(np.zeros((2, OBS_DIM)), np.array([0.0, 1.0]))
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "something-else"
    for fn in (check_archive, load_archive):
        with pytest.raises(UcmeslError, match="something-else"):
            fn(bad)


def test_check_archive_summary(written):
    info = check_archive(written["path"])
    assert info.filled == 9 and info.cells == 800
    assert info.qd_score == pytest.approx(written["quality"].sum())
    assert info.max_q == written["quality"].max()
    assert info.iterations == 5 and info.population_size == 2


def test_load_config_is_the_preset_loader(tmp_path):
    cfg = load_config("smoke")
    assert cfg.preset == "smoke" and cfg.neat.population == 4
    f = tmp_path / "c.toml"
    f.write_text("[robot]\nv_max = 0.3\n")
    assert load_config("paper", f).robot.v_max == 0.3
    with pytest.raises(UcmeslError, match="unknown preset"):
        load_config("huge")


def test_docs_api_examples_run(written, tmp_path, monkeypatch, capsys):
    """Every python block of docs/api.md runs on an archive named skills.h5."""
    import re
    import shutil
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "api.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 5
    shutil.copy(written["path"], tmp_path / "skills.h5")
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        exec(compile(block, "docs/api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "unusable" not in out and "9/800 cells" in out


def test_one_load_archive_and_one_archive_type(written):
    """The package, the API module and the storage layer share one ``load_archive`` and one
    ``Archive`` type; it holds everything the file stores and the API's reads."""
    import ucmesl_cli.api as api
    from ucmesl_cli.config import config_from_json
    from ucmesl_cli.qd.archive import SkillArchive
    from ucmesl_cli.storage import archive_file
    from ucmesl_cli.storage.elites import EliteGrid

    assert ucmesl_cli.load_archive is api.load_archive is archive_file.load_archive
    assert ucmesl_cli.Archive is api.Archive is archive_file.Archive
    assert ucmesl_cli.Skill is api.Skill and ucmesl_cli.SkillSet is api.SkillSet
    assert not hasattr(archive_file, "ArchiveData") and not hasattr(archive_file, "read_archive")

    archive = load_archive(written["path"])
    # What the storage reader gave: the grid of elites, config JSON, normalisation,
    # history, loop state, header and the /selector group (None here).
    assert isinstance(archive.elite_grid, EliteGrid) and not hasattr(archive, "archive")
    assert archive.config == config_from_json(archive.config_json)
    assert set(archive.normalization) >= {"rho", "eta", "kappa"}
    assert "iteration" in archive.history and "rng_state" in archive.loop_state
    assert archive.header["format"] == "ucmesl-archive" and archive.selector is None
    # What the API's wrapper gave: the check_archive summary and the per-elite reads.
    assert archive.info == check_archive(written["path"])
    assert [e.genome for e in archive.elites()] == archive.genomes
    assert archive.as_arrays()["genomes"] == archive.genomes
    assert archive.elite_at(archive.best().cell).index == archive.best().index
    assert len(archive.skills()) == len(archive)
    # The writer continues from the one type and from its grid alike.
    for source in (archive, archive.elite_grid):
        run = SkillArchive.of(source)
        np.testing.assert_array_equal(run.as_arrays()["quality"], archive.quality)
