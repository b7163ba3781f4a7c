"""The paper's figures from a results directory (matplotlib, no display needed).

- :func:`cumulative_reward` (Fig. 3): cumulative reward against simulated time, mean and
  95% bootstrap band across seeds, one line per model.
- :func:`success_bars` (Fig. 4): test success per condition, IQM bars with 95% CIs and one
  dot per seed.
- :func:`trajectories` (Fig. 5): hand paths from the 64 grid starts of one replicate per
  model, with the cup and the handle drawn.
- :func:`gate_curves` (Fig. 6): moving average (1000 control steps) of the actor and critic
  gates of each expert over training for one replicate; across seeds, by rank (expert
  labels are arbitrary per seed): the mean gate of the expert on top at the end, of the
  runner-up, ..., and the fraction of seeds whose handles share a top expert.
"""

from __future__ import annotations

import warnings

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats as sp_stats  # noqa: E402

from mjx_reach.analysis import allocation  # noqa: E402
from mjx_reach.analysis.plotting import iqm_errorbar  # noqa: E402
from mjx_reach.analysis.results import (  # noqa: E402
    Results,
    cell_geometry,
    condition_angles,
    condition_order,
)
from mjx_reach.core.names import NETWORKS, RANK  # noqa: E402
from mjx_reach.world.geometry import handle_positions  # noqa: E402

COLOURS = {1: "tab:orange", 2: "tab:green", 3: "tab:purple", 4: "tab:blue"}


def _label(row) -> str:
    return f"{row['n_experts']} expert{'s' if row['n_experts'] > 1 else ''}, {row['gating']}"


def _band(matrix: np.ndarray, seed: int = 0):
    """Mean and 95% percentile-bootstrap band over axis 0 (seeds) of [seeds, T]."""
    mean = matrix.mean(axis=0)
    if matrix.shape[0] < 2 or np.all(matrix == matrix[:1]):
        return mean, mean, mean
    # time points where every seed has the same value (the start) are degenerate: scipy
    # warns, and the band there is the value itself, which is what it returns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp_stats.DegenerateDataWarning)
        res = sp_stats.bootstrap(
            (matrix,),
            np.mean,
            axis=0,
            n_resamples=1000,
            method="percentile",
            random_state=np.random.default_rng(seed),
        )
    return mean, res.confidence_interval.low, res.confidence_interval.high


def cumulative_reward(results: Results, experiments=None):
    """Fig. 3 analogue; returns the figure (one panel per experiment)."""
    cells = results.done
    experiments = experiments or list(dict.fromkeys(cells["experiment"]))
    reward = results.curve("reward_sum").cumsum()
    seconds = reward.index.to_numpy() * results.control_period
    fig, axes = plt.subplots(
        1, len(experiments), figsize=(4.2 * len(experiments), 3.4), squeeze=False
    )
    for ax, experiment in zip(axes[0], experiments, strict=True):
        sub = cells[cells["experiment"] == experiment]
        for (n_experts, gating), group in sub.groupby(["n_experts", "gating"]):
            matrix = reward[group["cell_id"]].to_numpy().T
            mean, low, high = _band(matrix)
            colour = COLOURS.get(n_experts)
            style = "-" if gating == RANK else "--"
            ax.plot(
                seconds,
                mean,
                style,
                color=colour,
                label=f"{_label(group.iloc[0])} (n={len(group)})",
            )
            ax.fill_between(seconds, low, high, color=colour, alpha=0.2, linewidth=0)
        ax.set_title(f"{experiment}: {sub['conditions'].iloc[0].replace('+', ', ')}")
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel("cumulative reward: mean over seeds, 95% CI")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def success_bars(results: Results):
    """Fig. 4 analogue: success per experiment, model and condition."""
    ev = results.final_eval()
    groups = list(ev.groupby(["experiment", "n_experts", "gating"], sort=False))
    fig, ax = plt.subplots(
        figsize=(max(5, 1.3 * sum(g["condition"].nunique() for _, g in groups)), 3.6)
    )
    x, ticks, labels = 0.0, [], []
    rng = np.random.default_rng(0)
    for (experiment, n_experts, gating), group in groups:
        for condition in condition_order(group["condition"]):
            values = group.loc[group["condition"] == condition, "success"].to_numpy()
            hatch = None if gating == RANK else "//"
            bar = {"color": COLOURS.get(n_experts), "alpha": 0.6, "hatch": hatch}
            iqm_errorbar(ax, [x], [values], bar=bar)
            ax.scatter(
                x + rng.uniform(-0.2, 0.2, values.size), 100 * values, s=8, color="black", zorder=3
            )
            ticks.append(x)
            labels.append(f"{experiment}\n{n_experts}E {gating}\n{condition}")
            x += 1
        x += 0.5
    ax.set_xticks(ticks, labels, fontsize=7)
    ax.set_ylabel("test success (%), IQM and 95% CI")
    ax.set_ylim(0, 105)
    fig.tight_layout()
    return fig


def trajectories(results: Results, world=None):
    """Fig. 5 analogue: one replicate per model and condition."""
    from mjx_reach.world.env import World, WorldConfig

    traj = results.trajectories
    if traj.empty:
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, "no trajectories saved", ha="center", va="center")
        ax.axis("off")
        return fig
    world = world or World(WorldConfig(**_world_settings(results)))
    cells = results.done.set_index("cell_id")
    chosen = (
        cells.loc[cells.index.isin(traj["cell_id"])]
        .reset_index()
        .sort_values(["experiment", "n_experts", "gating", "seed"])
        .groupby(["experiment", "n_experts", "gating"], sort=False)
        .head(1)
    )
    panels = [(row, c) for _, row in chosen.iterrows() for c in row["conditions"].split("+")]
    cols = min(len(panels), 4)
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(panels) :]:
        ax.axis("off")
    for ax, (row, condition) in zip(axes.ravel(), panels, strict=False):
        t = traj[(traj["cell_id"] == row["cell_id"]) & (traj["condition"] == condition)]
        for _, path in t.groupby("start"):
            colour = "tab:green" if path["success"].iloc[0] else "tab:red"
            ax.plot(path["x"], path["y"], color=colour, linewidth=0.6, alpha=0.7)
            ax.plot(path["x"].iloc[0], path["y"].iloc[0], ".", color="grey", markersize=2)
        # the cell's own world: its geometry and its conditions' angles
        geometry = cell_geometry(row)
        handle = handle_positions(geometry, [condition_angles(row)[condition]])[0]
        cup = (geometry.cup_x, geometry.cup_y)
        ax.add_patch(plt.Circle(cup, world.cup_radius, color="tab:blue", alpha=0.6))
        ax.add_patch(plt.Circle(handle, world.handle_radius, color="tab:red"))
        ax.set_aspect("equal")
        ax.set_title(
            f"{row['experiment']}, {row['n_experts']}E {row['gating']}, "
            f"seed {row['seed']}\n{condition}",
            fontsize=8,
        )
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    return fig


def _world_settings(results: Results) -> dict:
    return dict(results.manifest["spec"]["world"])


def _smooth(values: np.ndarray, span: int) -> np.ndarray:
    """Moving average over ``span`` windows along the last axis (NaN-aware)."""
    frame = pd.DataFrame(np.atleast_2d(values).T)
    return frame.rolling(span, min_periods=1).mean().to_numpy().T


RANK_NAMES = ("top at the end", "runner-up", "third", "fourth")


def gate_curves(
    results: Results,
    experiment: str | None = None,
    n_experts: int | None = None,
    seed: int | None = None,
    average_steps: int = 1000,
):
    """Fig. 6 analogue: actor and critic gates against time, every condition of the
    experiment. Top: one replicate, one line per expert. Bottom: across seeds, one line
    per rank (each seed's experts ranked by its gates in the last window of that
    condition; averaging expert 0 over seeds would mix unrelated experts), and, dashed,
    the fraction of seeds whose conditions share a top expert window by window."""
    cells = results.done
    multi = cells[cells["n_experts"] > 1]
    if multi.empty:
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, "no multi-expert cells", ha="center", va="center")
        ax.axis("off")
        return fig
    if experiment is None:
        experiment = multi.sort_values("n_conditions", ascending=False)["experiment"].iloc[0]
    sub = multi[multi["experiment"] == experiment]
    sub = sub[sub["gating"] == (RANK if RANK in set(sub["gating"]) else sub["gating"].iloc[0])]
    n_experts = n_experts or int(sub["n_experts"].max())
    sub = sub[sub["n_experts"] == n_experts]
    model = sub["model"].iloc[0]
    sub = sub[sub["model"] == model]  # one model: seeds of other variants are other models
    seed = seed if seed is not None else int(sub["seed"].min())
    one = sub[sub["seed"] == seed]["cell_id"].iloc[0]
    ids = list(sub["cell_id"])
    conditions = sub["conditions"].iloc[0].split("+")
    window = int(results.manifest["spec"]["window_steps"])
    span = max(1, int(round(average_steps / window)))
    seconds = results.window_seconds
    fig, axes = plt.subplots(
        2, 2 * len(conditions), figsize=(3.0 * 2 * len(conditions), 5.2), squeeze=False
    )
    for k_net, net in enumerate(NETWORKS):
        shared = allocation.shared_top_by_window(results, ids, conditions, net)  # [S, W]
        for j, condition in enumerate(conditions):
            ax = axes[0, 2 * j + k_net]
            gates = _smooth(allocation.gate_matrix(results, one, condition, net), span)
            t = (np.arange(gates.shape[1]) + 1) * seconds
            for k in range(n_experts):
                ax.plot(t, gates[k], label=f"expert {k}")
            ax.set_title(f"{net} gates, {condition} (seed {seed})", fontsize=8)
            ax = axes[1, 2 * j + k_net]
            ranked = allocation.ranked_gate_curves(results, ids, condition, net)  # [S, E, W]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # windows no seed reached
                mean = _smooth(np.nanmean(ranked, axis=0), span)
            t = (np.arange(mean.shape[1]) + 1) * seconds
            for r in range(n_experts):
                name = RANK_NAMES[r] if r < len(RANK_NAMES) else f"rank {r + 1}"
                ax.plot(t, mean[r], label=name)
            if len(conditions) > 1:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    share = _smooth(np.nanmean(shared, axis=0), span)[0]
                ax.plot(
                    (np.arange(share.size) + 1) * seconds,
                    share,
                    "k--",
                    linewidth=0.8,
                    label="seeds sharing a top expert",
                )
            ax.set_title(
                f"{net} gates by rank, {condition}: mean over {len(ids)} seeds", fontsize=8
            )
    for ax in axes.ravel():
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("simulated time (s)", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    axes[1, 0].legend(fontsize=6)
    fig.suptitle(
        f"{experiment}, {model}: gate activations, moving average over {span * window} steps",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def save(fig, directory, name: str) -> list[str]:
    """PNG and PDF of ``fig`` under ``directory``; returns the file names. The PDF has no
    creation date, so a report rebuilt from the same results is byte for byte the same."""
    import io

    from mjx_reach.core.atomic import atomic_write_bytes

    names = []
    for ext in ("png", "pdf"):
        buffer = io.BytesIO()
        metadata = {"CreationDate": None} if ext == "pdf" else None
        fig.savefig(buffer, format=ext, dpi=130, metadata=metadata)
        atomic_write_bytes(directory / f"{name}.{ext}", buffer.getvalue())
        names.append(f"{name}.{ext}")
    plt.close(fig)
    return names


LEARNING_SPEED = "seconds_to_half_final_touch_rate"


def learning_speed(results: Results, fraction: float = 0.5) -> pd.Series:
    """Per cell: simulated seconds until the per-window handle-touch count first reaches
    ``fraction`` of its mean over the last tenth of training (NaN if never)."""
    pre = results.precomputed("learning_speed")
    if pre is not None and fraction == 0.5:
        return pd.Series(pre["value"].to_numpy(), index=list(pre["cell_id"]), name=LEARNING_SPEED)
    touches = results.curve("handle_touches")
    out = {}
    for cell_id in touches.columns:
        own = touches[cell_id].dropna()  # the cell's own windows (others may run longer)
        target = own.iloc[-max(1, len(own) // 10) :].mean() * fraction
        reached = np.flatnonzero(own.to_numpy() >= target)
        ok = target > 0 and reached.size
        out[cell_id] = own.index[reached[0]] * results.control_period if ok else np.nan
    return pd.Series(out, name=LEARNING_SPEED)
