"""``ucmesl ablate`` (Table 3) end to end at smoke: statistics, selector cache and resume,
refusals that leave the output alone, Ctrl-C, and what the blanked variants' selectors see."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from tests.cli.stop_requests import ScriptedStop
from tests.selectors.learned_helpers import save_crafted
from tests.selectors.skill_helpers import ROWS, skill_genomes
from ucmesl_cli.cli import ablate_cmd
from ucmesl_cli.cli.main import main
from ucmesl_cli.config import load_config
from ucmesl_cli.experiments import ablation as ab
from ucmesl_cli.experiments.methods import GroupContext
from ucmesl_cli.layout import G_INDEX, OBS_GROUPS
from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk
from ucmesl_cli.selectors import learned as learned_selector
from ucmesl_cli.selectors.rule import SkillLibrary
from ucmesl_cli.selectors.skill_select import SkillSelectVecEnv
from ucmesl_cli.storage.ablation_file import load_ablation
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.selector_file import write_selector

GENOMES = skill_genomes(len(ROWS))
T_MAX = 1.0


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """An archive without a selector, a short-episode config, and one ablate run of
    full + no-uncertainty + fixed-best (JSON, exit code, stderr)."""
    d = tmp_path_factory.mktemp("ablate")
    archive = save_crafted(d / "skills.h5", genomes=GENOMES)
    toml = d / "short.toml"
    toml.write_text(f"[evaluation]\nt_max = {T_MAX}\n")
    out = d / "ablate.h5"
    rc = main(args(archive, toml, out, "--json"))
    return {"dir": d, "archive": archive, "toml": toml, "out": out, "rc": rc}


def args(archive, toml, out, *extra, variants="no-uncertainty,fixed-best"):
    return ["ablate", str(archive), "--preset", "smoke", "--config", str(toml), "--seeds", "2",
            "--backend", "serial", "--variants", variants, "-o", str(out), *extra]


def run(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_ablate_end_to_end_at_smoke(made, capsys):
    assert made["rc"] == 0
    data, selectors = load_ablation(made["out"])
    rows = data.rows
    assert data.meta["kind"] == "ablation" and data.meta["complete"] is True
    assert data.meta["methods"] == ["full", "no-uncertainty", "fixed-best"]
    assert rows["method"].tolist() == ["full"] * 2 + ["no-uncertainty"] * 2 + ["fixed-best"] * 2
    # every variant on the same scenarios and noise draws
    for v in ("no-uncertainty", "fixed-best"):
        m = rows["method"] == v
        assert rows["seed"][m].tolist() == rows["seed"][rows["method"] == "full"].tolist()
        assert (rows["episode_seed"][m] == rows["episode_seed"][rows["method"] == "full"]).all()
    # the archive held no selector: full UC-MESL's was trained too, both with the budget
    assert set(selectors) == {"full", "no-uncertainty"}
    budget = load_config("smoke").selector.total_steps
    assert all(s.trained_steps >= budget and s.target_steps == budget
               for s in selectors.values())
    assert selectors["no-uncertainty"].extra["blank"] == ["uncertainty"]
    assert selectors["full"].extra["blank"] == []
    assert data.meta["selectors"]["full"]["origin"] == "train"
    assert "no trained selector" in data.meta["selectors"]["full"]["note"]
    # the switching methods have the Sec. 7.9 columns, the fixed skill NaN
    assert np.isnan(rows["switches"][rows["method"] == "fixed-best"]).all()
    assert np.isfinite(rows["switches"][rows["method"] == "full"]).all()


def test_ablate_json_statistics_match_the_rows(made, tmp_path, capsys, monkeypatch):
    calls = []
    monkeypatch.setattr(ab, "train_selector", lambda *a, **k: calls.append(k) or None)
    before = made["out"].read_bytes()
    copy = tmp_path / "ablate.h5"
    copy.write_bytes(before)
    rc, out, err = run(capsys, args(made["archive"], made["toml"], copy, "--json"))
    assert rc == 0, err
    assert calls == []  # resumed: cached selectors and finished rows, no retraining
    assert "selector cached in the output" in err and "reusing the finished rows" in err
    report = json.loads(out)
    assert [r["variant"] for r in report["results"]] == ["full", "no-uncertainty",
                                                         "fixed-best"]
    assert report["reference"] == "full" and report["complete"] is True
    rows = load_ablation(made["out"])[0].rows
    full = rows["method"] == "full"
    for c in report["comparisons"]:
        assert c["reference"] == "full" and c["variant"] != "full"
        m = rows["method"] == c["variant"]
        if c["metric"] in ("victims", "hazard", "collisions"):
            mean, ref = rows[c["metric"]][m].mean(), rows[c["metric"]][full].mean()
            assert c["mean"] == pytest.approx(mean) and c["reference_mean"] == pytest.approx(ref)
            if ref != 0:
                assert c["relative_difference"] == pytest.approx((mean - ref) / abs(ref))
        assert c["p_value"] is None or 0 <= c["p_value"] <= 1
    assert {(c["variant"], c["metric"]) for c in report["comparisons"]} == {
        (v, m) for v in ("no-uncertainty", "fixed-best")
        for m in ("victims", "ttfv", "hazard", "collisions")}
    entry = report["results"][2]
    assert entry["label"] == "Fixed skill (best elite)"
    m = rows["method"] == "fixed-best"
    assert entry["hazard"]["mean"] == pytest.approx(rows["hazard"][m].mean())


def test_a_new_variant_trains_only_its_own_selector(made, tmp_path, capsys, monkeypatch):
    copy = tmp_path / "ablate.h5"
    copy.write_bytes(made["out"].read_bytes())
    trained = []
    real = ab.train_selector

    def counting(cfg, data, **kw):
        trained.append(kw["blank"])
        return real(cfg, data, **kw)

    monkeypatch.setattr(ab, "train_selector", counting)
    rc, out, err = run(capsys, args(made["archive"], made["toml"], copy, "--json",
                                    variants="no-uncertainty,no-semantics,no-dwell"))
    assert rc == 0, err
    assert trained == [("semantics",)]
    data, selectors = load_ablation(copy)
    assert set(selectors) == {"full", "no-uncertainty", "no-semantics"}
    # full and no-uncertainty rows are the earlier run's; no-dwell runs full's selector
    old = load_ablation(made["out"])[0].rows
    for v in ("full", "no-uncertainty"):
        np.testing.assert_array_equal(data.rows["victims"][data.rows["method"] == v],
                                      old["victims"][old["method"] == v])
    assert data.rows["method"].tolist()[-2:] == ["no-dwell"] * 2
    # the variant not asked for this time stays in the file
    assert data.meta["methods"] == ["full", "no-semantics", "no-uncertainty", "fixed-best",
                                    "no-dwell"]
    np.testing.assert_array_equal(data.rows["hazard"][data.rows["method"] == "fixed-best"],
                                  old["hazard"][old["method"] == "fixed-best"])
    report = json.loads(out)
    assert [r["variant"] for r in report["results"]] == ["full", "no-semantics",
                                                         "no-uncertainty", "no-dwell"]


def test_foreign_outputs_are_refused_untouched(made, tmp_path, capsys):
    # an archive file as the output
    other = save_crafted(tmp_path / "other.h5", genomes=skill_genomes(len(ROWS), seed=5))
    before = other.read_bytes()
    rc, _, err = run(capsys, args(made["archive"], made["toml"], other))
    assert rc == 1 and "not an ablation output" in err and err.count("\n") == 1
    assert other.read_bytes() == before
    # made from this archive, but another config
    copy = tmp_path / "ablate.h5"
    copy.write_bytes(made["out"].read_bytes())
    before = copy.read_bytes()
    longer = tmp_path / "longer.toml"
    longer.write_text("[evaluation]\nt_max = 2.0\n")
    rc, _, err = run(capsys, args(made["archive"], longer, copy))
    assert rc == 1 and "another config" in err and err.startswith("error: ")
    # made with another archive
    rc, _, err = run(capsys, args(other, made["toml"], copy))
    assert rc == 1 and "another archive" in err
    # other scenarios would drop its rows
    more = args(made["archive"], made["toml"], copy)
    more[more.index("--seeds") + 1] = "3"
    rc, _, err = run(capsys, more)
    assert rc == 1 and "holds the ablation of rubble at low, 2 seeds" in err
    assert copy.read_bytes() == before
    # an evaluate output is not an ablation output
    res = tmp_path / "results.h5"
    rc, _, err = run(capsys, ["evaluate", "--preset", "smoke", "--config", str(made["toml"]),
                              "--archive", str(made["archive"]), "--methods", "best-elite",
                              "--families", "rubble", "--seeds", "1", "--backend", "serial",
                              "-o", str(res)])
    assert rc == 0, err
    before = res.read_bytes()
    rc, _, err = run(capsys, args(made["archive"], made["toml"], res))
    assert rc == 1 and "not the output of `ucmesl ablate`" in err
    assert res.read_bytes() == before
    rc, _, err = run(capsys, args(made["archive"], made["toml"], made["out"],
                                  variants="no-such"))
    assert rc == 1 and "unknown variant" in err


def test_the_archives_own_selector_serves_full_uc_mesl(made, tmp_path):
    """A matching, complete selector in the archive is used as is; one of another budget
    is not, and the reason is said."""
    archive = tmp_path / "skills.h5"
    archive.write_bytes(made["archive"].read_bytes())
    model = load_ablation(made["out"])[1]["full"]
    write_selector(archive, model)
    data = load_archive(archive)
    cfg = load_config("smoke", overrides={"evaluation": {"t_max": T_MAX}})
    src = ab.find_selectors(["full", "no-semantics"], archive, data, cfg, {})
    assert src["full"].origin == "archive" and src["full"].model.elite_ids == model.elite_ids
    assert src["no-semantics"].origin == "train"
    bigger = load_config("smoke", overrides={"selector": {"total_steps": 128}})
    src = ab.find_selectors(["full"], archive, data, bigger, {})
    assert src["full"].origin == "train" and "budget of 64 steps" in src["full"].note
    # a blanked-input selector cannot stand in for another key
    assert "blanked" in ab.selector_problem(
        load_ablation(made["out"])[1]["no-uncertainty"], data, cfg, "no-semantics")


class _StopDuringTraining(ScriptedStop):
    """A stop request that arrives once the first selector's training is under way."""

    polls = 0

    @property
    def requested(self) -> bool:
        _StopDuringTraining.polls += 1
        return _StopDuringTraining.polls > 3


def test_ctrl_c_keeps_the_partial_selector_and_a_rerun_continues_it(made, tmp_path, capsys,
                                                                    monkeypatch):
    monkeypatch.setattr(ablate_cmd, "StopRequest", _StopDuringTraining)
    out = tmp_path / "ablate.h5"
    rc, _, err = run(capsys, args(made["archive"], made["toml"], out, variants="fixed-best"))
    assert rc == 130 and "stopped: 0 of 2 variants finished" in err
    data, selectors = load_ablation(out)
    assert len(data) == 0 and data.meta["complete"] is False
    partial = selectors["full"]
    assert 0 < partial.trained_steps < partial.target_steps
    monkeypatch.undo()
    rc, _, err = run(capsys, args(made["archive"], made["toml"], out, variants="fixed-best"))
    assert rc == 0, err
    assert f"continuing the cached selector from {partial.trained_steps}/64" in err
    data, selectors = load_ablation(out)
    assert selectors["full"].complete and len(data) == 4


def _process_args(archive, toml, out, workers="2"):
    argv = args(archive, toml, out)
    argv[argv.index("serial")] = "process"
    return [*argv, "--workers", workers]


def test_with_worker_processes_the_selectors_train_side_by_side_to_the_same_models(
        made, tmp_path, capsys, monkeypatch):
    # The trainings must run in the workers: this process's trainer refuses.
    def not_here(*a, **k):
        raise AssertionError("a selector was trained in the calling process")

    monkeypatch.setattr(ab, "train_variant_selector", not_here)
    out = tmp_path / "ablate.h5"
    rc, _, err = run(capsys, _process_args(made["archive"], made["toml"], out))
    assert rc == 0, err
    data, selectors = load_ablation(out)
    ref, ref_selectors = load_ablation(made["out"])
    assert set(selectors) == set(ref_selectors) == {"full", "no-uncertainty"}
    for key, model in selectors.items():
        other = ref_selectors[key]
        assert model.trained_steps == other.trained_steps == model.target_steps
        assert model.weights.keys() == other.weights.keys()
        for name, w in model.weights.items():
            np.testing.assert_array_equal(w, other.weights[name], err_msg=f"{key} {name}")
        assert model.extra["blank"] == other.extra["blank"]
    for k in ("method", "seed", "victims", "hazard", "coverage", "switches"):
        np.testing.assert_array_equal(data.rows[k], ref.rows[k], err_msg=k)


class _StopOnceCheckpointed(ScriptedStop):
    """A stop request that arrives once the output file holds a first checkpoint."""

    out = None

    @property
    def requested(self) -> bool:
        return _StopOnceCheckpointed.out.exists()


def test_ctrl_c_stops_every_training_worker_and_keeps_their_selectors(made, tmp_path, capsys,
                                                                      monkeypatch):
    out = tmp_path / "ablate.h5"
    monkeypatch.setattr(_StopOnceCheckpointed, "out", out)
    monkeypatch.setattr(ablate_cmd, "StopRequest", _StopOnceCheckpointed)
    rc, _, err = run(capsys, _process_args(made["archive"], made["toml"], out))
    assert rc == 130 and "stopped: 0 of 3 variants finished" in err
    data, selectors = load_ablation(out)
    assert len(data) == 0 and data.meta["complete"] is False
    # both stopped early, their models so far kept (the first checkpoint is at 32 of 64)
    assert set(selectors) == {"full", "no-uncertainty"}
    assert any(0 < m.trained_steps < m.target_steps for m in selectors.values())
    monkeypatch.undo()
    rc, _, err = run(capsys, _process_args(made["archive"], made["toml"], out))
    assert rc == 0, err
    data, selectors = load_ablation(out)
    assert all(m.complete for m in selectors.values()) and len(data) == 6


def test_a_training_that_fails_in_its_worker_stops_the_others(made):
    """The failure reaches the caller as it happens: the healthy training, whose budget is
    far beyond what this test waits for, is stopped rather than run to its end."""
    import threading

    from ucmesl_cli.errors import UcmeslError

    data = load_archive(made["archive"])
    cfg = load_config("smoke", overrides={"selector": {"total_steps": 10_000_000}})
    _, trained = load_ablation(made["out"])
    hollow = dataclasses.replace(trained["no-uncertainty"], policy_state={})  # cannot resume
    sources = [ab.SelectorSource("no-uncertainty", hollow, "resume", ""),
               ab.SelectorSource("no-semantics", None, "train", "")]
    outcome: list[BaseException] = []

    def call() -> None:
        try:
            ab.train_variant_selectors(cfg, data, sources, processes=2)
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            outcome.append(exc)

    caller = threading.Thread(target=call, daemon=True)
    caller.start()
    caller.join(timeout=600)  # a liveness bound only: the call returns within seconds
    assert not caller.is_alive(), "the healthy training was not stopped"
    assert len(outcome) == 1 and isinstance(outcome[0], UcmeslError)
    assert "no training state to resume from" in str(outcome[0])


# ------------------------------------------------------------------- the blanked inputs


class _Spy:
    """Records every g_t the learned selectors are asked with."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def patch(self, monkeypatch):
        real = learned_selector.LearnedSelector.select

        def select(selector, g, current):
            self.seen.append(np.array(g, copy=True))
            return real(selector, g, current)
        monkeypatch.setattr(learned_selector.LearnedSelector, "select", select)


def _g_columns(group: str) -> list[int]:
    return [G_INDEX[k] for k in OBS_GROUPS[group]["g"]]


@pytest.mark.parametrize("variant", ["no-uncertainty", "no-semantics"])
def test_the_variants_selector_sees_blanked_inputs_at_evaluation(made, variant, monkeypatch):
    cfg = load_config("smoke", overrides={"selector": {"dwell_time": 0.2}})  # many queries
    data = load_archive(made["archive"])
    selectors = load_ablation(made["out"])[1]
    selectors.setdefault("no-semantics", selectors["full"])  # weights do not matter here
    ctx = GroupContext(cfg=cfg, family="rubble", level="low", n=2, stream=(0, 1, 0),
                       models={"archive": data})
    sc = ScenarioSet.for_level(cfg, "rubble", "low", 2)
    seen = {}
    for name in ("full", variant):
        spec, options = ab.builders([name], selectors)[name](ctx)
        spy = _Spy()
        spy.patch(monkeypatch)
        run_chunk(make_chunks(cfg, sc, spec, seed=0, stream=1, **options)[0])
        monkeypatch.undo()
        seen[name] = np.concatenate(spy.seen)
    cols = _g_columns(ab.VARIANTS[variant].blank[0])
    other = [i for i in range(8) if i not in cols]
    assert len(seen[variant]) > 0
    assert (seen[variant][:, cols] == 0).all()
    assert np.abs(seen[variant][:, other]).sum() > 0
    if variant == "no-uncertainty":  # H_global starts near 1 on an unknown map
        assert (seen["full"][:, cols] > 0).any()


def test_the_variants_selector_trains_on_blanked_inputs(made):
    cfg = load_config("smoke")
    data = load_archive(made["archive"])
    library = SkillLibrary.from_elites(data.elites(), data.grid)
    cols = _g_columns("uncertainty")
    plain = SkillSelectVecEnv(cfg, library, 2, seed=0).reset()
    blanked_env = SkillSelectVecEnv(cfg, library, 2, seed=0, blank=("uncertainty",))
    blanked = blanked_env.reset()
    assert (plain[:, cols] > 0).any() and (blanked[:, cols] == 0).all()
    np.testing.assert_array_equal(np.delete(blanked, cols, axis=1),
                                  np.delete(plain, cols, axis=1))
    obs, *_ = blanked_env.step(np.zeros(2, dtype=np.int64))
    assert (obs[:, cols] == 0).all()


def test_a_stopped_evaluation_continues_to_the_uninterrupted_rows(made, tmp_path, capsys,
                                                                  monkeypatch):
    from ucmesl_cli.experiments import evaluate as ev

    toml = tmp_path / "one.toml"  # one episode per chunk: a variant takes two chunks
    toml.write_text(f"[evaluation]\nt_max = {T_MAX}\n[compute]\nbatch = 1\n")
    whole, out = tmp_path / "whole.h5", tmp_path / "ablate.h5"
    assert main(args(made["archive"], toml, whole, variants="fixed-best")) == 0
    capsys.readouterr()
    real = ev.run_evaluation

    def stop_after_the_first_wave(plan, executor, **kw):
        polls = []
        return real(plan, executor, **{**kw, "should_stop": lambda: polls.append(1) or
                                       len(polls) > 1})

    with monkeypatch.context() as m:
        m.setattr(ev, "run_evaluation", stop_after_the_first_wave)
        rc, _, err = run(capsys, args(made["archive"], toml, out, variants="fixed-best"))
    assert rc == 130 and "stopped: 0 of 2 variants finished" in err
    data, _ = load_ablation(out)
    assert data.rows["method"].tolist() == ["full"] and data.meta["complete"] is False
    rc, _, err = run(capsys, args(made["archive"], toml, out, variants="fixed-best"))
    assert rc == 0, err
    assert "continuing full from the finished episodes" in err
    a, b = load_ablation(whole)[0], load_ablation(out)[0]
    assert b.meta["complete"] is True
    for key in a.rows:
        np.testing.assert_array_equal(a.rows[key], b.rows[key])
