"""The whole study (``examples/full-study.sh`` at ``PRESET=smoke``), killed with SIGKILL at
random moments and run again until it completes, against an uninterrupted run of it.

Each kill is ``kill -9`` of the script's whole process group, so every command it runs dies
at once, mid-write or mid-chunk, as on a pre-empted machine. The moments are drawn from a
fixed seed: one in the first seconds of the first run (before any checkpoint), then one
within 0.3 s of each stage's first checkpoint in the current run (MAP-Elites, Single
NEAT, the learned selector, PPO, SAC, ``evaluate``, ``ablate``'s selector trainings and its
evaluation), and one some seconds into the figures and into the report, so every stage is
interrupted half-way and run again at least once. After each kill no process of the run may
be alive 10 s later; at the end every output is complete, no temporary or lock file is left
anywhere under the output folder, every PNG is whole, and the outputs equal the
uninterrupted run's wherever a stage resumes exactly:

* **Evolution resumes exactly** (``skills.h5``, ``single.h5``): it checkpoints whole
  iterations with the generator, innovation and population state, and the pilot episodes
  before the first checkpoint are run again from their seeds. Elites, genomes, history (but
  its wall time) and the generator state are bit-identical.
* **``evaluate`` and ``ablate``'s evaluation resume exactly**: they keep every finished wave
  of chunks and every episode draws from random streams of its own, so a continued file
  holds the rows an uninterrupted run gives for the same models: the rows, traces and
  Table 1 and 2 entries of every method whose model resumed exactly (Frontier+PID, Single
  NEAT, the best and a random elite, the rule selector; Table 3's fixed-best, fixed-random
  and rule-only variants).
* **The trainings do not** (the learned selector, PPO, SAC, and ``ablate``'s selectors for
  its blanked-input variants): they continue from their last checkpoint with the weights,
  optimizer moments and step count, but not the generators' states: the resumed segment
  draws fresh training scenarios (seeded from the steps already done, or the segment
  number) and SAC refills an empty replay buffer. PPO and SAC killed after a checkpoint
  end with other weights than uninterrupted ones, and the PPO and SAC rows differ. For the
  trainings only completeness is checked, and the rows of a method are compared when its
  model came out identical all the same. At smoke that is the case for every selector:
  each smoke elite has Q < 0, so the selectors' masks leave a single choice, their policy
  gets no gradient and only their value networks (not used to select) differ; with elites
  to choose between, a selector killed after a checkpoint and resumed ends with other
  policy weights too.

Measured on two busy cores: the uninterrupted run about 13 minutes, the interrupted one
about 30 (every restart loads the stack again for each finished stage and redoes the work
since the last checkpoint).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from PIL import Image

from tests.proc_helpers import in_session
from ucmesl_cli.storage.ablation_file import load_ablation
from ucmesl_cli.storage.archive_file import load_archive
from ucmesl_cli.storage.policy_file import load_policy_file
from ucmesl_cli.storage.results_file import load_results
from ucmesl_cli.storage.selector_file import elite_ids, read_selector

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "full-study.sh"
SEED = 2027
"""Seeds the kill moments."""
EXACT_METHODS = ("frontier-pid", "single-neat", "best-elite", "random-elite", "rule")
"""evaluate's methods that run only models which resume exactly (the two archives)."""
TRAINED_METHODS = {"learned": "selector", "ppo": "ppo", "sac": "sac"}
"""evaluate's methods that run a trained model -> the training they run."""
EXACT_VARIANTS = ("fixed-best", "fixed-random", "rule-only")
"""ablate's variants that run only the archive's elites."""
STAGES = ("skills", "single", "selector", "ppo", "sac", "evaluate", "ablate-selectors",
          "ablate", "figures", "report")
"""The stages in the order the script runs them (PPO and SAC beside the selector; ablate
trains its blanked-input variants' selectors, then evaluates)."""
LOGGED = {"figures": ("] figures: ", 10.0), "report": ("] report: ", 2.0)}
"""Stages that write no checkpoint -> the script's line that starts them, and the longest
delay after it of a kill (drawn from the seed)."""
PATIENCE = 4 * 3600
"""Seconds a single run of the script may take before the test gives up."""


def _env() -> dict[str, str]:
    # The interpreter's own bin directory first: its `ucmesl` is the one under test.
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    return os.environ | {"PATH": path, "PRESET": "smoke", "WORKERS": "2"}


class Run:
    """One run of the script in a session of its own, its output read by a thread."""

    def __init__(self, out: Path) -> None:
        self.proc = subprocess.Popen(["bash", str(SCRIPT), str(out)], env=_env(),
                                     start_new_session=True, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def log(self) -> str:
        self._reader.join(timeout=30)
        return "".join(self.lines)

    def kill(self) -> list[int]:
        """kill -9 the whole process group; the session's processes alive 10 s later."""
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        deadline = time.time() + 10
        while time.time() < deadline and in_session(self.proc.pid):
            time.sleep(0.2)
        left = in_session(self.proc.pid)
        for pid in left:  # do not leave them behind on a failure
            os.kill(pid, signal.SIGKILL)
        return left


def _attr(path: Path, name: str, group: str = "/") -> object:
    """A root (or group) attribute of an HDF5 output, None while it is not there. The files
    are renamed into place complete, so a reader never sees half of one."""
    try:
        with h5py.File(path, "r", locking=False) as h5:
            if group not in h5:
                return None
            value = h5[group].attrs.get(name)
    except (OSError, KeyError):
        return None
    return value.decode() if isinstance(value, bytes) else value


def _rows(path: Path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as h5:
            return len(h5["episodes/method"]) if "episodes/method" in h5 else 0
    except (OSError, KeyError):
        return 0


def _mtime(path: Path) -> int:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return 0


def _progress(out: Path) -> dict[str, tuple[int, bool]]:
    """Per stage: the time its output was last written (every checkpoint renames a new file
    into place) and whether the output is a checkpoint short of the stage's end."""
    skills = out / "skills.h5"
    prog = {}
    for stage in ("skills", "single"):
        path = out / f"{stage}.h5"
        it = _attr(path, "iterations")
        prog[stage] = (_mtime(path), it is not None and it < 3)  # smoke: 3 iterations
    steps = _attr(skills, "trained_steps", "selector")
    target = _attr(skills, "target_steps", "selector")
    prog["selector"] = (_mtime(skills), steps is not None and steps < target)
    for algo in ("ppo", "sac"):
        path = out / f"{algo}.h5"
        steps, target = _attr(path, "num_timesteps"), _attr(path, "target_steps")
        prog[algo] = (_mtime(path), steps is not None and steps < target)
    all_h5, ablate_h5 = out / "all.h5", out / "ablate.h5"
    prog["evaluate"] = (_mtime(all_h5), _attr(all_h5, "complete") == "false")
    partial = _attr(ablate_h5, "complete") == "false"
    rows = _rows(ablate_h5)
    prog["ablate-selectors"] = (_mtime(ablate_h5), partial and rows == 0)
    prog["ablate"] = (_mtime(ablate_h5), partial and rows > 0)
    return prog


def _study_until_complete(out: Path) -> list[str]:
    """Run the script on ``out`` again and again, killing it as planned, until a run ends.
    Returns, per kill, where it landed."""
    rng = random.Random(SEED)
    first_kill = rng.uniform(3.0, 40.0)  # seconds into the first run: before any checkpoint
    delays = {stage: rng.uniform(0.0, LOGGED[stage][1] if stage in LOGGED else 0.3)
              for stage in STAGES}
    pending = list(STAGES)
    kills: list[str] = []
    for attempt in range(2 * len(STAGES) + 2):
        run = Run(out)
        start = time.time()
        base = _progress(out)
        due, why = (start + first_kill, "before the first checkpoint") if attempt == 0 else (
            None, "")
        while run.proc.poll() is None:
            assert time.time() - start < PATIENCE, "the study takes too long"
            now = _progress(out) if pending else base
            for stage in pending if due is None else ():
                if stage in LOGGED:
                    started = any(LOGGED[stage][0] in line for line in run.lines)
                    if started:
                        due, why = time.time() + delays[stage], f"{stage} after its start"
                        pending.remove(stage)
                        break
                    continue
                written, partial = now[stage]
                if written > base[stage][0] and partial:  # a checkpoint in this run
                    due, why = time.time() + delays[stage], f"{stage} after a checkpoint"
                    pending.remove(stage)
                    break
            if due is not None and time.time() >= due:
                left = run.kill()
                assert not left, f"processes {left} outlived the kill ({why})"
                kills.append(f"{why}, {time.time() - start:.0f} s into run {attempt + 1}")
                break
            time.sleep(0.1)
        else:
            log = run.log()
            assert run.proc.returncode == 0, log[-4000:]
            assert not in_session(run.proc.pid), "processes outlived the finished study"
            return kills
    raise AssertionError(f"the study never completed; kills: {kills}")


def _same_archive(ref: Path, got: Path) -> None:
    a, b = load_archive(ref), load_archive(got)
    assert elite_ids(a) == elite_ids(b), f"{got.name}: other elites or genomes"
    xa, xb = a.as_arrays(), b.as_arrays()
    for key in ("index", "descriptor", "quality"):
        np.testing.assert_array_equal(xa[key], xb[key], err_msg=f"{got.name} {key}")
    assert xa["metrics"].keys() == xb["metrics"].keys()
    for key in xa["metrics"]:
        np.testing.assert_array_equal(xa["metrics"][key], xb["metrics"][key],
                                      err_msg=f"{got.name} metric {key}")
    assert a.history.keys() == b.history.keys()
    for key in a.history:
        if "time" not in key:  # wall-clock seconds
            np.testing.assert_array_equal(a.history[key], b.history[key],
                                          err_msg=f"{got.name} history {key}")
    assert a.loop_state["iteration"] == b.loop_state["iteration"]
    assert a.loop_state["rng_state"] == b.loop_state["rng_state"]
    assert a.normalization == b.normalization


def _same_rows(a: dict, b: dict, names: tuple[str, ...], what: str) -> None:
    ma = np.isin(np.asarray(a["method"]).astype(str), names)
    mb = np.isin(np.asarray(b["method"]).astype(str), names)
    assert ma.sum() > 0 and ma.sum() == mb.sum(), what
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(np.asarray(a[key])[ma], np.asarray(b[key])[mb],
                                      err_msg=f"{what} {key}")


def _same_traces(a, b, names: tuple[str, ...]) -> None:
    """The per-step traces of ``names``' episodes (``evaluate --trace``) are the same."""
    assert (a.traces is None) == (b.traces is None)
    if a.traces is None:
        return
    ia = np.flatnonzero(np.isin(np.asarray(a.rows["method"]).astype(str), names))
    ib = np.flatnonzero(np.isin(np.asarray(b.rows["method"]).astype(str), names))
    for i, j in zip(ia, ib, strict=True):
        assert a.traces[i].keys() == b.traces[j].keys()
        for key in a.traces[i]:
            np.testing.assert_array_equal(a.traces[i][key], b.traces[j][key],
                                          err_msg=f"trace {key} of row {i}")


def _json_entries(path: Path, names: tuple[str, ...]) -> list[str]:
    """The Table 1 and 2 entries (``results``, ``robustness``) of ``names`` in a ``--json``
    output, in order. Comparisons are left out: each one also reads the rows of a method
    it is compared with, which need not resume exactly."""
    table = json.loads(path.read_text())
    return [json.dumps(e, sort_keys=True)  # as text: NaN equals NaN
            for key in ("results", "robustness") for e in table.get(key, [])
            if e.get("method", e.get("variant")) in names]


def _weights(path: Path, kind: str) -> dict[str, np.ndarray]:
    if kind == "selector":
        return read_selector(path / "skills.h5").weights
    return load_policy_file(path / f"{kind}.h5").weights


def _identical(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_smoke_study_killed_at_random_moments_ends_as_an_uninterrupted_one(tmp_path):
    ref, out = tmp_path / "uninterrupted", tmp_path / "killed"
    whole = Run(ref)
    whole.proc.wait(timeout=PATIENCE)
    assert whole.proc.returncode == 0, whole.log()[-4000:]

    kills = _study_until_complete(out)
    print("kills:", *kills, sep="\n  ")
    landed = [k.split(" after")[0] for k in kills if " after " in k]
    assert len(kills) == len(STAGES) + 1 and sorted(landed) == sorted(STAGES), kills

    # Complete, and nothing left behind: no temporary file (.NAME.XXXXXXXX.tmp, a figure's
    # .NAME.XXXXXXXX.png, all.json.tmp) and no lock (.NAME.lock).
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert files == sorted(str(p.relative_to(ref)) for p in ref.rglob("*"))
    left = [f for f in files if Path(f).name.startswith(".") or f.endswith(".tmp")]
    assert not left, f"left behind: {left}"
    for png in out.rglob("*.png"):
        with Image.open(png) as image:
            image.load()  # a whole PNG, not one cut off by a kill
    assert "## " in (out / "report" / "REPORT.md").read_text()
    assert load_archive(out / "skills.h5").loop_state["iteration"] == 3
    assert read_selector(out / "skills.h5").complete
    for algo in ("ppo", "sac"):
        policy = load_policy_file(out / f"{algo}.h5")
        assert policy.num_timesteps >= policy.target_steps, algo

    # Exact where the stages resume exactly.
    for name in ("skills.h5", "single.h5"):
        _same_archive(ref / name, out / name)
    a, b = load_results(ref / "all.h5"), load_results(out / "all.h5")
    assert b.meta["complete"] and len(a.rows["method"]) == len(b.rows["method"])
    _same_rows(a.rows, b.rows, EXACT_METHODS, "all.h5")
    _same_traces(a, b, EXACT_METHODS)
    entries = _json_entries(ref / "all.json", EXACT_METHODS)
    assert entries and entries == _json_entries(out / "all.json", EXACT_METHODS)
    c, d = load_ablation(ref / "ablate.h5")[0], load_ablation(out / "ablate.h5")[0]
    assert d.meta["complete"] and len(c.rows["method"]) == len(d.rows["method"])
    _same_rows(c.rows, d.rows, EXACT_VARIANTS, "ablate.h5")
    entries = _json_entries(ref / "ablate.json", EXACT_VARIANTS)
    assert entries and entries == _json_entries(out / "ablate.json", EXACT_VARIANTS)

    # The trainings resume, not exactly: what came out identical all the same.
    same = {kind: _identical(_weights(ref, kind), _weights(out, kind))
            for kind in ("selector", "ppo", "sac")}
    for method, kind in TRAINED_METHODS.items():
        if same[kind]:  # an identical model gives identical rows
            _same_rows(a.rows, b.rows, (method,), f"all.h5 ({method}, same model)")
    print("trained policies identical to the uninterrupted run's:", same)
    value = _identical(read_selector(ref / "skills.h5").policy_state,
                       read_selector(out / "skills.h5").policy_state)
    print("the selector's whole training state (value network too) identical:", value)
