"""docs/archive-format.md against the files the library writes.

The reference implementation in the doc (plain numpy + h5py) must give the library's actions,
and every name in the doc's tables must be what ``save_archive`` really writes, and back.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.storage.skill_archives import NORM, OMEGA_MAX, V_MAX, skill_config, write_skill_archive
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.qd.map_elites import ARCHIVE_METRICS, METRIC_NAMES, Evaluation, MapElites
from ucmesl_cli.skills.network import NetworkBatch
from ucmesl_cli.storage.archive_file import load_archive, save_archive

DOC = Path(__file__).parents[2] / "docs" / "archive-format.md"


def _doc() -> str:
    return DOC.read_text(encoding="utf-8")


def _reference_block() -> str:
    text = _doc()
    start = text.index("### Reference implementation")
    return re.search(r"```python\n(.*?)```", text[start:], flags=re.S).group(1)


def test_reference_implementation_matches_the_library(tmp_path, monkeypatch):
    written = write_skill_archive(tmp_path / "skills.h5", k=9, seed=3)
    code = _reference_block()
    assert "ucmesl" not in code  # plain numpy + h5py
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)  # the doc's own example runs on skills.h5
    nets, cells, n_in, v_max, omega_max = ns["load_networks"]("skills.h5")
    assert (n_in, v_max, omega_max) == (OBS_DIM, V_MAX, OMEGA_MAX)
    data = load_archive(written["path"])
    np.testing.assert_array_equal(cells, data.elite_grid.filled_cells())
    genomes = data.as_arrays()["genomes"]
    robot = json.loads(data.config_json)["robot"]
    library = NetworkBatch.from_genomes(genomes, v_max=robot["v_max"],
                                        omega_max=robot["omega_max"])
    rng = np.random.default_rng(7)
    obs = np.vstack([rng.uniform(-3.0, 3.0, size=(40, OBS_DIM)),
                     rng.normal(0.0, 1.0, size=(40, OBS_DIM))])
    for k, net in enumerate(nets):
        ref = ns["act"](net, obs, n_in, v_max, omega_max)
        lib = library.forward(obs, np.full(len(obs), k))
        assert ref.shape == (80, 2)
        np.testing.assert_allclose(ref, lib, rtol=0, atol=1e-6)
        assert np.ptp(ref[:, 0]) > 1e-3 and np.ptp(ref[:, 1]) > 1e-3


def test_reference_implementation_detects_a_wrong_reading(tmp_path, monkeypatch):
    """The comparison above can fail: counting disabled genes changes the actions."""
    write_skill_archive(tmp_path / "skills.h5", k=3, seed=4)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_reference_block(), str(DOC), "exec"), ns)
    nets, _, n_in, v_max, omega_max = ns["load_networks"]("skills.h5")
    nodes, conns = nets[0]
    assert not conns["enabled"].all()
    every = conns.copy()
    every["enabled"] = True
    obs = np.random.default_rng(0).uniform(-1, 1, size=(20, n_in))
    a = ns["act"]((nodes, conns), obs, n_in, v_max, omega_max)
    b = ns["act"]((nodes, every), obs, n_in, v_max, omega_max)
    assert np.abs(a - b).max() > 1e-3


class _FakeEvaluator:
    """Random but valid evaluations, so a real loop state can be written quickly."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, genomes, iteration) -> Evaluation:
        n = len(genomes)
        return Evaluation(descriptors=self.rng.uniform(0, 1, (n, 3)),
                          quality=self.rng.normal(size=n),
                          metrics={m: self.rng.uniform(size=n) for m in METRIC_NAMES},
                          robot_steps=10 * n)


@pytest.fixture(scope="module")
def loop_file(tmp_path_factory) -> Path:
    """An archive written the way ``ucmesl evolve`` checkpoints a MAP-Elites loop."""
    cfg = skill_config()
    loop = MapElites(cfg, _FakeEvaluator(0), n_in=OBS_DIM, seed=1)
    loop.run(2)
    path = tmp_path_factory.mktemp("fmt") / "skills.h5"
    save_archive(path, loop.archive, cfg.to_json(), NORM | {"source": "App. A.1 defaults"},
                 loop.state.history, loop.loop_state() | {"target_iterations": 2})
    return path


def _written_names(path: Path) -> set[str]:
    names: set[str] = set()
    with h5py.File(path, "r") as f:
        names |= set(f.attrs)

        def visit(name, obj):
            names.add(name.rsplit("/", 1)[-1])
            names.update(obj.attrs)

        f.visititems(visit)
        names |= set(json.loads(f["state"].attrs["extra"]))
        names |= set(json.loads(f.attrs["normalization"]))
        names |= set(f["genomes/nodes"].dtype.names) | set(f["genomes/conns"].dtype.names)
    return names


def test_every_written_name_is_documented(loop_file):
    doc = _doc()
    documented = {word for span in re.findall(r"`([^`\n]+)`", doc)
                  for word in re.findall(r"[A-Za-z_]\w*", span)}
    missing = sorted(_written_names(loop_file) - documented)
    assert missing == []


def _documented_tables() -> dict[str, list[str]]:
    """Group path -> the names in the first column of its table in the archive section."""
    doc = _doc()
    archive = doc[doc.index("## `ucmesl-archive`"):doc.index("## `ucmesl-normalization`")]
    out: dict[str, list[str]] = {}
    group = None
    for line in archive.splitlines():
        head = re.match(r"### (?:Group `(/\w*)`|Root attributes)", line)
        if head:
            group = head.group(1) or "/"
        elif line.startswith("Datasets of `/state/innovation`"):
            group = "/state/innovation"
        elif re.match(r"`(NODE|CONN)_DTYPE` fields", line):
            group = line[1:line.index("`", 1)]
        row = re.match(r"\| `([^`]+)` \|", line)
        if row and group is not None and "<" not in row.group(1):
            out.setdefault(group, []).append(row.group(1).rstrip("/"))
    return out


def test_every_documented_name_is_written(loop_file):
    tables = _documented_tables()
    assert set(tables) == {"/", "/elites", "/genomes", "/history", "/state",
                           "/state/innovation", "/selector", "NODE_DTYPE", "CONN_DTYPE"}
    tables.pop("/selector")  # written only by train-selector: test_selector_names_are_written
    with h5py.File(loop_file, "r") as f:
        assert tables.pop("NODE_DTYPE") == list(f["genomes/nodes"].dtype.names)
        assert tables.pop("CONN_DTYPE") == list(f["genomes/conns"].dtype.names)
        for group, names in tables.items():
            g = f[group]
            for name in names:
                assert name in g or name in g.attrs, f"{group}: {name} is documented, not written"
        assert "next_node_id" in f["state/innovation"] and "next_node" not in f[
            "state/innovation"]
        assert json.loads(f["elites"].attrs["metric_names"]) == list(ARCHIVE_METRICS)


def test_selector_names_are_written(loop_file, tmp_path):
    """Every name of the documented /selector table is in a file with a trained selector."""
    import shutil

    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.selector_file import elite_ids, write_selector
    from ucmesl_cli.storage.selector_group import SelectorModel

    path = tmp_path / "with-selector.h5"
    shutil.copy(loop_file, path)
    data = load_archive(path)
    rng = np.random.default_rng(0)
    sizes = (8, 64, 64, len(data))
    weights = {}
    for name, a, b in zip(("pi.0", "pi.1", "head"), sizes[:-1], sizes[1:], strict=True):
        weights[f"{name}.weight"] = rng.normal(size=(b, a))
        weights[f"{name}.bias"] = rng.normal(size=b)
    write_selector(path, SelectorModel(
        weights=weights, hidden=(64, 64), config_json=data.config_json,
        elite_ids=elite_ids(data), trained_steps=1, target_steps=2, seed=0,
        policy_state={"w": np.ones(2)}, optimizer_state={"0/exp_avg": np.ones(2)},
        optimizer_groups="[]", extra={}))
    names = _documented_tables()["/selector"]
    assert names
    with h5py.File(path, "r") as f:
        g = f["selector"]
        for name in names:
            assert name in g or name in g.attrs, f"/selector: {name} is documented, not written"
