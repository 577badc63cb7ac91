"""``ucmesl evaluate`` end to end at the smoke preset, on small hand-made archives."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math

import numpy as np
import pytest

from tests.cli.stop_requests import ScriptedStop
from ucmesl_cli.cli import evaluate_cmd
from ucmesl_cli.cli.main import main
from ucmesl_cli.config import load_config
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.qd.map_elites import METRIC_NAMES
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome
from ucmesl_cli.storage.archive_file import empty_history, save_archive, save_normalization
from ucmesl_cli.storage.results_file import EPISODE_KEYS, load_results

T_MAX = 1.0
EVAL_BASE = load_config("smoke").evaluation.eval_seed_base


def _has_frontier_pid() -> bool:
    try:
        return importlib.util.find_spec("ucmesl_cli.baselines.frontier_pid") is not None
    except ModuleNotFoundError:
        return False


def _save(path, mode: str, n: int = 5) -> None:
    cfg = load_config("smoke")
    rng = np.random.default_rng(0 if mode == "map-elites" else 1)
    tracker = InnovationTracker(OBS_DIM, 2)
    genomes = [minimal_genome(OBS_DIM, 2, tracker, rng, 0.5) for _ in range(n)]
    archive = SkillArchive.from_config(cfg, METRIC_NAMES)
    archive.add(genomes, rng.uniform(0, 1, (n, 3)), np.arange(n, dtype=float),
                {k: np.zeros(n) for k in METRIC_NAMES})
    loop = {"iteration": 1, "rng_state": rng.bit_generator.state,
            "innovation": tracker.state(), "population": genomes[:2], "mode": mode}
    save_archive(path, archive, cfg.to_json(),
                 {"rho": [0.003, 0.52], "eta": [0.041, 0.89], "kappa": [1.02, 8.74]},
                 empty_history(), loop)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    _save(d / "skills.h5", "map-elites")
    _save(d / "single.h5", "single")
    (d / "short.toml").write_text(f"[evaluation]\nt_max = {T_MAX}\n")
    return d


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def evaluate(models, out, *extra):
    return ["evaluate", "--preset", "smoke", "--config", str(models / "short.toml"),
            "--archive", str(models / "skills.h5"), "--backend", "serial",
            "--families", "rubble", "-o", str(out), *extra]


def _censored(ttfv):
    return np.where(np.isnan(ttfv), T_MAX, ttfv)


@pytest.mark.parametrize("methods", [
    "best-elite,random-elite",
    "rule,best-elite",
    pytest.param("frontier-pid,best-elite", marks=pytest.mark.skipif(
        not _has_frontier_pid(), reason="the Frontier+PID controller module is not installed")),
])
def test_evaluate_json_matches_the_rows(models, tmp_path, capsys, methods):
    out = tmp_path / "results.h5"
    code, stdout, _ = run(evaluate(models, out, "--methods", methods, "--seeds", "3",
                                   "--json"), capsys)
    assert code == 0
    data = json.loads(stdout)
    names = methods.split(",")
    assert [r["method"] for r in data["results"]] == names
    assert data["missing"] == [] and data["t_max"] == T_MAX
    res = load_results(out)
    rows = res.rows
    assert len(res) == 3 * len(names)
    for entry in data["results"]:
        m = rows["method"] == entry["method"]
        assert entry["family"] == "rubble" and entry["degradation"] == "low"
        assert entry["n"] == m.sum() == 3
        for metric in ("victims", "hazard", "coverage", "collisions", "near_misses",
                       "false_confirmations"):
            assert entry[metric]["mean"] == pytest.approx(rows[metric][m].mean())
            assert entry[metric]["std"] == pytest.approx(rows[metric][m].std(ddof=1))
            lo, hi = entry[metric]["ci"]
            assert lo <= entry[metric]["mean"] <= hi
        assert entry["ttfv"]["mean"] == pytest.approx(_censored(rows["ttfv"][m]).mean())
    # common random numbers: every method on the same scenarios and chunk seeds
    first = rows["method"] == names[0]
    for name in names[1:]:
        other = rows["method"] == name
        assert rows["seed"][other].tolist() == rows["seed"][first].tolist()
        assert rows["episode_seed"][other].tolist() == rows["episode_seed"][first].tolist()
    assert rows["seed"][first].tolist() == [EVAL_BASE, EVAL_BASE + 1, EVAL_BASE + 2]
    assert set(EPISODE_KEYS) <= set(rows)
    sha = hashlib.sha256((models / "skills.h5").read_bytes()).hexdigest()
    assert res.meta["models"]["archive"]["sha256"] == sha == data["models"]["archive"]["sha256"]
    assert res.meta["complete"] is True


def test_degradation_all_robustness(models, tmp_path, capsys):
    out = tmp_path / "results.h5"
    code, stdout, _ = run(evaluate(models, out, "--methods", "best-elite", "--seeds", "2",
                                   "--degradation", "all", "--json"), capsys)
    assert code == 0
    data = json.loads(stdout)
    assert [r["degradation"] for r in data["results"]] == ["none", "low", "medium", "high"]
    rows = load_results(out).rows
    clean = rows["victims"][rows["degradation"] == "none"].mean()
    assert [r["degradation"] for r in data["robustness"]] == ["low", "medium", "high"]
    for r in data["robustness"]:
        deg = rows["victims"][rows["degradation"] == r["degradation"]].mean()
        assert r["method"] == "best-elite" and r["family"] == "rubble"
        if clean == 0:  # nothing to lose: undefined, not -deg / eps
            assert r["delta"] is None or math.isnan(r["delta"])
        else:
            assert r["delta"] == pytest.approx((clean - deg) / (clean + 1e-6))
    # clean and degraded runs meet the same worlds
    for level in ("low", "medium", "high"):
        assert (rows["seed"][rows["degradation"] == level].tolist()
                == rows["seed"][rows["degradation"] == "none"].tolist())


def test_missing_models_listed_by_default(models, tmp_path, capsys):
    out = tmp_path / "results.h5"
    code, stdout, err = run(evaluate(models, out, "--seeds", "1", "--json"), capsys)
    assert code == 0
    data = json.loads(stdout)
    missing = {m["method"] for m in data["missing"]}
    assert "single-neat" in missing and "note: single-neat not evaluated" in err
    assert ("frontier-pid" in missing) == (not _has_frontier_pid())
    assert {"ppo", "sac"} <= missing and "note: ppo not evaluated: needs --ppo" in err
    assert {"best-elite", "random-elite", "rule"} <= set(data["methods"])
    assert set(load_results(out).meta["missing"]) == missing
    # comparisons need a single-policy baseline; with single-neat given there is one
    code, stdout, _ = run(evaluate(models, tmp_path / "b.h5", "--seeds", "2", "--methods",
                                   "single-neat,best-elite", "--single",
                                   str(models / "single.h5"), "--json"), capsys)
    assert code == 0
    comps = json.loads(stdout)["comparisons"]
    assert {c["reference"] for c in comps} == {"single-neat"}
    assert {c["metric"] for c in comps} == {"victims", "ttfv", "hazard", "collisions"}


@pytest.mark.parametrize(("args", "message"), [
    (["--methods", "single-neat"], "single-neat needs --single"),
    (["--methods", "best-elite,telepathy"], "unknown method 'telepathy'"),
    (["--families", "moon"], "unknown family 'moon'"),
    (["--degradation", "extreme"], "unknown degradation level 'extreme'"),
])
def test_bad_requests_are_one_line_errors(models, tmp_path, capsys, args, message):
    code, _, err = run(evaluate(models, tmp_path / "r.h5", *args), capsys)
    assert code != 0
    assert err.startswith("error:") and message in err and err.count("\n") == 1
    assert not (tmp_path / "r.h5").exists()


def test_missing_explicit_archive_and_foreign_archive(models, tmp_path, capsys):
    base = evaluate(models, tmp_path / "r.h5", "--methods", "best-elite")
    i = base.index("--archive")
    code, _, err = run(base[:i + 1] + [str(tmp_path / "none.h5")] + base[i + 2:], capsys)
    assert code == 1 and "best-elite needs --archive" in err
    norm = tmp_path / "norm.h5"
    save_normalization(norm, np.array([[0, 1], [0, 1], [1, 2]], dtype=float), "{}", 3)
    code, _, err = run(base[:i + 1] + [str(norm)] + base[i + 2:], capsys)
    assert code == 1 and "ucmesl-normalization" in err and err.count("\n") == 1
    code, _, err = run(base[:i + 1] + [str(models / "single.h5")] + base[i + 2:], capsys)
    assert code == 1 and "not a MAP-Elites skill archive" in err
    before = (models / "skills.h5").read_bytes()
    code, _, err = run(base + ["-o", str(models / "skills.h5"), "--force"], capsys)
    assert code == 1 and "is the model file" in err
    assert (models / "skills.h5").read_bytes() == before


def test_refuses_existing_output_and_is_deterministic(models, tmp_path, capsys):
    out = tmp_path / "results.h5"
    out.write_bytes(b"precious")
    args = evaluate(models, out, "--methods", "random-elite", "--seeds", "2")
    code, _, err = run(args, capsys)
    assert code == 1 and "exists" in err and out.read_bytes() == b"precious"
    assert run(args + ["--force"], capsys)[0] == 0
    first = load_results(out).rows
    assert run(args + ["--force"], capsys)[0] == 0
    again = load_results(out).rows
    for key in ("seed", "episode_seed", *EPISODE_KEYS):
        np.testing.assert_array_equal(first[key], again[key])
    code, _, _ = run(args[:-1] + ["2", "--seed-offset", "7", "--force"], capsys)
    assert code == 0
    shifted = load_results(out).rows
    assert shifted["seed"].tolist() == [EVAL_BASE + 7, EVAL_BASE + 8]
    assert not np.array_equal(shifted["episode_seed"], first["episode_seed"])


def test_table_and_trace(models, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")  # a CI log: not a terminal, 80 columns
    out = tmp_path / "results.h5"
    code, stdout, _ = run(evaluate(models, out, "--methods", "best-elite,random-elite,rule",
                                   "--seeds", "2", "--trace"), capsys)
    assert code == 0
    assert "Rubble, degradation 'low'" in stdout and "Best" in stdout and "Random" in stdout
    assert "T_max = 1 s" in stdout
    # Table 1 is printed 100 columns wide, so no cell wraps: each method's five values on
    # its own line, the five CIs on the next
    lines = stdout.splitlines()
    assert max(map(len, lines)) <= 100
    for label in ("Best elite", "Random elite", "UC-MESL (rule)"):
        at = [i for i, ln in enumerate(lines) if ln.strip().startswith(label)]
        assert len(at) == 1, (label, stdout)
        assert lines[at[0]].count("±") == 5 and lines[at[0] + 1].count("[") == 5, stdout
    res = load_results(out)
    assert res.header["format_version"] == 3
    assert len(res.traces) == len(res)
    for trace, steps, method in zip(res.traces, res.rows["steps"], res.rows["method"],
                                    strict=True):
        assert trace["true_pose"].shape == (int(steps), 3)
        assert trace["action"].dtype == np.float32
        assert trace["t"].shape == (int(steps),) and trace["t"][0] > 0
        assert trace["confirmed"].dtype == bool
        assert trace["elite"].dtype == np.int16 and trace["cell"].shape == (int(steps), 3)
        if method == "rule":  # the running elite, its behaviour region and the rule
            assert (trace["elite"] >= 0).all() and (trace["cell"] >= 0).all()
            assert set(np.unique(trace["region"])) <= {0, 1, 2}
            assert set(np.unique(trace["rule"])) <= {1, 2, 3, 4, 5, 6}
            np.testing.assert_array_equal(trace["rule1"], trace["g"][:, 4] >= 0.75)
        else:  # fixed skills: absent (-1 / NaN / False)
            assert (trace["elite"] == -1).all() and (trace["rule"] == -1).all()
            assert np.isnan(trace["descriptor"]).all() and not trace["switched"].any()
    code, stdout, err = run(["plot", "skill-usage", str(out), "--method", "rule",
                             "-o", str(tmp_path / "fig1.png")], capsys)
    assert code == 0, err
    assert (tmp_path / "fig1.png").stat().st_size > 10_000


def test_continuing_a_file_whose_traces_lack_the_running_skill_is_refused(models, tmp_path,
                                                                          capsys):
    """A file of results format 2 (traces without the skill) is not mixed with new rows."""
    import h5py

    out = tmp_path / "results.h5"
    argv = ("--methods", "best-elite", "--seeds", "1", "--trace")
    assert run(evaluate(models, out, *argv), capsys)[0] == 0
    with h5py.File(out, "a") as h5:
        h5.attrs["format_version"] = 2
        h5.attrs["complete"] = "false"
        for key in ("elite", "cell", "descriptor", "region", "rule", "rule1", "queried",
                    "switched", "confirmed", "t"):
            del h5["traces"][key]
        h5["traces"].attrs["keys"] = json.dumps(sorted(h5["traces"].keys() - {"offset"}))
    before = out.read_bytes()
    code, _, err = run(evaluate(models, out, *argv), capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "lack the running skill" in err and "--force" in err
    assert out.read_bytes() == before


class _StopAfterFirstWave(ScriptedStop):
    """A stop request that arrives while the first wave of chunks runs."""

    def __init__(self) -> None:
        self.checks = 0

    @property
    def requested(self) -> bool:
        self.checks += 1
        return self.checks > 1


def test_a_stopped_evaluation_continues_to_the_uninterrupted_results(models, tmp_path, capsys,
                                                                      monkeypatch):
    whole = tmp_path / "whole.h5"
    argv = ("--methods", "best-elite,random-elite", "--seeds", "2", "--trace", "--json")
    code, whole_json, _ = run(evaluate(models, whole, *argv), capsys)
    assert code == 0
    out = tmp_path / "results.h5"
    with monkeypatch.context() as m:
        m.setattr(evaluate_cmd, "StopRequest", _StopAfterFirstWave)
        code, _, err = run(evaluate(models, out, *argv), capsys)
    assert code == 130 and "stopped: 2 of 4 episodes written" in err
    res = load_results(out)
    assert set(res.rows["method"].tolist()) == {"best-elite"} and len(res) == 2
    assert res.meta["complete"] is False
    # the same command continues the file: only the missing chunks run
    code, resumed_json, err = run(evaluate(models, out, *argv), capsys)
    assert code == 0 and "continuing" in err and "2 finished episodes kept" in err
    a, b = load_results(whole), load_results(out)
    assert b.meta == a.meta and b.meta["complete"] is True
    assert a.rows.keys() == b.rows.keys()
    for key in a.rows:
        np.testing.assert_array_equal(a.rows[key], b.rows[key])
    assert len(a.traces) == len(b.traces) == 4
    for ta, tb in zip(a.traces, b.traces, strict=True):
        for key in ta:
            np.testing.assert_array_equal(ta[key], tb[key])
    first, again = json.loads(whole_json), json.loads(resumed_json)
    first.pop("output"), again.pop("output")
    assert first == again
    # once complete, the same command shows the file again and runs nothing
    before = out.read_bytes()
    code, shown_json, err = run(evaluate(models, out, *argv), capsys)
    assert code == 0 and "already holds this evaluation, complete" in err
    shown = json.loads(shown_json)
    shown.pop("output")
    assert shown == first and out.read_bytes() == before
    # another evaluation in the same file is refused, the file left alone
    code, _, err = run(evaluate(models, out, "--methods", "best-elite", "--seeds", "2",
                                "--trace"), capsys)
    assert code == 1 and "output file exists" in err and "methods differ" in err
    assert out.read_bytes() == before


def test_ppo_policy_is_evaluated_beside_the_skills(models, tmp_path, capsys):
    """A policy of `train-baseline ppo` runs through the same harness (deterministic)."""
    policy = tmp_path / "ppo.h5"
    code, _, err = run(["train-baseline", "ppo", "--preset", "smoke", "--steps", "64",
                        "-o", str(policy)], capsys)
    assert code == 0, err
    out = tmp_path / "results.h5"
    code, stdout, err = run(evaluate(models, out, "--methods", "ppo,best-elite", "--ppo",
                                     str(policy), "--seeds", "2", "--json"), capsys)
    assert code == 0, err
    assert "deterministically" in err
    data = json.loads(stdout)
    assert [r["method"] for r in data["results"]] == ["ppo", "best-elite"]
    rows = load_results(out).rows
    assert (rows["method"] == "ppo").sum() == 2
    assert load_results(out).meta["models"]["ppo"]["sha256"] == hashlib.sha256(
        policy.read_bytes()).hexdigest()
    code, _, err = run(evaluate(models, tmp_path / "x.h5", "--methods", "sac", "--sac",
                                str(models / "skills.h5")), capsys)
    assert code == 1 and err.startswith("error:") and len(err.strip().splitlines()) == 1


def test_learned_selector_runs_once_trained_and_a_stale_one_is_refused(models, tmp_path,
                                                                        capsys):
    import shutil

    archive = tmp_path / "skills.h5"
    shutil.copy(models / "skills.h5", archive)
    out = tmp_path / "r.h5"
    base = ["evaluate", "--preset", "smoke", "--config", str(models / "short.toml"),
            "--archive", str(archive), "--backend", "serial", "--families", "rubble",
            "--seeds", "2"]
    code, stdout, err = run([*base, "-o", str(out), "--json"], capsys)
    assert code == 0
    missing = {m["method"]: m["reason"] for m in json.loads(stdout)["missing"]}
    assert "trained selector" in missing["learned"]
    code, _, err = run([*base, "--methods", "learned", "-o", str(tmp_path / "x.h5")], capsys)
    assert code == 1 and "trained selector" in err and not (tmp_path / "x.h5").exists()

    code, _, err = run(["train-selector", str(archive), "--preset", "smoke"], capsys)
    assert code == 0, err
    code, stdout, err = run([*base, "--methods", "learned,rule", "-o", str(tmp_path / "l.h5"),
                             "--json"], capsys)
    assert code == 0, err
    assert [r["method"] for r in json.loads(stdout)["results"]] == ["learned", "rule"]


def test_switching_columns_are_stored_and_reported(models, tmp_path, capsys):
    """Sec. 7.9: the rule method's switches and co-occurrence per episode; NaN for a fixed
    skill; the pooled fraction in the JSON matches the stored rows."""
    out = tmp_path / "results.h5"
    toml = tmp_path / "switchy.toml"  # a short dwell, so the rules get to switch
    toml.write_text("[evaluation]\nt_max = 2.0\n[selector]\ndwell_time = 0.2\n")
    args = evaluate(models, out, "--methods", "rule,best-elite", "--seeds", "2", "--json")
    args[args.index(str(models / "short.toml"))] = str(toml)
    code, stdout, _ = run(args, capsys)
    assert code == 0
    data = json.loads(stdout)
    rows = load_results(out).rows
    rule, best = rows["method"] == "rule", rows["method"] == "best-elite"
    assert np.isfinite(rows["switches"][rule]).all()
    minutes = rows["steps"][rule] * load_config("smoke").episode.dt / 60.0
    np.testing.assert_allclose(rows["switches"][rule], rows["switches_per_min"][rule] * minutes)
    assert np.isnan(rows["switches"][best]).all()
    assert np.isnan(rows["switch_cooccurrence"][best]).all()
    entry = {r["method"]: r for r in data["results"]}
    assert entry["rule"]["switching"] is True and entry["best-elite"]["switching"] is False
    n, f = rows["switches"][rule], rows["switch_cooccurrence"][rule]
    ok = n > 0
    pooled = entry["rule"]["switch_cooccurrence_pooled"]
    if ok.any():
        assert pooled == pytest.approx((n[ok] * f[ok]).sum() / n[ok].sum())
    else:
        assert pooled is None  # NaN is written as null
    assert entry["rule"]["switch_cooccurrence"]["n"] == int(ok.sum())
    assert entry["best-elite"]["switch_cooccurrence"]["n"] == 0
    code, stdout, _ = run(evaluate(models, tmp_path / "r2.h5", "--methods", "rule",
                                   "--seeds", "1"), capsys)
    assert code == 0 and "Switching (Sec. 7.9)" in stdout
