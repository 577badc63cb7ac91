"""Archive pictures: elite quality over each pair of descriptor axes, and QD growth (Sec. 7.10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.plots import save_figure
from ucmesl_cli.storage.archive_file import ArchiveData

AXES = ("rho", "eta", "kappa")


def _projection(cells: np.ndarray, q: np.ndarray, grid: tuple[int, ...], i: int,
                j: int) -> np.ndarray:
    """Best Q over the third axis for each (axis i, axis j) bin; NaN where empty."""
    out = np.full((grid[i], grid[j]), np.nan)
    for c, v in zip(cells, q, strict=True):
        a, b = c[i], c[j]
        if np.isnan(out[a, b]) or v > out[a, b]:
            out[a, b] = v
    return out


def render_archive(data: ArchiveData, path: str | Path, *, dpi: int = 110) -> Path:
    """Three max-Q heat maps (rho-eta, rho-kappa, eta-kappa) and coverage / QD-score growth."""
    arrays = data.archive.as_arrays()
    cells, q = arrays["index"], arrays["quality"]
    grid = tuple(int(g) for g in data.archive.grid)
    fig = Figure(figsize=(16, 4.2), constrained_layout=True)
    FigureCanvasAgg(fig)
    axs = fig.subplots(1, 4)
    finite = q[np.isfinite(q)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    for ax, (i, j) in zip(axs[:3], ((0, 1), (0, 2), (1, 2)), strict=True):
        img = _projection(cells, q, grid, i, j)
        im = ax.imshow(img.T, origin="lower", cmap="viridis", vmin=vmin, vmax=vmax,
                       extent=(0, 1, 0, 1), aspect="auto", interpolation="nearest")
        ax.set_xlabel(f"{AXES[i]} (normalised)")
        ax.set_ylabel(f"{AXES[j]} (normalised)")
        ax.set_title(f"best Q over {AXES[3 - i - j]}", fontsize=10)
    fig.colorbar(im, ax=axs[2], label="Q")
    h = data.history
    ax = axs[3]
    if len(h.get("iteration", [])):
        ax.plot(h["iteration"], np.asarray(h["coverage"]) * 100, color="tab:blue")
        ax.set_ylabel("coverage [%]", color="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(h["iteration"], h["qd_score"], color="tab:red")
        ax2.set_ylabel("QD-score", color="tab:red")
    ax.set_xlabel("iteration")
    ax.set_title("archive growth", fontsize=10)
    fig.suptitle(f"{len(q)} elites in {int(np.prod(grid))} cells", fontsize=12)
    return save_figure(fig, path, dpi=dpi)
