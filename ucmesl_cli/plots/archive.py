"""Archive pictures: elite quality over each pair of descriptor axes, and QD growth (Sec. 7.10).

The colour scale of the heat maps is clipped to the 2nd-98th percentile of the elites' Q, so
one outlier (a skill with many collisions, Q ~ -20) does not crush the rest into one colour;
the colour bar's arrows and label say where it was clipped and how many elites lie beyond.
The QD-score is drawn twice: the plain sum of Q (Sec. 5.2.3, what the archive file stores)
and the offset QD-score of pyribs' ``qd_score_offset`` convention
(:func:`ucmesl_cli.experiments.statistics.qd_offset`), which grows as cells fill or improve
and falls only where re-evaluation lowers an elite's mean Q or moves it into an occupied
cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.experiments.statistics import offset_qd_score, qd_offset
from ucmesl_cli.plots import DPI, save_figure
from ucmesl_cli.storage.archive_file import Archive

AXES = ("rho", "eta", "kappa")
AXIS_LABELS = {"rho": r"$\rho$ risk exposure", "eta": r"$\eta$ uncertainty preference",
               "kappa": r"$\kappa$ tortuosity"}
"""Descriptor axes in the paper's symbols (Sec. 5.2.1), normalised to [0, 1]."""
CLIP_PERCENTILES = (2.0, 98.0)
"""Percentiles of the elites' Q the colour scale spans."""


def _projection(cells: np.ndarray, q: np.ndarray, grid: tuple[int, ...], i: int,
                j: int) -> np.ndarray:
    """Best Q over the third axis for each (axis i, axis j) bin; NaN where empty."""
    out = np.full((grid[i], grid[j]), np.nan)
    for c, v in zip(cells, q, strict=True):
        a, b = c[i], c[j]
        if np.isnan(out[a, b]) or v > out[a, b]:
            out[a, b] = v
    return out


def colour_limits(q: np.ndarray, percentiles: tuple[float, float] = CLIP_PERCENTILES
                  ) -> tuple[float, float, str]:
    """``(vmin, vmax, extend)`` of a percentile-clipped colour scale of ``q``.

    ``extend`` is matplotlib's colour-bar arrow spec (``neither``, ``min``, ``max``,
    ``both``): an arrow where some value lies beyond the clip.
    """
    finite = q[np.isfinite(q)]
    if not len(finite):
        return 0.0, 1.0, "neither"
    lo, hi = (float(v) for v in np.percentile(finite, percentiles))
    if hi <= lo:
        lo, hi = float(finite.min()), float(finite.max())
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
    below, above = bool((finite < lo).any()), bool((finite > hi).any())
    extend = {(False, False): "neither", (True, False): "min", (False, True): "max",
              (True, True): "both"}[(below, above)]
    return lo, hi, extend


def growth_series(data: Archive, offset: float) -> dict[str, np.ndarray]:
    """``iteration``, ``coverage`` (fraction), ``qd_score`` (plain sum) and ``qd_offset``
    (offset QD-score) of an archive's history."""
    h = data.history
    cells = int(np.prod(data.grid))
    it = np.asarray(h.get("iteration", []), dtype=np.float64)
    cov = np.asarray(h.get("coverage", []), dtype=np.float64)
    qd = np.asarray(h.get("qd_score", []), dtype=np.float64)
    return {"iteration": it, "coverage": cov, "qd_score": qd,
            "qd_offset": offset_qd_score(qd, np.rint(cov * cells), offset)}


def archive_offset(data: Archive) -> float:
    """:func:`qd_offset` of one archive file's elites and history."""
    return qd_offset(data.as_arrays()["quality"], data.history,
                     int(np.prod(data.grid)))


def render_archive(data: Archive, path: str | Path, *, dpi: int = DPI,
                   offset: float | None = None) -> Path:
    """Three max-Q heat maps (rho-eta, rho-kappa, eta-kappa) and coverage / QD-score growth.

    Args:
        data: the archive file's contents.
        path: output image; the suffix picks the format (.png, .pdf, .svg).
        dpi: raster resolution.
        offset: QD-score offset (default: :func:`archive_offset`).
    """
    arrays = data.as_arrays()
    cells, q = arrays["index"], arrays["quality"]
    grid = tuple(int(g) for g in data.grid)
    offset = archive_offset(data) if offset is None else float(offset)
    fig = Figure(figsize=(17, 4.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = fig.subplots(1, 4, gridspec_kw={"width_ratios": [1, 1, 1.25, 1.25]})
    vmin, vmax, extend = colour_limits(q)
    im = None
    for ax, (i, j) in zip(axs[:3], ((0, 1), (0, 2), (1, 2)), strict=True):
        img = _projection(cells, q, grid, i, j)
        im = ax.imshow(img.T, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax,
                       extent=(0, 1, 0, 1), aspect="auto", interpolation="nearest")
        ax.set_facecolor("0.92")
        ax.set_xlabel(AXIS_LABELS[AXES[i]])
        ax.set_ylabel(AXIS_LABELS[AXES[j]])
        ax.set_title(f"best Q over {AXIS_LABELS[AXES[3 - i - j]].split()[0]}", fontsize=10)
    n_low = int(np.sum(q < vmin))
    n_high = int(np.sum(q > vmax))
    lo_p, hi_p = CLIP_PERCENTILES
    fig.colorbar(im, ax=axs[2], extend=extend,
                 label=f"Q, clipped to p{lo_p:g}-p{hi_p:g} [{vmin:.2f}, {vmax:.2f}]\n"
                       f"({n_low} elites below, {n_high} above; grey: empty)")
    s = growth_series(data, offset)
    ax = axs[3]
    if len(s["iteration"]):
        ax.plot(s["iteration"], s["coverage"] * 100, color="tab:blue", label="coverage")
        ax.set_ylabel("coverage [%]", color="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(s["iteration"], s["qd_offset"], color="tab:red",
                 label=f"QD-score, offset {offset:g}")
        ax2.plot(s["iteration"], s["qd_score"], color="tab:red", ls="--", lw=1,
                 label="QD-score, plain sum")
        ax2.set_ylabel("QD-score", color="tab:red")
        ax2.legend(loc="best", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no history rows", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("iteration")
    ax.set_title("archive growth", fontsize=10)
    plain = float(q.sum())
    fig.suptitle(f"{len(q)} elites in {int(np.prod(grid))} cells "
                 f"({len(q) / np.prod(grid):.1%}); QD-score {plain:.2f} "
                 f"(offset {offset:g}: {plain - offset * len(q):.2f})", fontsize=12)
    return save_figure(fig, path, dpi=dpi)


def render_growth(runs: Sequence[tuple[str, Archive]], path: str | Path, *,
                  dpi: int = DPI, offset: float | None = None) -> Path:
    """Coverage and offset QD-score against iteration for several archives (Sec. 7.10).

    Each run is a thin line; with two or more runs the mean ± std over runs (on the
    iterations every run logged) is drawn over them. One offset serves every run (the
    lowest :func:`archive_offset` unless given), so their QD-scores compare.
    """
    if not runs:
        raise ValueError("render_growth needs at least one archive")
    offset = min(archive_offset(d) for _, d in runs) if offset is None else float(offset)
    series = [(label, growth_series(d, offset)) for label, d in runs]
    fig = Figure(figsize=(12, 4.4), constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = fig.subplots(1, 2)
    for ax, key, scale, ylabel in ((axs[0], "coverage", 100.0, "coverage [%]"),
                                   (axs[1], "qd_offset", 1.0,
                                    f"QD-score (offset {offset:g})")):
        for k, (label, s) in enumerate(series):
            ax.plot(s["iteration"], s[key] * scale, lw=1, alpha=0.8 if len(series) < 2 else 0.45,
                    color=f"C{k % 10}", label=label)
        common = _common_iterations([s["iteration"] for _, s in series])
        if len(series) > 1 and len(common):
            stack = np.stack([np.interp(common, s["iteration"], s[key] * scale)
                              for _, s in series])
            mean, std = stack.mean(axis=0), stack.std(axis=0, ddof=1)
            ax.plot(common, mean, color="black", lw=2, label=f"mean of {len(series)}")
            ax.fill_between(common, mean - std, mean + std, color="black", alpha=0.15,
                            label="± 1 std")
        ax.set_xlabel("iteration")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, loc="lower right")
    axs[0].set_title("archive coverage", fontsize=10)
    axs[1].set_title("QD-score (pyribs' offset convention)", fontsize=10)
    fig.suptitle(f"archive growth over {len(series)} run(s)", fontsize=12)
    return save_figure(fig, path, dpi=dpi)


def _common_iterations(its: list[np.ndarray]) -> np.ndarray:
    """Iterations inside every run's logged range (the union of their logged points)."""
    if not its or any(len(i) == 0 for i in its):
        return np.zeros(0)
    lo, hi = max(float(i[0]) for i in its), min(float(i[-1]) for i in its)
    pts = np.unique(np.concatenate(its))
    return pts[(pts >= lo) & (pts <= hi)]
