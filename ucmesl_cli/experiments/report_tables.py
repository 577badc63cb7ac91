"""The report's tables: ours beside the paper's, as records (CSV) and display tables
(Markdown, HTML, LaTeX).

A record is one flat dict of numbers per row (``victims_mean``, ``victims_ci_low``,
``victims_paper_mean``, ...), written to CSV as is; a :class:`ReportTable` is the same
rows formatted for reading, each cell a few short lines (ours, interval, paper).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ucmesl_cli.experiments import paper_values as paper
from ucmesl_cli.experiments.evaluate import HIGHER_IS_BETTER
from ucmesl_cli.experiments.methods import METHODS
from ucmesl_cli.experiments.statistics import qd_offset, rank_marks

T1 = (("victims", "Victims ↑", ".2f"), ("ttfv", "TTFV (s) ↓", ".1f"),
      ("hazard", "Hazard ↓", ".3f"), ("coverage", "Cov. ↑", ".3f"),
      ("collisions", "Coll. ↓", ".2f"))
T3 = tuple(m for m in T1 if m[0] != "coverage")


@dataclass
class Cell:
    """One table cell: its lines (ours first), and whether it is the column's best."""

    lines: list[str]
    bold: bool = False


@dataclass
class ReportTable:
    """A display table of the report."""

    name: str
    """File stem (``table1-low``) and HTML anchor."""
    title: str
    header: list[str]
    rows: list[list[Cell]]
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def fmt(x: float | None, spec: str) -> str:
    """``x`` formatted, ``–`` when missing or not finite."""
    return "–" if x is None or not math.isfinite(float(x)) else format(float(x), spec)


def _label(method: str) -> str:
    return METHODS[method].label if method in METHODS else method


def _ours(s: dict[str, Any], spec: str) -> list[str]:
    return [f"{fmt(s['mean'], spec)} ± {fmt(s['std'], spec)}",
            f"[{fmt(s['ci'][0], spec)}, {fmt(s['ci'][1], spec)}]"]


def _paper_line(cell: tuple[float, float] | None, spec: str) -> list[str]:
    if cell is None:
        return []
    return [f"paper {fmt(cell[0], spec)} ± {fmt(cell[1], spec)}"]


def _stat_record(prefix: str, s: dict[str, Any], ref: tuple[float, float] | None
                 ) -> dict[str, float]:
    return {f"{prefix}_mean": s["mean"], f"{prefix}_std": s["std"],
            f"{prefix}_ci_low": s["ci"][0], f"{prefix}_ci_high": s["ci"][1],
            f"{prefix}_paper_mean": ref[0] if ref else math.nan,
            f"{prefix}_paper_std": ref[1] if ref else math.nan}


# ------------------------------------------------------------------------------ Table 1


def _t1_paper(family: str, method: str, level: str, metric: str):
    if level != "low":
        return None
    return paper.TABLE1.get(family, {}).get(method, {}).get(metric)


def table1_records(results: list[dict[str, Any]], level: str) -> list[dict[str, Any]]:
    """One record per (family, method) at ``level``."""
    out = []
    for r in (r for r in results if r["degradation"] == level):
        rec: dict[str, Any] = {"family": r["family"], "degradation": level,
                               "method": r["method"], "n": r["n"],
                               "found_fraction": r["found_fraction"]}
        for m, _, _ in T1:
            rec |= _stat_record(m, r[m], _t1_paper(r["family"], r["method"], level, m))
        out.append(rec)
    return out


def table1_table(results: list[dict[str, Any]], level: str) -> ReportTable:
    """Table 1 at ``level``: every family and method, ours over the paper's (``low``)."""
    rows = []
    for family in dict.fromkeys(r["family"] for r in results if r["degradation"] == level):
        group = [r for r in results if r["family"] == family and r["degradation"] == level]
        marks = {m: rank_marks([r[m]["mean"] for r in group], HIGHER_IS_BETTER[m])
                 for m, _, _ in T1}
        for i, r in enumerate(group):
            cells = [Cell([family.capitalize()]), Cell([_label(r["method"])]),
                     Cell([str(r["n"])])]
            for m, _, spec in T1:
                cells.append(Cell(_ours(r[m], spec)
                                  + _paper_line(_t1_paper(family, r["method"], level, m), spec),
                                  bold=marks[m][i] == "best"))
            cells.append(Cell([f"{r['found_fraction']:.0%}"]))
            rows.append(cells)
    return ReportTable(
        name=f"table1-{level}",
        title=f"Table 1 at degradation '{level}': mean ± std, [95% bootstrap CI]"
              + (", paper's value below" if level == "low" else " (the paper reports 'low')"),
        header=["Scenario", "Method", "n", *(h for _, h, _ in T1), "found"],
        rows=rows, note="Best mean per family in bold. TTFV counts an episode without a "
                        "confirmed victim as T_max; 'found' is the share of episodes with one.")


# ------------------------------------------------------------------------------ Table 2


def table2_records(robustness: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per (family, level, method): Delta and the paired difference."""
    out = []
    for r in robustness:
        ref = (paper.TABLE2.get(r["degradation"], {}).get(r["method"])
               if r["family"] == paper.TABLE2_FAMILY else None)
        out.append({"family": r["family"], "degradation": r["degradation"],
                    "method": r["method"], "n": r["n"], "delta": r["delta"],
                    "delta_ci_low": r["ci"][0], "delta_ci_high": r["ci"][1],
                    "difference": r.get("difference", math.nan),
                    "difference_ci_low": r.get("difference_ci", [math.nan] * 2)[0],
                    "difference_ci_high": r.get("difference_ci", [math.nan] * 2)[1],
                    "delta_paper_mean": ref[0] if ref else math.nan,
                    "delta_paper_std": ref[1] if ref else math.nan})
    return out


def table2_table(robustness: list[dict[str, Any]]) -> ReportTable:
    """Table 2: a row per (family, level, method) with Delta, its CI, the absolute paired
    difference and the paper's Delta (rubble)."""
    rows = []
    keys = list(dict.fromkeys((r["family"], r["degradation"]) for r in robustness))
    for family, level in keys:
        group = [r for r in robustness if r["family"] == family and r["degradation"] == level]
        marks = rank_marks([r["delta"] for r in group], higher_is_better=False)
        for r, mark in zip(group, marks, strict=True):
            ref = (paper.TABLE2.get(level, {}).get(r["method"])
                   if family == paper.TABLE2_FAMILY else None)
            dci = r.get("difference_ci", [math.nan, math.nan])
            rows.append([Cell([family.capitalize()]), Cell([level]),
                         Cell([_label(r["method"])]),
                         Cell([fmt(r["delta"], ".3f"),
                               f"[{fmt(r['ci'][0], '.3f')}, {fmt(r['ci'][1], '.3f')}]"],
                              bold=mark == "best"),
                         Cell([fmt(r.get("difference", math.nan), "+.2f"),
                               f"[{fmt(dci[0], '+.2f')}, {fmt(dci[1], '+.2f')}]"]),
                         Cell(_paper_line(ref, ".3f") or ["–"])])
    return ReportTable(
        name="table2", title="Table 2: robustness of victims to sensing degradation",
        header=["Scenario", "Degradation", "Method", "Δ [95% paired CI]",
                "clean − degraded [95% CI]", "paper Δ"],
        rows=rows,
        note="Δ = (mean clean − mean degraded) / (mean clean + 1e-6), a ratio of means over "
             "the same scenario seeds, with a paired bootstrap interval; undefined (–) when no "
             "clean episode confirmed a victim. 'clean − degraded' is the mean paired "
             "difference in victims per episode. The paper's Δ is the ratio (its Sec. 7.7); "
             "lowest Δ per group in bold.")


# ------------------------------------------------------------------------------ Table 3


def table3_records(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per (family, level, variant)."""
    out = []
    for r in results:
        rec: dict[str, Any] = {"family": r["family"], "degradation": r["degradation"],
                               "variant": r["method"], "n": r["n"]}
        for m, _, _ in T3:
            rec |= _stat_record(m, r[m], paper.TABLE3.get(r["method"], {}).get(m))
        out.append(rec)
    return out


def table3_table(results: list[dict[str, Any]]) -> ReportTable:
    """Table 3: every ablation variant, ours over the paper's."""
    from ucmesl_cli.experiments.ablation import LABELS

    rows = []
    for family, level in dict.fromkeys((r["family"], r["degradation"]) for r in results):
        group = [r for r in results if r["family"] == family and r["degradation"] == level]
        marks = {m: rank_marks([r[m]["mean"] for r in group], HIGHER_IS_BETTER[m])
                 for m, _, _ in T3}
        for i, r in enumerate(group):
            cells = [Cell([f"{family.capitalize()}, {level}"]),
                     Cell([LABELS.get(r["method"], r["method"])]), Cell([str(r["n"])])]
            for m, _, spec in T3:
                cells.append(Cell(_ours(r[m], spec)
                                  + _paper_line(paper.TABLE3.get(r["method"], {}).get(m), spec),
                                  bold=marks[m][i] == "best"))
            rows.append(cells)
    return ReportTable(name="table3", title="Table 3: ablation (paper: rubble, low, 30 seeds)",
                       header=["Scenario", "Variant", "n", *(h for _, h, _ in T3)], rows=rows,
                       note="mean ± std, [95% bootstrap CI], the paper's value below; best "
                            "mean per group in bold.")


# --------------------------------------------------------------------------- Sec. 7.5 / 7.9


def archive_records(archives: Sequence[tuple[Path, Any]]) -> list[dict[str, Any]]:
    """One record per skills archive: the Sec. 7.5 quantities and the offset QD-score."""
    out = []
    for p, data in archives:
        q = data.as_arrays()["quality"]
        cells = int(np.prod(data.grid))
        elites = list(data.elites())
        off = qd_offset(q, data.history, cells)
        out.append({
            "archive": p.name, "mode": data.loop_state.get("mode", "map-elites"),
            "iterations": int(data.loop_state.get("iteration", 0)), "cells": cells,
            "filled": len(q), "coverage": len(q) / cells, "qd_score": float(q.sum()),
            "qd_offset": off, "qd_score_offset": float(q.sum() - off * len(q)),
            "mean_q": float(q.mean()) if len(q) else math.nan,
            "max_q": float(q.max()) if len(q) else math.nan,
            "min_q": float(q.min()) if len(q) else math.nan,
            "mean_hidden_nodes": float(np.mean([e.genome.n_hidden for e in elites]))
            if elites else math.nan,
            "mean_connections": float(np.mean([e.genome.n_enabled for e in elites]))
            if elites else math.nan})
    return out


SEC75_ROWS = (("coverage", "Archive coverage", ".1%"), ("filled", "Filled cells", ".0f"),
              ("qd_score", "QD-score (plain sum)", ".2f"),
              ("qd_score_offset", "QD-score (offset, pyribs)", ".2f"),
              ("mean_q", "Mean elite quality", ".2f"), ("max_q", "Max elite quality", ".2f"),
              ("min_q", "Min elite quality", ".2f"),
              ("mean_hidden_nodes", "Mean hidden nodes per elite", ".1f"),
              ("mean_connections", "Mean connections per elite", ".1f"))


def sec75_table(records: list[dict[str, Any]]) -> ReportTable:
    """Sec. 7.5: mean ± std over the archives beside the paper's (5 runs, 5000 iterations)."""
    rows = []
    for key, label, spec in SEC75_ROWS:
        v = np.array([r[key] for r in records], dtype=np.float64)
        ours = fmt(float(np.mean(v)), spec)
        if len(v) > 1:
            ours += f" ± {fmt(float(np.std(v, ddof=1)), spec)}"
        ref = paper.SEC75.get(key)
        ref_text = "–" if ref is None else (
            fmt(ref[0], spec) + ("" if math.isnan(ref[1]) else f" ± {fmt(ref[1], spec)}"))
        rows.append([Cell([label]), Cell([ours]), Cell([ref_text])])
    its = sorted({r["iterations"] for r in records})
    offsets = ", ".join(f"{r['qd_offset']:g}" for r in records)
    return ReportTable(name="sec75", title=f"Sec. 7.5: archive diagnostics over "
                                           f"{len(records)} archive(s)",
                       header=["Metric", f"ours ({'/'.join(map(str, its))} iterations)",
                               "paper (5000 iterations, 5 runs)"], rows=rows,
                       note=f"QD-score offsets (per archive): {offsets}. The paper's QD-score is "
                            "a plain sum with every Q > 0 (min 0.87), i.e. offset 0.")


def switching_records(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Sec. 7.9 per (family, level, method) that switches skills."""
    out = []
    for r in results:
        if not r.get("switching"):
            continue
        spm, co = r["switches_per_min"], r["switch_cooccurrence"]
        out.append({"family": r["family"], "degradation": r["degradation"],
                    "method": r["method"], "n": r["n"], "switches_per_min_mean": spm["mean"],
                    "switches_per_min_std": spm["std"],
                    "switch_cooccurrence_mean": co["mean"],
                    "switch_cooccurrence_pooled": r.get("switch_cooccurrence_pooled",
                                                        math.nan)})
    return out


def switching_table(records: list[dict[str, Any]]) -> ReportTable:
    """Sec. 7.9 switching beside the paper's learned-selector values."""
    p_spm, p_co = paper.SEC79["switches_per_min"], paper.SEC79["switch_cooccurrence_pooled"]
    rows = [[Cell([r["family"].capitalize()]), Cell([r["degradation"]]),
             Cell([_label(r["method"])]),
             Cell([f"{fmt(r['switches_per_min_mean'], '.2f')} ± "
                   f"{fmt(r['switches_per_min_std'], '.2f')}"]),
             Cell([fmt(r["switch_cooccurrence_pooled"], ".0%")])] for r in records]
    return ReportTable(name="switching", title="Sec. 7.9: skill switching",
                       header=["Scenario", "Degradation", "Method", "switches/min",
                               "co-occurring (pooled)"], rows=rows,
                       note=f"Paper (UC-MESL learned): {p_spm[0]} ± {p_spm[1]} switches/min, "
                            f"{p_co[0]:.0%} of switches co-occur with a > 10% change of h_t, "
                            "v_max or H_global.")


# ------------------------------------------------------------------------------ writers


def _tex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"),
                 ("#", r"\#"), ("±", r"$\pm$"), ("↑", r"$\uparrow$"), ("↓", r"$\downarrow$"),
                 ("Δ", r"$\Delta$"), ("−", "--"), ("–", "--")):
        text = text.replace(a, b)
    return text


def to_latex(table: ReportTable) -> str:
    """A booktabs tabular of ``table`` (cells' lines joined by a space; best bold)."""
    cols = "l" * 2 + "r" * (len(table.header) - 2)
    lines = [f"% {table.title}", rf"\begin{{tabular}}{{{cols}}}", r"\toprule",
             " & ".join(_tex_escape(h) for h in table.header) + r" \\", r"\midrule"]
    for row in table.rows:
        cells = []
        for c in row:
            text = _tex_escape(" ".join(c.lines))
            cells.append(rf"\textbf{{{text}}}" if c.bold else text)
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(lines)


def write_table(table: ReportTable, records: list[dict[str, Any]], folder: Path
                ) -> list[Path]:
    """``<name>.csv`` (the records) and ``<name>.tex`` (the display table) in ``folder``."""
    csv_path, tex_path = folder / f"{table.name}.csv", folder / f"{table.name}.tex"
    keys = list(dict.fromkeys(k for r in records for k in r))
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in records:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in r.items()})
    tex_path.write_text(to_latex(table))
    return [csv_path, tex_path]
