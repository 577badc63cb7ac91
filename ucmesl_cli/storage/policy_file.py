"""The end-to-end RL policy file (``ucmesl-policy`` v1), documented in ``docs/policy-format.md``.

A policy file holds a trained PPO or SAC policy without any pickle: the torch ``state_dict``
tensors as named float datasets, the algorithm and its hyperparameters as JSON, the
observation and action spaces, the observation layout it was trained for, and the producing
config. For ``--resume`` it also holds the optimizer states (tensors as datasets, the param
groups as JSON), extra learner tensors (SAC's entropy coefficient) and the step count.
Reading one never runs code: every value is a numeric dataset or a JSON string attribute.

This module knows nothing of torch or Stable-Baselines3: it moves numpy arrays and plain
values (``ucmesl_cli.baselines.rl`` converts).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.layout import OBS_DIM, OBS_PARTS
from ucmesl_cli.storage.hdf5 import (
    ArchiveError,
    atomic_write,
    attr_value,
    open_checked,
    read_header,
    write_header,
)

POLICY_FORMAT = "ucmesl-policy"
POLICY_VERSION = 1
HISTORY_COLUMNS = ("timesteps", "episodes", "mean_reward", "mean_victims", "wall_time")
"""Columns of ``/history``: one row per checkpoint."""

OptimizerState = dict[str, Any]
"""``{"param_groups": [...], "state": {index: {key: array or number}}}`` (torch layout)."""


@dataclass
class PolicyData:
    """Everything in a policy file."""

    algo: str
    """"ppo" or "sac"."""
    config_json: str
    """The producing config as JSON."""
    weights: dict[str, np.ndarray]
    """The policy's ``state_dict``: parameter name -> array."""
    hyper: dict[str, Any]
    """What rebuilds the model: ``net_arch`` and the algorithm's keyword arguments."""
    observation_space: dict[str, Any]
    """``{"low", "high"}`` arrays, ``shape``, ``dtype``."""
    action_space: dict[str, Any]
    """As ``observation_space``, plus ``mapping`` (how actions become (v, omega))."""
    obs_layout: list[tuple[str, int]] = field(default_factory=lambda: list(OBS_PARTS))
    """The o_t parts (name, size) the policy was trained on."""
    num_timesteps: int = 0
    """Environment steps trained so far."""
    target_steps: int = 0
    """The run's training budget."""
    train_state: dict[str, Any] = field(default_factory=dict)
    """Plain counters of the learner (``n_updates``, ``segment``, ``seed``...)."""
    optimizers: dict[str, OptimizerState] = field(default_factory=dict)
    """Optimizer states by name (``policy``; ``actor``, ``critic``, ``ent_coef`` for SAC)."""
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    """Learner tensors outside the policy (SAC: ``log_ent_coef``)."""
    history: dict[str, np.ndarray] = field(default_factory=dict)
    """``HISTORY_COLUMNS`` -> (rows,) arrays."""


def _write_space(group: h5py.Group, space: dict[str, Any]) -> None:
    group.create_dataset("low", data=np.asarray(space["low"]))
    group.create_dataset("high", data=np.asarray(space["high"]))
    group.attrs["dtype"] = str(space["dtype"])
    group.attrs["shape"] = json.dumps(list(space["shape"]))
    if "mapping" in space:
        group.attrs["mapping"] = json.dumps(space["mapping"], sort_keys=True)


def _read_space(group: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = {"low": group["low"][()], "high": group["high"][()],
                           "dtype": attr_value(group.attrs["dtype"]),
                           "shape": tuple(json.loads(attr_value(group.attrs["shape"])))}
    if "mapping" in group.attrs:
        out["mapping"] = json.loads(attr_value(group.attrs["mapping"]))
    return out


def _write_optimizer(group: h5py.Group, state: OptimizerState) -> None:
    group.attrs["param_groups"] = json.dumps(state["param_groups"], sort_keys=True)
    states = group.create_group("state")
    for index, entries in state["state"].items():
        g = states.create_group(str(index))
        for key, value in entries.items():
            ds = g.create_dataset(key, data=np.asarray(value))
            ds.attrs["kind"] = "array" if isinstance(value, np.ndarray) else "number"


def _read_optimizer(group: h5py.Group) -> OptimizerState:
    state: dict[int, dict[str, Any]] = {}
    for index, g in group["state"].items():
        entries: dict[str, Any] = {}
        for key, ds in g.items():
            value = ds[()]
            entries[key] = (np.asarray(value) if attr_value(ds.attrs.get("kind")) == "array"
                            else np.asarray(value).item())
        state[int(index)] = entries
    return {"param_groups": json.loads(attr_value(group.attrs["param_groups"])),
            "state": state}


def save_policy(path: str | os.PathLike, data: PolicyData) -> Path:
    """Write ``data`` to ``path`` atomically (the old file survives any failure)."""

    def write(h5: h5py.File) -> None:
        write_header(h5, POLICY_FORMAT, POLICY_VERSION, data.config_json, {
            "algo": data.algo, "hyper": data.hyper, "obs_dim": int(OBS_DIM),
            "obs_layout": [[n, int(s)] for n, s in data.obs_layout],
            "num_timesteps": int(data.num_timesteps), "target_steps": int(data.target_steps),
            "train_state": data.train_state})
        weights = h5.create_group("policy")
        for name, value in data.weights.items():
            weights.create_dataset(name, data=np.asarray(value))
        spaces = h5.create_group("spaces")
        _write_space(spaces.create_group("observation"), data.observation_space)
        _write_space(spaces.create_group("action"), data.action_space)
        opt = h5.create_group("optimizers")
        for name, state in data.optimizers.items():
            _write_optimizer(opt.create_group(name), state)
        extra = h5.create_group("extra")
        for name, value in data.extra.items():
            extra.create_dataset(name, data=np.asarray(value))
        hist = h5.create_group("history")
        for col in HISTORY_COLUMNS:
            hist.create_dataset(col, data=np.asarray(data.history.get(col, []),
                                                     dtype=np.float64))

    return atomic_write(path, write)


def refuse_sb3_zip(path: str | os.PathLike, trust: bool) -> None:
    """Refuse a Stable-Baselines3 zip unless the user trusts it (its pickles can run code).

    Call it before opening any member: callers recognise a zip with :func:`is_zip`, which
    reads only the zip directory.
    """
    p = Path(path)
    if not trust:
        raise ArchiveError(f"{p}: a Stable-Baselines3 zip holds Python pickles, and loading "
                           "one can run arbitrary code; pass --trust only for a file you "
                           "made yourself or fully trust (ucmesl's own .h5 policy files "
                           "need no trust)")


def is_zip(path: str | os.PathLike) -> bool:
    """``path`` is a zip file (judged from its directory; nothing is unpacked)."""
    p = Path(path)
    try:
        return p.is_file() and zipfile.is_zipfile(p)
    except OSError:
        return False


def check_obs_layout(p: Path, obs_dim: int, layout: list[tuple[str, int]] | None) -> None:
    """Refuse a policy trained for another observation layout than this ucmesl's o_t."""
    if obs_dim != OBS_DIM:
        raise ArchiveError(f"{p}: policy was trained on {obs_dim}-dim observations, this "
                           f"ucmesl's o_t has {OBS_DIM}; retrain it")
    if layout is not None and [tuple(x) for x in layout] != [tuple(x) for x in OBS_PARTS]:
        names = ", ".join(f"{n}:{s}" for n, s in layout)
        raise ArchiveError(f"{p}: policy was trained on another observation layout ({names}); "
                           "retrain it")


def load_policy_file(path: str | os.PathLike) -> PolicyData:
    """Read and check a policy file.

    Raises:
        ArchiveError: missing, damaged or foreign file (an SB3 zip is named as such), a
            newer format version, missing parts, or a policy trained for another o_t layout.
    """
    p = Path(path)
    if is_zip(p):
        raise ArchiveError(f"{p}: is a Stable-Baselines3 zip, not a {POLICY_FORMAT} file; "
                           "read it with --from-sb3 and --trust if you trust it")
    required = ("/policy", "/spaces/observation", "/spaces/action")
    with open_checked(p, POLICY_FORMAT, POLICY_VERSION, required) as h5:
        try:
            header = read_header(h5)
            attrs = {k: attr_value(v) for k, v in h5.attrs.items()}
            layout = [tuple(x) for x in json.loads(attrs["obs_layout"])]
            check_obs_layout(p, int(attrs["obs_dim"]), layout)
            weights = {name: ds[()] for name, ds in h5["policy"].items()}
            obs_space = _read_space(h5["spaces/observation"])
            act_space = _read_space(h5["spaces/action"])
            optimizers = ({name: _read_optimizer(g) for name, g in h5["optimizers"].items()}
                          if "optimizers" in h5 else {})
            extra = ({name: ds[()] for name, ds in h5["extra"].items()}
                     if "extra" in h5 else {})
            history = ({c: h5["history"][c][()] for c in HISTORY_COLUMNS
                        if c in h5["history"]} if "history" in h5 else {})
            data = PolicyData(
                algo=str(attrs["algo"]), config_json=header["config"], weights=weights,
                hyper=json.loads(attrs["hyper"]), observation_space=obs_space,
                action_space=act_space, obs_layout=layout,
                num_timesteps=int(attrs["num_timesteps"]),
                target_steps=int(attrs["target_steps"]),
                train_state=json.loads(attrs.get("train_state", "{}")),
                optimizers=optimizers, extra=extra, history=history)
        except ArchiveError:
            raise
        except (KeyError, ValueError, TypeError, OSError) as exc:
            raise ArchiveError(f"{p}: damaged {POLICY_FORMAT} file ({type(exc).__name__}: "
                               f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    if data.algo not in ("ppo", "sac"):
        raise ArchiveError(f"{p}: unknown algorithm {data.algo!r} (expected ppo or sac)")
    return data


__all__ = ["HISTORY_COLUMNS", "POLICY_FORMAT", "POLICY_VERSION", "PolicyData",
           "check_obs_layout", "is_zip", "load_policy_file", "refuse_sb3_zip", "save_policy"]
