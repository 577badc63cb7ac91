"""Training the learned selector (Sec. 5.4.3, App. A.5) with MaskablePPO over frozen skills.

:func:`train_selector` trains the policy of ``selectors/learned.py`` in the
:class:`~ucmesl_cli.selectors.skill_select.SkillSelect` environment (its vector form, one
batched Mission) with the App. A.5 settings (:func:`build_ppo`), through the training
callback the RL baselines use too (``baselines/callback.py``: stop requests, progress,
checkpoints), and returns the :class:`~ucmesl_cli.storage.selector_group.SelectorModel` that
``storage/selector_file.py`` stores in the archive file. torch, SB3 and sb3-contrib are
imported here only, so running a trained selector needs none of them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.config import Config, SelectorConfig, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.parallel.threads import restore_threads, single_threaded
from ucmesl_cli.selectors.learned import layer_names, parameter_count
from ucmesl_cli.selectors.rule import SkillLibrary

if TYPE_CHECKING:
    from ucmesl_cli.baselines.callback import TrainingCallback
    from ucmesl_cli.storage.archive_file import Archive
    from ucmesl_cli.storage.selector_group import SelectorModel


def policy_kwargs(cfg: SelectorConfig) -> dict[str, Any]:
    """SB3 policy arguments: separate (64, 64) ELU policy and value MLPs (App. A.5)."""
    import torch.nn as nn

    hidden = list(cfg.hidden)
    return {"net_arch": {"pi": hidden, "vf": hidden}, "activation_fn": nn.ELU}


def extract_weights(policy: Any) -> dict[str, np.ndarray]:
    """The policy branch of an SB3 ``MaskableActorCriticPolicy`` as named numpy arrays."""
    import torch.nn as nn

    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    linears.append(policy.action_net)
    hidden = tuple(m.out_features for m in linears[:-1])
    out: dict[str, np.ndarray] = {}
    for name, m in zip(layer_names(hidden), linears, strict=True):
        out[f"{name}.weight"] = m.weight.detach().cpu().numpy().astype(np.float64)
        out[f"{name}.bias"] = m.bias.detach().cpu().numpy().astype(np.float64)
    return out


def _optimizer_arrays(optimizer: Any) -> tuple[dict[str, np.ndarray], str]:
    sd = optimizer.state_dict()
    arrays = {f"{i}/{name}": value.detach().cpu().numpy()
              for i, state in sd["state"].items() for name, value in state.items()}
    return arrays, json.dumps(sd["param_groups"])


def _load_optimizer(optimizer: Any, arrays: dict[str, np.ndarray], groups_json: str) -> None:
    import torch

    state: dict[int, dict[str, Any]] = {}
    for key, value in arrays.items():
        i, name = key.split("/", 1)
        state.setdefault(int(i), {})[name] = torch.as_tensor(value)
    optimizer.load_state_dict({"state": state, "param_groups": json.loads(groups_json)})


def build_ppo(cfg: SelectorConfig, env: Any, seed: int) -> Any:
    """A ``MaskablePPO`` with the App. A.5 settings on ``env`` (a VecEnv of n_envs)."""
    from sb3_contrib import MaskablePPO

    n_envs = env.num_envs
    n_steps = max(1, cfg.n_steps // n_envs)
    batch = min(cfg.batch_size, n_steps * n_envs)
    return MaskablePPO("MlpPolicy", env, learning_rate=cfg.learning_rate, n_steps=n_steps,
                       batch_size=batch, n_epochs=cfg.n_epochs, gamma=cfg.gamma,
                       gae_lambda=cfg.gae_lambda, clip_range=cfg.clip, ent_coef=cfg.ent_coef,
                       policy_kwargs=policy_kwargs(cfg), seed=int(seed), device="cpu",
                       verbose=0)


def train_selector(cfg: Config, data: Archive, *, steps: int, seed: int,
                   previous: SelectorModel | None = None,
                   checkpoint: Callable[[SelectorModel], None] | None = None,
                   on_progress: Callable[[dict[str, Any]], None] | None = None,
                   should_stop: Callable[[], bool] | None = None,
                   blank: tuple[str, ...] = ()) -> SelectorModel:
    """Train the learned selector on the archive's frozen elites with MaskablePPO.

    Args:
        cfg: resolved config (``cfg.selector`` settings; the grid must be the archive's).
        data: the archive (elites, normalisation).
        steps: total environment steps (selector decisions) to reach.
        seed: run seed (scenario seeds come from ``cfg.evaluation.selector_seed_base``).
        previous: a stored model to continue (``--resume``): weights, value network, Adam
            moments and step count are restored; its scenario stream continues with fresh
            episodes (not bit-identical to an uninterrupted run).
        checkpoint: called with the model every ``cfg.selector.checkpoint_every`` steps and
            at the end.
        on_progress: called after every rollout and every 16 vector steps with ``steps``,
            ``episodes``, ``mean_reward``, ``mean_victims`` (NaN before the first episode
            ends) and ``steps_per_s``.
        should_stop: polled every step; True stops training (the model so far is returned
            and checkpointed).
        blank: ablation groups zeroed in o_t and g_t during training (Table 3's "w/o
            semantics" / "w/o uncertainty inputs" selectors); recorded as
            ``extra["blank"]``.

    Returns:
        The trained :class:`~ucmesl_cli.storage.selector_group.SelectorModel`.
    """
    from sb3_contrib import MaskablePPO  # noqa: F401  (fail early if missing)

    from ucmesl_cli.baselines.callback import TrainingCallback
    from ucmesl_cli.selectors.skill_select import SkillSelectVecEnv, archive_ranges
    from ucmesl_cli.storage.selector_file import elite_ids
    from ucmesl_cli.storage.selector_group import HISTORY_COLUMNS, SelectorModel

    sc = cfg.selector
    library = SkillLibrary.from_elites(data.elites(), data.grid)
    ids = elite_ids(data)
    done_before = 0 if previous is None else int(previous.trained_steps)
    # a resumed segment draws fresh episodes: its env seed depends on the steps already done
    env = SkillSelectVecEnv(cfg, library, sc.n_envs, seed=int(seed) + done_before,
                            ranges=archive_ranges(data), blank=tuple(blank))
    # batch-1 missions in one process: numba's and torch's thread pools would only spin
    # against each other on shared cores (docs/performance.md, "Threads")
    threads = single_threaded()
    t0 = time.perf_counter()
    history = {k: list(np.asarray(previous.history.get(k, []), dtype=np.float64))
               for k in HISTORY_COLUMNS} if previous else {k: [] for k in HISTORY_COLUMNS}
    wall_before = float(previous.extra.get("wall_time", 0.0)) if previous else 0.0
    try:
        model = build_ppo(sc, env, seed + done_before)
        if previous is not None:
            _restore(model, previous)
        model.num_timesteps = done_before

        def snapshot() -> SelectorModel:
            wall = wall_before + time.perf_counter() - t0
            trained = int(model.num_timesteps)
            opt, groups = _optimizer_arrays(model.policy.optimizer)
            return SelectorModel(
                weights=extract_weights(model.policy), hidden=tuple(sc.hidden),
                config_json=cfg.to_json(), elite_ids=ids, trained_steps=trained,
                target_steps=int(steps), seed=int(seed),
                history={k: np.asarray(v, dtype=np.float64) for k, v in history.items()},
                policy_state={k: v.detach().cpu().numpy()
                              for k, v in model.policy.state_dict().items()},
                optimizer_state=opt, optimizer_groups=groups,
                extra={"wall_time": wall, "k": len(library),
                       "parameters": parameter_count(len(library), tuple(sc.hidden)),
                       "control_steps": int(env.control_steps)
                       + int(previous.extra.get("control_steps", 0) if previous else 0),
                       "n_envs": sc.n_envs, "blank": list(blank)})

        def stats(cb: TrainingCallback) -> dict[str, Any]:
            eps = list(cb.model.ep_info_buffer)
            elapsed = max(time.perf_counter() - t0, 1e-9)
            return {"steps": int(cb.num_timesteps), "episodes": env.episodes_done,
                    "mean_reward": (float(np.mean([e["r"] for e in eps]))
                                    if eps else float("nan")),
                    "mean_victims": (float(np.mean([e["victims"] for e in eps]))
                                     if eps else float("nan")),
                    "steps_per_s": (cb.num_timesteps - done_before) / elapsed,
                    "control_steps_per_s": env.control_steps / elapsed}

        def log_rollout(cb: TrainingCallback) -> None:
            info = cb.report()
            history["steps"].append(info["steps"])
            history["episodes"].append(info["episodes"])
            history["mean_reward"].append(info["mean_reward"])
            history["mean_victims"].append(info["mean_victims"])
            history["wall_time"].append(wall_before + time.perf_counter() - t0)

        callback = TrainingCallback(
            stats=stats, on_progress=on_progress, report_calls=16, should_stop=should_stop,
            checkpoint=None if checkpoint is None else (lambda _: checkpoint(snapshot())),
            every=sc.checkpoint_every, checkpoint_at="rollout", aligned=False,
            on_rollout_end=log_rollout)
        remaining = max(0, int(steps) - done_before)
        if remaining:
            model.learn(total_timesteps=remaining, callback=callback,
                        reset_num_timesteps=False)
        final = snapshot()
        final.extra["steps_per_s"] = ((final.trained_steps - done_before)
                                      / max(time.perf_counter() - t0, 1e-9))
        final.extra["stopped"] = bool(callback.stopped)
        if checkpoint is not None:
            checkpoint(final)
        return final
    finally:
        restore_threads(threads)
        env.close()


def _restore(model: Any, previous: SelectorModel) -> None:
    """Load a stored model's policy/value state and Adam moments into a fresh MaskablePPO."""
    import torch

    if not previous.policy_state:
        raise UcmeslError("the stored selector has no training state to resume from")
    state = {k: torch.as_tensor(np.asarray(v)) for k, v in previous.policy_state.items()}
    try:
        model.policy.load_state_dict(state)
        if previous.optimizer_state:
            _load_optimizer(model.policy.optimizer, previous.optimizer_state,
                            previous.optimizer_groups)
    except (RuntimeError, ValueError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise UcmeslError(f"cannot resume: the stored selector does not fit ({first})") from None


def selector_config(model: SelectorModel) -> Config:
    """The config a stored selector was trained with."""
    return config_from_json(model.config_json)


__all__ = ["build_ppo", "extract_weights", "policy_kwargs", "selector_config", "train_selector"]
