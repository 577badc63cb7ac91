"""Summary statistics and tests of the result tables (Tables 1-2, Sec. 7.6-7.7).

Pure functions over 1-D samples (one value per evaluation episode):

* :func:`summarize`: mean, sample standard deviation (ddof = 1) and a 95% percentile
  bootstrap confidence interval of the mean (``scipy.stats.bootstrap``, fixed seed);
* :func:`censored_ttfv`: time to first victim with "no victim found" counted as the
  mission length (right-censored at T_max);
* :func:`degradation_delta`: Table 2's Delta = (clean - degraded) / (clean + eps) of the mean
  victims (a ratio of means), with a paired bootstrap interval over scenarios, and the
  absolute paired difference mean(clean - degraded) with its own interval;
* :func:`offset_qd_score`, :func:`qd_offset`: the QD-score with pyribs' ``qd_score_offset``
  subtracted per elite, which grows as cells fill or improve and falls only where
  re-evaluation lowers an elite's mean Q or moves it into an occupied cell (Sec. 7.10);
* :func:`compare`: the relative difference of two methods' means and a two-sided
  Mann-Whitney U test;
* :func:`rank_marks`: best / second-best per column, direction-aware.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ucmesl_cli import seeds

CONFIDENCE = 0.95
"""Level of every confidence interval (ours)."""
N_RESAMPLES = 9999
"""Bootstrap resamples (scipy's default)."""
BOOTSTRAP_SEED = 0
"""Seed of the bootstrap stream: a sample always gets the same interval."""
DELTA_EPS = 1e-6
"""epsilon of Table 2's Delta (Sec. 7.7 leaves it open; ours)."""


@dataclass(frozen=True)
class Summary:
    """Mean, spread and interval of one sample."""

    n: int
    """Finite values used."""
    mean: float
    std: float
    """Sample standard deviation (ddof = 1); NaN below two values."""
    ci: tuple[float, float]
    """95% percentile bootstrap interval of the mean; NaN below two values."""

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["ci"] = list(self.ci)
        return d


def _rng() -> np.random.Generator:
    return seeds.generator(BOOTSTRAP_SEED, seeds.BOOTSTRAP)


def _finite(x: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def bootstrap_ci(x: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of ``x`` (NaNs dropped; fixed seed)."""
    a = _finite(x)
    if len(a) < 2:
        return (float("nan"), float("nan"))
    if np.all(a == a[0]):  # no spread: every resample has the same mean
        return (float(a[0]), float(a[0]))
    from scipy import stats  # here: scipy.stats costs ~1 s to import, and reading an
    # archive (inspect-archive's QD-score offset) needs none of it

    res = stats.bootstrap((a,), np.mean, confidence_level=CONFIDENCE, n_resamples=N_RESAMPLES,
                          method="percentile", vectorized=True, rng=_rng())
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def summarize(x: Sequence[float] | np.ndarray) -> Summary:
    """Mean, sample std and bootstrap CI of the finite values of ``x``."""
    a = _finite(x)
    n = len(a)
    return Summary(n=n, mean=float(a.mean()) if n else float("nan"),
                   std=float(a.std(ddof=1)) if n > 1 else float("nan"), ci=bootstrap_ci(a))


def censored_ttfv(ttfv: Sequence[float] | np.ndarray, t_max: float) -> np.ndarray:
    """TTFV per episode with "no confirmed victim" (NaN) counted as ``t_max`` seconds."""
    a = np.asarray(ttfv, dtype=np.float64)
    return np.where(np.isfinite(a), np.minimum(a, t_max), float(t_max))


def delta(clean: float, degraded: float, eps: float = DELTA_EPS) -> float:
    """Table 2: (clean - degraded) / (clean + eps)."""
    return (clean - degraded) / (clean + eps)


def degradation_delta(clean: Sequence[float] | np.ndarray,
                      degraded: Sequence[float] | np.ndarray,
                      eps: float = DELTA_EPS) -> dict[str, object]:
    """Delta of the means of paired samples (same scenarios clean and degraded).

    Returns ``delta``, ``ci`` (paired percentile bootstrap over scenarios, fixed seed),
    ``difference`` = mean(clean - degraded) with ``difference_ci`` (the same resamples'
    scheme) and ``n``. Delta is a ratio of means, not a mean of per-episode ratios: one
    episode without a victim in the clean run would otherwise divide by eps. When no clean
    episode found a victim (a clean mean of 0) there is nothing to lose: Delta and its
    interval are NaN (undefined), not -degraded / eps; the difference stays defined.
    """
    c = np.asarray(clean, dtype=np.float64)
    d = np.asarray(degraded, dtype=np.float64)
    if c.shape != d.shape:
        raise ValueError(f"paired samples must have one shape, got {c.shape} and {d.shape}")
    n = len(c)
    nan2 = [float("nan"), float("nan")]
    if n == 0:
        return {"delta": float("nan"), "ci": nan2, "difference": float("nan"),
                "difference_ci": nan2, "n": 0}
    difference = float((c - d).mean())
    difference_ci = list(bootstrap_ci(c - d))
    if float(c.mean()) == 0.0:
        return {"delta": float("nan"), "ci": nan2, "difference": difference,
                "difference_ci": difference_ci, "n": n}
    value = delta(float(c.mean()), float(d.mean()), eps)
    ci = (float("nan"), float("nan"))
    if n >= 2:
        if np.all(c == c[0]) and np.all(d == d[0]):
            ci = (value, value)
        else:
            from scipy import stats

            res = stats.bootstrap(
                (c, d), lambda a, b, axis=-1: delta(a.mean(axis=axis), b.mean(axis=axis), eps),
                paired=True, vectorized=True, confidence_level=CONFIDENCE,
                n_resamples=N_RESAMPLES, method="percentile", rng=_rng())
            ci = (float(res.confidence_interval.low), float(res.confidence_interval.high))
    return {"delta": value, "ci": list(ci), "difference": difference,
            "difference_ci": difference_ci, "n": n}


def qd_offset(quality: Sequence[float] | np.ndarray,
              history: dict[str, np.ndarray] | None = None, cells: int | None = None) -> float:
    """The QD-score offset of an archive: a lower bound of every Q it ever held (<= 0).

    pyribs subtracts ``qd_score_offset`` from every elite's objective before summing, so
    that an elite with a negative objective still adds to the score; it asks for a lower
    bound of the objective. Q (Sec. 5.2.2) has none a priori (collisions are unbounded),
    so this takes the lowest bound the archive's own record shows: the lowest elite Q and,
    per logged history step, the mean Q of the cells filled in it (Delta QD / Delta filled,
    a bound the step's new elites cannot all lie above), rounded down to an integer.

    Args:
        quality: (n,) Q of the elites now in the archive.
        history: the archive's ``/history`` (``qd_score``, ``coverage``), or None.
        cells: cells of the grid (for ``coverage`` -> filled), with ``history``.

    Returns:
        A non-positive whole number; 0 when no Q was ever negative.
    """
    q = _finite(quality)
    low = float(q.min()) if len(q) else 0.0
    if history is not None and cells and len(history.get("qd_score", [])) > 1:
        qd = np.asarray(history["qd_score"], dtype=np.float64)
        filled = np.rint(np.asarray(history["coverage"], dtype=np.float64) * cells)
        grew = np.diff(filled) > 0
        if grew.any():
            low = min(low, float(np.min(np.diff(qd)[grew] / np.diff(filled)[grew])))
    return float(min(0.0, np.floor(low)))


def offset_qd_score(qd_score: float | np.ndarray, filled: float | np.ndarray,
                    offset: float) -> float | np.ndarray:
    """QD-score with ``offset`` subtracted per elite: sum(Q - offset) = sum(Q) - offset n."""
    return np.asarray(qd_score, dtype=np.float64) - offset * np.asarray(filled,
                                                                         dtype=np.float64)


def relative_difference(value: float, reference: float) -> float:
    """(value - reference) / |reference|; NaN when the reference is 0."""
    if reference == 0 or not np.isfinite(reference):
        return float("nan")
    return (value - reference) / abs(reference)


def mann_whitney(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float:
    """Two-sided Mann-Whitney U p-value of ``x`` against ``y`` (finite values).

    Two samples of one and the same constant value give p = 1 (scipy returns NaN); fewer
    than one value on either side gives NaN.
    """
    a, b = _finite(x), _finite(y)
    if not len(a) or not len(b):
        return float("nan")
    if np.all(a == a[0]) and np.all(b == a[0]):
        return 1.0
    from scipy import stats

    return float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)


def compare(x: Sequence[float] | np.ndarray, reference: Sequence[float] | np.ndarray
            ) -> dict[str, float]:
    """``x`` against ``reference``: their means, relative difference and MWU p-value."""
    mx, mr = float(np.mean(_finite(x))), float(np.mean(_finite(reference)))
    return {"mean": mx, "reference_mean": mr, "relative_difference": relative_difference(mx, mr),
            "p_value": mann_whitney(x, reference)}


def rank_marks(means: Sequence[float], higher_is_better: bool) -> list[str]:
    """``"best"``, ``"second"`` or ``""`` per entry (ties share a rank; NaN never ranks)."""
    m = np.asarray(means, dtype=np.float64)
    distinct = np.unique(m[np.isfinite(m)])
    if higher_is_better:
        distinct = distinct[::-1]
    out = []
    for v in m:
        if not np.isfinite(v):
            out.append("")
        elif v == distinct[0]:
            out.append("best")
        elif len(distinct) > 1 and v == distinct[1]:
            out.append("second")
        else:
            out.append("")
    return out
