"""Evaluation runs of Tables 1 and 2 (Sec. 7.6-7.7): every method on the same scenarios.

Seed scheme (common random numbers, documented in ``docs/results-format.md``): the group of
episodes of family ``f`` (index ``i`` in ``FAMILIES``) at level ``l`` (index ``j`` in
``DEGRADATION_LEVELS``) with ``--seed-offset K`` uses

* the scenario seeds ``eval_seed_base + K + e``, e = 0..n-1 (:meth:`ScenarioSet.for_level`,
  the evaluation range, disjoint from training and selector training): the same worlds at
  every level, so clean and degraded runs pair up;
* the episode seeds of :func:`make_chunks` under the group seed
  ``SeedSequence([run seed, i, j, K, EVALUATION])``, the same for every method.

So every method meets the same worlds and the same sensor, detector and estimator noise
draws per episode; a group's numbers do not depend on which other families, levels or methods
run beside it. Episodes last ``evaluation.t_max`` (T_max = 600 s except at smoke).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES, Config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments import statistics as st
from ucmesl_cli.experiments.methods import METHODS, GroupContext, Resolved
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.runner import (
    SKILL_TRACE_KEYS,
    MissionChunk,
    ScenarioSet,
    make_chunks,
    run_chunks,
)
from ucmesl_cli.parallel.executors import Executor
from ucmesl_cli.storage.results_file import EPISODE_KEYS, SWITCHING_KEYS

METRICS = ("victims", "ttfv", "hazard", "coverage", "collisions", "near_misses",
           "false_confirmations", "safety_overrides", "switches_per_min",
           "switch_cooccurrence")
"""Per-method summaries of the results (TTFV censored at T_max, see :func:`metric_values`;
``switch_cooccurrence`` over the episodes with a switch)."""
HIGHER_IS_BETTER = {"victims": True, "coverage": True, "ttfv": False, "hazard": False,
                    "collisions": False, "near_misses": False, "false_confirmations": False,
                    "safety_overrides": False}
"""Direction of the ranked metrics (switches per minute has none)."""
COMPARED = ("victims", "ttfv", "hazard", "collisions")
"""Metrics tested against the best single-policy baseline."""
TEST_NAME = "mann-whitney-u (two-sided)"
TRACE_KEYS = ("t", "true_pose", "est_pose", "g", "action", "h_local_hazard", "emergency_stop",
              "hazard_cap", "energy_saving", "confirmed", *SKILL_TRACE_KEYS)
"""Per-step trace entries kept with ``--trace`` (one row per control step; floats as
float32, integers as int16, flags as bool): the mission's, ``confirmed`` and the running
skill (``selectors/switching.py::skill_trace``; -1 / NaN / False for methods that do not
switch). ``docs/results-format.md`` lists them."""
SKILL_TRACE_SINCE = 3
"""The results format version whose traces first hold the running skill."""


def evaluation_config(cfg: Config) -> Config:
    """``cfg`` with the episode length of evaluation missions (``evaluation.t_max``)."""
    return dataclasses.replace(cfg, episode=dataclasses.replace(cfg.episode,
                                                                t_max=cfg.evaluation.t_max))


def group_seed(cfg: Config, family: str, level: str, offset: int) -> int:
    """The seed every method's chunks of one (family, level) group derive from."""
    idx = (FAMILIES.index(family), DEGRADATION_LEVELS.index(level), int(offset))
    return int(seeds.sequence(cfg.seed, seeds.EVALUATION, *idx).generate_state(1)[0])


GroupBuilder = Callable[[GroupContext], tuple[ControllerSpec, dict[str, Any]]]
"""A row of a plan: the controller of a group's episodes and further ``MissionChunk`` options
(e.g. ``blank``)."""


@dataclass
class EvaluationPlan:
    """Which methods run on which groups."""

    cfg: Config
    resolved: Resolved
    families: list[str]
    levels: list[str]
    episodes: int
    """Episodes (scenario seeds) per group."""
    seed_offset: int = 0
    trace: bool = False
    builders: dict[str, GroupBuilder] | None = None
    """Row name -> builder, in table order (None: ``resolved.methods`` from ``METHODS``)."""

    @property
    def methods(self) -> list[str]:
        return list(self.builders) if self.builders is not None else self.resolved.methods

    def build(self, name: str, ctx: GroupContext) -> tuple[ControllerSpec, dict[str, Any]]:
        """Controller spec and chunk options of row ``name`` for one group."""
        if self.builders is not None:
            return self.builders[name](ctx)
        return METHODS[name].build(ctx), {}

    @property
    def t_max(self) -> float:
        return float(self.cfg.evaluation.t_max)


@dataclass
class EvaluationRun:
    """Per-episode rows of the finished groups (row order: family, level, method, episode)."""

    rows: dict[str, np.ndarray]
    """``method``, ``family``, ``degradation`` (str arrays), ``seed``, ``episode``,
    ``episode_seed`` and every ``EPISODE_KEYS`` entry."""
    traces: list[dict[str, np.ndarray]] | None = None
    """One per row (``--trace``): ``TRACE_KEYS`` arrays of shape (steps, ...)."""
    complete: bool = True
    """Every planned group finished."""
    groups: list[tuple[str, str, str]] = field(default_factory=list)
    """Finished (method, family, level) groups."""


def _group_chunks(plan: EvaluationPlan, eval_cfg: Config, cfg_json: str
                  ) -> list[tuple[tuple[str, str, str], list[MissionChunk]]]:
    out = []
    for family in plan.families:
        for level in plan.levels:
            scen = ScenarioSet.for_level(eval_cfg, family, level, plan.episodes,
                                         offset=plan.seed_offset)
            stream = (FAMILIES.index(family), DEGRADATION_LEVELS.index(level), plan.seed_offset)
            gseed = group_seed(plan.cfg, family, level, plan.seed_offset)
            for method in plan.methods:
                ctx = GroupContext(cfg=eval_cfg, family=family, level=level, n=len(scen),
                                   stream=stream, models=plan.resolved.models)
                spec, options = plan.build(method, ctx)
                chunks = make_chunks(eval_cfg, scen, spec, seed=gseed, stream=seeds.EVALUATION,
                                     cfg_json=cfg_json, record=plan.trace, **options)
                out.append(((method, family, level), chunks))
    return out


def _compact(x: np.ndarray) -> np.ndarray:
    if x.dtype == bool:
        return x
    if np.issubdtype(x.dtype, np.integer):
        return x.astype(np.int16)
    return x.astype(np.float32)


def _trace_rows(trace: dict[str, np.ndarray], steps: np.ndarray) -> list[dict[str, np.ndarray]]:
    rows = []
    for b, n in enumerate(steps):
        t = int(min(max(n, 1), len(trace["t"])))
        rows.append({k: _compact(trace[k][:t, b]) for k in TRACE_KEYS if k in trace})
    return rows


Block = tuple[dict[str, np.ndarray], list[dict[str, np.ndarray]] | None]
"""The rows of one chunk's episodes (columns of ``EvaluationRun.rows``) and their traces."""
STRING_KEYS = ("method", "family", "degradation")
INT_KEYS = ("seed", "episode", "episode_seed")


def _row_keys() -> tuple[str, ...]:
    return (*STRING_KEYS, *INT_KEYS, *EPISODE_KEYS, *SWITCHING_KEYS)


def _chunk_block(group: tuple[str, str, str], chunk: MissionChunk, first: int,
                 result: dict[str, Any], trace: bool) -> Block:
    method, family, level = group
    n = len(chunk.scenarios)
    rows: dict[str, np.ndarray] = {
        "method": np.array([method] * n, dtype=object),
        "family": np.array([family] * n, dtype=object),
        "degradation": np.array([level] * n, dtype=object),
        "seed": np.asarray(chunk.scenarios.seeds, dtype=np.int64),
        "episode": np.arange(first, first + n, dtype=np.int64),
        "episode_seed": chunk.episode_seeds.view(np.int64).astype(np.int64)}
    for key in (*EPISODE_KEYS, *SWITCHING_KEYS):
        rows[key] = np.asarray(result[key], dtype=np.float64)
    traces = _trace_rows(result["trace"], np.asarray(result["steps"])) if trace else None
    return rows, traces


def _previous_block(index: dict[tuple[str, str, str, int], int], previous: EvaluationRun,
                    group: tuple[str, str, str], chunk: MissionChunk, first: int,
                    trace: bool) -> Block | None:
    """The rows of an earlier run for exactly this chunk's episodes, or None."""
    n = len(chunk.scenarios)
    at = [index.get((*group, e)) for e in range(first, first + n)]
    if any(i is None for i in at):
        return None
    rows = {k: np.asarray(v)[at] for k, v in previous.rows.items() if k in _row_keys()}
    same = (np.array_equal(rows["seed"], np.asarray(chunk.scenarios.seeds, dtype=np.int64))
            and np.array_equal(rows["episode_seed"], chunk.episode_seeds.view(np.int64)))
    if not same or (trace and previous.traces is None):
        return None
    return rows, [previous.traces[i] for i in at] if trace else None


def _assemble(blocks: dict[tuple[int, int], Block], groups: list, trace: bool,
              complete: bool) -> EvaluationRun:
    order = sorted(blocks)
    keys = _row_keys()
    if order:
        rows = {k: np.concatenate([blocks[o][0][k] for o in order]) for k in keys}
    else:
        rows = {k: (np.zeros(0, dtype=object) if k in STRING_KEYS else
                    np.zeros(0, dtype=np.int64) if k in INT_KEYS else np.zeros(0))
                for k in keys}
    for k in STRING_KEYS:
        rows[k] = np.asarray(rows[k], dtype=object)
    traces = [t for o in order for t in blocks[o][1]] if trace else None
    finished = [name for g, (name, chunks) in enumerate(groups)
                if all((g, k) in blocks for k in range(len(chunks)))]
    return EvaluationRun(rows=rows, traces=traces, complete=complete, groups=finished)


def run_evaluation(plan: EvaluationPlan, executor: Executor, *,
                   progress: Callable[[int], None] | None = None,
                   should_stop: Callable[[], bool] | None = None,
                   previous: EvaluationRun | None = None,
                   checkpoint: Callable[[EvaluationRun], None] | None = None) -> EvaluationRun:
    """Run every (method, family, level) group of ``plan``.

    Chunks run in waves of ``executor.workers``; ``progress(episodes_done)`` after each
    wave, and ``checkpoint(run)`` with the rows of every chunk finished so far (``complete``
    False). When ``should_stop()`` turns true, the run ends after the current wave.

    ``previous`` is an earlier, unfinished run of the same plan (e.g. read back from its
    checkpoint): every chunk whose episodes it holds, with the same scenario and episode
    seeds, is taken from it instead of run again. Episodes draw from streams of their own,
    so the rows are the same as an uninterrupted run's, in the same order.

    Returns:
        The rows of every finished chunk, in plan order (family, level, method, episode);
        ``groups`` lists the groups whose chunks all finished.
    """
    eval_cfg = evaluation_config(plan.cfg)
    cfg_json = eval_cfg.to_json()
    groups = _group_chunks(plan, eval_cfg, cfg_json)
    index: dict[tuple[str, str, str, int], int] = {}
    if previous is not None and len(previous.rows.get("method", ())):
        r = previous.rows
        index = {(str(m), str(f), str(d), int(e)): i for i, (m, f, d, e) in enumerate(zip(
            r["method"], r["family"], r["degradation"], r["episode"], strict=True))}
    blocks: dict[tuple[int, int], Block] = {}
    flat = []
    done = 0
    for g, (name, chunks) in enumerate(groups):
        first = 0
        for k, chunk in enumerate(chunks):
            block = (_previous_block(index, previous, name, chunk, first, plan.trace)
                     if index else None)
            if block is None:
                flat.append((g, k, chunk, first))
            else:
                blocks[(g, k)] = block
                done += len(chunk.scenarios)
            first += len(chunk.scenarios)
    if progress is not None and done:
        progress(done)
    wave = max(1, executor.workers)
    stopped = False
    for start in range(0, len(flat), wave):
        if should_stop is not None and should_stop():
            stopped = True
            break
        part = flat[start: start + wave]
        out = run_chunks(executor, [c for _, _, c, _ in part])
        for (g, k, c, first), r in zip(part, out, strict=True):
            blocks[(g, k)] = _chunk_block(groups[g][0], c, first, r, plan.trace)
        done += sum(len(c.scenarios) for _, _, c, _ in part)
        if progress is not None:
            progress(done)
        if checkpoint is not None and start + wave < len(flat):
            checkpoint(_assemble(blocks, groups, plan.trace, complete=False))
    total = sum(len(chunks) for _, chunks in groups)
    return _assemble(blocks, groups, plan.trace, complete=not stopped and len(blocks) == total)


def previous_run(rows: dict[str, np.ndarray], traces: list[dict[str, np.ndarray]] | None
                 ) -> EvaluationRun:
    """An earlier run as read back from its results file, for ``run_evaluation(previous=)``."""
    return EvaluationRun(rows=rows, traces=traces, complete=False)


def resume_problem(meta: dict[str, Any], config_json: str, has_traces: bool,
                   plan: EvaluationPlan, new_meta: dict[str, Any], *,
                   trace_keys: set[str] | None = None) -> str | None:
    """Why a results file with ``meta`` cannot be continued by ``plan`` (None: it can): it
    must come from the same config, models, methods, groups, seeds and ``--trace``, and its
    traces (``trace_keys``, when it has any) must hold every ``TRACE_KEYS`` entry."""
    if config_json != plan.cfg.to_json():
        return "it was made with another config"
    if has_traces != plan.trace:
        return "it was made with" + ("out" if plan.trace else "") + " --trace"
    if has_traces and trace_keys is not None and not set(TRACE_KEYS) <= set(trace_keys):
        return ("its traces lack the running skill (written before results format version "
                f"{SKILL_TRACE_SINCE})")
    for key in ("methods", "missing", "models", "families", "levels", "episodes",
                "seed_offset", "t_max"):
        if meta.get(key) != new_meta.get(key):
            return f"it holds another evaluation ({key} differ)"
    return None


# ------------------------------------------------------------------------------- summaries


def metric_values(rows: dict[str, np.ndarray], mask: np.ndarray, metric: str,
                  t_max: float) -> np.ndarray:
    """Per-episode values of ``metric`` for the rows in ``mask``.

    TTFV is censored at ``t_max``: an episode without a confirmed victim counts as T_max.
    An optional column (``SWITCHING_KEYS``) the rows lack reads as NaN.
    """
    if metric not in rows and metric in SWITCHING_KEYS:
        return np.full(int(np.count_nonzero(mask)), np.nan)
    values = np.asarray(rows[metric], dtype=np.float64)[mask]
    return st.censored_ttfv(values, t_max) if metric == "ttfv" else values


def pooled_cooccurrence(rows: dict[str, np.ndarray], mask: np.ndarray) -> float:
    """Sec. 7.9 over all switches of the rows in ``mask``: co-occurring switches / switches
    (NaN without a switch, or for rows of a file without the switching columns)."""
    if "switches" not in rows or "switch_cooccurrence" not in rows:
        return float("nan")
    n = np.asarray(rows["switches"], dtype=np.float64)[mask]
    f = np.asarray(rows["switch_cooccurrence"], dtype=np.float64)[mask]
    ok = np.isfinite(n) & np.isfinite(f) & (n > 0)
    total = float(n[ok].sum())
    return float((n[ok] * f[ok]).sum() / total) if total > 0 else float("nan")


def _mask(rows: dict[str, np.ndarray], **where: str) -> np.ndarray:
    m = np.ones(len(rows["method"]), dtype=bool)
    for key, value in where.items():
        if value != "all":
            m &= rows[key] == value
    return m


def _present(rows: dict[str, np.ndarray], key: str, order: list[str] | tuple[str, ...]
             ) -> list[str]:
    seen = set(rows[key].tolist())
    return [v for v in order if v in seen]


def summarize_results(rows: dict[str, np.ndarray], t_max: float,
                      methods: list[str] | None = None, *,
                      reference: str | None = None) -> dict[str, Any]:
    """``results``, ``robustness`` and ``comparisons`` of the per-episode rows.

    * ``results``: one entry per (method, family, level): ``n``, each of ``METRICS`` as
      ``{mean, std, ci}``, and ``found_fraction`` (episodes with a confirmed victim) beside
      the censored TTFV;
    * ``robustness``: Table 2's Delta of victims per (method, family, level != none), when
      ``none`` ran;
    * ``comparisons``: every method against the best single-policy baseline of its
      (family, level), and over all families pooled (family ``"all"``), on ``COMPARED``;
      against the row ``reference`` instead when one is named (the ablation table).

    ``results`` entries also hold ``switching`` (the method switches skills) and
    ``switch_cooccurrence_pooled``, the Sec. 7.9 fraction over all switches of the group
    (:func:`pooled_cooccurrence`).
    """
    methods = _present(rows, "method", methods or list(METHODS))
    families = _present(rows, "family", FAMILIES)
    levels = _present(rows, "degradation", DEGRADATION_LEVELS)
    results = []
    for family in families:
        for level in levels:
            for method in methods:
                m = _mask(rows, method=method, family=family, degradation=level)
                if not m.any():
                    continue
                entry: dict[str, Any] = {"method": method, "family": family,
                                         "degradation": level, "n": int(m.sum())}
                for metric in METRICS:
                    entry[metric] = st.summarize(
                        metric_values(rows, m, metric, t_max)).to_dict()
                entry["found_fraction"] = float(np.mean(np.isfinite(rows["ttfv"][m])))
                entry["switching"] = bool("switches" in rows
                                          and np.isfinite(rows["switches"][m]).any())
                entry["switch_cooccurrence_pooled"] = pooled_cooccurrence(rows, m)
                results.append(entry)
    robustness = []
    if "none" in levels:
        for family in families:
            for level in (lv for lv in levels if lv != "none"):
                for method in methods:
                    clean = _paired(rows, method, family, "none")
                    degraded = _paired(rows, method, family, level)
                    if clean is None or degraded is None:
                        continue
                    common = sorted(set(clean) & set(degraded))
                    d = st.degradation_delta([clean[s] for s in common],
                                             [degraded[s] for s in common])
                    robustness.append({"method": method, "family": family,
                                       "degradation": level, **d})
    comparisons = []
    for level in levels:
        for family in [*families, "all"] if len(families) > 1 else families:
            comparisons += _comparisons(rows, methods, family, level, t_max, reference)
    return {"results": results, "robustness": robustness, "comparisons": comparisons}


def _paired(rows: dict[str, np.ndarray], method: str, family: str, level: str
            ) -> dict[int, float] | None:
    m = _mask(rows, method=method, family=family, degradation=level)
    if not m.any():
        return None
    return dict(zip(rows["seed"][m].tolist(), rows["victims"][m].tolist(), strict=True))


def _comparisons(rows: dict[str, np.ndarray], methods: list[str], family: str, level: str,
                 t_max: float, reference: str | None = None) -> list[dict[str, Any]]:
    masks = {m: _mask(rows, method=m, family=family, degradation=level) for m in methods}
    masks = {m: k for m, k in masks.items() if k.any()}
    if reference is not None:
        if reference not in masks:
            return []
    else:
        baselines = [m for m in masks if m in METHODS and METHODS[m].single_policy]
        if not baselines:
            return []
        means = [float(np.mean(rows["victims"][masks[b]])) for b in baselines]
        reference = baselines[int(np.argmax(means))]  # the first listed wins a tie
    out = []
    for method, mask in masks.items():
        if method == reference:
            continue
        for metric in COMPARED:
            c = st.compare(metric_values(rows, mask, metric, t_max),
                           metric_values(rows, masks[reference], metric, t_max))
            out.append({"method": method, "reference": reference, "family": family,
                        "degradation": level, "metric": metric, "test": TEST_NAME, **c})
    return out


def check_selection(values: list[str], choices: tuple[str, ...], what: str) -> list[str]:
    """``values`` if every one is in ``choices`` (duplicates dropped), else a one-line error."""
    for v in values:
        if v not in choices:
            raise UcmeslError(f"unknown {what} {v!r}; choose from {', '.join(choices)}")
    if not values:
        raise UcmeslError(f"no {what} given")
    return list(dict.fromkeys(values))


TTFV_CENSORING = "an episode without a confirmed victim counts as TTFV = t_max"


def results_meta(plan: EvaluationPlan, run: EvaluationRun) -> dict[str, Any]:
    """The ``meta`` of a results file (see ``ResultsData.meta``)."""
    return {"methods": list(plan.methods), "missing": dict(plan.resolved.missing),
            "models": plan.resolved.identities, "families": list(plan.families),
            "levels": list(plan.levels), "episodes": int(plan.episodes),
            "seed_offset": int(plan.seed_offset), "t_max": plan.t_max,
            "complete": bool(run.complete), "ttfv_censoring": TTFV_CENSORING}


def report(meta: dict[str, Any], summary: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object of an evaluation from its results meta and summary."""
    return {**summary, "missing": [{"method": m, "reason": r}
                                   for m, r in meta["missing"].items()],
            "methods": meta["methods"], "families": meta["families"], "levels": meta["levels"],
            "episodes": meta["episodes"], "seed_offset": meta["seed_offset"],
            "t_max": meta["t_max"], "models": meta["models"], "complete": meta["complete"],
            "ttfv_censoring": meta["ttfv_censoring"], "test": TEST_NAME}
