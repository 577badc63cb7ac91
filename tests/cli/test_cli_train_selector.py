"""``ucmesl train-selector``: end to end at smoke, refusals, resume, Ctrl-C."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.selectors.learned_helpers import save_crafted
from tests.selectors.skill_helpers import ROWS, crafted_archive, skill_genomes
from ucmesl_cli.cli import selector_cmd
from ucmesl_cli.cli.main import main
from ucmesl_cli.selectors.learned import learned_spec
from ucmesl_cli.storage.archive_file import check_archive, load_archive, save_archive
from ucmesl_cli.storage.selector_file import load_selector, read_selector

GENOMES = skill_genomes(len(ROWS))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """An archive for the smoke training of the end-to-end test."""
    return save_crafted(tmp_path_factory.mktemp("sel") / "skills.h5", genomes=GENOMES)


def run(capsys, *args):
    rc = main(["train-selector", *map(str, args)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_train_selector_end_to_end_at_smoke(trained, capsys):
    path = trained
    rc, out, err = run(capsys, path, "--preset", "smoke", "--steps", "32", "--json")
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["steps"] == 32 and summary["target_steps"] == 32
    assert summary["k"] == len(ROWS) and summary["parameters"] == 5_191
    assert summary["interrupted"] is False and summary["steps_per_s"] > 0
    model = load_selector(path)
    assert model.trained_steps == 32 and model.complete and model.k == len(ROWS)
    assert len(model.history["steps"]) >= 2  # one row per rollout (2 x 8 steps each)
    assert model.policy_state and model.optimizer_state
    info = check_archive(path)
    assert info.format_version == 2 and info.filled == len(ROWS)
    spec = learned_spec(path)
    assert spec.kind == "learned" and len(spec.params["weights"]["head.bias"]) == len(ROWS)


def test_refusals_leave_the_file_alone(trained, capsys):
    path = trained
    if read_selector(path) is None:
        pytest.skip("needs the trained archive of the end-to-end test")
    before = path.read_bytes()
    rc, _, err = run(capsys, path, "--steps", "8")
    assert rc == 1 and "already holds a selector" in err and "--force" in err
    rc, _, err = run(capsys, path, "--resume", "--seed", "3")
    assert rc == 1 and "--seed 3 cannot change" in err
    rc, _, err = run(capsys, path, "--resume", "--steps", "8")
    assert rc == 1 and "below the 32 steps" in err
    rc, _, err = run(capsys, path, "--resume", "--force")
    assert rc == 1 and "exclude" in err
    assert err.count("\n") == 1 and err.startswith("error: ")
    assert path.read_bytes() == before


def test_missing_and_foreign_files(tmp_path, capsys):
    rc, _, err = run(capsys, tmp_path / "none.h5")
    assert rc == 1 and "no such file" in err
    path = save_crafted(tmp_path / "fresh.h5", genomes=GENOMES)
    rc, _, err = run(capsys, path, "--steps", "0")
    assert rc == 1 and "--steps must be >= 1" in err


def test_resume_starts_continues_and_a_stale_selector_is_refused(tmp_path, capsys):
    path = save_crafted(tmp_path / "skills.h5", genomes=GENOMES)
    # nothing to resume: --resume starts a training, as evolve --resume does
    rc, _, err = run(capsys, path, "--resume", "--preset", "smoke", "--steps", "16")
    assert rc == 0, err
    assert "holds no selector yet; starting a new training" in err
    first = load_selector(path)
    assert first.trained_steps == 16
    # the preset it was started with may be repeated, as the study script does
    rc, out, err = run(capsys, path, "--resume", "--preset", "smoke", "--steps", "32", "--json")
    assert rc == 0, err
    assert json.loads(out)["resumed"] is True
    second = load_selector(path)
    assert second.trained_steps == 32 and second.seed == first.seed
    assert not np.array_equal(first.weights["head.weight"], second.weights["head.weight"])
    # a resume with nothing left to train leaves the archive byte for byte as it was
    before = path.read_bytes()
    rc, out, err = run(capsys, path, "--resume", "--json")
    assert rc == 0 and json.loads(out)["already_complete"] is True, err
    assert path.read_bytes() == before
    # the archive's elites change (as an evolve --resume would): the selector is stale
    data = load_archive(path)
    changed = [g.copy() for g in GENOMES]
    changed[0].conns["weight"][0] -= 1.0
    save_archive(path, crafted_archive(changed), data.config_json, data.normalization,
                 data.history, data.loop_state)
    rc, _, err = run(capsys, path, "--resume")
    assert rc == 1 and "stale selector" in err and "--force" in err
    rc, _, err = run(capsys, path, "--preset", "smoke", "--steps", "8", "--force")
    assert rc == 0, err
    assert load_selector(path).trained_steps == 16  # whole rollouts: 2 episodes x 8 steps


def test_ctrl_c_keeps_a_checkpoint_and_exits_130(tmp_path, capsys, monkeypatch):
    class StopSoon(selector_cmd.StopRequest):
        """Behaves as if Ctrl-C arrived once training is under way."""

        polls = 0

        @property
        def requested(self):
            StopSoon.polls += 1
            return StopSoon.polls > 3

        @requested.setter
        def requested(self, value):
            pass

    monkeypatch.setattr(selector_cmd, "StopRequest", StopSoon)
    path = save_crafted(tmp_path / "skills.h5", genomes=GENOMES)
    rc, out, err = run(capsys, path, "--preset", "smoke", "--json")
    assert rc == 130, err
    assert json.loads(out)["interrupted"] is True
    model = load_selector(path)
    assert 0 < model.trained_steps < 64 and not model.complete
    monkeypatch.undo()
    rc, _, err = run(capsys, path, "--resume", "--steps", "16")
    assert rc == 0, err
    assert load_selector(path).trained_steps == model.trained_steps + 16  # one rollout
