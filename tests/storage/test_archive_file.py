"""The ucmesl-archive and ucmesl-normalization files: round trip, refusals, atomic writes."""

from __future__ import annotations

import json
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import h5py
import numpy as np
import pytest

import ucmesl_cli
from ucmesl_cli.config import load_config
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.skills.genome import (
    ACT_TANH,
    CONN_DTYPE,
    NODE_BIAS,
    NODE_DTYPE,
    NODE_HIDDEN,
    NODE_INPUT,
    NODE_OUTPUT,
    Genome,
)
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import reproduce
from ucmesl_cli.storage.archive_file import (
    ARCHIVE_VERSION,
    HISTORY_COLUMNS,
    check_archive,
    load_archive,
    load_normalization,
    save_archive,
    save_normalization,
)
from ucmesl_cli.storage.hdf5 import ArchiveError, atomic_write, open_checked, write_header

CFG = load_config("smoke")
METRICS = ("victims", "ttfv", "collisions")
N_IN, N_OUT = 6, 2


def make_genome(rng: np.random.Generator, n_hidden: int) -> Genome:
    """A feed-forward genome: inputs+bias fully connected to outputs, plus hidden chains."""
    nodes = [(i, NODE_INPUT, ACT_TANH, 0.0) for i in range(N_IN)]
    nodes.append((N_IN, NODE_BIAS, ACT_TANH, 0.0))
    outs = list(range(N_IN + 1, N_IN + 1 + N_OUT))
    nodes += [(o, NODE_OUTPUT, ACT_TANH, rng.normal()) for o in outs]
    conns = [(src, o) for src in range(N_IN + 1) for o in outs]
    prev = 0
    for h in range(n_hidden):
        hid = 100 + h
        nodes.append((hid, NODE_HIDDEN, ACT_TANH, rng.normal()))
        conns += [(prev, hid), (hid, outs[h % N_OUT])]
        prev = hid
    c = np.zeros(len(conns), CONN_DTYPE)
    c["innovation"] = np.arange(len(conns))
    c["src"], c["dst"] = np.array(conns).T
    c["weight"] = rng.normal(size=len(conns))
    c["enabled"] = rng.uniform(size=len(conns)) < 0.8
    return Genome(np.array(nodes, dtype=NODE_DTYPE), c, N_IN, N_OUT)


def make_archive(rng: np.random.Generator, k: int = 12) -> SkillArchive:
    a = SkillArchive.from_config(CFG, metric_names=METRICS)
    b = rng.uniform(0, 1, size=(k, 3))
    b[0] = 1.0  # top edge of every axis
    a.add([make_genome(rng, int(rng.integers(0, 4))) for _ in range(k)], b,
          rng.normal(size=k), {m: rng.uniform(0, 10, size=k) for m in METRICS})
    return a


def make_state(rng: np.random.Generator) -> dict:
    from ucmesl_cli.skills.innovation import InnovationTracker

    gen = np.random.default_rng(123)
    gen.normal(size=17)
    tracker = InnovationTracker(N_IN, N_OUT)
    for src, dst in ((0, N_IN + 1), (1, N_IN + 2), (2, N_IN + 1)):
        tracker.connection(src, dst)
    tracker.split_node(1)
    return {"iteration": 42, "rng_state": gen.bit_generator.state,
            "innovation": tracker.state(),
            "population": [make_genome(rng, 2) for _ in range(3)],
            "evaluations": 1234}


def make_history(h: int = 5) -> dict:
    hist = {c: np.linspace(0, 1, h) for c in HISTORY_COLUMNS}
    hist["iteration"] = np.arange(h) * 10
    hist["evaluations"] = np.arange(h) * 80
    hist["robot_steps"] = np.arange(h) * 9600
    return hist


NORM = {"rho": [0.003, 0.52], "eta": [0.041, 0.89], "kappa": [1.02, 8.74], "source": "config"}


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, SkillArchive, dict, dict]:
    rng = np.random.default_rng(0)
    archive, state, hist = make_archive(rng), make_state(rng), make_history()
    path = tmp_path / "skills.h5"
    save_archive(path, archive, CFG.to_json(), NORM, hist, state)
    return path, archive, state, hist


def _genomes_equal(a: Genome, b: Genome) -> bool:
    return (a.n_in == b.n_in and a.n_out == b.n_out and np.array_equal(a.nodes, b.nodes)
            and np.array_equal(a.conns, b.conns))


def test_round_trip_every_field(saved):
    path, archive, state, hist = saved
    data = load_archive(path)
    assert data.config_json == CFG.to_json()
    assert data.normalization == NORM
    assert data.header["format"] == "ucmesl-archive"
    assert data.header["format_version"] == ARCHIVE_VERSION
    assert data.header["ucmesl_version"] == ucmesl_cli.__version__
    datetime.strptime(data.header["created"], "%Y-%m-%dT%H:%M:%SZ")
    a, b = archive.as_arrays(), data.as_arrays()
    np.testing.assert_array_equal(a["index"], b["index"])
    np.testing.assert_array_equal(a["descriptor"], b["descriptor"])
    np.testing.assert_array_equal(a["quality"], b["quality"])
    for m in METRICS:
        np.testing.assert_array_equal(a["metrics"][m], b["metrics"][m])
    assert all(_genomes_equal(x, y) for x, y in zip(a["genomes"], b["genomes"], strict=True))
    assert data.metric_names == METRICS and data.grid == archive.grid
    assert data.elite_grid.qd_score() == archive.qd_score()
    assert list(data.history) == list(hist)
    for c in hist:
        np.testing.assert_array_equal(data.history[c], hist[c])
    ls = data.loop_state
    assert ls["iteration"] == 42 and ls["evaluations"] == 1234
    assert ls["rng_state"] == state["rng_state"]
    restored = np.random.default_rng()
    restored.bit_generator.state = ls["rng_state"]
    original = np.random.default_rng()
    original.bit_generator.state = state["rng_state"]
    np.testing.assert_array_equal(restored.integers(0, 1 << 30, 8),
                                  original.integers(0, 1 << 30, 8))
    assert ls["innovation"]["next_innovation"] == state["innovation"]["next_innovation"]
    np.testing.assert_array_equal(ls["innovation"]["conn_keys"],
                                  state["innovation"]["conn_keys"])
    assert all(_genomes_equal(x, y)
               for x, y in zip(ls["population"], state["population"], strict=True))
    # the reloaded archive gives the loop's parent draws exactly like the original
    kids = []
    for arch in (archive, data.elite_grid):
        elites = list(arch.elites())
        tracker = InnovationTracker.from_state(state["innovation"])
        kids.append(reproduce([e.genome for e in elites], [e.quality for e in elites], 20,
                              CFG.neat, tracker, np.random.default_rng(9), temperature=1.5))
    assert all(_genomes_equal(x, y) for x, y in zip(*kids, strict=True))


def test_reading_an_archive_does_not_import_pyribs_and_adding_to_it_then_does(saved):
    """pyribs (with torch and scikit-learn) is imported only when an archive is added to."""
    path = saved[0]
    code = ("import sys\n"
            "from ucmesl_cli.storage.archive_file import load_archive\n"
            f"d = load_archive({str(path)!r})\n"
            "e = list(d.elite_grid.elites())\n"
            "print(len(e), 'ribs' in sys.modules, 'torch' in sys.modules)\n"
            "best = max(e, key=lambda x: x.quality)\n"
            "from ucmesl_cli.qd.archive import SkillArchive\n"
            "run = SkillArchive.of(d)  # continuing a run from the file\n"
            "print('ribs' in sys.modules)\n"
            "st = run.add([best.genome], best.descriptor[None], [best.quality + 1.0],\n"
            "             {m: [best.metrics[m]] for m in run.metric_names})\n"
            "print(int(st[0]), len(run), 'ribs' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split("\n")
    k = len(saved[1])
    assert out[0] == f"{k} False False"
    assert out[1] == "False"
    # The improved elite replaces its cell's (status 1); every other elite is still there.
    assert out[2] == f"1 {k} True"


def test_check_archive_summarises(saved):
    path, archive, _, hist = saved
    info = check_archive(path)
    assert info.filled == len(archive) and info.cells == 800
    assert info.coverage == pytest.approx(len(archive) / 800)
    assert info.qd_score == pytest.approx(archive.qd_score())
    assert info.iterations == 42 and info.history_rows == len(hist["iteration"])
    assert info.population_size == 3 and info.grid == tuple(CFG.descriptor.grid)
    hidden = np.mean([g.n_hidden for g in archive.as_arrays()["genomes"]])
    assert info.mean_hidden_nodes == pytest.approx(hidden)
    json.dumps(info.to_dict())


def test_empty_archive_round_trips(tmp_path):
    path = tmp_path / "empty.h5"
    a = SkillArchive.from_config(CFG, metric_names=METRICS)
    hist = {c: np.zeros(0) for c in HISTORY_COLUMNS}
    save_archive(path, a, CFG.to_json(), NORM, hist,
                 {"iteration": 0, "rng_state": np.random.default_rng(0).bit_generator.state})
    data = load_archive(path)
    assert len(data) == 0 and data.loop_state["population"] is None
    assert check_archive(path).filled == 0


def _refused(path: Path, *words: str) -> str:
    with pytest.raises(ArchiveError) as exc:
        check_archive(path)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_refuses_missing_file(tmp_path):
    _refused(tmp_path / "nope.h5", "no such file")


def test_refuses_text_file(tmp_path):
    p = tmp_path / "notes.h5"
    p.write_text("these are not the skills you are looking for\n")
    _refused(p, "not an HDF5 file")


def test_refuses_truncated_file(saved, tmp_path):
    path = saved[0]
    raw = path.read_bytes()
    for keep in (len(raw) // 2, len(raw) - 64):
        cut = tmp_path / f"cut{keep}.h5"
        cut.write_bytes(raw[:keep])
        msg = _refused(cut)
        assert "truncated" in msg or "damaged" in msg


def test_refuses_foreign_and_unlabelled_hdf5(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as h5:
        h5.attrs["format"] = "somebody-elses-format"
        h5.create_dataset("x", data=np.arange(3))
    _refused(p, "'somebody-elses-format'", "expected 'ucmesl-archive'")
    q = tmp_path / "plain.h5"
    with h5py.File(q, "w") as h5:
        h5.create_dataset("x", data=np.arange(3))
    _refused(q, "no 'format' attribute")


def test_refuses_newer_format_version(saved):
    path = saved[0]
    with h5py.File(path, "r+") as h5:
        h5.attrs["format_version"] = np.int64(ARCHIVE_VERSION + 1)
    _refused(path, f"format_version {ARCHIVE_VERSION + 1}", "newer")


def test_refuses_missing_group(saved):
    path = saved[0]
    with h5py.File(path, "r+") as h5:
        del h5["history"]
    _refused(path, "missing", "history")


def test_refuses_index_not_matching_descriptor(saved):
    path = saved[0]
    with h5py.File(path, "r+") as h5:
        idx = h5["elites/index"][()]
        idx[0] = (idx[0] + 1) % np.asarray(CFG.descriptor.grid)
        h5["elites/index"][...] = idx
    _refused(path, "/elites/index")


def _save_with_genome(path: Path, g: Genome) -> None:
    a = SkillArchive.from_config(CFG)
    a.add([g], np.array([[0.5, 0.5, 0.5]]), np.array([1.0]))
    save_archive(path, a, CFG.to_json(), NORM, make_history(1),
                 {"iteration": 1, "rng_state": np.random.default_rng(0).bit_generator.state})


def test_refuses_cyclic_and_dangling_genomes(tmp_path):
    rng = np.random.default_rng(4)
    g = make_genome(rng, 3)
    cyc = g.copy()
    extra = np.zeros(1, CONN_DTYPE)
    extra[0] = (999, 102, 100, 0.1, False)  # 100 -> 101 -> 102 -> 100, disabled edge too
    cyc.conns = np.concatenate([cyc.conns, extra])
    _save_with_genome(tmp_path / "cyc.h5", cyc)
    _refused(tmp_path / "cyc.h5", "cycle")
    dang = g.copy()
    dang.conns = dang.conns.copy()
    dang.conns["dst"][-1] = 5000
    _save_with_genome(tmp_path / "dang.h5", dang)
    _refused(tmp_path / "dang.h5", "dangling")
    dup = g.copy()
    dup.nodes = dup.nodes.copy()
    dup.nodes["id"][-1] = dup.nodes["id"][-2]
    _save_with_genome(tmp_path / "dup.h5", dup)
    _refused(tmp_path / "dup.h5", "duplicate node ids")
    _save_with_genome(tmp_path / "ok.h5", g)
    assert check_archive(tmp_path / "ok.h5").filled == 1


def test_interrupted_atomic_write_keeps_previous_file(saved):
    path, archive, state, hist = saved
    before = path.read_bytes()

    def broken(h5: h5py.File) -> None:
        write_header(h5, "ucmesl-archive", ARCHIVE_VERSION, CFG.to_json())
        h5.create_dataset("half", data=np.zeros(1000))
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(path, broken)
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]
    assert check_archive(path).filled == len(archive)
    # a failing save (bad input) also leaves the old file alone
    with pytest.raises(TypeError):
        bad = SkillArchive.from_config(CFG)
        bad.add(["not a genome"], np.array([[0.1, 0.1, 0.1]]), np.array([0.0]))
        save_archive(path, bad, CFG.to_json(), NORM, hist, state)
    assert path.read_bytes() == before
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def test_save_rejects_bad_normalization_and_history(tmp_path):
    a = SkillArchive.from_config(CFG)
    st = {"iteration": 0, "rng_state": np.random.default_rng(0).bit_generator.state}
    with pytest.raises(ValueError, match="p99 > p1"):
        save_archive(tmp_path / "x.h5", a, CFG.to_json(), {**NORM, "eta": [0.5, 0.1]},
                     make_history(), st)
    hist = make_history()
    del hist["wall_time"]
    with pytest.raises(ValueError, match="wall_time"):
        save_archive(tmp_path / "x.h5", a, CFG.to_json(), NORM, hist, st)
    assert not list(tmp_path.iterdir())


def test_normalization_round_trip_and_refusals(tmp_path, saved):
    p = tmp_path / "norm.h5"
    rng = np.random.default_rng(2)
    samples = rng.uniform(size=(50, 3))
    pct = np.array([[0.01, 0.5], [0.05, 0.9], [1.0, 8.0]])
    save_normalization(p, pct, CFG.to_json(), 50, samples=samples)
    n = load_normalization(p)
    np.testing.assert_array_equal(n.percentiles, pct)
    np.testing.assert_array_equal(n.samples, samples)
    assert n.n_episodes == 50 and n.config_json == CFG.to_json()
    assert n.as_dict()["kappa"] == [1.0, 8.0]
    with pytest.raises(ArchiveError, match="expected 'ucmesl-normalization'"):
        load_normalization(saved[0])
    with pytest.raises(ArchiveError, match="expected 'ucmesl-archive'"):
        check_archive(p)


def test_open_checked_and_error_type(saved):
    assert issubclass(ArchiveError, ValueError)
    with open_checked(saved[0], "ucmesl-archive", ARCHIVE_VERSION, ("elites",)) as h5:
        assert json.loads(h5.attrs["config"])["preset"] == "smoke"
        assert h5.attrs["python"] and h5.attrs["platform"]


def test_every_file_records_the_machine_its_bits_came_from(saved):
    from importlib.metadata import version

    from threadpoolctl import threadpool_info

    with open_checked(saved[0], "ucmesl-archive", ARCHIVE_VERSION, ("elites",)) as h5:
        machine = json.loads(h5.attrs["machine"])
    assert machine["libraries"]["numpy"] == np.__version__
    assert machine["libraries"]["gtsam"] == version("gtsam")
    assert machine["machine"] and machine["cpu"]
    # the kernels numpy's OpenBLAS runs here (pinned on an AVX2 machine, tests/conftest.py)
    cores = {i["architecture"] for i in threadpool_info() if i.get("internal_api") == "openblas"}
    assert cores and all(any(b.endswith(" " + c) for b in machine["blas"]) for c in cores)
    assert set(machine["simd"]) <= {"avx", "avx2", "fma", "avx512f"}


def test_real_neat_genomes_and_tracker_round_trip(tmp_path):
    from ucmesl_cli.skills.innovation import InnovationTracker
    from ucmesl_cli.skills.variation import minimal_genome, mutate_add_node, validate_genome

    rng = np.random.default_rng(8)
    tracker = InnovationTracker(N_IN, N_OUT)
    genomes = []
    for _ in range(6):
        g = minimal_genome(N_IN, N_OUT, tracker, rng, CFG.neat.init_weight_std)
        for _ in range(int(rng.integers(0, 4))):
            g = mutate_add_node(g, tracker, rng)
        genomes.append(g)
    a = SkillArchive.from_config(CFG)
    a.add(genomes, rng.uniform(size=(6, 3)), rng.normal(size=6))
    state = {"iteration": 3, "rng_state": rng.bit_generator.state,
             "innovation": tracker.state(), "population": genomes}
    save_archive(tmp_path / "s.h5", a, CFG.to_json(), NORM, make_history(2), state)
    data = load_archive(tmp_path / "s.h5")
    for g in data.as_arrays()["genomes"] + data.loop_state["population"]:
        validate_genome(g)
    resumed = InnovationTracker.from_state(data.loop_state["innovation"])
    assert resumed.state().keys() == tracker.state().keys()
    assert resumed.connection(0, N_IN + 1) == tracker.connection(0, N_IN + 1)
    assert resumed.connection(N_IN + 5, N_IN + 2) == tracker.connection(N_IN + 5, N_IN + 2)


def test_cycle_check_agrees_with_topological_sort():
    from ucmesl_cli.skills.variation import is_acyclic
    from ucmesl_cli.storage.archive_file import genome_structure_problem

    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(200):
        g = make_genome(rng, int(rng.integers(1, 6)))
        hidden = g.nodes["id"][g.nodes["kind"] == NODE_HIDDEN]
        extra = np.zeros(1, CONN_DTYPE)
        extra[0] = (10_000, rng.choice(hidden), rng.choice(hidden), 0.5, True)
        g.conns = np.concatenate([g.conns, extra])
        cyclic = not is_acyclic(g)
        seen.add(cyclic)
        problem = genome_structure_problem(g)
        assert (problem is not None and "cycle" in problem) == cyclic
    assert seen == {True, False}


def test_inspect_archive_loads_no_training_or_statistics_stack(saved):
    """Reading and summarising an archive needs h5py and numpy, not pyribs, torch,
    scikit-learn or scipy.stats (whose import alone took longer than the whole read)."""
    code = ("import contextlib, io, sys\n"
            "from ucmesl_cli.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            f"    rc = main(['inspect-archive', {str(saved[0])!r}, '--json'])\n"
            "heavy = ('ribs', 'torch', 'sklearn', 'scipy.stats', 'stable_baselines3')\n"
            "print(rc, '\"coverage\"' in out.getvalue(), [m for m in heavy if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=300).stdout.strip().splitlines()[-1]
    assert out == "0 True []"
