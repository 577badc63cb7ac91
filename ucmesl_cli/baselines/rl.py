"""End-to-end RL baselines (Sec. 7.4): PPO and SAC on o_t with the Eq. 1-6 reward.

Both use the paper's network, an MLP of three layers of 256 units (``cfg.baselines.ppo_hidden``,
``sac_hidden``) for the actor and for the critic(s), and its budgets (``ppo_steps`` 20M,
``sac_steps`` 15M; the quick and smoke presets cut them). Everything the paper leaves open
(learning rate, rollout length, batch sizes, replay size, activations) is the
Stable-Baselines3 default, in ``cfg.baselines``.

Training runs on :class:`~ucmesl_cli.baselines.rescue_nav.RescueNavVec` with the scenario streams
of the training range (``seeds.RL_SCENARIOS``), disjoint from the evaluation seeds. Policies
are stored without pickles (:mod:`ucmesl_cli.storage.policy_file`) and rebuilt by
constructing the same SB3 architecture and loading the ``state_dict``.

:func:`load_policy` gives an object with ``predict(obs, deterministic=True)`` for evaluation;
the controller kinds "ppo" and "sac" (``mission.controllers.CONTROLLERS``) run one on a
Mission, acting deterministically on o_t.
"""

from __future__ import annotations

import io
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import recursive_getattr
from stable_baselines3.common.vec_env import VecMonitor

from ucmesl_cli import seeds
from ucmesl_cli.baselines.callback import TrainingCallback
from ucmesl_cli.baselines.rescue_nav import (
    RescueNavVec,
    action_space,
    observation_space,
    to_velocity,
)
from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.parallel.threads import single_threaded
from ucmesl_cli.storage.hdf5 import ArchiveError, atomic_write_bytes
from ucmesl_cli.storage.policy_file import (
    HISTORY_COLUMNS,
    PolicyData,
    is_zip,
    load_policy_file,
    refuse_sb3_zip,
    save_policy,
)

if TYPE_CHECKING:
    from ucmesl_cli.mission.controllers import ControllerSpec
    from ucmesl_cli.mission.mission import Mission

ALGOS = ("ppo", "sac")
_CLASSES: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}


# ---------------------------------------------------------------------------- models
def budget(algo: str, cfg: Config) -> int:
    """The configured training steps of ``algo`` (Sec. 7.4)."""
    return cfg.baselines.ppo_steps if algo == "ppo" else cfg.baselines.sac_steps


def hyperparameters(algo: str, cfg: Config) -> dict[str, Any]:
    """The SB3 keyword arguments of ``algo`` (``policy_kwargs`` included), as plain values."""
    if algo not in ALGOS:
        raise UcmeslError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    b = cfg.baselines
    if algo == "ppo":
        hidden = [int(h) for h in b.ppo_hidden]
        return {"policy_kwargs": {"net_arch": {"pi": hidden, "vf": hidden}},
                "learning_rate": b.learning_rate, "n_steps": b.ppo_n_steps,
                "batch_size": b.ppo_batch_size, "n_epochs": b.ppo_n_epochs,
                "gamma": cfg.reward.gamma}
    hidden = [int(h) for h in b.sac_hidden]
    return {"policy_kwargs": {"net_arch": {"pi": hidden, "qf": hidden}},
            "learning_rate": b.learning_rate, "buffer_size": b.sac_buffer_size,
            "batch_size": b.sac_batch_size, "learning_starts": b.sac_learning_starts,
            "gamma": cfg.reward.gamma}


def make_model(algo: str, cfg: Config, env: Any, *, seed: int) -> BaseAlgorithm:
    """A fresh SB3 ``algo`` model on ``env`` with the paper's network (CPU)."""
    return _CLASSES[algo]("MlpPolicy", env, seed=int(seed), device="cpu", verbose=0,
                          **hyperparameters(algo, cfg))


def learner_seed(seed: int, segment: int) -> int:
    """The SB3 seed (network init, exploration) of training segment ``segment``."""
    return int(seeds.sequence(seed, seeds.RL_TRAINING, segment).generate_state(1)[0])


def _space_dict(space: Any, mapping: dict[str, Any] | None = None) -> dict[str, Any]:
    out = {"low": np.asarray(space.low), "high": np.asarray(space.high),
           "shape": tuple(space.shape), "dtype": str(space.dtype)}
    if mapping is not None:
        out["mapping"] = mapping
    return out


def _numpy_state(state: dict[str, Any]) -> dict[str, Any]:
    return {k: v.detach().cpu().numpy() if torch.is_tensor(v) else v for k, v in state.items()}


def policy_data(algo: str, model: BaseAlgorithm, cfg: Config, *, target_steps: int,
                train_state: dict[str, Any], history: dict[str, np.ndarray]) -> PolicyData:
    """Everything needed to use or resume ``model``, as numpy arrays and plain values."""
    names, variables = model._get_torch_save_params()
    optimizers = {}
    for name in names:
        if name == "policy":
            continue
        sd = recursive_getattr(model, name).state_dict()
        optimizers[name] = {"param_groups": sd["param_groups"],
                            "state": {int(i): _numpy_state(s) for i, s in sd["state"].items()}}
    extra = {name: recursive_getattr(model, name).detach().cpu().numpy() for name in variables}
    robot = cfg.robot
    mapping = {"kind": "normalised", "v_max": robot.v_max, "omega_max": robot.omega_max}
    return PolicyData(
        algo=algo, config_json=cfg.to_json(),
        weights={k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()},
        hyper=hyperparameters(algo, cfg),
        observation_space=_space_dict(model.observation_space),
        action_space=_space_dict(model.action_space, mapping),
        num_timesteps=int(model.num_timesteps), target_steps=int(target_steps),
        train_state=dict(train_state, n_updates=int(getattr(model, "_n_updates", 0))),
        optimizers=optimizers, extra=extra, history=history)


def _load_weights(policy: torch.nn.Module, weights: dict[str, np.ndarray], where: str) -> None:
    try:
        policy.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in weights.items()})
    except RuntimeError as exc:
        raise ArchiveError(f"{where}: weights do not fit the stored architecture "
                           f"({str(exc).splitlines()[0]})") from None


def restore_training(model: BaseAlgorithm, data: PolicyData, where: str) -> None:
    """Load weights, optimizer states, learner tensors and counters of ``data`` into ``model``."""
    _load_weights(model.policy, data.weights, where)
    for name, state in data.optimizers.items():
        sd = {"param_groups": state["param_groups"],
              "state": {int(i): {k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v
                                 for k, v in s.items()} for i, s in state["state"].items()}}
        recursive_getattr(model, name).load_state_dict(sd)
    for name, value in data.extra.items():
        with torch.no_grad():
            recursive_getattr(model, name).copy_(torch.as_tensor(value))
    model.num_timesteps = int(data.num_timesteps)
    if hasattr(model, "_n_updates"):
        model._n_updates = int(data.train_state.get("n_updates", 0))


# ---------------------------------------------------------------------------- training
def _stats(cb: TrainingCallback) -> dict[str, Any]:
    """Mean episode reward and victims over the last episodes, steps/s of this run."""
    buf = list(cb.model.ep_info_buffer or [])
    elapsed = max(time.perf_counter() - cb.t0, 1e-9)
    return {"timesteps": int(cb.num_timesteps), "episodes": cb.episodes,
            "mean_reward": float(np.mean([e["r"] for e in buf])) if buf else math.nan,
            "mean_victims": (float(np.mean([e.get("victims", 0) for e in buf]))
                             if buf else math.nan),
            "steps_per_s": (cb.num_timesteps - cb.start_steps) / elapsed,
            "elapsed": elapsed}


def train(algo: str, cfg: Config, *, output: str | os.PathLike, steps: int | None = None,
          n_envs: int | None = None, resume: bool = False, from_sb3: str | None = None,
          trust: bool = False, export_sb3: str | os.PathLike | None = None,
          checkpoint_every: int | None = None,
          on_progress: Callable[[dict[str, Any]], None] | None = None,
          should_stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Train (or continue) an end-to-end ``algo`` policy into the policy file ``output``.

    Args:
        algo: "ppo" or "sac".
        cfg: resolved config (on ``resume`` the file's config is used instead).
        output: the policy file, rewritten atomically at every checkpoint and at the end.
        steps: total environment steps (default: the config's budget; a resumed run
            continues up to it).
        n_envs: sub-missions K (default ``cfg.baselines.n_envs``, or the resumed run's).
        resume: continue the run stored in ``output`` (weights, optimizers, step count;
            SAC starts with an empty replay buffer and refills it for ``sac_learning_starts``
            steps before learning again).
        from_sb3: start from the weights of an SB3 zip (needs ``trust``: zips hold pickles).
        trust: allow reading ``from_sb3``.
        export_sb3: also write SB3's own zip of the final model there.
        checkpoint_every: checkpoint every this many steps (default from the config).
        on_progress: called with training stats now and then.
        should_stop: polled every step; True checkpoints and stops.

    Torch and numba run on one thread (:func:`single_threaded`, process-wide).

    Returns:
        A summary: steps, target, episodes, mean reward and victims, steps/s, wall time,
        whether it was interrupted, the output path.
    """
    if algo not in ALGOS:
        raise UcmeslError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    single_threaded()
    out = Path(output)
    history: dict[str, list[float]] = {c: [] for c in HISTORY_COLUMNS}
    train_state: dict[str, Any] = {"segment": 0, "wall_time": 0.0}
    data: PolicyData | None = None
    asked = steps is not None
    if resume:
        data = load_policy_file(out)
        if data.algo != algo:
            raise UcmeslError(f"{out} holds a {data.algo} policy, not {algo}")
        cfg = config_from_json(data.config_json)
        history = {c: list(np.asarray(data.history.get(c, []))) for c in HISTORY_COLUMNS}
        train_state = dict(data.train_state)
        train_state["segment"] = int(train_state.get("segment", 0)) + 1
        if steps is None:
            steps = data.target_steps
    target = budget(algo, cfg) if steps is None else int(steps)
    # PPO trains whole rollouts, so a run can end past its target; resuming it without
    # --steps then has nothing left to do, as for one that ended on it.
    if data is not None and asked and target < data.num_timesteps:
        raise UcmeslError(f"--steps {target} is below the {data.num_timesteps} steps already "
                          f"in {out}")
    k = int(train_state.get("n_envs", cfg.baselines.n_envs)) if n_envs is None else int(n_envs)
    train_state["n_envs"] = k
    every = cfg.baselines.checkpoint_every if checkpoint_every is None else int(checkpoint_every)
    seed = int(train_state.get("seed", cfg.seed))
    train_state["seed"] = seed
    segment = int(train_state["segment"])
    venv = VecMonitor(RescueNavVec(cfg, k, seed=seed, segment=segment),
                      info_keywords=("victims",))
    if from_sb3 is not None:
        _, model = _load_sb3(algo, from_sb3, trust=trust, env=venv)
    else:
        model = make_model(algo, cfg, venv, seed=learner_seed(seed, segment))
    if data is not None:
        restore_training(model, data, str(out))
        if algo == "sac":
            model.learning_starts = model.num_timesteps + cfg.baselines.sac_learning_starts
    wall0 = float(train_state.get("wall_time", 0.0))
    t0 = time.perf_counter()

    def checkpoint(m: BaseAlgorithm) -> None:
        s = hooks.stats()
        row = {"timesteps": s["timesteps"], "episodes": s["episodes"],
               "mean_reward": s["mean_reward"], "mean_victims": s["mean_victims"],
               "wall_time": wall0 + time.perf_counter() - t0}
        if history["timesteps"] and history["timesteps"][-1] == row["timesteps"]:
            for c in HISTORY_COLUMNS:  # the final write after a checkpoint at the same step
                history[c].pop()
        for c in HISTORY_COLUMNS:
            history[c].append(float(row[c]))
        state = dict(train_state, wall_time=row["wall_time"])
        save_policy(out, policy_data(algo, m, cfg, target_steps=target, train_state=state,
                                     history={c: np.asarray(v) for c, v in history.items()}))

    hooks = TrainingCallback(stats=_stats, on_progress=on_progress, report_s=0.5,
                             should_stop=should_stop, checkpoint=checkpoint, every=every)
    remaining = target - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=hooks, reset_num_timesteps=False,
                    progress_bar=False)
        checkpoint(model)
    else:
        hooks.init_callback(model)
        if data is None:
            checkpoint(model)
        # A resumed run with nothing left to train leaves its file as it is.
    if export_sb3 is not None:
        # Built in memory, then renamed into place: a full disk leaves the previous zip.
        image = io.BytesIO()
        model.save(image)
        atomic_write_bytes(export_sb3, image.getvalue())
    venv.close()
    s = hooks.stats()
    return {"algo": algo, "output": str(out), "timesteps": int(model.num_timesteps),
            "target_steps": target, "n_envs": k, "episodes": s["episodes"],
            "mean_reward": s["mean_reward"], "mean_victims": s["mean_victims"],
            "steps_per_s": s["steps_per_s"], "wall_time": time.perf_counter() - t0,
            "interrupted": hooks.stopped, "resumed": bool(resume),
            "export_sb3": None if export_sb3 is None else str(export_sb3)}


# ---------------------------------------------------------------------------- using a policy
def _check_sb3_spaces(model: BaseAlgorithm, where: str) -> None:
    obs, act = model.observation_space, model.action_space
    if getattr(obs, "shape", None) != (OBS_DIM,):
        raise ArchiveError(f"{where}: policy was trained on observations of shape "
                           f"{getattr(obs, 'shape', None)}, this ucmesl's o_t is ({OBS_DIM},); "
                           "retrain it")
    ours = action_space()
    if (getattr(act, "shape", None) != ours.shape or not np.allclose(act.low, ours.low)
            or not np.allclose(act.high, ours.high)):
        raise ArchiveError(f"{where}: policy acts in {act}, not ucmesl's normalised "
                           f"{ours}")


def _load_sb3(algo: str | None, path: str | os.PathLike, *, trust: bool,
              env: Any = None) -> tuple[str, BaseAlgorithm]:
    """The algorithm and model of an SB3 zip (only with ``trust``: its pickles run on loading)."""
    p = Path(path)
    if not p.exists():
        raise ArchiveError(f"{p}: no such file")
    if not is_zip(p):
        raise ArchiveError(f"{p}: not a Stable-Baselines3 zip")
    refuse_sb3_zip(p, trust)
    errors = []
    for name in ([algo] if algo else list(ALGOS)):
        try:
            model = _CLASSES[name].load(str(p), env=env, device="cpu")
        except Exception as exc:  # SB3 raises many kinds for a zip of the other algorithm
            errors.append(f"{name}: {type(exc).__name__}")
            continue
        _check_sb3_spaces(model, str(p))
        return name, model
    raise ArchiveError(f"{p}: cannot read as a Stable-Baselines3 {'/'.join(ALGOS)} zip "
                       f"({'; '.join(errors)})")


class LoadedPolicy:
    """A trained policy for acting: ``predict`` as in SB3, ``velocity`` in robot units.

    Attributes:
        algo: "ppo" or "sac".
        policy: the SB3 policy module (eval mode, CPU).
        v_max, omega_max: the action mapping the policy was trained with.
        config_json: the training config (None for an SB3 zip).
        num_timesteps: environment steps it was trained for.
    """

    def __init__(self, algo: str, policy: Any, *, v_max: float, omega_max: float,
                 config_json: str | None, num_timesteps: int) -> None:
        self.algo = algo
        self.policy = policy
        self.policy.set_training_mode(False)
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)
        self.config_json = config_json
        self.num_timesteps = int(num_timesteps)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Normalised actions in [-1, 1]^2 for o_t (B, OBS_DIM) (or (OBS_DIM,)), SB3-style."""
        o = np.clip(np.asarray(obs, dtype=np.float32), -1.0, 1.0)
        action, _ = self.policy.predict(o, deterministic=deterministic)
        return np.asarray(action, dtype=np.float32), None

    def velocity(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """(B, 2) raw (v, omega) for o_t (B, OBS_DIM)."""
        action, _ = self.predict(np.asarray(obs).reshape(-1, OBS_DIM), deterministic)
        return to_velocity(action, self.v_max, self.omega_max)


def load_policy(path: str | os.PathLike, *, trust: bool = False,
                algo: str | None = None) -> LoadedPolicy:
    """The policy in ``path``: a ``ucmesl-policy`` file, or an SB3 zip with ``trust``.

    Raises:
        ArchiveError: a missing, damaged or foreign file, an SB3 zip without ``trust``, a
            policy trained for another observation layout or action space.
        UcmeslError: ``algo`` given and the file holds the other algorithm.
    """
    p = Path(path)
    if is_zip(p):
        name, model = _load_sb3(algo, p, trust=trust)
        robot = Config().robot  # an SB3 zip does not say; ucmesl's own zips use these
        return LoadedPolicy(name, model.policy, v_max=robot.v_max,
                            omega_max=robot.omega_max, config_json=None,
                            num_timesteps=model.num_timesteps)
    data = load_policy_file(p)
    if algo is not None and data.algo != algo:
        raise UcmeslError(f"{p} holds a {data.algo} policy, not {algo}")
    mapping = data.action_space.get("mapping", {})
    if mapping.get("kind") != "normalised":
        raise ArchiveError(f"{p}: unknown action mapping {json.dumps(mapping)}")
    policy_cls = _CLASSES[data.algo].policy_aliases["MlpPolicy"]
    # The stored weights replace the initial ones: skip PPO's (slow) orthogonal init.
    skip_init = {"ortho_init": False} if data.algo == "ppo" else {}
    try:
        policy = policy_cls(observation_space(), action_space(), lambda _: 0.0,
                            **data.hyper["policy_kwargs"], **skip_init)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArchiveError(f"{p}: cannot rebuild the {data.algo} network "
                           f"({type(exc).__name__}: {exc})") from None
    _load_weights(policy, data.weights, str(p))
    return LoadedPolicy(data.algo, policy, v_max=float(mapping["v_max"]),
                        omega_max=float(mapping["omega_max"]), config_json=data.config_json,
                        num_timesteps=data.num_timesteps)


class PolicyController:
    """Drives a Mission with a trained policy, deterministically on o_t (one batched pass)."""

    def __init__(self, policy: LoadedPolicy) -> None:
        self.policy = policy

    def reset(self, mission: Mission) -> None:
        return None

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        return self.policy.velocity(obs, deterministic=True)


_POLICIES: dict[tuple[str, int, int, bool, str], LoadedPolicy] = {}


def rl_controller(spec: ControllerSpec, cfg: Config, n: int) -> PolicyController:
    """Controller factory of the kinds "ppo" and "sac": ``spec.params["path"]`` (and
    ``"trust"`` for an SB3 zip). A worker loads each file once."""
    path = spec.params.get("path")
    if not path:
        raise UcmeslError(f"controller {spec.kind!r} needs params['path'] (a policy file)")
    p = Path(path).resolve()
    trust = bool(spec.params.get("trust", False))
    try:
        st = p.stat()
    except OSError:
        raise ArchiveError(f"{path}: no such file") from None
    key = (str(p), st.st_mtime_ns, st.st_size, trust, spec.kind)
    if key not in _POLICIES:
        single_threaded()  # one evaluation worker per core
        _POLICIES[key] = load_policy(p, trust=trust, algo=spec.kind)
    return PolicyController(_POLICIES[key])


__all__ = ["ALGOS", "LoadedPolicy", "PolicyController", "budget",
           "hyperparameters", "learner_seed", "load_policy", "make_model", "policy_data",
           "restore_training", "rl_controller", "single_threaded", "train"]
