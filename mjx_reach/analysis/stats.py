"""Seed statistics and expert allocation (honest numbers across replicates).

Aggregates: mean, interquartile mean (IQM, the mean of the middle 50%), 95% bootstrap
confidence intervals (``scipy.stats.bootstrap``, BCa where defined, percentile otherwise;
a degenerate all-equal sample gets the zero-width interval at its value), the probability
of improvement between two groups (Mann-Whitney U / (n m), ties counting one half).

Allocation: which expert each condition uses per seed (argmax of the noise-free gates),
how often conditions share an expert, a specialisation index (mutual information between
the condition and the expert chosen by the gates, in bits) and the runner-up expert's
mean gate activation ("latent duplication").
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import stats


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
) -> tuple[float, float]:
    """Bootstrap confidence interval of ``statistic`` (vectorised: it takes an ``axis``
    keyword, as ``np.mean`` and ``interquartile_mean`` do); (v, v) when every value
    equals v, (nan, nan) for fewer than two values."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if values.size < 2:
        return float("nan"), float("nan")
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(seed)

    def stat(sample, axis=-1):
        return statistic(sample, axis=axis)

    for method in ("BCa", "percentile"):
        # BCa is undefined for nearly constant samples (scipy warns and returns nan): the
        # percentile interval below is the fallback, so the warning is only noise here.
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap(
                (values,),
                stat,
                confidence_level=confidence,
                n_resamples=n_resamples,
                method=method,
                random_state=rng,
                vectorized=True,
            )
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(low) and np.isfinite(high):
            return low, high
    return float("nan"), float("nan")


def aggregate(values: Sequence[float], seed: int = 0) -> Aggregate:
    """n, mean, IQM and the 95% bootstrap CI of the IQM."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    low, high = bootstrap_ci(values, statistic=interquartile_mean, seed=seed)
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


# ------------------------------------------------------------------ allocation
def allocation_by_seed(evals: pd.DataFrame) -> pd.DataFrame:
    """One row per (cell, network): the expert each condition of the experiment uses.

    ``evals`` holds the final eval rows of some cells (with columns cell_id, condition,
    in_experiment, actor_expert, critic_expert)."""
    rows = []
    for cell_id, group in evals[evals["in_experiment"]].groupby("cell_id", sort=False):
        for net in ("actor", "critic"):
            experts = dict(zip(group["condition"], group[f"{net}_expert"], strict=True))
            rows.append({"cell_id": cell_id, "network": net, **experts})
    return pd.DataFrame(rows)


def sharing_summary(allocation: pd.DataFrame, conditions: Sequence[str]) -> dict:
    """Fractions of seeds whose conditions all share one expert, all separate, and (for
    three handles) left and centre share one expert while right uses another."""
    sub = allocation[list(conditions)]
    n = len(sub)
    distinct = sub.nunique(axis=1)
    out = {
        "seeds": n,
        "all_share": float((distinct == 1).mean()) if n else float("nan"),
        "all_separate": float((distinct == len(conditions)).mean()) if n else float("nan"),
    }
    for a, b in itertools.combinations(conditions, 2):
        out[f"{a}={b}"] = float((sub[a] == sub[b]).mean()) if n else float("nan")
    if set(conditions) == {"left", "centre", "right"}:
        pattern = (sub["left"] == sub["centre"]) & (sub["right"] != sub["left"])
        out["left=centre!=right"] = float(pattern.mean()) if n else float("nan")
    return out


def specialisation_index(gates: np.ndarray) -> float:
    """Mutual information (bits) between the condition (uniform over the rows of
    ``gates`` [C, E]) and the expert, reading each row of gates as p(expert | condition):
    ``H(mean_c g_c) - mean_c H(g_c)``. 0 when every condition uses the same mixture,
    log2(C) at most when the conditions use disjoint experts."""
    g = np.clip(np.asarray(gates, np.float64), 1e-12, None)
    g = g / g.sum(axis=1, keepdims=True)

    def entropy(p):
        return float(-(p * np.log2(p)).sum())

    # MI is never negative; identical rows can give -1e-16 by rounding, shown as "-0.00"
    return max(0.0, entropy(g.mean(axis=0)) - float(np.mean([entropy(row) for row in g])))


def runner_up_gate(gates: np.ndarray) -> float:
    """Mean over conditions of the second-largest gate (0 for a single expert)."""
    g = np.sort(np.asarray(gates, np.float64), axis=1)
    return float(g[:, -2].mean()) if g.shape[1] > 1 else 0.0


def allocation_metrics(evals: pd.DataFrame) -> pd.DataFrame:
    """Per cell and network: specialisation index and runner-up gate over the experiment's
    conditions."""
    rows = []
    for cell_id, group in evals[evals["in_experiment"]].groupby("cell_id", sort=False):
        for net in ("actor", "critic"):
            gates = np.stack(group[f"{net}_gates"].map(np.asarray).to_list())
            rows.append(
                {
                    "cell_id": cell_id,
                    "network": net,
                    "specialisation_bits": specialisation_index(gates),
                    "runner_up_gate": runner_up_gate(gates),
                }
            )
    return pd.DataFrame(rows)
