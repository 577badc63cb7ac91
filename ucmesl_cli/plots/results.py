"""Figures of evaluation results: metrics against degradation (Sec. 7.6-7.7), Table 3's
ablation, and training histories of the selector and the PPO/SAC baselines.

Every interval is the 95% percentile bootstrap interval of the mean
(:func:`ucmesl_cli.experiments.statistics.summarize`), TTFV censored at T_max as in the
tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES
from ucmesl_cli.experiments import statistics as st
from ucmesl_cli.experiments.evaluate import metric_values
from ucmesl_cli.experiments.methods import METHODS
from ucmesl_cli.experiments.paper_values import TABLE3
from ucmesl_cli.plots import DPI, save_figure
from ucmesl_cli.storage.results_file import ResultsData

METRIC_LABELS = {"victims": "victims confirmed ↑", "ttfv": "TTFV [s] ↓ (censored at T_max)",
                 "coverage": "coverage ↑", "hazard": "hazard ↓", "collisions": "collisions ↓"}
RESULT_METRICS = ("victims", "ttfv", "coverage")
ABLATION_METRICS = ("victims", "ttfv", "hazard", "collisions")


def _present(values: np.ndarray, order: Sequence[str]) -> list[str]:
    seen = set(values.tolist())
    return [v for v in order if v in seen] + sorted(seen - set(order))


def group_summaries(data: ResultsData, metric: str) -> dict[tuple[str, str, str], st.Summary]:
    """(method, family, level) -> Summary of ``metric`` over the group's episodes."""
    rows, t_max = data.rows, float(data.meta["t_max"])
    out = {}
    for method in _present(rows["method"], list(METHODS)):
        for family in _present(rows["family"], FAMILIES):
            for level in _present(rows["degradation"], DEGRADATION_LEVELS):
                m = ((rows["method"] == method) & (rows["family"] == family)
                     & (rows["degradation"] == level))
                if m.any():
                    out[(method, family, level)] = st.summarize(
                        metric_values(rows, m, metric, t_max))
    return out


def _label(method: str, labels: dict[str, str] | None = None) -> str:
    if labels and method in labels:
        return labels[method]
    return METHODS[method].label if method in METHODS else method


def render_results(data: ResultsData, path: str | Path, *, dpi: int = DPI,
                   metrics: Sequence[str] = RESULT_METRICS) -> Path:
    """One panel per (metric, family): each method's mean against the degradation level,
    with its 95% bootstrap band (a whisker where only one level ran)."""
    rows = data.rows
    if not len(rows["method"]):
        raise ValueError("the results file holds no episodes")
    families = _present(rows["family"], FAMILIES)
    levels = _present(rows["degradation"], DEGRADATION_LEVELS)
    methods = _present(rows["method"], list(METHODS))
    fig = Figure(figsize=(4.2 * len(families) + 1.5, 3.1 * len(metrics) + 0.6),
                 constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = np.atleast_2d(fig.subplots(len(metrics), len(families), squeeze=False))
    x = np.arange(len(levels), dtype=float)
    for r, metric in enumerate(metrics):
        summaries = group_summaries(data, metric)
        for c, family in enumerate(families):
            ax = axs[r, c]
            for k, method in enumerate(methods):
                pts = [(i, summaries[(method, family, lv)]) for i, lv in enumerate(levels)
                       if (method, family, lv) in summaries]
                if not pts:
                    continue
                xi = x[[i for i, _ in pts]] + (k - (len(methods) - 1) / 2) * 0.04
                mean = np.array([s.mean for _, s in pts])
                lo = np.array([s.ci[0] for _, s in pts])
                hi = np.array([s.ci[1] for _, s in pts])
                colour = f"C{k % 10}"
                ax.plot(xi, mean, marker="o", ms=4, color=colour, label=_label(method))
                if len(pts) > 1:
                    ax.fill_between(xi, lo, hi, color=colour, alpha=0.15, lw=0)
                else:
                    ax.errorbar(xi, mean, yerr=[mean - lo, hi - mean], color=colour,
                                capsize=3, lw=1, fmt="none")
            ax.set_xticks(x, levels)
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(family.capitalize(), fontsize=11)
            if r == len(metrics) - 1:
                ax.set_xlabel("sensing degradation")
            if c == 0:
                ax.set_ylabel(METRIC_LABELS.get(metric, metric))
    handles, labels = axs[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=9)
    n = len(rows["method"])
    fig.suptitle(f"{n} episodes: mean and 95% bootstrap band per method", fontsize=12)
    return save_figure(fig, path, dpi=dpi)


def render_ablation(data: ResultsData, path: str | Path, *, dpi: int = DPI,
                    labels: dict[str, str] | None = None) -> Path:
    """Table 3 as bars: each variant's mean with its 95% bootstrap interval, per metric, and
    the paper's value as a black tick (pooled over the families and levels present)."""
    rows, t_max = data.rows, float(data.meta["t_max"])
    variants = list(dict.fromkeys(rows["method"].tolist()))
    if not variants:
        raise ValueError("the ablation file holds no episodes")
    fig = Figure(figsize=(4.0 * len(ABLATION_METRICS), 0.45 * len(variants) + 2.2),
                 constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = fig.subplots(1, len(ABLATION_METRICS), sharey=True)
    y = np.arange(len(variants))
    for ax, metric in zip(axs, ABLATION_METRICS, strict=True):
        s = [st.summarize(metric_values(rows, rows["method"] == v, metric, t_max))
             for v in variants]
        mean = np.array([x.mean for x in s])
        err = np.array([[x.mean - x.ci[0], x.ci[1] - x.mean] for x in s]).T
        ax.barh(y, mean, xerr=np.nan_to_num(err), color=[f"C{i % 10}" for i in y],
                alpha=0.8, capsize=3)
        paper = [TABLE3.get(v, {}).get(metric, (np.nan, np.nan))[0] for v in variants]
        ax.scatter(paper, y, marker="|", s=250, color="black", zorder=3,
                   label="paper (Table 3)")
        ax.set_xlabel(METRIC_LABELS.get(metric, metric))
        ax.grid(axis="x", alpha=0.3)
    axs[0].set_yticks(y, [_label(v, labels) for v in variants])
    axs[0].invert_yaxis()
    axs[-1].legend(fontsize=8, loc="lower right")
    fams = ", ".join(sorted(set(rows["family"].tolist())))
    levels = ", ".join(sorted(set(rows["degradation"].tolist())))
    fig.suptitle(f"Ablation ({fams}; degradation {levels}): mean and 95% bootstrap CI",
                 fontsize=12)
    return save_figure(fig, path, dpi=dpi)


TRAINING_PANELS = (("mean_reward", "mean episode reward"),
                   ("mean_victims", "mean victims per episode"))


def render_training(runs: Sequence[tuple[str, dict[str, np.ndarray]]], path: str | Path, *,
                    dpi: int = DPI) -> Path:
    """Training histories: mean reward and mean victims against training steps, one line per
    run (the selector's per-rollout history, PPO/SAC's per-checkpoint history).

    Each history maps column -> (R,) array with ``steps`` (a selector's decisions, rewarded
    per decision) or ``timesteps`` (an RL baseline's control steps, rewarded per step) and the
    panels' columns. The two kinds count different steps and rewards of different scales, so
    each kind present gets a row of its own; a run without rows is listed in the first row's
    legend as empty.
    """
    if not runs:
        raise ValueError("render_training needs at least one history")
    kinds = [("steps", "selector decisions"), ("timesteps", "environment steps")]
    rows = [k for k in kinds if any(k[0] in h for _, h in runs)] or kinds[:1]
    fig = Figure(figsize=(12, 4.2 * len(rows)), constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = np.asarray(fig.subplots(len(rows), len(TRAINING_PANELS))).reshape(len(rows), -1)
    for k, (label, h) in enumerate(runs):
        row = next((i for i, (key, _) in enumerate(rows) if key in h), 0)
        steps = np.asarray(h.get(rows[row][0], []), dtype=np.float64)
        for ax, (key, _) in zip(axs[row], TRAINING_PANELS, strict=True):
            y = np.asarray(h.get(key, []), dtype=np.float64)
            n = min(len(steps), len(y))
            name = label if n else f"{label} (no rows)"
            ax.plot(steps[:n], y[:n], marker="o" if n < 30 else None, ms=3,
                    color=f"C{k % 10}", label=name)
    for r, (_, unit) in enumerate(rows):
        for ax, (_, title) in zip(axs[r], TRAINING_PANELS, strict=True):
            ax.set_xlabel(unit)
            ax.set_ylabel(title)
            ax.grid(alpha=0.3)
        axs[r, 0].legend(fontsize=8)
    fig.suptitle("training history", fontsize=12)
    return save_figure(fig, path, dpi=dpi)
