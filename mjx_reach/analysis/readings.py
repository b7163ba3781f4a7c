"""Which open reading decides what: the readings table, sensitivity curves and
performance profiles of a sweep with ``[variants]`` (issue 12; docs/model.md section 9).

- :func:`readings_table`: a row per variant and gating kind, a column per claim of
  docs/model.md section 8 (the fraction of seeds where it holds, or the IQM for claims on
  a mean), and the number of claims that hold.
- :func:`choose_reading`: the stated criterion applied to that table.
- :func:`sensitivity_figure`: success against a swept value, IQM and 95% CI over seeds.
- :func:`performance_profiles`: the fraction of seeds whose worst handle exceeds each
  success threshold (the run-score distribution of Agarwal et al. 2021, with the ECDF's
  confidence band from ``scipy.stats.ecdf``).
"""

from __future__ import annotations

import warnings

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats as sp_stats  # noqa: E402

from mjx_reach.analysis.claims import (  # noqa: E402
    PROBABILITY,
    SUPPLEMENTARY,
    ClaimRow,
    claim_rows,
)
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import Results  # noqa: E402
from mjx_reach.core.names import GATING_KINDS, RANK  # noqa: E402

PAPER_BOUND = 10.0
"""``N^max`` as the paper gives it; preferred at equal evidence (issue 12)."""


def _variants(results: Results) -> list[str]:
    return list(dict.fromkeys(results.done["variant"]))


def claim_cell(c: ClaimRow) -> str:
    """A claim in the readings table, from its numbers: the fraction of seeds where it
    holds seed by seed, else its probability of improvement or its IQM; ``+`` / ``-``
    where it is judged."""
    mark = (" +" if c.holds else " -") if c.judged else ""
    if np.isfinite(c.seed_fraction):
        return f"{100 * c.seed_fraction:.0f}%{mark}"
    if c.kind == PROBABILITY:
        return f"P={c.value:.2f}{mark}"
    return f"{100 * c.value:.1f}% [{100 * c.ci_low:.1f}, {100 * c.ci_high:.1f}]{mark}"


def readings_table(results: Results) -> pd.DataFrame:
    """One row per (variant, gating kind of the multi-expert models): each claim's
    fraction of seeds where it holds (in %; a mean-based claim shows its IQM and a mark),
    and ``claims held`` = how many claims with a threshold hold."""
    rows = []
    for variant in _variants(results):
        sub = results.where(variant=variant)
        first = sub.done.iloc[0]
        for gating in [g for g in GATING_KINDS if g in set(sub.done["gating"])]:
            claims = [c for c in claim_rows(sub, gating) if c.key not in SUPPLEMENTARY]
            row = {
                "variant": variant,
                "noise_reading": first.get("noise_reading", ""),
                "noise_max": first.get("noise_max", np.nan),
                "gating": gating,
            }
            for c in claims:
                row[c.key] = claim_cell(c)
            judged = [c for c in claims if c.judged]
            held = sum(c.holds for c in judged)
            fractions = [c.seed_fraction for c in claims if np.isfinite(c.seed_fraction)]
            row["claims held"] = f"{held}/{len(judged)}"
            row["_held"] = held
            row["_mean_fraction"] = float(np.mean(fractions)) if fractions else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def choose_reading(table: pd.DataFrame, gating: str = RANK) -> pd.DataFrame:
    """The rows of ``gating`` ranked by the criterion of issue 12: most claims held, then
    the larger mean fraction of seeds over the claims judged seed by seed, then a reading
    that keeps ``N^max = 10`` (the paper's bound). The first row is the winner."""
    t = table[table["gating"] == gating].copy()
    t["_paper_bound"] = np.isclose(t["noise_max"].astype(float), PAPER_BOUND)
    t = t.sort_values(
        ["_held", "_mean_fraction", "_paper_bound"], ascending=[False, False, False], kind="stable"
    )
    return t


def public(table: pd.DataFrame) -> pd.DataFrame:
    """The table without its sorting columns."""
    return table[[c for c in table.columns if not c.startswith("_")]]


def worst_handle(results: Results) -> pd.DataFrame:
    """Per cell: the success of its worst handle in the final test, with its config."""
    ev = results.final_eval()
    worst = ev.groupby("cell_id")["success"].min().rename("worst")
    return results.done.merge(worst, left_on="cell_id", right_index=True)


def performance_profiles(results: Results, n_experts: int = 4, gating: str = RANK):
    """Fraction of seeds whose worst handle's success exceeds each threshold, one panel
    per experiment, one line per variant, with the ECDF's 95% band."""
    cells = worst_handle(results)
    cells = cells[(cells["n_experts"] == n_experts) & (cells["gating"] == gating)]
    experiments = list(dict.fromkeys(cells["experiment"]))
    fig, axes = plt.subplots(
        1, max(len(experiments), 1), figsize=(4.2 * max(len(experiments), 1), 3.4), squeeze=False
    )
    taus = np.linspace(0, 1, 101)
    for ax, experiment in zip(axes[0], experiments, strict=False):
        for variant, group in cells[cells["experiment"] == experiment].groupby(
            "variant", sort=False
        ):
            values = group["worst"].to_numpy()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # undefined at the ends
                fitted = sp_stats.ecdf(values).sf
                band = fitted.confidence_interval(0.95)
                low, high = band.low.evaluate(taus), band.high.evaluate(taus)
            line = ax.step(taus * 100, fitted.evaluate(taus), where="post", label=variant)
            ax.fill_between(
                taus * 100,
                np.nan_to_num(low, nan=0.0),
                np.nan_to_num(high, nan=1.0),
                step="post",
                alpha=0.12,
                color=line[0].get_color(),
                linewidth=0,
            )
        ax.set_title(f"{experiment}, {n_experts}E {gating}: worst handle", fontsize=9)
        ax.set_xlabel("success threshold (%)")
        ax.set_ylabel("fraction of seeds above it")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=6)
    fig.tight_layout()
    return fig


def sensitivity_figure(
    results: Results, parameter: str = "noise_max", by: str = "noise_reading", n_experts=4
):
    """Success (IQM, 95% CI over seeds) against ``parameter``, one line per value of
    ``by``, one panel per experiment and condition (rank gating)."""
    ev = results.final_eval().merge(
        results.done[["cell_id", parameter, by]], on="cell_id", how="left"
    )
    ev = ev[(ev["n_experts"] == n_experts) & (ev["gating"] == RANK)]
    panels = list(dict.fromkeys(zip(ev["experiment"], ev["condition"], strict=True)))
    cols = min(max(len(panels), 1), 3)
    rows = int(np.ceil(max(len(panels), 1) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.ravel()[len(panels) :]:
        ax.axis("off")
    for ax, (experiment, condition) in zip(axes.ravel(), panels, strict=False):
        sub = ev[(ev["experiment"] == experiment) & (ev["condition"] == condition)]
        for line, group in sub.groupby(by, sort=False):
            groups = list(group.groupby(parameter))
            iqm_errorbar(
                ax, [v for v, _ in groups], [g["success"] for _, g in groups], label=str(line)
            )
        ax.set_title(f"{experiment}: {condition}", fontsize=9)
        ax.set_xlabel(parameter)
        ax.set_ylabel("test success (%), IQM, 95% CI")
        ax.set_ylim(-2, 102)
        ax.legend(fontsize=6)
    fig.suptitle(f"{n_experts} experts, rank gating: success against {parameter}", fontsize=9)
    fig.tight_layout()
    return fig
