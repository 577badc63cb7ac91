"""Hand-made study files (results, ablation, archives, policy) for the figure and report tests.

The rows are drawn from known distributions, not simulated, so they cost nothing and every
statistic a test checks has an expected value: method m's victims at level l have mean
``VICTIMS[m] - DROP[m] * level_index`` (so Delta grows with the level).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.storage.skill_archives import write_skill_archive
from ucmesl_cli.config import load_config
from ucmesl_cli.experiments.evaluate import TTFV_CENSORING
from ucmesl_cli.storage.ablation_file import save_ablation
from ucmesl_cli.storage.archive_file import load_archive, save_archive
from ucmesl_cli.storage.results_file import EPISODE_KEYS, save_results

T_MAX = 60.0
VICTIMS = {"learned": 2.4, "rule": 2.2, "ppo": 1.9, "frontier-pid": 1.7}
DROP = {"learned": 0.1, "rule": 0.15, "ppo": 0.3, "frontier-pid": 0.35}
LEVELS = ("none", "low", "medium", "high")


def _rows(methods, families, levels, n: int, seed: int,
          victims: dict[str, float], drop: dict[str, float]) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("method", "family", "degradation", "seed",
                                             "episode", "episode_seed", *EPISODE_KEYS,
                                             "switches", "switch_cooccurrence")}
    for family in families:
        for j, level in enumerate(levels):
            for method in methods:
                for e in range(n):
                    mean = victims[method] - drop[method] * j
                    v = float(np.clip(np.round(rng.normal(mean, 0.5)), 0, 4))
                    row = {k: float(rng.uniform(0, 1)) for k in EPISODE_KEYS}
                    row |= {"victims": v, "coverage": float(rng.uniform(0.5, 0.9)),
                            "ttfv": float(rng.uniform(5, T_MAX)) if v else np.nan,
                            "collisions": float(rng.poisson(0.3)),
                            "hazard": float(rng.uniform(0.05, 0.12))}
                    switching = method in ("learned", "rule")
                    row["switches"] = float(rng.integers(1, 5)) if switching else np.nan
                    row["switch_cooccurrence"] = float(rng.uniform(0.6, 1)) if switching \
                        else np.nan
                    for k, val in row.items():
                        cols[k].append(val)
                    cols["method"].append(method)
                    cols["family"].append(family)
                    cols["degradation"].append(level)
                    cols["seed"].append(1000 + e)
                    cols["episode"].append(e)
                    cols["episode_seed"].append(e)
    return {k: (np.array(v, dtype=object) if k in ("method", "family", "degradation")
                else np.array(v, dtype=np.int64) if k in ("seed", "episode", "episode_seed")
                else np.array(v, dtype=np.float64)) for k, v in cols.items()}


def _meta(methods, families, levels, n: int) -> dict:
    return {"methods": list(methods), "missing": {}, "models": {}, "families": list(families),
            "levels": list(levels), "episodes": n, "seed_offset": 0, "t_max": T_MAX,
            "complete": True, "ttfv_censoring": TTFV_CENSORING}


def write_results(path: Path, *, methods=tuple(VICTIMS), families=("rubble", "flood"),
                  levels=LEVELS, n: int = 8, seed: int = 0) -> Path:
    """A results file of ``n`` episodes per (method, family, level)."""
    rows = _rows(methods, families, levels, n, seed, VICTIMS, DROP)
    return save_results(path, rows, load_config("smoke").to_json(),
                        _meta(methods, families, levels, n))


ABLATION_VICTIMS = {"full": 2.4, "no-semantics": 1.8, "no-uncertainty": 2.0,
                    "fixed-best": 1.9, "fixed-random": 1.4, "rule-only": 2.2, "no-dwell": 2.1}


def write_ablation(path: Path, *, n: int = 8) -> Path:
    """An ablation file: every Table 3 variant on rubble at level low."""
    variants = tuple(ABLATION_VICTIMS)
    rows = _rows(variants, ("rubble",), ("low",), n, 1, ABLATION_VICTIMS,
                 dict.fromkeys(variants, 0.0))
    meta = _meta(variants, ("rubble",), ("low",), n) | {"reference": "full", "selectors": {}}
    return save_ablation(path, rows, load_config("smoke").to_json(), meta, {})


def write_grown_archive(path: Path, *, seed: int = 0, k: int = 9) -> Path:
    """A skill archive whose history has 20 rows: coverage rising to the archive's, the
    plain QD-score falling (new cells with negative Q), as in a short real run."""
    write_skill_archive(path, k=k, seed=seed)
    data = load_archive(path)
    cells = int(np.prod(data.grid))
    rng = np.random.default_rng(seed)
    filled = np.maximum(1, np.round(np.linspace(1, k, 20))).astype(int)
    per_cell = -1.0 + np.cumsum(rng.uniform(0, 0.05, 20))
    history = {"iteration": np.arange(1, 21), "coverage": filled / cells,
               "qd_score": filled * per_cell, "max_q": per_cell + 1, "mean_q": per_cell,
               "evaluations": np.arange(1, 21) * 10, "robot_steps": np.arange(1, 21) * 100,
               "wall_time": np.linspace(0.1, 2.0, 20)}
    save_archive(path.with_suffix(".tmp.h5"), data.elite_grid, data.config_json,
                 data.normalization, history, data.loop_state)
    path.with_suffix(".tmp.h5").replace(path)
    return path


TRACE_STEPS = 200
"""Steps (0.1 s each) of every episode of :func:`write_traced_results`."""
RULE1_STEPS = (80, 100)
"""Steps [a, b) on which h_t is above h_crit (0.75) in the switching episodes."""
CONFIRM_STEP = 150


def _switching_trace(e: int) -> dict[str, np.ndarray]:
    """A rule-selector episode: frontier exploration, a heat pocket (Rule 1, the minimum-risk
    skill), then a victim approach and a confirmation at ``CONFIRM_STEP``."""
    s = TRACE_STEPS
    t = (np.arange(s) + 1) * 0.1
    g = np.zeros((s, 8), dtype=np.float32)
    g[:, 1] = np.linspace(0.9, 0.4, s)  # H_global falls as the map fills
    a, b = RULE1_STEPS
    g[a:b, 4] = 0.85  # h_t over h_crit
    g[120:, 5] = np.linspace(0.5, 0.9, s - 120)  # v_max rises toward the victim
    elite = np.zeros(s, dtype=np.int16)
    elite[a:b] = 1
    elite[120:] = 2
    descriptors = np.array([[0.2, 0.8, 0.5], [0.05, 0.5, 0.5], [0.2, 0.2, 0.5]], np.float32)
    cells = np.array([[2, 8, 4], [0, 5, 4], [2, 2, 4]], dtype=np.int16)
    rule = np.full(s, 5, dtype=np.int16)
    rule[a:b] = 1
    rule[120:] = 3
    switched = np.zeros(s, dtype=bool)
    switched[[a, b, 120]] = True
    confirmed = np.zeros(s, dtype=bool)
    confirmed[CONFIRM_STEP + e] = True
    return {"t": t.astype(np.float32), "g": g, "elite": elite, "cell": cells[elite],
            "descriptor": descriptors[elite], "region": np.array([0, 2, 1], np.int16)[elite],
            "rule": rule, "rule1": g[:, 4] >= 0.75, "queried": switched.copy(),
            "switched": switched, "confirmed": confirmed,
            "true_pose": np.zeros((s, 3), np.float32)}


def _fixed_trace() -> dict[str, np.ndarray]:
    s = TRACE_STEPS
    return {"t": ((np.arange(s) + 1) * 0.1).astype(np.float32),
            "g": np.zeros((s, 8), np.float32), "elite": np.full(s, -1, np.int16),
            "cell": np.full((s, 3), -1, np.int16), "descriptor": np.full((s, 3), np.nan,
                                                                         np.float32),
            "region": np.full(s, -1, np.int16), "rule": np.full(s, -1, np.int16),
            "rule1": np.zeros(s, bool), "queried": np.zeros(s, bool),
            "switched": np.zeros(s, bool), "confirmed": np.zeros(s, bool),
            "true_pose": np.zeros((s, 3), np.float32)}


def write_traced_results(path: Path, *, n: int = 2) -> Path:
    """A results file with per-step traces (as ``evaluate --trace`` writes them) of the rule
    selector and Frontier+PID (no skills), ``n`` episodes each, on rubble at level low."""
    methods = ("rule", "frontier-pid")
    rows = _rows(methods, ("rubble",), ("low",), n, 2, VICTIMS, DROP)
    traces = [_switching_trace(e) if m == "rule" else _fixed_trace()
              for m, e in zip(rows["method"], rows["episode"], strict=True)]
    return save_results(path, rows, load_config("smoke").to_json(),
                        _meta(methods, ("rubble",), ("low",), n), traces)
