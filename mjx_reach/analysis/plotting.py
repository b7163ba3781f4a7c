"""The one way the analysis draws an IQM with its 95% bootstrap CI (matplotlib, no
display): bars or a line with error bars, over groups of per-seed values."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402


def iqm_errorbar(
    ax,
    x: Sequence[float],
    samples: Sequence[Sequence[float]],
    scale: float = 100.0,
    bar: dict | None = None,
    capsize: float = 3,
    **line,
) -> list[stats.Aggregate]:
    """At each ``x[i]``: the IQM of ``samples[i]`` (times ``scale``) with its 95% CI as
    an error bar. ``bar`` (keyword arguments of ``ax.bar``, ``{}`` for none): bars at the
    IQMs with black error bars; else one line through the IQMs (``line``: keyword
    arguments of ``ax.errorbar``, marker ``o`` by default). Groups without a finite CI
    get no error bar. Returns the aggregates."""
    aggs = [stats.aggregate(np.asarray(s, np.float64)) for s in samples]
    x = np.asarray(x, np.float64)
    y = np.array([a.iqm for a in aggs]) * scale
    low = np.array([a.ci_low for a in aggs]) * scale
    high = np.array([a.ci_high for a in aggs]) * scale
    has_ci = np.isfinite(low) & np.isfinite(high)
    err = np.where(has_ci, [y - low, high - y], 0.0)
    if bar is not None:
        ax.bar(x, y, **bar)
        if has_ci.any():
            ax.errorbar(
                x[has_ci],
                y[has_ci],
                yerr=err[:, has_ci],
                fmt="none",
                color="black",
                capsize=capsize,
            )
    else:
        line.setdefault("marker", "o")
        ax.errorbar(x, y, yerr=err, capsize=capsize, **line)
    return aggs
