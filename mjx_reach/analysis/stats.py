"""Seed statistics (honest numbers across replicates).

- Aggregates: mean, interquartile mean (IQM, the mean of the middle 50%), 95% bootstrap
  confidence intervals (``scipy.stats.bootstrap``): the percentile interval by default
  (:data:`CI_METHOD`, the field's standard, as rliable computes it), BCa as an option
  (percentile where BCa is undefined); a degenerate all-equal sample gets the zero-width
  interval at its value.
- The probability of improvement between two groups (Mann-Whitney U / (n m), ties
  counting one half).
- "k of n seeds": the fraction with its 95% Wilson score interval
  (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``).
- Tolerance intervals: distribution-free (order-statistic) intervals that hold a fraction
  ``coverage`` of seeds with confidence ``confidence``; None where n is too small for one.

Expert allocation (which expert each condition uses, specialisation, runner-up gate) is
in :mod:`mjx_reach.analysis.allocation`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import stats

CI_METHODS = ("percentile", "BCa")
CI_METHOD = "percentile"
"""The bootstrap interval :func:`bootstrap_ci` and :func:`aggregate` give by default: the
percentile interval, the field's standard (rliable's stratified bootstrap; Agarwal et al.
2021). "BCa" is the option: where many seeds sit tied at the ceiling its bias and
acceleration corrections pull the interval in to the estimate (16 seeds, twelve at 96.9%:
BCa [96.5, 96.9] against percentile [88.9, 96.9]; issue 30)."""


class Aggregate(NamedTuple):
    n: int
    mean: float
    iqm: float
    ci_low: float
    ci_high: float


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: ``scipy.stats.trim_mean`` cutting 25% at each end."""
    values = np.asarray(values, np.float64)
    return float(stats.trim_mean(values, 0.25)) if values.size else float("nan")


def interquartile_mean(values, axis=-1):
    """The IQM along ``axis`` (vectorised over the others: the bootstrap's resamples)."""
    return stats.trim_mean(values, 0.25, axis=axis)


def bootstrap_ci(
    values: Sequence[float],
    statistic=np.mean,
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
    method: str = CI_METHOD,
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``statistic`` (vectorised: it takes an ``axis``
    keyword, as ``np.mean`` and ``interquartile_mean`` do) by ``method``, "percentile" or
    "BCa" (:data:`CI_METHOD`); BCa falls back to the percentile interval where it is
    undefined. (v, v) when every value equals v, (nan, nan) for fewer than two values."""
    if method not in CI_METHODS:
        raise ValueError(f"unknown bootstrap method {method!r}: use one of {CI_METHODS}")
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if values.size < 2:
        return float("nan"), float("nan")
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(seed)

    def stat(sample, axis=-1):
        return statistic(sample, axis=axis)

    for name in dict.fromkeys((method, "percentile")):
        # BCa is undefined for nearly constant samples (scipy warns and returns nan): the
        # percentile interval is the fallback, so the warning is only noise here.
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap(
                (values,),
                stat,
                confidence_level=confidence,
                n_resamples=n_resamples,
                method=name,
                random_state=rng,
                vectorized=True,
            )
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(low) and np.isfinite(high):
            return low, high
    return float("nan"), float("nan")


def aggregate(values: Sequence[float], seed: int = 0, method: str = CI_METHOD) -> Aggregate:
    """n, mean, IQM and the 95% bootstrap CI of the IQM (``method``: :func:`bootstrap_ci`)."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    low, high = bootstrap_ci(values, statistic=interquartile_mean, seed=seed, method=method)
    mean = float(values.mean()) if values.size else float("nan")
    return Aggregate(int(values.size), mean, iqm(values), low, high)


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + P(X = Y) / 2 over independent draws, from the Mann-Whitney U statistic:
    1.0 when every x beats every y, 0.5 for identical samples."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.size == 0 or y.size == 0:
        return float("nan")
    u = stats.mannwhitneyu(x, y, alternative="two-sided").statistic
    return float(u / (x.size * y.size))


def success_distribution(values: Sequence[float], bins: int = 10) -> pd.DataFrame:
    """How many seeds reached each band of success (0-10%, ..., 90-100%)."""
    edges = np.linspace(0, 1, bins + 1)
    counts, _ = np.histogram(np.clip(values, 0, 1), bins=edges)
    return pd.DataFrame({"low": edges[:-1], "high": edges[1:], "seeds": counts})


# ------------------------------------------------------------------ k of n seeds
class Proportion(NamedTuple):
    """k of n seeds, with the 95% Wilson score interval of the fraction."""

    k: int
    n: int
    fraction: float
    ci_low: float
    ci_high: float


def proportion(mask: Sequence[bool] | np.ndarray, confidence: float = 0.95) -> Proportion:
    """The fraction of True in ``mask`` and its Wilson interval (NaN for no values)."""
    mask = np.asarray(mask, bool)
    return proportion_of(int(mask.sum()), int(mask.size), confidence)


def proportion_of(k: int, n: int, confidence: float = 0.95) -> Proportion:
    """``k`` of ``n`` and the Wilson score interval of ``k / n``."""
    if n == 0:
        return Proportion(0, 0, float("nan"), float("nan"), float("nan"))
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence, method="wilson")
    return Proportion(int(k), int(n), k / n, float(ci.low), float(ci.high))


# ------------------------------------------------------------------ tolerance intervals
class Tolerance(NamedTuple):
    """A distribution-free tolerance interval: at least ``coverage`` of the population
    lies in ``[low, high]`` with confidence ``confidence``; ``low`` is the ``r``-th
    smallest of n values and ``high`` the ``s``-th largest (``s = 0``: no upper bound,
    a one-sided interval)."""

    n: int
    low: float
    high: float
    r: int
    s: int
    coverage: float
    confidence: float  # the confidence these order statistics reach (>= the one asked)


def order_statistic_confidence(n: int, r: int, s: int, coverage: float) -> float:
    """P(the interval from the r-th smallest to the s-th largest of n draws holds at least
    ``coverage`` of a continuous distribution); ``s = 0``: no upper end. The coverage of
    such an interval is Beta(n - r - s + 1, r + s) distributed (Wilks 1941)."""
    m = r + s
    if r < 0 or s < 0 or m < 1 or m > n:
        return float("nan")
    return float(stats.beta.sf(coverage, n - m + 1, m))


def smallest_n(coverage: float = 0.90, confidence: float = 0.95, two_sided=True) -> int:
    """The fewest seeds for which any distribution-free interval (the extremes) reaches
    ``confidence``: 46 two-sided and 29 one-sided for 90% / 95%."""
    m = 2 if two_sided else 1
    n = m
    while order_statistic_confidence(n, m - (m // 2), m // 2, coverage) < confidence:
        n += 1
    return n


def tolerance_interval(
    values: Sequence[float],
    coverage: float = 0.90,
    confidence: float = 0.95,
    two_sided: bool = True,
) -> Tolerance | None:
    """The narrowest symmetric (two-sided: ``r = s``) or lower (one-sided: ``s = 0``)
    distribution-free tolerance interval holding ``coverage`` of seeds with at least
    ``confidence``; None where n is too small for one (:func:`smallest_n`)."""
    x = np.sort(np.asarray(values, np.float64)[np.isfinite(np.asarray(values, np.float64))])
    n = x.size
    best = None
    for r in range(1, n + 1):
        s = r if two_sided else 0
        conf = order_statistic_confidence(n, r, s, coverage)
        if not np.isfinite(conf) or conf < confidence:
            break
        best = (r, s, conf)
    if best is None:
        return None
    r, s, conf = best
    high = float(x[n - s]) if s else float("inf")
    return Tolerance(int(n), float(x[r - 1]), high, r, s, coverage, conf)
