"""Policy files: weights round-trip without pickles; foreign, mismatched and SB3 zips refused."""

from __future__ import annotations

import base64
import json
import pickle
import zipfile

import h5py
import numpy as np
import pytest
import torch

from ucmesl_cli.baselines.rescue_nav import RescueNavVec
from ucmesl_cli.baselines.rl import (
    load_policy,
    make_model,
    policy_data,
    restore_training,
    rl_controller,
)
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import ControllerSpec, build_controller
from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk
from ucmesl_cli.storage.hdf5 import ArchiveError
from ucmesl_cli.storage.policy_file import load_policy_file, save_policy

torch.set_num_threads(1)  # as training and the controllers run it


def _model(algo, cfg, seed=0):
    # A VecEnv builds no mission until reset, and nothing here trains: no simulation runs.
    return make_model(algo, cfg, RescueNavVec(cfg, 1), seed=seed)


def _obs(n=16, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, OBS_DIM)).astype(np.float32)


def _save(model, algo, cfg, path, steps=0):
    model.num_timesteps = steps
    save_policy(path, policy_data(algo, model, cfg, target_steps=100, train_state={"seed": 0},
                                  history={}))


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_round_trip_gives_the_same_actions(algo, smoke_cfg, tmp_path):
    model = _model(algo, smoke_cfg, seed=3)
    path = tmp_path / f"{algo}.h5"
    _save(model, algo, smoke_cfg, path, steps=42)
    policy = load_policy(path)
    obs = _obs()
    expected, _ = model.predict(obs, deterministic=True)
    got, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(got, expected)
    assert policy.algo == algo and policy.num_timesteps == 42
    # the paper's network: three hidden layers of 256 in the actor
    layers = [v for k, v in load_policy_file(path).weights.items()
              if k.endswith("weight") and v.shape[0] == 256 and ("policy_net" in k
                                                                  or k.startswith("actor."))]
    assert len(layers) == 3
    # and a different model acts differently (the comparison above can fail)
    other, _ = _model(algo, smoke_cfg, seed=4).predict(obs, deterministic=True)
    assert not np.array_equal(other, expected)


def test_resume_state_restores_optimizer_and_counters(smoke_cfg, tmp_path):
    model = _model("ppo", smoke_cfg, seed=1)
    opt = model.policy.optimizer
    opt.zero_grad()
    sum(p.square().sum() for p in model.policy.parameters()).backward()
    opt.step()
    model._n_updates = 7
    path = tmp_path / "ppo.h5"
    _save(model, "ppo", smoke_cfg, path, steps=640)
    fresh = _model("ppo", smoke_cfg, seed=2)
    restore_training(fresh, load_policy_file(path), str(path))
    assert fresh.num_timesteps == 640 and fresh._n_updates == 7
    a, b = opt.state_dict(), fresh.policy.optimizer.state_dict()
    assert a["state"].keys() == b["state"].keys() and len(a["state"]) > 0
    for i in a["state"]:
        for key in ("exp_avg", "exp_avg_sq", "step"):
            torch.testing.assert_close(a["state"][i][key], b["state"][i][key])
    for pa, pb in zip(model.policy.parameters(), fresh.policy.parameters(), strict=True):
        torch.testing.assert_close(pa, pb)


def test_sac_entropy_coefficient_is_kept(smoke_cfg, tmp_path):
    model = _model("sac", smoke_cfg)
    with torch.no_grad():
        model.log_ent_coef.fill_(-1.25)
    path = tmp_path / "sac.h5"
    _save(model, "sac", smoke_cfg, path)
    fresh = _model("sac", smoke_cfg)
    restore_training(fresh, load_policy_file(path), str(path))
    assert fresh.log_ent_coef.item() == pytest.approx(-1.25)


def test_foreign_files_are_refused(tmp_path):
    random_h5 = tmp_path / "random.h5"
    with h5py.File(random_h5, "w") as h5:
        h5.create_dataset("x", data=np.arange(3))
    with pytest.raises(ArchiveError, match="not a ucmesl file"):
        load_policy(random_h5)
    archive = tmp_path / "skills.h5"
    with h5py.File(archive, "w") as h5:
        h5.attrs["format"] = "ucmesl-archive"
        h5.attrs["format_version"] = 1
    with pytest.raises(ArchiveError, match="ucmesl-archive"):
        load_policy(archive)
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    with pytest.raises(ArchiveError, match="not an HDF5 file"):
        load_policy(text)


def test_other_observation_layout_is_refused(smoke_cfg, tmp_path):
    path = tmp_path / "ppo.h5"
    _save(_model("ppo", smoke_cfg), "ppo", smoke_cfg, path)
    with h5py.File(path, "a") as h5:
        h5.attrs["obs_dim"] = 148
    with pytest.raises(ArchiveError, match="148-dim"):
        load_policy(path)
    with h5py.File(path, "a") as h5:
        h5.attrs["obs_dim"] = OBS_DIM
        h5.attrs["obs_layout"] = json.dumps([["lidar_range", 72], ["odometry", 60]])
    with pytest.raises(ArchiveError, match="another observation layout"):
        load_policy(path)


class _WritesMarker:
    """Unpickling this creates a file: what a hostile SB3 zip could do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def evil_zip(path, marker):
    """An SB3-shaped zip whose "data" entry unpickles _WritesMarker (as SB3 would load it)."""
    blob = base64.b64encode(pickle.dumps(_WritesMarker(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": blob}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.9.2")
    return path


def test_sb3_zip_needs_trust_and_nothing_runs_without_it(tmp_path):
    marker = tmp_path / "marker"
    path = evil_zip(tmp_path / "model.zip", marker)
    with pytest.raises(ArchiveError, match="pickles.*--trust"):
        load_policy(path)
    with pytest.raises(ArchiveError, match="pickles"):
        build_controller(ControllerSpec(kind="ppo", params={"path": str(path)}), None, 1)
    with pytest.raises(ArchiveError, match="Stable-Baselines3 zip"):
        load_policy_file(path)
    assert not marker.exists()
    # the file is armed: trusting it runs its code (that is why trust is asked for)
    with pytest.raises(ArchiveError):
        load_policy(path, trust=True, algo="ppo")
    assert marker.exists()


def test_controller_kinds_act_deterministically(smoke_cfg, tmp_path):
    path = tmp_path / "sac.h5"
    model = _model("sac", smoke_cfg, seed=5)
    _save(model, "sac", smoke_cfg, path)
    ctrl = build_controller(ControllerSpec(kind="sac", params={"path": str(path)}),
                            smoke_cfg, 16)
    obs = _obs()
    act = ctrl.act(obs, np.zeros((16, 8)), None)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(act[:, 0], (expected[:, 0] + 1) / 2 * smoke_cfg.robot.v_max,
                               rtol=1e-6)
    np.testing.assert_allclose(act[:, 1], expected[:, 1] * smoke_cfg.robot.omega_max,
                               rtol=1e-6)
    np.testing.assert_array_equal(ctrl.act(obs, np.zeros((16, 8)), None), act)
    with pytest.raises(Exception, match="holds a sac policy, not ppo"):
        rl_controller(ControllerSpec(kind="ppo", params={"path": str(path)}), smoke_cfg, 1)


def test_policy_runs_as_an_evaluation_controller(smoke_cfg, tmp_path):
    path = tmp_path / "ppo.h5"
    _save(_model("ppo", smoke_cfg, seed=2), "ppo", smoke_cfg, path)
    scenarios = ScenarioSet.for_level(smoke_cfg, "rubble", "low", 2)
    spec = ControllerSpec(kind="ppo", params={"path": str(path)})
    (chunk,) = make_chunks(smoke_cfg, scenarios, spec, seed=0, stream=1)
    out = run_chunk(chunk)
    assert out["steps"].shape == (2,) and (out["steps"] > 0).all()
    assert out["robot_steps"] == int(out["steps"].sum())
