"""The learned selector (Sec. 5.4.3, App. A.5): a small policy over the archive's elites.

The policy mu_phi(k | g_t) is an MLP 8 -> (64, 64) ELU -> K logits with a softmax over the
K filled cells of the archive it was trained on (``cfg.selector.hidden``). It is trained
with PPO (sb3-contrib ``MaskablePPO``, App. A.5 hyperparameters) in the
:class:`~ucmesl_cli.selectors.skill_select.SkillSelect` environment with the skills frozen
(:func:`train_selector`), and stored inside the archive file (``storage/selector_file.py``).

At evaluation the selector is deterministic: the argmax of the masked logits
(:class:`LearnedSelector`), computed in numpy from the stored weights, so worker processes
need neither torch nor SB3. It runs inside Alg. 2's
:class:`~ucmesl_cli.selectors.switching.SwitchingController` (controller kind ``"learned"``,
:func:`learned_spec`), which keeps tau_dwell and the Rule 1 preemption.

:class:`SafetyMask` is the action mask of Sec. 5.4.3 ("cells where the safety layer would
immediately override the skill are masked out"), the same in training and at evaluation:

* h_t >= h_crit (Rule 1 territory): only elites with normalised rho < ``mask_rho``;
* b_t <= b_min (energy saving): only elites with S_energy at or below the
  ``mask_energy_quantile`` quantile of the archive;
* both: elites meeting both, else the hazard mask alone (safety first);
* a mask never empties: if no elite meets the rho bound, the minimum-rho elite(s) stay;
* every mask admits only elites that move (``SkillLibrary.usable``: mean speed and stuck
  rate), whatever g_t, as the rule selector does.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.config import Config, SelectorConfig, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_DIM, G_INDEX
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.parallel.threads import restore_threads, single_threaded
from ucmesl_cli.selectors.rule import RHO, TIE, SkillLibrary

if TYPE_CHECKING:
    from ucmesl_cli.selectors.switching import SwitchingController
    from ucmesl_cli.storage.archive_file import ArchiveData
    from ucmesl_cli.storage.selector_file import SelectorModel


def parameter_count(k: int, hidden: tuple[int, ...] = (64, 64), n_in: int = G_DIM) -> int:
    """Weights + biases of the policy MLP n_in -> hidden -> k (Sec. 5.4.3 says ~5,200)."""
    sizes = (n_in, *hidden, k)
    return int(sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:], strict=True)))


def layer_names(hidden: tuple[int, ...]) -> list[str]:
    """``pi.0``, ``pi.1``, ..., ``head``: the policy's linear layers in order."""
    return [f"pi.{i}" for i in range(len(hidden))] + ["head"]


def elu(x: np.ndarray) -> np.ndarray:
    """ELU with alpha = 1 (torch.nn.ELU)."""
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


# ----------------------------------------------------------------------------- the mask


class SafetyMask:
    """The action mask over a skill library for mission states g_t (module docstring).

    Args:
        cfg: selector settings (h_crit, b_min, mask_rho, mask_energy_quantile).
        library: the elites.
    """

    def __init__(self, cfg: SelectorConfig, library: SkillLibrary) -> None:
        self.h_crit = float(cfg.h_crit)
        self.b_min = float(cfg.b_min)
        self.usable = library.usable(cfg)
        """(K,) elites allowed at all: those that move."""
        u = self.usable
        rho = np.where(u, library.descriptors[:, RHO], np.inf)  # unusable: never low
        low = rho < cfg.mask_rho
        self.low_rho = low if low.any() else rho <= rho.min() + TIE
        """(K,) elites allowed while h_t >= h_crit."""
        energy = library.metrics.get("S_energy")
        if energy is None:
            self.low_energy = u.copy()
        else:
            low_e = (energy <= np.quantile(energy[u], cfg.mask_energy_quantile) + TIE) & u
            self.low_energy = low_e if low_e.any() else u.copy()
        """(K,) elites allowed while b_t <= b_min (all usable ones, if the archive lacks
        S_energy)."""
        both = self.low_rho & self.low_energy
        self.both = both if both.any() else self.low_rho
        """(K,) elites allowed when both hold."""

    def __call__(self, g: np.ndarray) -> np.ndarray:
        """(B, K) bool: True where the elite may be chosen at g_t (B, 8)."""
        g = np.asarray(g, dtype=np.float64).reshape(-1, G_DIM)
        hazard = g[:, G_INDEX["hazard"]] >= self.h_crit
        battery = g[:, G_INDEX["battery"]] <= self.b_min
        out = np.repeat(self.usable[None, :], len(g), axis=0)
        out[hazard & ~battery] = self.low_rho
        out[battery & ~hazard] = self.low_energy
        out[hazard & battery] = self.both
        return out


# --------------------------------------------------------------------------- the policy


@dataclasses.dataclass
class SelectorWeights:
    """The policy MLP as numpy arrays, in torch's (out, in) layout."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    """(weight (out, in), bias (out,)) per linear layer; ELU between, none after the last."""

    @property
    def k(self) -> int:
        return int(self.layers[-1][0].shape[0])

    @classmethod
    def from_named(cls, weights: dict[str, np.ndarray], hidden: tuple[int, ...]
                   ) -> SelectorWeights:
        """From ``pi.<i>.weight`` ... ``head.bias`` (the stored names)."""
        try:
            return cls([(np.asarray(weights[f"{n}.weight"], dtype=np.float64),
                         np.asarray(weights[f"{n}.bias"], dtype=np.float64))
                        for n in layer_names(hidden)])
        except KeyError as exc:
            raise UcmeslError(f"selector weights lack {exc}") from None

    def named(self) -> dict[str, np.ndarray]:
        hidden = tuple(w.shape[0] for w, _ in self.layers[:-1])
        out: dict[str, np.ndarray] = {}
        for name, (w, b) in zip(layer_names(hidden), self.layers, strict=True):
            out[f"{name}.weight"], out[f"{name}.bias"] = w, b
        return out

    def logits(self, g: np.ndarray) -> np.ndarray:
        """(B, K) logits for g_t (B, 8)."""
        x = np.asarray(g, dtype=np.float64).reshape(-1, G_DIM)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i < len(self.layers) - 1:
                x = elu(x)
        return x


def masked_probabilities(logits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B, K) softmax over the unmasked logits (masked entries are exactly 0)."""
    z = np.where(mask, logits, -np.inf)
    z = z - z.max(axis=1, keepdims=True)
    e = np.where(mask, np.exp(z), 0.0)
    return e / e.sum(axis=1, keepdims=True)


class LearnedSelector:
    """The trained policy as a :class:`~ucmesl_cli.selectors.rule.Selector`.

    ``select`` is deterministic: the argmax over the masked logits (ties: lowest index), so
    a masked elite is never chosen however strongly the policy prefers it.
    """

    def __init__(self, cfg: SelectorConfig, library: SkillLibrary,
                 weights: SelectorWeights) -> None:
        if weights.k != len(library):
            raise UcmeslError(f"the selector has {weights.k} outputs for a library of "
                              f"{len(library)} elites")
        self.library = library
        self.weights = weights
        self.mask = SafetyMask(cfg, library)

    def reset(self, n: int) -> None:
        return None

    def probabilities(self, g: np.ndarray) -> np.ndarray:
        """(B, K) the policy's masked softmax mu_phi(k | g_t)."""
        return masked_probabilities(self.weights.logits(g), self.mask(g))

    def select(self, g: np.ndarray, current: np.ndarray) -> np.ndarray:
        logits = np.where(self.mask(g), self.weights.logits(g), -np.inf)
        return np.argmax(logits, axis=1).astype(np.int64)


# ----------------------------------------------------------------- naming the controller


def learned_spec(source: str | Path | ArchiveData, model: SelectorModel | None = None, *,
                 dwell: bool = True) -> ControllerSpec:
    """The ``"learned"`` controller spec: Alg. 2 with the archive's trained selector.

    Args:
        source: the archive file (its selector is loaded and checked for staleness), or an
            :class:`~ucmesl_cli.storage.archive_file.ArchiveData` together with ``model``.
        model: the selector (default: the one stored in ``source``).
        dwell: enforce tau_dwell (False: the "no dwell hysteresis" ablation of Table 3).

    Returns:
        A spec whose genomes are the elites' genomes in action order and whose params hold
        the library and the selector weights as plain lists.
    """
    from ucmesl_cli.storage.archive_file import ArchiveData, load_archive
    from ucmesl_cli.storage.selector_file import load_selector, staleness

    if isinstance(source, ArchiveData):
        data = source
        if model is None:
            raise UcmeslError("learned_spec needs the selector model with loaded archive data")
        problem = staleness(model, data)
        if problem:
            raise UcmeslError(f"stale selector, {problem}")
    else:
        data = load_archive(source)
        model = load_selector(source, data) if model is None else model
    library = SkillLibrary.from_elites(data.archive.elites(), data.archive.grid)
    params = library.to_params()
    params.update(dwell=bool(dwell), hidden=list(model.hidden),
                  weights={k: np.asarray(v).tolist() for k, v in model.weights.items()})
    return ControllerSpec(kind="learned", params=params, genomes=list(library.genomes or []))


def learned_controller(spec: ControllerSpec, cfg: Config, n: int) -> SwitchingController:
    """Registry factory of kind ``"learned"``: Alg. 2 with the learned selector.

    ``spec.params`` carries the library (``SkillLibrary.to_params``), ``hidden`` and either
    ``weights`` (name -> nested lists) or ``path`` (an archive file holding the selector).
    """
    from ucmesl_cli.selectors.switching import SwitchingController

    params = spec.params
    if "weights" in params:
        library = SkillLibrary.from_params(params, genomes=spec.genomes,
                                           grid=cfg.descriptor.grid)
        weights = SelectorWeights.from_named(
            {k: np.asarray(v, dtype=np.float64) for k, v in params["weights"].items()},
            tuple(params["hidden"]))
    elif "path" in params:
        full = learned_spec(params["path"], dwell=bool(params.get("dwell", True)))
        return learned_controller(full, cfg, n)
    else:
        raise UcmeslError("a learned controller needs 'weights' or 'path' in its params")
    selector = LearnedSelector(cfg.selector, library, weights)
    return SwitchingController(cfg, library, selector, dwell=bool(params.get("dwell", True)))


# ------------------------------------------------------------------------------ training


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


def train_selector(cfg: Config, data: ArchiveData, *, steps: int, seed: int,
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
        The trained :class:`~ucmesl_cli.storage.selector_file.SelectorModel`.
    """
    from sb3_contrib import MaskablePPO  # noqa: F401  (fail early if missing)
    from stable_baselines3.common.callbacks import BaseCallback

    from ucmesl_cli.selectors.skill_select import SkillSelectVecEnv, archive_ranges
    from ucmesl_cli.storage.selector_file import HISTORY_COLUMNS, SelectorModel, elite_ids

    sc = cfg.selector
    library = SkillLibrary.from_elites(data.archive.elites(), data.archive.grid)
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

        class Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.last_checkpoint = done_before
                self.stopped = False

            def _report(self) -> dict[str, Any]:
                eps = list(self.model.ep_info_buffer)
                elapsed = max(time.perf_counter() - t0, 1e-9)
                info = {"steps": int(self.num_timesteps), "episodes": env.episodes_done,
                        "mean_reward": (float(np.mean([e["r"] for e in eps]))
                                        if eps else float("nan")),
                        "mean_victims": (float(np.mean([e["victims"] for e in eps]))
                                         if eps else float("nan")),
                        "steps_per_s": (self.num_timesteps - done_before) / elapsed,
                        "control_steps_per_s": env.control_steps / elapsed}
                if on_progress is not None:
                    on_progress(info)
                return info

            def _on_step(self) -> bool:
                if should_stop is not None and should_stop():
                    self.stopped = True
                    return False
                if self.n_calls % 16 == 0:
                    self._report()
                return True

            def _on_rollout_end(self) -> None:
                info = self._report()
                history["steps"].append(info["steps"])
                history["episodes"].append(info["episodes"])
                history["mean_reward"].append(info["mean_reward"])
                history["mean_victims"].append(info["mean_victims"])
                history["wall_time"].append(wall_before + time.perf_counter() - t0)
                if (checkpoint is not None
                        and self.num_timesteps - self.last_checkpoint >= sc.checkpoint_every):
                    checkpoint(snapshot())
                    self.last_checkpoint = self.num_timesteps

        remaining = max(0, int(steps) - done_before)
        callback = Callback()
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


__all__ = ["LearnedSelector", "SafetyMask", "SelectorWeights", "build_ppo", "elu",
           "extract_weights", "layer_names", "learned_controller", "learned_spec",
           "masked_probabilities", "parameter_count", "policy_kwargs", "selector_config",
           "train_selector"]
