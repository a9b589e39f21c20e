"""Confidence intervals on one binomial success rate: Wilson's score interval or Clopper-Pearson's exact one.

Both take success and trial counts (scalars or numpy arrays) and return fractions in [0, 1]. A pooled
rate (trials of several tasks and seeds added up) treats every trial as an independent draw of one
rate, so its interval ignores the spread between tasks and seeds: it is a floor on the uncertainty of
a cell, not its CI (that is the bootstrap over tasks).
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from ..errors import ParamError
from .spec import INTERVALS

INTERVAL_NAMES = {"wilson": "Wilson score", "exact": "Clopper-Pearson exact"}


def wilson(successes, trials, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson's score interval: the rates whose score test at `level` does not reject; never leaves [0, 1]."""
    x, n = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    z = NormalDist().inv_cdf((1 + level) / 2)  # as scipy's norm.ppf to 1e-15, without importing scipy.stats
    p = x / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def clopper_pearson(successes, trials, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The exact interval from beta quantiles: covers at least `level` for every true rate (conservative)."""
    from scipy import stats as sps  # only here: importing it costs more than a whole `smva stats`

    x, n = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    alpha = 1 - level
    with np.errstate(invalid="ignore"):  # beta(0, .) at the edges: replaced by 0 and 1 below
        low = np.where(x == 0, 0.0, sps.beta.ppf(alpha / 2, x, n - x + 1))
        high = np.where(x == n, 1.0, sps.beta.ppf(1 - alpha / 2, x + 1, n - x))
    return low, high


def rate_interval(successes, trials, level: float = 0.95, method: str = "wilson") -> tuple[np.ndarray, np.ndarray]:
    if method not in INTERVALS:
        raise ParamError("interval", f"must be one of {', '.join(INTERVALS)} (got {method!r})")
    return (wilson if method == "wilson" else clopper_pearson)(successes, trials, level)


@dataclass(frozen=True)
class Proportion:
    """Successes out of trials, with the rate and its interval in percent."""

    successes: int
    trials: int
    low: float
    high: float

    @property
    def rate(self) -> float:
        return 100.0 * self.successes / self.trials


def proportions(counts: dict, level: float, method: str) -> dict:
    """{key: (successes, trials)} -> {key: Proportion}, all intervals computed in one vectorised call."""
    keys = list(counts)
    if not keys:
        return {}
    x, n = np.array([counts[k] for k in keys]).T
    low, high = rate_interval(x, n, level, method)
    return {k: Proportion(int(a), int(b), 100.0 * lo, 100.0 * hi) for k, a, b, lo, hi in zip(keys, x, n, low, high)}
