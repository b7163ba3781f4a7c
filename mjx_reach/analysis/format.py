"""How statistics are written in reports and comparisons (one place for every table)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mjx_reach.analysis.stats import Aggregate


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
    """``"3/8 seeds (38%)"`` of a boolean per-seed series."""
    mask = np.asarray(mask, bool)
    if mask.size == 0:
        return "-"
    return f"{int(mask.sum())}/{mask.size} seeds ({100 * mask.mean():.0f}%)"


def markdown_table(frame: pd.DataFrame) -> str:
    """A GitHub-style table (pandas' ``to_markdown`` needs tabulate, which we do not ship)."""
    columns = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in frame.iterrows():
        lines.append("| " + " | ".join(str(v) for v in row.to_list()) + " |")
    return "\n".join(lines)
