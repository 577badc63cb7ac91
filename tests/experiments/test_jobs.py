"""The job functions of ``ucmesl_cli.experiments.jobs`` called directly, at the smoke preset
with the tiny models and short episodes of the command tests: each writes its file, reports
through its ``progress`` hook, refuses bad input with a ``UcmeslError``, and ``evolve()``
gives the archive ``ucmesl evolve`` gives."""

from __future__ import annotations

import json

import h5py
import pytest

from tests.cli.test_cli_evaluate import _save
from tests.selectors.learned_helpers import save_crafted
from tests.selectors.skill_helpers import ROWS, skill_genomes
from ucmesl_cli.cli.main import main
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments import jobs
from ucmesl_cli.storage.ablation_file import load_ablation
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.policy_file import load_policy_file
from ucmesl_cli.storage.results_file import load_results
from ucmesl_cli.storage.selector_file import load_selector

T_MAX = 1.0


class Events(list):
    """A ``progress`` hook that keeps every event."""

    def __call__(self, event: jobs.JobEvent) -> None:
        assert isinstance(event, jobs.JobEvent)
        self.append(event)

    def kinds(self, task: str) -> list[str]:
        return [e.kind for e in self if e.task == task]


def _datasets(path, group: str) -> dict[str, bytes]:
    """Every dataset under ``group`` of an HDF5 file, as its raw bytes."""
    out: dict[str, bytes] = {}
    with h5py.File(path, "r") as h5:
        h5[group].visititems(lambda name, obj: out.__setitem__(name, obj[()].tobytes())
                             if isinstance(obj, h5py.Dataset) else None)
    assert out, group
    return out


@pytest.fixture
def short_toml(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(f"[evaluation]\nt_max = {T_MAX}\n")
    return path


def test_evolve_writes_the_archive_the_command_writes(tmp_path, capsys):
    events = Events()
    lib = jobs.evolve("smoke", tmp_path / "lib.h5", iters=2, backend="serial",
                      norm="paper", progress=events)
    assert lib.iteration == 2 and lib.target_iterations == 2 and not lib.interrupted
    assert lib.summary["output"] == str(tmp_path / "lib.h5")
    updates = [e for e in events if e.task == "evolve" and e.kind == "update"]
    assert [e.completed for e in updates] == [1, 2]
    assert {"coverage", "qd_score", "max_q"} <= set(updates[-1].data)
    assert events.kinds("evolve")[0] == "open" and events[-1].kind == "close"
    cli = tmp_path / "cli.h5"
    assert main(["evolve", "--preset", "smoke", "--iters", "2", "--backend", "serial",
                 "--norm", "paper", "-o", str(cli), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["qd_score"] == lib.summary["qd_score"]
    for group in ("elites", "genomes", "state/population"):
        assert _datasets(tmp_path / "lib.h5", group) == _datasets(cli, group), group
    a, b = load_archive(tmp_path / "lib.h5"), load_archive(cli)
    assert a.config_json == b.config_json and a.normalization == b.normalization
    # resuming a finished run runs nothing
    again = jobs.evolve(None, tmp_path / "lib.h5", resume=True, iters=2)
    assert again.already_complete and again.summary == {}


def test_evolve_pilot_reports_and_a_stop_in_it_writes_nothing(tmp_path):
    events = Events()
    out = tmp_path / "stopped.h5"
    result = jobs.evolve("smoke", out, iters=1, backend="serial", progress=events,
                         should_stop=lambda: True)
    assert result.stopped_in_pilot and result.interrupted and not out.exists()
    assert events.kinds("pilot episodes")[0] == "start"
    assert any(e.kind == "note" and "stopped during the pilot" in e.text for e in events)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"backend": "gpu"}, "unknown --backend"),
    ({"workers": -1}, "--workers must be >= 0"),
    ({"iters": 0}, "--iters must be >= 1"),
    ({"mode": "diverse"}, "unknown --mode"),
    ({"ray_address": "auto"}, "--ray-address needs --backend ray"),
])
def test_evolve_refuses_bad_options(tmp_path, kwargs, message):
    with pytest.raises(UcmeslError, match=message):
        jobs.evolve("smoke", tmp_path / "x.h5", **kwargs)
    assert not (tmp_path / "x.h5").exists()


def test_normalize_writes_the_percentiles(tmp_path):
    events = Events()
    result = jobs.normalize("smoke", tmp_path / "norm.h5", episodes=2, backend="serial",
                            progress=events)
    assert result.episodes == 2 and result.percentiles.shape == (3, 2)
    assert (tmp_path / "norm.h5").exists()
    assert events.kinds("pilot episodes")[-1] == "update"


def test_evaluate_writes_results_and_reports_progress(tmp_path, short_toml):
    _save(tmp_path / "skills.h5", "map-elites")
    events = Events()
    out = tmp_path / "results.h5"
    result = jobs.evaluate(out, archive=tmp_path / "skills.h5", methods=["best-elite"],
                           families=["rubble"], seeds=2, cfg="smoke", config=short_toml,
                           backend="serial", progress=events)
    assert result.complete and result.output == out and result.episodes == 2
    assert result.total == 2 and load_results(out).rows["method"].tolist() == ["best-elite"] * 2
    assert [e.completed for e in events if e.kind == "update"][-1] == 2
    again = jobs.evaluate(out, archive=tmp_path / "skills.h5", methods=["best-elite"],
                          families=["rubble"], seeds=2, cfg="smoke", config=short_toml,
                          backend="serial")
    assert again.already_complete and again.episodes == 2
    with pytest.raises(UcmeslError, match="--seed-offset must be >= 0"):
        jobs.evaluate(tmp_path / "x.h5", seed_offset=-1)
    with pytest.raises(UcmeslError, match="unknown method"):
        jobs.evaluate(tmp_path / "x.h5", methods=["oracle"])


def test_ablate_trains_the_selector_and_writes_the_table(tmp_path, short_toml):
    archive = save_crafted(tmp_path / "skills.h5", genomes=skill_genomes(len(ROWS)))
    events = Events()
    out = tmp_path / "ablate.h5"
    result = jobs.ablate(archive, out, seeds=2, variants=["fixed-best"], cfg="smoke",
                         config=short_toml, backend="serial", progress=events)
    assert result.complete and result.variants == ["full", "fixed-best"]
    data, selectors = load_ablation(out)
    assert data.rows["method"].tolist() == ["full"] * 2 + ["fixed-best"] * 2
    assert set(selectors) == {"full"}
    assert "update" in events.kinds("selector full") and "update" in events.kinds("ablate")
    assert result.report()["complete"] is True and result.report()["output"] == str(out)
    # The file gives back what the job returned (reproduce's ablate.json is made from it).
    again = jobs.AblateResult.from_file(out)
    assert json.dumps(again.report(), sort_keys=True, default=str) == json.dumps(
        result.report(), sort_keys=True, default=str)
    assert again.finished == result.finished
    with pytest.raises(UcmeslError, match="unknown --backend"):
        jobs.ablate(archive, tmp_path / "y.h5", backend="gpu")


def test_train_selector_writes_into_the_archive(tmp_path):
    archive = save_crafted(tmp_path / "skills.h5", genomes=skill_genomes(len(ROWS)))
    events = Events()
    result = jobs.train_selector(archive, "smoke", steps=8, progress=events)
    assert result.steps == load_selector(archive).trained_steps >= 8 and not result.interrupted
    assert events.kinds("train-selector")[-1] == "update"
    with pytest.raises(UcmeslError, match="already holds a selector"):
        jobs.train_selector(archive, "smoke", steps=8)


def test_train_baseline_writes_the_policy(tmp_path):
    events = Events()
    out = tmp_path / "ppo.h5"
    result = jobs.train_baseline("ppo", out, "smoke", steps=32, progress=events)
    assert result.steps == load_policy_file(out).num_timesteps >= 32
    assert "update" in events.kinds("ppo")
    with pytest.raises(UcmeslError, match="unknown algorithm"):
        jobs.train_baseline("dqn", tmp_path / "x.h5")
