"""Figure 1 (Sec. 7.9): skill usage and mission-state signals over one switching episode.

Top: stacked area of the share of time spent in each behaviour region of the archive (over
a sliding window); the regions are those the paper names, on the running skill's normalised
descriptor (rho, eta): frontier exploration (eta > 0.60, rho < 0.35), confirmation and
approach (eta < 0.40, rho < 0.35), other / mixed; steps where Rule 1 overrides (h_t >= h_crit)
count as the safety region. Middle: v_t^max and H_global. Bottom: h_t with h_crit dotted and
the Rule 1 steps shaded. Victim confirmations are vertical lines in every panel.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.plots import DPI, save_figure

REGIONS = (("frontier exploration (high η, low ρ)", "tab:blue"),
           ("confirmation / approach (low η, low ρ)", "tab:green"),
           ("other / mixed", "orange"),
           ("safety (Rule 1 override)", "tab:red"))


def behaviour_regions(descriptor: np.ndarray, hazard: np.ndarray, h_crit: float
                      ) -> np.ndarray:
    """(T,) region index (``REGIONS``) of each step from the running skill's (T, 3)
    normalised descriptor and h_t."""
    rho, eta = descriptor[:, 0], descriptor[:, 1]
    region = np.full(len(rho), 2, dtype=np.int64)
    region[(eta > 0.60) & (rho < 0.35)] = 0
    region[(eta < 0.40) & (rho < 0.35)] = 1
    region[np.asarray(hazard) >= h_crit] = 3
    return region


def region_shares(region: np.ndarray, window: int) -> np.ndarray:
    """(4, T) share of the steps in each region over a centred window of ``window`` steps."""
    onehot = np.stack([region == k for k in range(len(REGIONS))]).astype(np.float64)
    kernel = np.ones(max(1, int(window)))
    counts = np.stack([np.convolve(row, kernel, mode="same") for row in onehot])
    return counts / np.maximum(counts.sum(axis=0, keepdims=True), 1e-12)


def render_skill_usage(trace: dict[str, np.ndarray], path: str | Path, *, h_crit: float,
                       confirmations: Sequence[float] = (), b: int = 0, window_s: float = 20.0,
                       title: str = "", dpi: int = DPI) -> Path:
    """Figure 1 for robot ``b`` of a :meth:`SwitchingController.trace`.

    Args:
        trace: ``t`` (T,) or (T, B), ``active``, ``descriptor`` (T, B, 3), ``hazard``, ``victim_max``,
            ``h_global``, ``switched`` (T, B).
        path: output figure.
        h_crit: the Rule 1 threshold (``cfg.selector.h_crit``).
        confirmations: mission times in s of the robot's victim confirmations.
        window_s: width of the sliding window of the top panel in s.
    """
    active = np.asarray(trace["active"])[:, b].astype(bool)
    t = np.asarray(trace["t"], dtype=np.float64)
    t = (t[:, b] if t.ndim == 2 else t)[active]
    if len(t) < 2:
        raise ValueError("the trace has fewer than two active steps")
    desc = np.asarray(trace["descriptor"])[active, b]
    hazard = np.asarray(trace["hazard"])[active, b]
    region = behaviour_regions(desc, hazard, h_crit)
    dt = float(np.median(np.diff(t)))
    shares = region_shares(region, int(round(window_s / dt)))
    switches = t[np.asarray(trace["switched"])[active, b].astype(bool)]

    fig = Figure(figsize=(12, 8), constrained_layout=True)
    FigureCanvasAgg(fig)
    top, mid, bot = fig.subplots(3, 1, sharex=True, height_ratios=[2, 1, 1])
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
    bot.fill_between(t, 0, 1, where=hazard >= h_crit, color="tab:red", alpha=0.15, lw=0,
                     label="Rule 1 override")
    bot.set_ylim(-0.02, 1.02)
    bot.set_xlabel("mission time [s]")
    bot.legend(loc="upper right", fontsize=8)
    for ax in (top, mid, bot):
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
