"""The numbers the paper prints (Tables 1-3, Sec. 7.5, Sec. 7.9), for reports beside ours.

Every value is a literal copied from the paper's text: ``(mean, std)`` per cell. Metric keys
are the results file's (``victims``, ``ttfv``, ``hazard``, ``coverage``, ``collisions``);
method and variant keys are ``experiments.methods.METHODS``' and ``ablation.VARIANTS``'.
"""

from __future__ import annotations

Cell = tuple[float, float]
"""(mean, std) as printed."""

_T1_METRICS = ("victims", "ttfv", "hazard", "coverage", "collisions")


def _rows(text: dict[str, tuple[float, ...]]) -> dict[str, dict[str, Cell]]:
    return {m: {k: (v[2 * i], v[2 * i + 1]) for i, k in enumerate(_T1_METRICS)}
            for m, v in text.items()}


TABLE1: dict[str, dict[str, dict[str, Cell]]] = {
    "rubble": _rows({
        "learned": (2.41, 0.41, 118.2, 22.4, 0.072, 0.019, 0.813, 0.064, 0.13, 0.35),
        "rule": (2.28, 0.48, 131.7, 27.3, 0.079, 0.021, 0.792, 0.071, 0.17, 0.41),
        "single-neat": (1.93, 0.52, 172.4, 35.6, 0.118, 0.034, 0.721, 0.078, 0.44, 0.68),
        "frontier-pid": (1.77, 0.61, 198.7, 44.2, 0.091, 0.028, 0.754, 0.082, 0.28, 0.52),
        "ppo": (2.01, 0.55, 159.3, 31.8, 0.104, 0.031, 0.735, 0.079, 0.38, 0.63),
        "sac": (1.88, 0.58, 181.2, 39.4, 0.112, 0.036, 0.710, 0.083, 0.51, 0.74)}),
    "flood": _rows({
        "learned": (2.18, 0.44, 143.8, 28.6, 0.061, 0.017, 0.776, 0.072, 0.09, 0.29),
        "rule": (2.04, 0.51, 158.3, 31.4, 0.068, 0.022, 0.751, 0.080, 0.14, 0.37),
        "single-neat": (1.71, 0.55, 203.5, 42.1, 0.103, 0.031, 0.673, 0.091, 0.52, 0.72),
        "frontier-pid": (1.55, 0.63, 228.4, 48.7, 0.083, 0.026, 0.701, 0.084, 0.31, 0.56),
        "ppo": (1.82, 0.57, 188.7, 38.2, 0.097, 0.029, 0.692, 0.086, 0.47, 0.69),
        "sac": (1.68, 0.60, 215.6, 44.9, 0.108, 0.033, 0.668, 0.094, 0.58, 0.79)}),
    "urban": _rows({
        "learned": (2.31, 0.43, 127.4, 24.8, 0.081, 0.022, 0.798, 0.069, 0.16, 0.39),
        "rule": (2.15, 0.49, 144.6, 29.7, 0.091, 0.026, 0.773, 0.076, 0.22, 0.46),
        "single-neat": (1.84, 0.54, 185.2, 38.4, 0.131, 0.038, 0.706, 0.082, 0.61, 0.79),
        "frontier-pid": (1.69, 0.65, 211.3, 47.5, 0.097, 0.030, 0.738, 0.087, 0.35, 0.59),
        "ppo": (1.92, 0.57, 172.8, 34.6, 0.119, 0.034, 0.720, 0.081, 0.53, 0.72),
        "sac": (1.79, 0.61, 198.4, 41.3, 0.127, 0.039, 0.699, 0.090, 0.66, 0.83)}),
}
"""Table 1: family -> method -> metric -> (mean, std), degradation ``low``, 30 seeds."""

TABLE2: dict[str, dict[str, Cell]] = {
    "low": {"learned": (0.042, 0.018), "rule": (0.051, 0.022),
            "single-neat": (0.131, 0.041), "ppo": (0.112, 0.038)},
    "medium": {"learned": (0.064, 0.024), "rule": (0.078, 0.029),
               "single-neat": (0.218, 0.057), "ppo": (0.187, 0.051)},
    "high": {"learned": (0.083, 0.031), "rule": (0.102, 0.036),
             "single-neat": (0.297, 0.074), "ppo": (0.253, 0.068)},
}
"""Table 2 (rubble): level -> method -> Delta of victims (mean, std over 30 seeds)."""
TABLE2_FAMILY = "rubble"

TABLE3: dict[str, dict[str, Cell]] = {
    v: {k: (x[2 * i], x[2 * i + 1]) for i, k in enumerate(("victims", "ttfv", "hazard",
                                                              "collisions"))}
    for v, x in {
        "full": (2.41, 0.41, 118.2, 22.4, 0.072, 0.019, 0.13, 0.35),
        "no-semantics": (1.87, 0.55, 181.4, 37.8, 0.104, 0.031, 0.39, 0.63),
        "no-uncertainty": (2.01, 0.50, 163.7, 33.1, 0.091, 0.027, 0.29, 0.55),
        "fixed-best": (1.96, 0.53, 155.8, 30.4, 0.114, 0.034, 0.41, 0.66),
        "fixed-random": (1.44, 0.68, 244.3, 55.7, 0.143, 0.048, 0.72, 0.89),
        "rule-only": (2.28, 0.48, 131.7, 27.3, 0.079, 0.021, 0.17, 0.41),
        "no-dwell": (2.18, 0.46, 141.9, 29.8, 0.088, 0.024, 0.24, 0.49),
    }.items()}
"""Table 3 (rubble, low degradation): variant -> metric -> (mean, std)."""

SEC75: dict[str, Cell] = {
    "coverage": (0.648, 0.021),
    "filled": (518.0, float("nan")),
    "qd_score": (2847.0, 183.0),
    "mean_q": (5.48, 0.31),
    "max_q": (8.92, 0.44),
    "min_q": (0.87, 0.18),
    "mean_hidden_nodes": (22.4, 6.3),
    "mean_connections": (118.7, 34.2),
}
"""Sec. 7.5 archive diagnostics after 5000 iterations (mean ± std over 5 runs). The QD-score
is the plain sum of Q: every elite's Q is positive there (min 0.87), so an offset of 0."""

SEC79 = {"switches_per_min": (1.8, 0.6), "switch_cooccurrence_pooled": (0.92, float("nan"))}
"""Sec. 7.9: switches per minute of the learned selector and the share of switches that
co-occur with a > 10% change of h_t, v_max or H_global."""
