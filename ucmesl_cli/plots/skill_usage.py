"""Figure 1 (Sec. 7.9): skill usage and mission-state signals over one switching episode.

Top: stacked area of the share of time spent in each behaviour region of the archive (over
a sliding window); the regions are those the paper names, on the running skill's normalised
descriptor (rho, eta): frontier exploration (eta > 0.60, rho < 0.35), confirmation and
approach (eta < 0.40, rho < 0.35), other / mixed (``selectors/switching.py::REGIONS``); steps
where Rule 1 overrides (h_t >= h_crit) count as the safety region. Middle: v_t^max and
H_global. Bottom: h_t with h_crit dotted and the Rule 1 steps shaded. For the rule selector
a last panel shows the rule that chose the running skill. Victim confirmations are vertical
lines in every panel.

The trace comes from a live episode (:meth:`SwitchingController.trace`, ``render
skill-usage``) or from a results file of ``evaluate --trace`` (:func:`results_episode`,
``plot skill-usage``); both are drawn by :func:`render_skill_usage`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.mission.runner import SKILL_TRACE_KEYS
from ucmesl_cli.plots import DPI, save_figure
from ucmesl_cli.selectors.rule import RULE_NAMES, RULES
from ucmesl_cli.selectors.switching import REGIONS as REGION_NAMES
from ucmesl_cli.selectors.switching import behaviour_region

REGIONS = ((f"{REGION_NAMES[0]} (high η, low ρ)", "tab:blue"),
           (f"{REGION_NAMES[1]} (low η, low ρ)", "tab:green"),
           (REGION_NAMES[2], "orange"),
           ("safety (Rule 1 override)", "tab:red"))
SAFETY = 3
"""Index of the safety region in ``REGIONS``."""


def behaviour_regions(descriptor: np.ndarray, hazard: np.ndarray, h_crit: float
                      ) -> np.ndarray:
    """(T,) region index (``REGIONS``) of each step from the running skill's (T, 3)
    normalised descriptor and h_t."""
    region = behaviour_region(descriptor)
    region[np.asarray(hazard) >= h_crit] = SAFETY
    return region


def region_shares(region: np.ndarray, window: int) -> np.ndarray:
    """(4, T) share of the steps in each region over a centred window of ``window`` steps
    (at most T: a longer window is the whole episode's share)."""
    onehot = np.stack([region == k for k in range(len(REGIONS))]).astype(np.float64)
    kernel = np.ones(max(1, min(int(window), len(region))))
    counts = np.stack([np.convolve(row, kernel, mode="same") for row in onehot])
    return counts / np.maximum(counts.sum(axis=0, keepdims=True), 1e-12)


def render_skill_usage(trace: dict[str, np.ndarray], path: str | Path, *, h_crit: float,
                       confirmations: Sequence[float] = (), b: int = 0, window_s: float = 20.0,
                       title: str = "", dpi: int = DPI) -> Path:
    """Figure 1 for robot ``b`` of a :meth:`SwitchingController.trace`.

    Args:
        trace: ``t`` (T,) or (T, B), ``active``, ``descriptor`` (T, B, 3), ``hazard``,
            ``victim_max``, ``h_global``, ``switched`` (T, B); optionally ``rule1`` (the
            Rule 1 steps; default h_t >= h_crit) and ``fired_rule`` (the rule that chose
            the running skill, 1-6; drawn in a last panel when present).
        path: output figure.
        h_crit: the Rule 1 threshold (``cfg.selector.h_crit``).
        confirmations: mission times in s of the robot's victim confirmations.
        window_s: width of the sliding window of the top panel in s.
    """
    active = np.asarray(trace["active"])[:, b].astype(bool)
    t = np.asarray(trace["t"], dtype=np.float64)
    t = (t[:, b] if t.ndim == 2 else t)[active]
    if len(t) < 2:
        raise UcmeslError("the trace has fewer than two active steps")
    desc = np.asarray(trace["descriptor"])[active, b]
    hazard = np.asarray(trace["hazard"])[active, b]
    rule1 = (np.asarray(trace["rule1"])[active, b].astype(bool) if "rule1" in trace
             else hazard >= h_crit)
    region = behaviour_region(desc)
    region[rule1] = SAFETY
    dt = float(np.median(np.diff(t)))
    shares = region_shares(region, int(round(window_s / dt)))
    switches = t[np.asarray(trace["switched"])[active, b].astype(bool)]
    fired = None
    if "fired_rule" in trace:
        fired = np.asarray(trace["fired_rule"])[active, b]
        if not (fired >= 1).any():
            fired = None

    fig = Figure(figsize=(12, 9.5 if fired is not None else 8), constrained_layout=True)
    FigureCanvasAgg(fig)
    ratios = [2, 1, 1, 0.7] if fired is not None else [2, 1, 1]
    axes = fig.subplots(len(ratios), 1, sharex=True, height_ratios=ratios)
    top, mid, bot = axes[:3]
    top.stackplot(t, shares, colors=[c for _, c in REGIONS], labels=[n for n, _ in REGIONS],
                  alpha=0.85)
    top.set_ylim(0, 1)
    top.set_ylabel(f"time share ({window_s:g} s window)")
    top.legend(loc="upper right", fontsize=8, ncol=2)
    for x in switches:
        top.axvline(x, color="white", lw=0.5, alpha=0.6)
    mid.plot(t, np.asarray(trace["victim_max"])[active, b], color="purple",
             label=r"$v_t^{max}$")
    mid.plot(t, np.asarray(trace["h_global"])[active, b], color="teal", ls="--",
             label=r"$\bar H_{global}$")
    mid.set_ylim(-0.02, 1.02)
    mid.legend(loc="upper right", fontsize=8)
    bot.plot(t, hazard, color="tab:red", label=r"$h_t$")
    bot.axhline(h_crit, color="black", ls=":", label=rf"$h_{{crit}}$ = {h_crit:g}")
    bot.fill_between(t, 0, 1, where=rule1, color="tab:red", alpha=0.15, lw=0,
                     label=f"Rule 1 override ({int(rule1.sum())} steps)")
    bot.set_ylim(-0.02, 1.02)
    bot.legend(loc="upper right", fontsize=8)
    if fired is not None:
        low = axes[3]
        low.step(t, fired, where="post", color="black", lw=1.2, label="rule that chose the skill")
        low.set_yticks(list(RULES))
        low.set_yticklabels([f"{r} {RULE_NAMES[r]}" for r in RULES], fontsize=7)
        low.set_ylim(6.5, 0.5)
        low.set_ylabel("rule")
    axes[-1].set_xlabel("mission time [s]")
    for ax in axes:
        for i, c in enumerate(confirmations):
            ax.axvline(c, color="black", lw=1.2, label="victim confirmed"
                       if (ax is mid and i == 0) else None)
    if len(confirmations):
        mid.legend(loc="upper right", fontsize=8)
    minutes = (t[-1] - t[0] + dt) / 60.0
    fig.suptitle(f"{title + ': ' if title else ''}{len(switches)} switches "
                 f"({len(switches) / minutes:.1f}/min), {len(confirmations)} confirmation(s)",
                 fontsize=12)
    return save_figure(fig, path, dpi=dpi)


# --- Figure 1 from a results file -----------------------------------------------------------


def stored_trace(stored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One episode's trace of a results file (``evaluate --trace``, (S, ...) arrays) in the
    layout :func:`render_skill_usage` draws: (S, 1) arrays, every step active."""
    g = np.asarray(stored["g"], dtype=np.float64)
    n = len(g)
    out: dict[str, np.ndarray] = {
        "t": np.asarray(stored["t"], dtype=np.float64).reshape(n, 1),
        "active": np.ones((n, 1), dtype=bool),
        "descriptor": np.asarray(stored["descriptor"], dtype=np.float64).reshape(n, 1, 3),
        "switched": np.asarray(stored["switched"], dtype=bool).reshape(n, 1),
        "rule1": np.asarray(stored["rule1"], dtype=bool).reshape(n, 1),
        "skill": np.asarray(stored["elite"], dtype=np.int64).reshape(n, 1),
        "cell": np.asarray(stored["cell"], dtype=np.int64).reshape(n, 1, 3)}
    for name in ("hazard", "victim_max", "h_global"):
        out[name] = g[:, G_INDEX[name]].reshape(n, 1)
    rule = np.asarray(stored["rule"], dtype=np.int64)
    if (rule >= 1).any():
        out["fired_rule"] = rule.reshape(n, 1)
    return out


def results_episode(data: Any, path: Path, *, method: str, episode: int,
                    family: str | None = None, level: str | None = None
                    ) -> tuple[dict[str, np.ndarray], list[float], str]:
    """Pick one episode of a results file for Figure 1.

    Args:
        data: :class:`~ucmesl_cli.storage.results_file.ResultsData` (read from ``path``).
        path: the file, for messages.
        method: a switching method of the file (``rule``, ``learned``, an ablation variant).
        episode: index of the episode in its (method, family, level) group.
        family, level: the group (default: the file's only, first family; level ``low`` if it
            ran, else the first).

    Returns:
        The trace (:func:`stored_trace`), the confirmation times in s and a title. Every
        unusable request (no traces, traces without the running skill, an unknown method,
        family or level, an episode out of range, a method that does not switch) is a
        one-line UcmeslError.
    """
    rows = data.rows
    if data.traces is None:
        raise UcmeslError(f"{path} holds no per-step traces; run `ucmesl evaluate --trace`")
    have = set(data.traces[0]) if data.traces else set()
    if not {"t", "g", "confirmed", *SKILL_TRACE_KEYS} <= have:
        version = data.header.get("format_version", "?")
        raise UcmeslError(f"{path}: its traces (results format version {version}) lack the "
                          "running skill; run `ucmesl evaluate --trace` again to record it")
    methods = list(dict.fromkeys(rows["method"].tolist()))
    if method not in methods:
        raise UcmeslError(f"{path} holds no method {method!r}; it holds {', '.join(methods)}")
    families = list(dict.fromkeys(rows["family"][rows["method"] == method].tolist()))
    family = families[0] if family is None else family
    if family not in families:
        raise UcmeslError(f"{path} holds no {method} episodes of family {family!r}; it holds "
                          f"{', '.join(families)}")
    at = (rows["method"] == method) & (rows["family"] == family)
    levels = list(dict.fromkeys(rows["degradation"][at].tolist()))
    level = ("low" if "low" in levels else levels[0]) if level is None else level
    if level not in levels:
        raise UcmeslError(f"{path} holds no {method} episodes of {family} at degradation "
                          f"{level!r}; it holds {', '.join(levels)}")
    group = np.flatnonzero(at & (rows["degradation"] == level))
    match = group[np.asarray(rows["episode"])[group] == episode]
    if episode < 0 or len(match) == 0:
        raise UcmeslError(f"--episode {episode} is out of range: {path} holds episodes "
                          f"0..{len(group) - 1} of {method}, {family}, {level}")
    i = int(match[0])
    stored = data.traces[i]
    if not (np.asarray(stored["elite"]) >= 0).any():
        raise UcmeslError(f"{method} does not switch skills (its trace has no running "
                          "elite); choose a switching method such as rule or learned")
    trace = stored_trace(stored)
    t = trace["t"][:, 0]
    confirmations = t[np.asarray(stored["confirmed"], dtype=bool)].tolist()
    title = (f"{family} seed {int(rows['seed'][i])}, {level}, {method} "
             f"(episode {episode} of {path.name})")
    return trace, confirmations, title


__all__ = ["REGIONS", "behaviour_regions", "region_shares", "render_skill_usage",
           "results_episode", "stored_trace"]
