"""The semi-Markov communications outage process of Sec. 7.3.

The link alternates between outages of LogNormal(outage_mu, outage_sigma) s and available
periods of LogNormal(available_mu, available_sigma) s. Each episode starts in the process's
stationary regime, so the outage fraction is right from t = 0 rather than only after the
first cycle: the initial state is an outage with probability E[out] / (E[out] + E[avail]),
and the time left in it is the residual life of a length-biased period.

The Sec. 5.3 training randomisation gives an outage rate lambda in [0, 0.05] 1/s instead:
available periods keep their log-std but have mean 1 / lambda, so lambda = 0 never drops the
link and larger lambda means more frequent outages of the same length.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import CommsConfig
from ucmesl_cli.streams import RowStreams, as_streams


def _lognormal_mean(mu: np.ndarray | float, sigma: float) -> np.ndarray | float:
    return np.exp(mu + 0.5 * sigma * sigma)


def _available_mu(cfg: CommsConfig, outage_rate: np.ndarray) -> np.ndarray:
    """Log-mean of the available duration whose mean is 1 / outage_rate (inf where rate 0)."""
    with np.errstate(divide="ignore"):
        # E[LogNormal(mu, s)] = exp(mu + s^2 / 2) = 1 / lambda.
        return -np.log(outage_rate) - 0.5 * cfg.available_sigma ** 2


def default_outage_rate(cfg: CommsConfig) -> float:
    """The lambda (1/s) equivalent to the Sec. 7.3 available duration: 1 / E[d_avail]."""
    return float(1.0 / _lognormal_mean(cfg.available_mu, cfg.available_sigma))


def steady_state_outage_fraction(cfg: CommsConfig, outage_rate: float | None = None) -> float:
    """Long-run fraction of time in outage, E[d_out] / (E[d_out] + E[d_avail]) (Sec. 7.3).

    Args:
        cfg: the outage model.
        outage_rate: lambda in 1/s; None uses ``cfg.outage_rate``, and if that is None too,
            the LogNormal(available_mu, available_sigma) available periods.
    """
    rate = cfg.outage_rate if outage_rate is None else outage_rate
    mean_out = float(_lognormal_mean(cfg.outage_mu, cfg.outage_sigma))
    if rate is None:
        mean_avail = float(_lognormal_mean(cfg.available_mu, cfg.available_sigma))
    elif rate < 0:
        raise ValueError(f"outage_rate must be >= 0, got {rate}")
    elif rate == 0:
        return 0.0
    else:
        mean_avail = 1.0 / rate
    return mean_out / (mean_out + mean_avail)


class CommsProcess:
    """Comms availability c_t of n episodes (Sec. 7.3).

    Attributes:
        n: number of episodes.
    """

    def __init__(self, n: int, cfg: CommsConfig, enabled: np.ndarray, rng: RowStreams | np.random.Generator,
                 outage_rate: np.ndarray | None = None) -> None:
        """Args:
            n: number of episodes.
            cfg: the outage model.
            enabled: (n,) bool; disabled episodes always have c_t = 1.
            rng: the episodes' random streams (one row each).
            outage_rate: optional (n,) lambda in 1/s (Sec. 5.3); None uses ``cfg.outage_rate``
                for every episode, or the Sec. 7.3 available durations if that is None too.

        Raises:
            ValueError: wrong shapes or a negative rate.
        """
        enabled = np.asarray(enabled, dtype=bool)
        if enabled.shape != (n,):
            raise ValueError(f"enabled must have shape ({n},), got {enabled.shape}")
        if outage_rate is None and cfg.outage_rate is not None:
            outage_rate = np.full(n, cfg.outage_rate)
        self.n = n
        self.cfg = cfg
        self._rng = as_streams(rng, n)
        if outage_rate is None:
            self._mu_avail = np.full(n, cfg.available_mu)
            never = np.zeros(n, dtype=bool)
        else:
            rate = np.asarray(outage_rate, dtype=np.float64)
            if rate.shape != (n,):
                raise ValueError(f"outage_rate must have shape ({n},), got {rate.shape}")
            if np.any(rate < 0) or not np.all(np.isfinite(rate)):
                raise ValueError("outage_rate must be finite and >= 0")
            never = rate == 0
            self._mu_avail = np.where(never, 0.0, _available_mu(cfg, np.where(never, 1.0, rate)))
        self._static = ~enabled | never
        self._outage = np.zeros(n, dtype=bool)
        self._remaining = np.full(n, np.inf)
        self._stationary_start(np.arange(n))

    def _stationary_start(self, idx: np.ndarray) -> None:
        """Draw the initial state of episodes ``idx`` from the stationary regime."""
        c = self.cfg
        mean_out = _lognormal_mean(c.outage_mu, c.outage_sigma)
        mean_avail = _lognormal_mean(self._mu_avail[idx], c.available_sigma)
        static = self._static[idx]
        p_out = np.where(static, 0.0, mean_out / (mean_out + mean_avail))
        outage = self._rng.random(None, rows=idx) < p_out
        mu = np.where(outage, c.outage_mu, self._mu_avail[idx])
        sigma = np.where(outage, c.outage_sigma, c.available_sigma)
        # Residual life = U * (length-biased period); LogNormal(mu, s) length-biased is
        # LogNormal(mu + s^2, s).
        biased = np.exp(mu + sigma * sigma + sigma * self._rng.standard_normal(None, rows=idx))
        remaining = self._rng.random(None, rows=idx) * biased
        remaining[static] = np.inf
        self._outage[idx] = outage
        self._remaining[idx] = remaining

    def reset_rows(self, rows: np.ndarray, enabled: np.ndarray,
                   outage_rate: np.ndarray | None = None) -> None:
        """Episodes ``rows`` start again (new ``enabled`` flags and rates, as in ``__init__``,
        one per row); the other episodes are untouched."""
        rows = np.asarray(rows, dtype=np.int64)
        c = self.cfg
        if outage_rate is None and c.outage_rate is not None:
            outage_rate = np.full(rows.size, c.outage_rate)
        if outage_rate is None:
            self._mu_avail[rows] = c.available_mu
            never = np.zeros(rows.size, dtype=bool)
        else:
            rate = np.asarray(outage_rate, dtype=np.float64).reshape(rows.size)
            if np.any(rate < 0) or not np.all(np.isfinite(rate)):
                raise ValueError("outage_rate must be finite and >= 0")
            never = rate == 0
            self._mu_avail[rows] = np.where(never, 0.0,
                                            _available_mu(c, np.where(never, 1.0, rate)))
        self._static[rows] = ~np.asarray(enabled, dtype=bool).reshape(rows.size) | never
        self._stationary_start(rows)

    def _draw(self, outage: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Fresh period lengths for episodes ``idx`` entering state ``outage[idx]``."""
        c = self.cfg
        out = outage[idx]
        mu = np.where(out, c.outage_mu, self._mu_avail[idx])
        sigma = np.where(out, c.outage_sigma, c.available_sigma)
        return np.exp(mu + sigma * self._rng.standard_normal(None, rows=idx))

    @property
    def available(self) -> np.ndarray:
        """(n,) float c_t in {0, 1} of the current state."""
        return (~self._outage).astype(np.float64)

    def step(self, dt: float | np.ndarray) -> np.ndarray:
        """Advance by ``dt`` s (one for all or (n,) per episode; 0 leaves an episode as it
        is); returns (n,) float c_t in {0, 1} at the end of the step."""
        available = np.empty(self.n)
        if isinstance(dt, float | int):
            expired = _tick(self._remaining, _NO_DT, float(dt), self._outage, available)
        elif isinstance(dt, np.ndarray) and dt.shape == (self.n,) and dt.dtype == np.float64:
            expired = _tick(self._remaining, np.ascontiguousarray(dt), 0.0, self._outage,
                            available)
        else:
            self._remaining -= dt
            expired = True
        if not expired:
            return available
        expired = self._remaining <= 0.0
        while expired.any():
            idx = np.flatnonzero(expired)
            self._outage[idx] = ~self._outage[idx]
            self._remaining[idx] += self._draw(self._outage, idx)
            expired = self._remaining <= 0.0
        return (~self._outage).astype(np.float64)


_NO_DT = np.zeros(0)


@njit(cache=True)
def _tick(remaining, dt_rows, dt, outage, available):  # pragma: no cover
    """``remaining -= dt`` (``dt_rows`` (n,) if given, else the scalar ``dt``) and the
    availability ``(~outage).astype(float64)``; True if some period expired (the caller then
    draws and recomputes the availability)."""
    expired = False
    per_row = dt_rows.size > 0
    for b in range(remaining.size):
        remaining[b] -= dt_rows[b] if per_row else dt
        if remaining[b] <= 0.0:
            expired = True
        available[b] = 0.0 if outage[b] else 1.0
    return expired
