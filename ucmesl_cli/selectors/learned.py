"""The learned selector (Sec. 5.4.3, App. A.5): a small policy over the archive's elites.

The policy mu_phi(k | g_t) is an MLP 8 -> (64, 64) ELU -> K logits with a softmax over the
K filled cells of the archive it was trained on (``cfg.selector.hidden``). It is trained
with PPO (sb3-contrib ``MaskablePPO``, App. A.5 hyperparameters) in the
:class:`~ucmesl_cli.selectors.skill_select.SkillSelect` environment with the skills frozen
(``selectors/training.py``), and stored inside the archive file (``storage/selector_file.py``).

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
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ucmesl_cli.config import Config, SelectorConfig
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_DIM, G_INDEX
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.selectors.rule import RHO, TIE, SkillLibrary

if TYPE_CHECKING:
    from ucmesl_cli.selectors.switching import SwitchingController
    from ucmesl_cli.storage.archive_file import Archive
    from ucmesl_cli.storage.selector_group import SelectorModel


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


def learned_spec(source: str | Path | Archive, model: SelectorModel | None = None, *,
                 dwell: bool = True) -> ControllerSpec:
    """The ``"learned"`` controller spec: Alg. 2 with the archive's trained selector.

    Args:
        source: the archive file (its selector is loaded and checked for staleness), or an
            :class:`~ucmesl_cli.storage.archive_file.Archive` together with ``model``.
        model: the selector (default: the one stored in ``source``).
        dwell: enforce tau_dwell (False: the "no dwell hysteresis" ablation of Table 3).

    Returns:
        A spec whose genomes are the elites' genomes in action order and whose params hold
        the library and the selector weights as plain lists.
    """
    from ucmesl_cli.storage.archive_file import Archive, load_archive
    from ucmesl_cli.storage.selector_file import load_selector, staleness

    if isinstance(source, Archive):
        data = source
        if model is None:
            raise UcmeslError("learned_spec needs the selector model with loaded archive data")
        problem = staleness(model, data)
        if problem:
            raise UcmeslError(f"stale selector, {problem}")
    else:
        data = load_archive(source)
        model = load_selector(source, data) if model is None else model
    library = SkillLibrary.from_elites(data.elites(), data.grid)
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


__all__ = ["LearnedSelector", "SafetyMask", "SelectorWeights", "elu", "layer_names",
           "learned_controller", "learned_spec", "masked_probabilities", "parameter_count"]
