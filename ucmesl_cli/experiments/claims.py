"""The paper's qualitative claims, each checked against our statistics.

A claim *holds* when our point estimates (means) order the way the sentence says, *fails*
when they do not, and is *not tested* when the files lack the methods, levels or variants it
is about. Each verdict carries the numbers it was decided on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ucmesl_cli.experiments.evaluate import HIGHER_IS_BETTER

HOLDS, FAILS, NOT_TESTED = "holds", "fails", "not tested"


@dataclass(frozen=True)
class Claim:
    """One checked sentence of the paper."""

    source: str
    """Where the paper says it (``Sec. 7.6``)."""
    text: str
    verdict: str
    """``holds``, ``fails`` or ``not tested``."""
    evidence: str
    """Our numbers behind the verdict, or what was missing."""


def _means(results: list[dict[str, Any]], level: str, metric: str
           ) -> dict[str, dict[str, float]]:
    """family -> method -> mean of ``metric`` at ``level``."""
    out: dict[str, dict[str, float]] = {}
    for r in results:
        if r["degradation"] == level:
            out.setdefault(r["family"], {})[r["method"]] = float(r[metric]["mean"])
    return out


def _best_everywhere(results: list[dict[str, Any]], level: str, method: str,
                     metrics: Sequence[str]) -> tuple[str, str]:
    lines, ok, tested = [], True, False
    for metric in metrics:
        for family, by in _means(results, level, metric).items():
            if method not in by or len(by) < 2:
                continue
            tested = True
            sign = 1.0 if HIGHER_IS_BETTER[metric] else -1.0
            finite = {m: sign * x for m, x in by.items() if math.isfinite(x)}
            best = max(finite, key=finite.__getitem__, default=None)
            won = best is not None and (best == method or by[best] == by[method])
            ok &= won
            if not won:
                lines.append(f"{family} {metric}: {best} {by[best]:.3g} vs {by[method]:.3g}")
    if not tested:
        return NOT_TESTED, f"no '{level}' group with {method} and another method"
    return (HOLDS, "best in every family") if ok else (FAILS, "; ".join(lines))


def _pooled(results: list[dict[str, Any]], level: str, method: str, metric: str) -> float:
    vals = [(r[metric]["mean"], r["n"]) for r in results
            if r["degradation"] == level and r["method"] == method]
    if not vals:
        return math.nan
    return float(sum(m * n for m, n in vals) / sum(n for _, n in vals))


def _table1_claims(results: list[dict[str, Any]]) -> list[Claim]:
    levels = [r["degradation"] for r in results]
    level = "low" if "low" in levels else (levels[0] if levels else "low")
    out = []
    for metrics, text in ((("victims",), "UC-MESL (learned) confirms the most victims in "
                                         "every family"),
                          (("ttfv",), "UC-MESL (learned) has the shortest TTFV in every family"),
                          (("victims", "ttfv", "hazard", "coverage", "collisions"),
                           "UC-MESL (learned) is best on every Table 1 metric in every family")):
        verdict, why = _best_everywhere(results, level, "learned", metrics)
        out.append(Claim("Sec. 7.6", text, verdict, f"degradation {level}: {why}"))
    learned = _pooled(results, level, "learned", "victims")
    rule = _pooled(results, level, "rule", "victims")
    if math.isfinite(learned) and math.isfinite(rule):
        out.append(Claim("Sec. 7.6", "the learned selector confirms more victims than the rule "
                                     "selector (paper: +5.8%)",
                         HOLDS if learned > rule else FAILS,
                         f"{learned:.3f} vs {rule:.3f} victims ({_rel(learned, rule)})"))
    else:
        out.append(Claim("Sec. 7.6", "the learned selector confirms more victims than the rule "
                                     "selector (paper: +5.8%)", NOT_TESTED,
                         "needs both 'learned' and 'rule' at " + level))
    singles = {m: _pooled(results, level, m, "victims") for m in ("ppo", "sac", "single-neat",
                                                                  "frontier-pid")}
    singles = {m: v for m, v in singles.items() if math.isfinite(v)}
    text = ("UC-MESL (learned) confirms more victims than the strongest single-policy "
            "baseline (paper: +18.4% over PPO)")
    if math.isfinite(learned) and singles:
        best = max(singles, key=singles.get)
        out.append(Claim("Sec. 7.6", text, HOLDS if learned > singles[best] else FAILS,
                         f"{learned:.3f} vs {best} {singles[best]:.3f} "
                         f"({_rel(learned, singles[best])})"))
    else:
        out.append(Claim("Sec. 7.6", text, NOT_TESTED, "needs 'learned' and a baseline"))
    return out


def _rel(a: float, b: float) -> str:
    return f"{(a - b) / abs(b):+.1%}" if b else "reference 0"


def _table2_claims(robustness: list[dict[str, Any]]) -> list[Claim]:
    text = "UC-MESL (learned) degrades least (lowest Δ) at every degradation level (H1)"
    by: dict[tuple[str, str], dict[str, float]] = {}
    for r in robustness:
        by.setdefault((r["family"], r["degradation"]), {})[r["method"]] = float(r["delta"])
    groups = {k: v for k, v in by.items() if "learned" in v and len(v) > 1}
    out = []
    if not groups:
        out.append(Claim("Sec. 7.7", text, NOT_TESTED,
                         "needs `evaluate --degradation all` with 'learned' and another method"))
    else:
        bad = [f"{f} {lv}: " + ", ".join(f"{m} {d:.3f}" for m, d in v.items())
               for (f, lv), v in groups.items()
               if not math.isfinite(v["learned"])
               or any(math.isfinite(d) and d < v["learned"] for d in v.values())]
        out.append(Claim("Sec. 7.7", text, FAILS if bad else HOLDS,
                         "; ".join(bad) if bad else f"lowest in {len(groups)} group(s)"))
    text = "Δ grows with the degradation level for every method (low < medium < high)"
    series: dict[tuple[str, str], list[float]] = {}
    for level in ("low", "medium", "high"):
        for r in robustness:
            if r["degradation"] == level:
                series.setdefault((r["family"], r["method"]), []).append(float(r["delta"]))
    full = {k: v for k, v in series.items() if len(v) == 3}
    if not full:
        out.append(Claim("Sec. 7.7", text, NOT_TESTED, "needs levels low, medium and high"))
    else:
        bad = [f"{f} {m}: " + " / ".join(f"{d:.3f}" for d in v) for (f, m), v in full.items()
               if not all(np.isfinite(v)) or not (v[0] < v[1] < v[2])]
        out.append(Claim("Sec. 7.7", text, FAILS if bad else HOLDS,
                         "; ".join(bad) if bad else f"{len(full)} series"))
    return out


def _ablation_claims(results: list[dict[str, Any]]) -> list[Claim]:
    v = {r["method"]: float(r["victims"]["mean"]) for r in results}
    out = []

    def claim(text: str, needs: Sequence[str], test: Callable[[], tuple[bool, str]]) -> None:
        missing = [n for n in needs if n not in v]
        if missing:
            out.append(Claim("Sec. 7.8", text, NOT_TESTED, "missing " + ", ".join(missing)))
        else:
            ok, why = test()
            out.append(Claim("Sec. 7.8", text, HOLDS if ok else FAILS, why))

    others = [k for k in v if k != "full"]
    claim("full UC-MESL confirms more victims than every ablated variant", ["full", *others[:1]],
          lambda: (all(v["full"] > v[k] for k in others),
                   ", ".join(f"{k} {v[k]:.3f}" for k in ["full", *others])))
    components = [k for k in ("no-uncertainty", "fixed-best", "rule-only", "no-dwell") if k in v]
    claim("removing semantics is the largest single-component loss of victims",
          ["no-semantics", *components[:1]],
          lambda: (all(v["no-semantics"] < v[k] for k in components),
                   ", ".join(f"{k} {v[k]:.3f}" for k in ["no-semantics", *components])))
    claim("a randomly chosen fixed skill confirms the fewest victims", ["fixed-random",
                                                                        *others[:1]],
          lambda: (all(v["fixed-random"] <= v[k] for k in v),
                   ", ".join(f"{k} {v[k]:.3f}" for k in sorted(v, key=v.get))))
    return out


def _archive_claims(archives: Sequence[Any]) -> list[Claim]:
    text = "the QD-score (plain sum of Q, Sec. 5.2.3) grows monotonically over the iterations"
    hist = [np.asarray(d.history.get("qd_score", []), dtype=np.float64) for d in archives]
    hist = [h for h in hist if len(h) > 1]
    if not hist:
        return [Claim("Sec. 7.10", text, NOT_TESTED, "no archive with two or more history rows")]
    falls = [int(np.sum(np.diff(h) < -1e-9)) for h in hist]
    return [Claim("Sec. 7.10", text, FAILS if any(falls) else HOLDS,
                  f"falls in {sum(falls)} of {sum(len(h) - 1 for h in hist)} logged steps over "
                  f"{len(hist)} archive(s) (re-evaluation lowers and merges elites)")]


def _switching_claims(results: list[dict[str, Any]]) -> list[Claim]:
    text = "most skill switches co-occur with a > 10% change of h_t, v_max or H_global " \
           "(paper: 92%, learned selector)"
    vals = [r.get("switch_cooccurrence_pooled", math.nan) for r in results
            if r["method"] == "learned" and r.get("switching")]
    vals = [x for x in vals if math.isfinite(x)]
    if not vals:
        return [Claim("Sec. 7.9", text, NOT_TESTED, "no switching of the learned selector")]
    m = float(np.mean(vals))
    return [Claim("Sec. 7.9", text, HOLDS if m > 0.5 else FAILS,
                  f"{m:.0%} (mean over {len(vals)} group(s))")]


def evaluate_claims(summary: dict[str, Any] | None, ablation: dict[str, Any] | None,
                    archives: Sequence[Any]) -> list[Claim]:
    """Every claim the inputs can speak to (and the rest as not tested).

    Args:
        summary: ``summarize_results`` of the evaluation rows, or None.
        ablation: ``summarize_results`` of the ablation rows, or None.
        archives: Archive of the skills archives.
    """
    results = summary["results"] if summary else []
    out = _table1_claims(results)
    out += _table2_claims(summary["robustness"] if summary else [])
    out += _switching_claims(results)
    out += _ablation_claims(ablation["results"] if ablation else [])
    out += _archive_claims(archives)
    return out
