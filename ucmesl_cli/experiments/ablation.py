"""The ablation study of Table 3 (Sec. 7.8): UC-MESL (learned) with one component removed.

``VARIANTS`` is the registry ``ucmesl ablate`` runs, in table order. Every variant meets the
same evaluation scenarios and noise draws as full UC-MESL (the seed scheme of
:mod:`ucmesl_cli.experiments.evaluate`: the variant names stand where the method names do):

* ``full``: the learned selector inside Alg. 2 (dwell time, Rule 1 preemption);
* ``no-semantics`` / ``no-uncertainty``: the victim-likelihood and hazard feature groups, or
  H_N, H_global and Tr(Sigma), zeroed in o_t and g_t (``layout.OBS_GROUPS``) for the skills,
  the selector, its mask and the Rule 1 trigger alike. Their inputs differ from full
  UC-MESL's, so each has its own selector, trained with the same budget
  (``cfg.selector.total_steps``), seed and training scenarios on the blanked inputs;
* ``fixed-best`` / ``fixed-random``: no switching, the highest-Q elite / one uniformly drawn
  elite per episode (the evaluate methods ``best-elite`` and ``random-elite``);
* ``rule-only``: the rule selector (the evaluate method ``rule``);
* ``no-dwell``: full UC-MESL's selector asked on every control step (no tau_dwell).

Full UC-MESL's selector is the archive's own when it matches (:func:`selector_problem`);
otherwise it is trained like the others. Trained selectors are cached in the output file
(``storage/ablation_file.py``), so a re-run resumes instead of retraining.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.experiments.evaluate import (
    TTFV_CENSORING,
    EvaluationPlan,
    GroupBuilder,
    summarize_results,
)
from ucmesl_cli.experiments.methods import METHODS, GroupContext, Resolved
from ucmesl_cli.experiments.names import ABLATION_VARIANTS
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.selectors.learned import learned_spec
from ucmesl_cli.selectors.training import train_selector
from ucmesl_cli.storage.archive_file import Archive
from ucmesl_cli.storage.selector_file import (
    StaleSelectorError,
    load_selector,
    read_selector,
    staleness,
)
from ucmesl_cli.storage.selector_group import SelectorModel

REFERENCE = "full"
"""The variant every other is compared with."""

SELECTOR_INPUTS: dict[str, tuple[str, ...]] = {
    "full": (),
    "no-semantics": ("semantics",),
    "no-uncertainty": ("uncertainty",),
}
"""Selector key -> the feature groups blanked in what it is trained and evaluated on."""


@dataclass(frozen=True)
class Variant:
    """One row of Table 3."""

    label: str
    """Name in the table (the paper's wording)."""
    build: Callable[[GroupContext, dict[str, SelectorModel]], ControllerSpec]
    """The controller of a group's episodes, from the group and the trained selectors."""
    selector: str | None = None
    """The ``SELECTOR_INPUTS`` key of the learned selector it runs (None: none)."""

    @property
    def blank(self) -> tuple[str, ...]:
        """Feature groups zeroed in o_t and g_t."""
        return SELECTOR_INPUTS[self.selector] if self.selector else ()


def _learned(key: str, *, dwell: bool = True
             ) -> Callable[[GroupContext, dict[str, SelectorModel]], ControllerSpec]:
    def build(ctx: GroupContext, selectors: dict[str, SelectorModel]) -> ControllerSpec:
        return learned_spec(ctx.models["archive"], selectors[key], dwell=dwell)
    return build


def _method(name: str) -> Callable[[GroupContext, dict[str, SelectorModel]], ControllerSpec]:
    def build(ctx: GroupContext, selectors: dict[str, SelectorModel]) -> ControllerSpec:
        return METHODS[name].build(ctx)
    return build


VARIANTS: dict[str, Variant] = {
    "full": Variant("Full UC-MESL (learned)", _learned("full"), selector="full"),
    "no-semantics": Variant("w/o semantics", _learned("no-semantics"),
                            selector="no-semantics"),
    "no-uncertainty": Variant("w/o uncertainty inputs", _learned("no-uncertainty"),
                              selector="no-uncertainty"),
    "fixed-best": Variant("Fixed skill (best elite)", _method("best-elite")),
    "fixed-random": Variant("Fixed skill (random)", _method("random-elite")),
    "rule-only": Variant("Rule selector only", _method("rule")),
    "no-dwell": Variant("No dwell hysteresis", _learned("full", dwell=False), selector="full"),
}
"""Variant name -> Variant, in Table 3 order."""
assert tuple(VARIANTS) == ABLATION_VARIANTS, "experiments.names lists the variants"

LABELS = {name: v.label for name, v in VARIANTS.items()}


def with_reference(variants: list[str]) -> list[str]:
    """``variants`` in table order, full UC-MESL always among them."""
    wanted = set(variants) | {REFERENCE}
    return [v for v in VARIANTS if v in wanted]


def needed_selectors(variants: list[str]) -> list[str]:
    """The selector keys the variants run, in ``SELECTOR_INPUTS`` order."""
    keys = {VARIANTS[v].selector for v in variants} - {None}
    return [k for k in SELECTOR_INPUTS if k in keys]


# ------------------------------------------------------------------------------ selectors


def selector_problem(model: SelectorModel, data: Archive, cfg: Config,
                     key: str) -> str | None:
    """Why ``model`` cannot serve as selector ``key`` of an ablation under ``cfg`` (None: it
    can). It must fit the archive's elites, be trained on the key's inputs, and with the
    run's selector settings (budget ``total_steps``, PPO settings, decision period)."""
    problem = staleness(model, data)
    if problem:
        return f"stale, {problem}"
    blank = tuple(model.extra.get("blank", ()))
    if blank != SELECTOR_INPUTS[key]:
        return f"trained with {list(blank) or 'no'} blanked inputs"
    try:
        trained = config_from_json(model.config_json).selector
    except Exception:  # noqa: BLE001 - any unreadable config is simply not a match
        return "its config cannot be read"
    if trained != cfg.selector:
        if trained.total_steps != cfg.selector.total_steps:
            return (f"trained for a budget of {trained.total_steps} steps, this run's is "
                    f"{cfg.selector.total_steps}")
        return "trained with other selector settings than this run's"
    if model.target_steps != cfg.selector.total_steps:
        return (f"trained towards {model.target_steps} steps, this run's budget is "
                f"{cfg.selector.total_steps}")
    return None


@dataclass
class SelectorSource:
    """Where one selector of the run comes from."""

    key: str
    model: SelectorModel | None
    """The model as found (None: train from scratch)."""
    origin: str
    """``archive`` (the archive's own), ``cached`` (the output file's, complete),
    ``resume`` (the output file's, training unfinished) or ``train``."""
    note: str
    """One line for the user."""

    @property
    def needs_training(self) -> bool:
        return self.origin in ("resume", "train")


def find_selectors(keys: list[str], archive: Path, data: Archive, cfg: Config,
                   cached: dict[str, SelectorModel]) -> dict[str, SelectorSource]:
    """For each key: the archive's selector (``full`` only, when it matches), else the
    output file's cached one (when it matches), else a fresh training."""
    out: dict[str, SelectorSource] = {}
    budget = cfg.selector.total_steps
    for key in keys:
        why_not = None
        if key == REFERENCE:
            try:
                stored = read_selector(archive)
                model = None if stored is None else load_selector(archive, data)
            except StaleSelectorError as exc:
                model, why_not = None, str(exc).split(": ", 1)[-1]
            if model is None and why_not is None:
                why_not = "the archive holds no trained selector"
            if model is not None:
                why_not = selector_problem(model, data, cfg, key)
                if why_not is None and not model.complete:
                    why_not = (f"its training stopped at {model.trained_steps}/"
                               f"{model.target_steps} steps")
                if why_not is None:
                    out[key] = SelectorSource(key, model, "archive", (
                        f"{key}: the archive's trained selector ({model.trained_steps} steps)"))
                    continue
        model = cached.get(key)
        if model is not None and selector_problem(model, data, cfg, key) is None:
            if model.complete:
                out[key] = SelectorSource(key, model, "cached", (
                    f"{key}: selector cached in the output ({model.trained_steps} steps)"))
            else:
                out[key] = SelectorSource(key, model, "resume", (
                    f"{key}: continuing the cached selector from {model.trained_steps}/"
                    f"{budget} steps"))
            continue
        inputs = SELECTOR_INPUTS[key]
        what = f"on inputs without {', '.join(inputs)}" if inputs else "on the full inputs"
        because = f" ({why_not})" if why_not else ""
        out[key] = SelectorSource(key, None, "train", (
            f"{key}: training a selector {what}, {budget} steps{because}; cached in the "
            "output"))
    return out


def train_variant_selector(cfg: Config, data: Archive, source: SelectorSource, *,
                           checkpoint: Callable[[SelectorModel], None] | None = None,
                           on_progress: Callable[[dict[str, Any]], None] | None = None,
                           should_stop: Callable[[], bool] | None = None) -> SelectorModel:
    """Train (or continue) the selector of ``source`` with the run's budget and seed on the
    selector-training scenarios (disjoint from evaluation), its inputs blanked."""
    return train_selector(cfg, data, steps=cfg.selector.total_steps, seed=cfg.seed,
                          previous=source.model if source.origin == "resume" else None,
                          checkpoint=checkpoint, on_progress=on_progress,
                          should_stop=should_stop, blank=SELECTOR_INPUTS[source.key])


def _train_in_worker(cfg: Config, data: Archive, source: SelectorSource, queue: Any,
                     stop: Any) -> SelectorModel:
    key = source.key
    return train_variant_selector(
        cfg, data, source, checkpoint=lambda m: queue.put(("checkpoint", key, m)),
        on_progress=lambda info: queue.put(("progress", key, int(info["steps"]))),
        should_stop=stop.is_set)


def train_variant_selectors(cfg: Config, data: Archive, sources: list[SelectorSource], *,
                            processes: int = 1,
                            checkpoint: Callable[[str, SelectorModel], None] | None = None,
                            on_progress: Callable[[str, int], None] | None = None,
                            should_stop: Callable[[], bool] | None = None,
                            ) -> dict[str, SelectorModel]:
    """:func:`train_variant_selector` for each source, in up to ``processes`` worker processes
    at once (one training per core: each runs numba and torch on one thread); the models are
    the same whatever the count.

    ``checkpoint(key, model)`` and ``on_progress(key, steps)`` are called in this process;
    once ``should_stop()`` is true every training stops at its next step, checkpointed.
    """
    from queue import Empty

    from ucmesl_cli.parallel.executors import worker_manager, worker_pool

    models: dict[str, SelectorModel] = {}
    stop_now = should_stop or (lambda: False)
    if processes < 2 or len(sources) < 2:
        for source in sources:
            key = source.key
            models[key] = train_variant_selector(
                cfg, data, source,
                checkpoint=None if checkpoint is None else (lambda m, k=key: checkpoint(k, m)),
                on_progress=None if on_progress is None else (
                    lambda info, k=key: on_progress(k, int(info["steps"]))),
                should_stop=should_stop)
            if stop_now():
                break
        return models

    latest: dict[str, SelectorModel] = {}

    def handle(kind: str, key: str, value: Any) -> None:
        if kind == "progress":
            if on_progress is not None:
                on_progress(key, value)
        elif key not in latest or value.trained_steps >= latest[key].trained_steps:
            latest[key] = value
            if checkpoint is not None:
                checkpoint(key, value)

    # A manager's queue: a worker's put returns once the message is delivered, so a worker
    # never waits at its exit for the parent to read what it sent (a plain multiprocessing
    # queue's pipe fills with checkpoints).
    with worker_manager() as manager, \
            worker_pool(min(processes, len(sources))) as pool:
        queue, stop = manager.Queue(), manager.Event()
        pending = {pool.submit(_train_in_worker, cfg, data, s, queue, stop): s.key
                   for s in sources}
        try:
            while pending:
                if stop_now():
                    stop.set()
                try:
                    handle(*queue.get(timeout=0.2))
                except Empty:
                    pass
                for future in [f for f in pending if f.done()]:
                    models[pending.pop(future)] = future.result()
        except BaseException:
            # A failed training (or a second Ctrl-C) stops the others at their next step, so
            # the pool's shutdown does not wait for them to finish.
            stop.set()
            raise
        while True:  # what the workers sent before they returned
            try:
                handle(*queue.get_nowait())
            except Empty:
                break
    for key, model in models.items():  # a training checkpoints its end itself
        if key not in latest or latest[key].trained_steps < model.trained_steps:
            handle("checkpoint", key, model)
    return models


# ---------------------------------------------------------------------------- evaluation


def builders(variants: list[str], selectors: dict[str, SelectorModel]
             ) -> dict[str, GroupBuilder]:
    """Row builders of an :class:`EvaluationPlan`: spec and ``blank`` per variant."""
    def make(name: str) -> GroupBuilder:
        variant = VARIANTS[name]

        def build(ctx: GroupContext) -> tuple[ControllerSpec, dict[str, Any]]:
            return variant.build(ctx, selectors), {"blank": variant.blank}
        return build
    return {name: make(name) for name in variants}


def ablation_plan(cfg: Config, data: Archive, identity: dict[str, str], variants: list[str],
                  selectors: dict[str, SelectorModel], *, family: str, level: str,
                  episodes: int, seed_offset: int = 0) -> EvaluationPlan:
    """The evaluation plan of ``variants`` on one (family, level) group."""
    resolved = Resolved(methods=list(variants), missing={}, models={"archive": data},
                        identities={"archive": identity})
    return EvaluationPlan(cfg=cfg, resolved=resolved, families=[family], levels=[level],
                          episodes=episodes, seed_offset=seed_offset,
                          builders=builders(variants, selectors))


def ablation_meta(plan: EvaluationPlan, variants: list[str], complete: bool,
                  sources: dict[str, SelectorSource]) -> dict[str, Any]:
    """The results-file meta of an ablation (``variants`` planned, in table order)."""
    return {"methods": list(variants), "missing": {}, "models": plan.resolved.identities,
            "families": list(plan.families), "levels": list(plan.levels),
            "episodes": int(plan.episodes), "seed_offset": int(plan.seed_offset),
            "t_max": plan.t_max, "complete": bool(complete), "ttfv_censoring": TTFV_CENSORING,
            "reference": REFERENCE,
            "selectors": {k: {"origin": s.origin, "note": s.note} for k, s in sources.items()}}


def group_mismatch(meta: dict[str, Any], plan: EvaluationPlan) -> str | None:
    """How an earlier run's group (family, level, episodes, seed offset) differs from the
    plan's, or None if it is the same (its rows can then stand in this run's table)."""
    old = (meta.get("families"), meta.get("levels"), meta.get("episodes"),
           meta.get("seed_offset"))
    new = (plan.families, plan.levels, plan.episodes, plan.seed_offset)
    if old == new:
        return None

    def text(g: tuple) -> str:
        fams, levels, n, k = g
        return f"{'/'.join(fams or [])} at {'/'.join(levels or [])}, {n} seeds from offset {k}"
    return f"holds the ablation of {text(old)}, this run is {text(new)}"


def merge_rows(old: dict[str, np.ndarray], new: dict[str, np.ndarray], order: list[str]
               ) -> dict[str, np.ndarray]:
    """Rows of both, ordered by variant (``order``) and episode; ``new`` wins a variant."""
    if not len(old.get("method", ())):
        return new
    if not len(new.get("method", ())):
        return old
    keys = [k for k in new if k in old]
    fresh = set(new["method"].tolist())
    parts = []
    for name in order:
        src = new if name in fresh else old
        m = np.asarray(src["method"]) == name
        if m.any():
            parts.append({k: np.asarray(src[k])[m] for k in keys})
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


def summarize_ablation(rows: dict[str, np.ndarray], t_max: float, variants: list[str]
                       ) -> dict[str, Any]:
    """``results`` and ``comparisons`` (every variant against full UC-MESL: relative
    difference of means and a two-sided Mann-Whitney U test) of the rows, keyed by
    ``method`` as in evaluate (:func:`as_variants` renames for the JSON)."""
    summary = summarize_results(rows, t_max, variants, reference=REFERENCE)
    return {"results": summary["results"], "comparisons": summary["comparisons"]}


def as_variants(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary with ``variant`` (and its ``label``) in place of ``method``."""
    def rename(entry: dict[str, Any]) -> dict[str, Any]:
        entry = dict(entry)
        entry["variant"] = entry.pop("method")
        entry["label"] = LABELS.get(entry["variant"], entry["variant"])
        return entry
    return {k: [rename(e) for e in v] for k, v in summary.items()}


__all__ = ["LABELS", "REFERENCE", "SELECTOR_INPUTS", "VARIANTS", "SelectorSource", "Variant",
           "ablation_meta", "as_variants", "ablation_plan", "builders", "find_selectors", "merge_rows",
           "needed_selectors", "group_mismatch", "selector_problem", "summarize_ablation",
           "train_variant_selector", "train_variant_selectors", "with_reference"]
