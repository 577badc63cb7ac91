"""``ucmesl train-baseline ppo|sac`` end to end at the smoke preset (tiny budgets)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from tests.storage.test_policy_file import evil_zip
from ucmesl_cli.baselines.rl import load_policy, train
from ucmesl_cli.cli.main import main
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.storage.policy_file import load_policy_file

torch.set_num_threads(1)


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_ppo_trains_checkpoints_and_resumes(tmp_path, capsys):
    out = tmp_path / "ppo.h5"
    code, stdout, _ = run(["train-baseline", "ppo", "--preset", "smoke", "--steps", "32",
                           "--envs", "1", "-o", str(out), "--json"], capsys)
    assert code == 0
    summary = json.loads(stdout)
    assert summary["timesteps"] == 32 and summary["target_steps"] == 32
    assert summary["steps_per_s"] > 0 and not summary["interrupted"]
    data = load_policy_file(out)
    assert data.algo == "ppo" and data.num_timesteps == 32
    assert data.optimizers["policy.optimizer"]["state"]  # one PPO update happened
    first = data.weights
    code, _, err = run(["train-baseline", "ppo", "--steps", "64", "--resume", "-o", str(out)],
                       capsys)
    assert code == 0 and "done: 64/64 steps" in err and str(out.name) in err
    data = load_policy_file(out)
    assert data.num_timesteps == 64 and data.train_state["segment"] == 1
    assert list(data.history["timesteps"]) == [32.0, 64.0]
    assert any(not np.array_equal(first[k], data.weights[k]) for k in first)
    # Resuming a finished run trains nothing and leaves the file byte for byte, but can
    # still export the final model.
    before = out.read_bytes()
    zip_path = tmp_path / "ppo.zip"
    code, stdout, err = run(["train-baseline", "ppo", "--resume", "-o", str(out),
                             "--export-sb3", str(zip_path), "--json"], capsys)
    assert code == 0, err
    assert json.loads(stdout)["timesteps"] == 64 and zip_path.exists()
    assert out.read_bytes() == before


def test_a_run_that_overshot_its_target_resumes_to_nothing(tmp_path, capsys):
    # Two sub-missions of 32-step rollouts: 40 steps asked, 64 trained.
    out = tmp_path / "ppo.h5"
    code, stdout, err = run(["train-baseline", "ppo", "--preset", "smoke", "--steps", "40",
                             "-o", str(out), "--json"], capsys)
    assert code == 0, err
    assert json.loads(stdout)["timesteps"] == 64 and load_policy_file(out).target_steps == 40
    before = out.read_bytes()
    code, stdout, err = run(["train-baseline", "ppo", "--resume", "-o", str(out), "--json"],
                            capsys)
    assert code == 0, err  # the study script resumes every training it finds
    assert json.loads(stdout)["timesteps"] == 64 and out.read_bytes() == before
    code, _, err = run(["train-baseline", "ppo", "--resume", "--steps", "48", "-o", str(out)],
                       capsys)
    assert code == 1 and "--steps 48 is below the 64 steps" in err  # asked for, refused
    assert out.read_bytes() == before


def test_sac_trains_and_exports_sb3(tmp_path, capsys):
    out, zip_path = tmp_path / "sac.h5", tmp_path / "sac.zip"
    code, stdout, _ = run(["train-baseline", "sac", "--preset", "smoke", "--steps", "40",
                           "--envs", "1", "-o", str(out), "--export-sb3", str(zip_path),
                           "--json"], capsys)
    assert code == 0 and json.loads(stdout)["timesteps"] == 40
    assert zip_path.exists()
    obs = np.random.default_rng(1).uniform(-1, 1, (8, OBS_DIM)).astype(np.float32)
    a, _ = load_policy(out).predict(obs)
    b, _ = load_policy(zip_path, trust=True).predict(obs)
    np.testing.assert_array_equal(a, b)


def test_refusals_leave_files_alone(tmp_path, capsys):
    existing = tmp_path / "ppo.h5"
    existing.write_bytes(b"precious")
    code, _, err = run(["train-baseline", "ppo", "--preset", "smoke", "-o", str(existing)],
                       capsys)
    assert code == 1 and "exists" in err and existing.read_bytes() == b"precious"
    code, _, err = run(["train-baseline", "a2c", "-o", str(tmp_path / "x.h5")], capsys)
    assert code == 1 and "unknown algorithm" in err
    code, _, err = run(["train-baseline", "ppo", "-o", str(tmp_path / "x.zip")], capsys)
    assert code == 1 and "--export-sb3" in err
    code, _, err = run(["train-baseline", "ppo", "--resume", "-o", str(tmp_path / "none.h5")],
                       capsys)
    assert code == 1 and "nothing to resume" in err
    marker = tmp_path / "marker"
    bad = evil_zip(tmp_path / "model.zip", marker)
    code, _, err = run(["train-baseline", "ppo", "--preset", "smoke", "--from-sb3", str(bad),
                        "-o", str(tmp_path / "new.h5")], capsys)
    assert code == 1 and "pickles" in err and "--trust" in err
    assert len(err.strip().splitlines()) == 1
    assert not marker.exists() and not (tmp_path / "new.h5").exists()


def test_stop_request_checkpoints(smoke_cfg, tmp_path):
    out = tmp_path / "ppo.h5"
    summary = train("ppo", smoke_cfg, output=out, steps=1000, n_envs=1,
                    should_stop=lambda: True)
    assert summary["interrupted"] and summary["timesteps"] == 1
    assert load_policy_file(out).num_timesteps == 1


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from ucmesl_cli.cli.main import entry; "
            "sys.argv = ['ucmesl'] + sys.argv[1:]; entry()", *args]


@pytest.mark.slow
def test_ctrl_c_keeps_checkpoint_and_exits_130(tmp_path):
    out = tmp_path / "ppo.h5"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen(_cli("train-baseline", "ppo", "--preset", "smoke", "--steps",
                                 "100000", "--envs", "1", "-o", str(out)),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while not out.exists() and time.monotonic() < deadline:  # first checkpoint at 64 steps
        time.sleep(0.5)
    assert out.exists()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err.decode()
    data = load_policy_file(out)
    assert 64 <= data.num_timesteps < 100000
