"""How statistics are written in reports and comparisons (one place for every table)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mjx_reach.analysis.stats import Aggregate, Tolerance, proportion, proportion_of


def iqm_ci(
    agg: Aggregate, scale: float = 100.0, unit: str = "", n: bool = True, digits: int = 1
) -> str:
    """``"93.8 [92.1, 95.0] (n=32)"``: IQM and its 95% CI, scaled (percent by default);
    ``"-"`` for no values; the CI left out where it is undefined (one value)."""
    if agg.n == 0:
        return "-"
    text = f"{scale * agg.iqm:.{digits}f}{unit}"
    if np.isfinite(agg.ci_low) and np.isfinite(agg.ci_high):
        text += f" [{scale * agg.ci_low:.{digits}f}, {scale * agg.ci_high:.{digits}f}]"
    return text + (f" (n={agg.n})" if n else "")


def percent(agg: Aggregate) -> str:
    """A success rate: ``iqm_ci`` in percent, no unit (the column says %)."""
    return iqm_ci(agg)


def fraction_of_seeds(mask: pd.Series | np.ndarray) -> str:
    """``"3/8 seeds (38% [14, 69])"`` of a boolean per-seed series: k of n and the
    fraction with its 95% Wilson interval."""
    mask = np.asarray(mask, bool)
    if mask.size == 0:
        return "-"
    p = proportion(mask)
    return (
        f"{p.k}/{p.n} seeds ({100 * p.fraction:.0f}% [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}])"
    )


def tolerance(interval: Tolerance | None, n: int, needed: int, scale=100.0, digits=1) -> str:
    """A tolerance interval as text: ``"[42.2, 100.0]"`` (two-sided), ``">= 42.2"``
    (one-sided, lower), or ``"n too small (32 < 46)"``."""
    if interval is None:
        return f"n too small ({n} < {needed})"
    low = f"{scale * interval.low:.{digits}f}"
    if np.isfinite(interval.high):
        return f"[{low}, {scale * interval.high:.{digits}f}]"
    return f">= {low}"


def markdown_table(frame: pd.DataFrame) -> str:
    """A GitHub-style table (pandas' ``to_markdown`` needs tabulate, which we do not ship)."""
    columns = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in frame.iterrows():
        lines.append("| " + " | ".join(str(v) for v in row.to_list()) + " |")
    return "\n".join(lines)


def k_of_n(k: int, n: int) -> str:
    """``"5/16 (31 %, [14, 56])"``: k of n with its Wilson interval in per cent."""
    p = proportion_of(k, n)
    return f"{k}/{n} ({100 * p.fraction:.0f} %, [{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}])"
