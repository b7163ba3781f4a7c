"""Latent duplication, measured: how much of a condition's success survives when its top
expert is knocked out of the mixture after training (issue 13; docs/model.md section 8).

The paper argues that rank-based gating keeps a runner-up expert learning "in background",
so that it could take over. Per seed, ``kept`` = success without the top actor expert /
intact success (seeds whose intact success is 0 are left out); rank against softmax is the
comparison the claim is about."""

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
from mjx_reach.core.names import NETWORKS as GATED  # noqa: E402
from mjx_reach.core.names import RANK, SOFTMAX  # noqa: E402

NETWORKS = (*GATED, "both")
"""What a knock-out removes: the top actor expert, the top critic expert, or both."""


def knockout_frame(results: Results) -> pd.DataFrame:
    """The knock-out rows of the experiment's conditions, with config columns and
    ``kept`` = success / intact success (NaN where the intact success is 0)."""
    k = results.knockouts
    if k.empty:
        return k
    columns = ["cell_id", "experiment", "n_experts", "gating", "variant", "model", "seed"]
    config = results.done[columns].assign(pair=results.pairs().to_numpy())
    k = k[k["in_experiment"]].merge(config, on="cell_id")
    intact = k["intact_success"].to_numpy()
    with np.errstate(invalid="ignore", divide="ignore"):
        k["kept"] = np.where(intact > 0, k["success"].to_numpy() / intact, np.nan)
    return k


def knockout_table(results: Results) -> pd.DataFrame:
    """Per experiment, model, condition and knocked-out network: intact and knocked-out
    success, the fraction kept (IQM [95% CI] over seeds), and P(rank > softmax) of the
    fraction kept where both gating kinds ran."""
    k = knockout_frame(results)
    if k.empty:
        return pd.DataFrame()
    rows = []
    # rank and softmax of the same model (same ``pair`` label) side by side
    keys = ["experiment", "pair", "condition", "network"]
    for (experiment, _, condition, network), group in k.groupby(keys, sort=False):
        by_gating = {g: grp for g, grp in group.groupby("gating")}
        for gating, g in by_gating.items():
            row = {
                "experiment": experiment,
                "model": g["model"].iloc[0],
                "condition": condition,
                "removed": network,
                "intact %": iqm_ci(stats.aggregate(g["intact_success"]), n=False),
                "knocked out %": iqm_ci(stats.aggregate(g["success"]), n=False),
                "kept, IQM [CI]": iqm_ci(stats.aggregate(g["kept"].dropna()), 1.0, digits=2),
            }
            if gating == RANK and SOFTMAX in by_gating:
                p = stats.probability_of_improvement(
                    g["kept"].dropna(), by_gating[SOFTMAX]["kept"].dropna()
                )
                row["P(rank keeps more than softmax)"] = f"{p:.2f}"
            rows.append(row)
    return pd.DataFrame(rows).fillna("")


def knockout_figure(results: Results, network: str = "actor"):
    """Intact against knocked-out success per condition (IQM and 95% CI), rank and
    softmax side by side, one panel per experiment (multi-expert models)."""
    k = knockout_frame(results)
    k = k[k["network"] == network] if not k.empty else k
    experiments = list(dict.fromkeys(k["experiment"])) if not k.empty else []
    fig, axes = plt.subplots(
        1, max(len(experiments), 1), figsize=(4.6 * max(len(experiments), 1), 3.4), squeeze=False
    )
    for ax, experiment in zip(axes[0], experiments, strict=False):
        sub = k[k["experiment"] == experiment]
        x, ticks, labels = 0.0, [], []
        for (model, condition), g in sub.groupby(["model", "condition"], sort=False):
            for offset, column, colour in (
                (0.0, "intact_success", "tab:grey"),
                (0.4, "success", "tab:red"),
            ):
                bar = {"width": 0.38, "color": colour, "alpha": 0.7}
                iqm_errorbar(ax, [x + offset], [g[column]], bar=bar, capsize=2)
            ticks.append(x + 0.2)
            labels.append(f"{model}\n{condition}")
            x += 1.2
        ax.set_xticks(ticks, labels, fontsize=6)
        ax.set_ylim(0, 105)
        ax.set_ylabel("test success (%), IQM, 95% CI")
        ax.set_title(
            f"{experiment}: intact (grey) / top {network} expert removed (red)", fontsize=8
        )
    fig.tight_layout()
    return fig
