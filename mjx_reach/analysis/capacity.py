"""How many experts, and how sharp a gate (issue 13): success and the number of experts
in use against the number of experts E and the rank base b of eq. 1.

Experts in use, per seed: the number of distinct experts that lead the actor gates (or
the critic gates) across the experiment's conditions in the final test (1 = every handle
uses the same expert; at most the number of handles). The effective number of experts of
one condition's gates is ``2^H(g)`` (1 for a one-hot gate; rank gates with b = 6 and E = 4
have 1.71 by construction, whatever was learned)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjx_reach.analysis import stats  # noqa: E402
from mjx_reach.analysis.format import iqm_ci  # noqa: E402
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import Results  # noqa: E402


def effective_experts(gates) -> float:
    """``2^H(g)`` of one gate vector (bits)."""
    g = np.clip(np.asarray(gates, float), 1e-12, None)
    g = g / g.sum()
    return float(2 ** (-(g * np.log2(g)).sum()))


def per_seed(results: Results) -> pd.DataFrame:
    """Per cell: worst-handle success, mean success, distinct top actor / critic experts
    across the conditions, mean effective number of actor experts; with E and b."""
    ev = results.final_eval()
    if ev.empty:
        return pd.DataFrame()
    rows = []
    for cell_id, g in ev.groupby("cell_id", sort=False):
        rows.append(
            {
                "cell_id": cell_id,
                "worst": g["success"].min(),
                "mean": g["success"].mean(),
                "actor experts in use": g["actor_expert"].nunique(),
                "critic experts in use": g["critic_expert"].nunique(),
                "effective actor experts": float(np.mean(g["actor_gates"].map(effective_experts))),
            }
        )
    columns = ["cell_id", "experiment", "n_experts", "gating", "seed", "rank_base", "model"]
    return pd.DataFrame(rows).merge(results.done[columns], on="cell_id")


def capacity_table(results: Results) -> pd.DataFrame:
    """Per experiment, E and b: worst-handle and mean success, experts in use (IQM [CI]
    over seeds), against the paper's E = 4 and b = 6."""
    seeds = per_seed(results)
    if seeds.empty:
        return pd.DataFrame()
    rows = []
    for (experiment, n_experts, rank_base), g in seeds.groupby(
        ["experiment", "n_experts", "rank_base"], sort=True
    ):
        rows.append(
            {
                "experiment": experiment,
                "experts E": n_experts,
                "rank base b": "-" if n_experts == 1 else f"{rank_base:g}",
                "worst handle %": iqm_ci(stats.aggregate(g["worst"]), n=False),
                "mean over handles %": iqm_ci(stats.aggregate(g["mean"]), n=False),
                "actor experts in use": iqm_ci(
                    stats.aggregate(g["actor experts in use"]), 1.0, n=False
                ),
                "critic experts in use": iqm_ci(
                    stats.aggregate(g["critic experts in use"]), 1.0, n=False
                ),
                "effective actor experts (2^H)": f"{g['effective actor experts'].mean():.2f}",
                "seeds": len(g),
            }
        )
    return pd.DataFrame(rows)


def swept_axis(results: Results) -> str:
    """The axis a capacity figure plots against: ``"rank_base"`` where the sweep varies b
    at one number of experts (above 1), else ``"n_experts"``."""
    multi = results.done[results.done["n_experts"] > 1]
    if multi["n_experts"].nunique() <= 1 and multi["rank_base"].nunique() > 1:
        return "rank_base"
    return "n_experts"


def capacity_figure(results: Results):
    """Worst-handle success (top) and actor experts in use (bottom) against E (one line
    per b) or, where only b varies, against b (one line per E); one column per experiment;
    IQM and 95% CI over seeds."""
    seeds = per_seed(results)
    experiments = list(dict.fromkeys(seeds["experiment"])) if not seeds.empty else []
    x_axis = swept_axis(results)
    line_axis = "rank_base" if x_axis == "n_experts" else "n_experts"
    fig, axes = plt.subplots(
        2, max(len(experiments), 1), figsize=(4.2 * max(len(experiments), 1), 6.0), squeeze=False
    )
    for j, experiment in enumerate(experiments):
        sub = seeds[seeds["experiment"] == experiment]
        one = sub[sub["n_experts"] == 1]
        for line, g in sub[sub["n_experts"] > 1].groupby(line_axis):
            if x_axis == "n_experts":
                g = pd.concat([one, g])  # one expert has no b: the same point on every line
            for row, column, scale in ((0, "worst", 100), (1, "actor experts in use", 1)):
                groups = list(g.groupby(x_axis))
                iqm_errorbar(
                    axes[row, j],
                    [value for value, _ in groups],
                    [gx[column] for _, gx in groups],
                    scale=scale,
                    label=f"b = {line:g}" if line_axis == "rank_base" else f"E = {line:g}",
                )
        axes[0, j].set_title(f"{experiment}", fontsize=9)
        axes[0, j].set_ylabel("worst handle's success (%), IQM, 95% CI")
        axes[1, j].set_ylabel("actor experts in use, IQM, 95% CI")
        for ax in axes[:, j]:
            if x_axis == "n_experts":
                ax.set_xlabel("experts E")
                ax.axvline(4, color="grey", linewidth=0.5, linestyle=":")
            else:
                ax.set_xscale("log")
                ax.set_xlabel("rank base b (eq. 1)")
                ax.axvline(6, color="grey", linewidth=0.5, linestyle=":")
            ax.legend(fontsize=6)
    fig.tight_layout()
    return fig
