"""Rich renderings of the result summaries: Table 1, Table 2 and the baseline comparison."""

from __future__ import annotations

import math
from typing import Any

from rich import box
from rich.table import Table

from ucmesl_cli.experiments.evaluate import COMPARED, HIGHER_IS_BETTER
from ucmesl_cli.experiments.methods import METHODS
from ucmesl_cli.experiments.statistics import rank_marks

TABLE1 = (("victims", "Victims ↑", "{:.2f}"), ("ttfv", "TTFV (s) ↓", "{:.1f}"),
          ("hazard", "Hazard ↓", "{:.3f}"), ("coverage", "Cov. ↑", "{:.3f}"),
          ("collisions", "Coll. ↓", "{:.2f}"))
"""Table 1 columns: metric, header, number format."""
TTFV_NOTE = ("TTFV counts an episode without a confirmed victim as T_max = {t_max:g} s; "
             "'found' is the fraction of episodes with one.")


def _num(fmt: str, x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else fmt.format(x)


def _style(text: str, mark: str) -> str:
    return {"best": f"[bold]{text}[/bold]", "second": f"[underline]{text}[/underline]"}.get(
        mark, text)


def _ci(fmt: str, ci: list[float] | tuple[float, float]) -> str:
    """An interval without inner spaces, so Table 1 fits 100 columns."""
    return f"[{_num(fmt, ci[0])},{_num(fmt, ci[1])}]"


def _label(method: str, labels: dict[str, str] | None) -> str:
    if labels is not None and method in labels:
        return labels[method]
    return METHODS[method].label if method in METHODS else method


TABLE_WIDTH = 100
"""Columns Tables 1 and 2 fit without wrapping a cell; below, Table 1 has a compact layout."""
COMPACT_NOTE = ("Compact layout (fewer than 100 columns): 95% CIs left out; they are in "
                "--json, the results file and `ucmesl report`.")


def table1(results: list[dict[str, Any]], level: str, t_max: float, *,
           labels: dict[str, str] | None = None, title: str | None = None,
           underline: str | None = None, compact: bool = False) -> list[Table]:
    """Table 1 at one degradation level, one table per family: a row per method with
    mean ± std over the 95% bootstrap CI; best bold, second underlined, direction-aware.

    ``labels`` names the rows (default: the ``METHODS`` labels); ``title`` prefixes the
    title; ``underline`` is a row whose name is underlined (Table 3's full UC-MESL) instead
    of the second-best marks. ``compact`` leaves the CIs out (one line per row, about 75
    columns wide) for a terminal narrower than ``TABLE_WIDTH``."""
    tables = []
    families = list(dict.fromkeys(r["family"] for r in results if r["degradation"] == level))
    for family in families:
        rows = [r for r in results if r["family"] == family and r["degradation"] == level]
        what = "mean ± std" if compact else "mean ± std [95% bootstrap CI]"
        note = TTFV_NOTE.format(t_max=t_max) + (" " + COMPACT_NOTE if compact else "")
        table = Table(title=f"{title + ': ' if title else ''}{family.capitalize()}, "
                            f"degradation {level!r}: {what}, n = {rows[0]['n']}",
                      caption=note, box=box.SIMPLE_HEAD,
                      padding=0 if compact else (0, 0, 0, 1), pad_edge=False,
                      show_edge=not compact)
        table.add_column("Method")
        for _, header, _ in TABLE1:
            table.add_column(header, justify="right")
        table.add_column("found", justify="right")
        marks = {m: rank_marks([r[m]["mean"] for r in rows], HIGHER_IS_BETTER[m])
                 for m, _, _ in TABLE1}
        if underline is not None:
            marks = {m: [k if k == "best" else "" for k in v] for m, v in marks.items()}
        for i, r in enumerate(rows):
            cells = []
            for m, _, fmt in TABLE1:
                s = r[m]
                if compact:
                    text = f"{_num(fmt, s['mean'])}±{_num(fmt, s['std'])}"
                    cells.append(_style(text, marks[m][i]))
                    continue
                text = f"{_num(fmt, s['mean'])} ± {_num(fmt, s['std'])}"
                ci = _ci(fmt, s["ci"])
                cells.append(_style(text, marks[m][i]) + "\n" + ci)
            name = _label(r["method"], labels)
            if r["method"] == underline:
                name = f"[underline]{name}[/underline]"
            table.add_row(name, *cells, f"{r['found_fraction']:.0%}")
        tables.append(table)
    return tables


def switching_table(results: list[dict[str, Any]], *,
                    labels: dict[str, str] | None = None) -> Table | None:
    """Sec. 7.9 for the rows that switch skills: switches per minute and the share of
    switches that co-occur with a > 10% change of h_t, v_t^max or H_global (mean ± std over
    the episodes with a switch, and pooled over all switches); None if no row switches."""
    rows = [r for r in results if r.get("switching")]
    if not rows:
        return None
    table = Table(title="Switching (Sec. 7.9): switches per minute; share of switches "
                        "co-occurring with a > 10% change of h_t, v_max or H_global",
                  box=box.SIMPLE_HEAD, padding=(0, 1))
    for header in ("Scenario", "Degradation", "Method", "switches/min", "co-occurring",
                   "pooled", "episodes"):
        table.add_column(header, justify="left" if header in ("Scenario", "Degradation",
                                                              "Method") else "right")
    for r in rows:
        spm, co = r["switches_per_min"], r["switch_cooccurrence"]
        table.add_row(r["family"].capitalize(), r["degradation"], _label(r["method"], labels),
                      f"{_num('{:.2f}', spm['mean'])} ± {_num('{:.2f}', spm['std'])}",
                      f"{_num('{:.0%}', co['mean'])} ± {_num('{:.0%}', co['std'])}",
                      _num("{:.0%}", r.get("switch_cooccurrence_pooled")),
                      f"{co['n']}/{r['n']}")
    return table


def table2(robustness: list[dict[str, Any]]) -> Table:
    """Table 2: a row per (family, method), a column per degraded level; each cell holds
    Delta of victims with its paired 95% CI and, below, the absolute paired difference
    clean - degraded (victims per episode) with its CI. Lowest Delta per (family, level)
    bold."""
    levels = list(dict.fromkeys(r["degradation"] for r in robustness))
    table = Table(title="Robustness of victims: Δ = (mean clean − mean degraded) / (mean "
                        "clean + ε) [95% paired CI]; below, clean − degraded per episode",
                  caption="Lower Δ is more robust (best bold); Δ is undefined (–) when no "
                          "clean episode confirmed a victim. The paper's Table 2 is Δ.",
                  box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1), pad_edge=False)
    table.add_column("Scenario")
    table.add_column("Method")
    for level in levels:
        table.add_column(level.capitalize(), justify="right")
    families = list(dict.fromkeys(r["family"] for r in robustness))
    for family in families:
        methods = list(dict.fromkeys(r["method"] for r in robustness if r["family"] == family))
        by = {(r["method"], r["degradation"]): r for r in robustness if r["family"] == family}
        marks = {lv: dict(zip(methods, rank_marks(
            [by[(m, lv)]["delta"] if (m, lv) in by else math.nan for m in methods],
            higher_is_better=False), strict=True)) for lv in levels}
        for i, method in enumerate(methods):
            cells = []
            for level in levels:
                d = by.get((method, level))
                if d is None:
                    cells.append("–")
                    continue
                text = _style(_num("{:.3f}", d["delta"]),
                              "best" if marks[level][method] == "best" else "")
                diff = d.get("difference", math.nan)
                dci = d.get("difference_ci", [math.nan, math.nan])
                cells.append(f"{text} {_ci('{:.3f}', d['ci'])}\n"
                             f"{_num('{:+.2f}', diff)} {_ci('{:+.2f}', dci)}")
            table.add_row(family.capitalize() if i == 0 else "", _label(method, None), *cells)
    return table


def comparison_table(comparisons: list[dict[str, Any]], level: str, *,
                     against: str = "the best single-policy baseline",
                     labels: dict[str, str] | None = None) -> Table:
    """Relative difference to the best single-policy baseline (or the row named by
    ``against``) and the two-sided Mann-Whitney U p-value, per family (and all families
    pooled)."""
    table = Table(title=f"Against {against}, degradation {level!r} "
                        "(relative difference of means; two-sided Mann-Whitney U p)",
                  box=box.SIMPLE_HEAD, padding=(0, 1))
    for header in ("Scenario", "Method", "vs", *(m for m in COMPARED)):
        table.add_column(header, justify="right" if header in COMPARED else "left")
    rows = [c for c in comparisons if c["degradation"] == level]
    keys = list(dict.fromkeys((c["family"], c["method"]) for c in rows))
    for family, method in keys:
        by = {c["metric"]: c for c in rows if c["family"] == family and c["method"] == method}
        cells = []
        for metric in COMPARED:
            c = by.get(metric)
            if c is None:
                cells.append("–")
                continue
            rel = c["relative_difference"]
            rel_text = "–" if not math.isfinite(rel) else f"{rel:+.1%}"
            cells.append(f"{rel_text}\np={_num('{:.2g}', c['p_value'])}")
        ref = next(iter(by.values()))["reference"]
        if labels is not None:
            method, ref = _label(method, labels), _label(ref, labels)
        table.add_row(family.capitalize(), method, ref, *cells)
    return table
