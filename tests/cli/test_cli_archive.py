"""``ucmesl inspect-archive`` on archives written by the library, and on bad files."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from ucmesl_cli.cli.main import main
from ucmesl_cli.config import load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.qd.map_elites import METRIC_NAMES
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome, mutate_add_node
from ucmesl_cli.storage.archive_file import empty_history, save_archive


@pytest.fixture
def archive_file(tmp_path):
    cfg = load_config("smoke")
    rng = np.random.default_rng(0)
    tracker = InnovationTracker(8, 2)
    archive = SkillArchive.from_config(cfg, METRIC_NAMES)
    genomes = []
    for _ in range(12):
        g = minimal_genome(8, 2, tracker, rng, 0.5)
        genomes.append(mutate_add_node(g, tracker, rng, activation=0))
    desc = rng.uniform(0, 1, (12, 3))
    q = rng.normal(1.0, 1.0, 12)
    metrics = {k: rng.uniform(0, 0.5, 12) for k in METRIC_NAMES}
    archive.add(genomes, desc, q, metrics)
    path = tmp_path / "skills.h5"
    loop = {"iteration": 7, "rng_state": rng.bit_generator.state,
            "innovation": tracker.state(), "population": genomes[:3], "mode": "map-elites"}
    save_archive(path, archive, cfg.to_json(),
                 {"rho": [0.003, 0.52], "eta": [0.041, 0.89], "kappa": [1.02, 8.74]},
                 empty_history(), loop)
    return path, archive


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_inspect_json(archive_file, capsys):
    path, archive = archive_file
    code, out, _ = run(["inspect-archive", str(path), "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    for key in ("format_version", "iterations", "filled", "coverage", "qd_score", "mean_q",
                "max_q", "min_q", "mean_hidden_nodes", "mean_connections"):
        assert key in data
    assert data["iterations"] == 7
    assert data["filled"] == len(archive)
    assert data["qd_score"] == pytest.approx(archive.qd_score())
    assert data["mean_hidden_nodes"] == pytest.approx(1.0)
    assert sum(data["skill_types"].values()) == pytest.approx(1.0)
    assert sum(data["fill_per_dimension"]["rho"]) == data["filled"]
    assert data["selector"] is None  # no selector trained into this archive


def test_inspect_table_and_cell(archive_file, capsys):
    path, archive = archive_file
    code, out, _ = run(["inspect-archive", str(path)], capsys)
    assert code == 0 and "QD-score" in out
    elite = next(archive.elites())
    cell = ",".join(str(c) for c in elite.cell)
    code, out, _ = run(["inspect-archive", str(path), "--cell", cell, "--json"], capsys)
    assert code == 0
    assert json.loads(out)["quality"] == pytest.approx(elite.quality)


def test_inspect_empty_and_bad_cell(archive_file, capsys):
    path, archive = archive_file
    filled = {e.cell for e in archive.elites()}
    empty = next((i, j, k) for i in range(10) for j in range(10) for k in range(8)
                 if (i, j, k) not in filled)
    code, _, err = run(["inspect-archive", str(path), "--cell", ",".join(map(str, empty))],
                       capsys)
    assert code == 1 and "is empty" in err
    code, _, err = run(["inspect-archive", str(path), "--cell", "99,0,0"], capsys)
    assert code == 1 and "outside" in err


@pytest.mark.parametrize("kind", ["missing", "text", "truncated", "foreign"])
def test_inspect_refuses_bad_files(kind, archive_file, tmp_path, capsys):
    path, _ = archive_file
    bad = tmp_path / f"{kind}.h5"
    if kind == "text":
        bad.write_text("hello, not an archive\n")
    elif kind == "truncated":
        data = path.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    elif kind == "foreign":
        with h5py.File(bad, "w") as f:
            f.attrs["format"] = "something-else"
    code, out, err = run(["inspect-archive", str(bad)], capsys)
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: ")


def test_plot_archive(archive_file, tmp_path, capsys):
    path, _ = archive_file
    out = tmp_path / "a.png"
    code, _, _ = run(["plot", "archive", str(path), "-o", str(out)], capsys)
    assert code == 0 and out.stat().st_size > 20_000
    bad = tmp_path / "bad.h5"
    bad.write_text("nope")
    code, _, err = run(["plot", "archive", str(bad), "-o", str(tmp_path / "b.png")], capsys)
    assert code == 1 and err.startswith("error: ")


def test_inspect_reads_through_the_one_load_archive(archive_file, capsys, monkeypatch):
    """inspect-archive loads the file with ``load_archive`` (the storage layer's, which the
    Python API re-exports) and reports it."""
    import ucmesl_cli.api as api
    import ucmesl_cli.storage.archive_file as archive_file_module

    path, _ = archive_file
    calls = []
    real = archive_file_module.load_archive
    assert api.load_archive is real

    def spy(p):
        calls.append(p)
        return real(p)

    monkeypatch.setattr(archive_file_module, "load_archive", spy)
    code, out, _ = run(["inspect-archive", str(path), "--json"], capsys)
    assert code == 0 and calls == [path]
    data = json.loads(out)
    loaded = real(path)
    assert data["filled"] == len(loaded) and data["qd_score"] == pytest.approx(
        float(loaded.quality.sum()))
    labels = loaded.skill_types()
    assert data["skill_types"] == {t: labels.count(t) / len(labels)
                                   for t in api.SKILL_TYPES}


def _with_selector(path):
    """Write a selector (random weights) for the archive's elites into ``path``."""
    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.selector_file import elite_ids, write_selector
    from ucmesl_cli.storage.selector_group import SelectorModel

    data = load_archive(path)
    rng = np.random.default_rng(1)
    sizes = (8, 16, len(data))
    weights = {}
    for name, a, b in zip(("pi.0", "head"), sizes[:-1], sizes[1:], strict=True):
        weights[f"{name}.weight"] = rng.normal(size=(b, a))
        weights[f"{name}.bias"] = rng.normal(size=b)
    write_selector(path, SelectorModel(
        weights=weights, hidden=(16,), config_json=data.config_json,
        elite_ids=elite_ids(data), trained_steps=8, target_steps=8, seed=0,
        history={"steps": np.array([8.0])}))


def _damage_selector(path, how: str) -> None:
    """Damage only the ``/selector`` group of ``path``; every other group stays readable."""
    if how == "flipped bytes":  # the checksummed bytes of a weight matrix on disk
        with h5py.File(path, "r") as h5:
            ds = h5["selector/weights/0000"]
            chunk = ds.id.get_chunk_info(0)
            offset, size = chunk.byte_offset, chunk.size
        raw = bytearray(path.read_bytes())
        for i in range(offset + size // 4, offset + size // 2):
            raw[i] ^= 0xFF
        path.write_bytes(bytes(raw))
        return
    with h5py.File(path, "r+") as h5:
        if how == "missing weights":
            del h5["selector/weights/0002"]
        elif how == "wrong elites hash":
            h5["selector"].attrs["elite_hash"] = "0" * 64


READERS = {
    "plot archive": lambda p, d: ["plot", "archive", str(p), "-o", str(d / "out.png")],
    "plot growth": lambda p, d: ["plot", "growth", str(p), "-o", str(d / "out.png")],
    "inspect-archive": lambda p, d: ["inspect-archive", str(p)],
    "evaluate best-elite": lambda p, d: ["evaluate", "--archive", str(p), "--preset", "smoke",
                                         "--methods", "best-elite", "--seeds", "1", "-o",
                                         str(d / "out.h5")],
}


@pytest.mark.parametrize("how", ["missing weights", "flipped bytes", "wrong elites hash"])
def test_a_damaged_selector_is_refused_by_every_reader(archive_file, tmp_path, capsys, how):
    """``plot archive`` needs no selector, but reads the file as every other command does:
    a damaged ``/selector`` group is one error line, and nothing is written."""
    from ucmesl_cli.storage.archive_file import check_archive

    path, _ = archive_file
    _with_selector(path)
    fine = tmp_path / "fine"
    fine.mkdir()
    code, _, err = run(READERS["plot archive"](path, fine), capsys)
    assert code == 0, err  # a sound selector is no reason to refuse
    _damage_selector(path, how)
    with pytest.raises(UcmeslError, match="/selector"):
        check_archive(path)
    for name, argv in READERS.items():
        out = tmp_path / name.replace(" ", "-")
        out.mkdir()
        code, stdout, err = run(argv(path, out), capsys)
        assert code == 1, f"{name} accepted a damaged selector: {err}"
        assert err.startswith(f"error: {path}: ") and "/selector" in err, err
        assert err.count("\n") == 1 and stdout == "", f"{name}: {err}"
        assert list(out.iterdir()) == [], f"{name} wrote {list(out.iterdir())}"


def test_a_figure_replaces_what_a_killed_plot_left(archive_file, tmp_path, capsys):
    """A plot killed while it saved leaves its temporary file beside the figure; the next
    plot of that figure removes it, and leaves neither a temporary file nor a lock."""
    path, _ = archive_file
    figures = tmp_path / "figures"
    figures.mkdir()
    left = figures / ".archive.k1ll3d_x.png"  # as tempfile.mkstemp names it
    left.write_bytes(b"\x89PNG half a figure")
    other = figures / ".growth.k1ll3d_x.png"  # another figure's: not this plot's business
    other.write_bytes(b"\x89PNG")
    code, _, err = run(["plot", "archive", str(path), "-o", str(figures / "archive.png")],
                       capsys)
    assert code == 0, err
    assert sorted(p.name for p in figures.iterdir()) == [other.name, "archive.png"]
