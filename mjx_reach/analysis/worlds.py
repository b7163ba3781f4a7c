"""Is it the model or our world? The findings measured per geometry, and the
generalisation test at untrained handles (issue 19). Data only, no JAX.

A geometry is a cell's ``cup_x``, ``cup_y`` and ``handle_distance`` (columns of
cells.parquet). Each finding is judged seed by seed and reported per geometry as the
fraction of seeds where it holds, with its 95% Wilson interval (``stats.proportion``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_reach.analysis import stats
from mjx_reach.analysis.paper import PAPER_FAILED, PAPER_LEARNED
from mjx_reach.analysis.results import Results

SUCCESS = 0.85
ONE_EXPERT_FAILS = 0.50
GEOMETRY = ["cup_x", "cup_y", "handle_distance"]
AWAY = 30.0
"""Degrees from the nearest trained handle beyond which a test handle counts as 'away'."""


def geometry_label(row) -> str:
    return (
        f"d = {row['handle_distance'] * 100:.1f} cm, cup ({row['cup_x'] * 100:.0f}, "
        f"{row['cup_y'] * 100:.0f}) cm"
    )


def model_kind(row) -> str:
    """``"4E rank"``, ``"4E rank, paired critic"``: the model without its geometry."""
    n = row["n_experts"]
    label = f"{n}E" if n == 1 else f"{n}E {row['gating']}"
    if row.get("actor_gate_critic_mix", 0.0) and n > 1:
        label += ", paired critic"
    return label


def _final(results: Results) -> pd.DataFrame:
    ev = results.final_eval()
    cells = results.done
    extra = [c for c in [*GEOMETRY, "actor_gate_critic_mix"] if c in cells]
    return ev.merge(cells[["cell_id", *extra]], on="cell_id")


def per_seed(results: Results) -> pd.DataFrame:
    """One row per (geometry, model kind, experiment, seed): the final success of every
    trained condition and whether the conditions' top actor / critic experts differ."""
    ev = _final(results)
    if "actor_gate_critic_mix" not in ev:
        ev["actor_gate_critic_mix"] = 0.0
    keys = [*GEOMETRY, "experiment", "n_experts", "gating", "actor_gate_critic_mix", "seed"]
    rows = []
    for key, g in ev.groupby(keys):
        success = dict(zip(g["condition"], g["success"], strict=True))
        rows.append(
            {
                **dict(zip(keys, key, strict=True)),
                **{f"success_{c}": s for c, s in success.items()},
                **{f"actor_{c}": e for c, e in zip(g["condition"], g["actor_expert"], strict=True)},
                "actors_apart": g["actor_expert"].nunique() == len(g),
                "critics_apart": g["critic_expert"].nunique() == len(g),
                "min_success": g["success"].min(),
                "max_success": g["success"].max(),
            }
        )
    return pd.DataFrame(rows)


Finding = tuple[str, str, dict, Callable[[pd.DataFrame], pd.Series]]
FINDINGS: list[Finding] = [
    (
        "two_4e_actors_apart",
        "two handles, 4E rank, eq. 10: the handles' top actor experts differ",
        {"experiment": "two", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: d["actors_apart"],
    ),
    (
        "two_4e_both_85",
        "two handles, 4E rank, eq. 10: both >= 85 %",
        {"experiment": "two", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: d["min_success"] >= SUCCESS,
    ),
    (
        "two_4e_critics_apart",
        "two handles, 4E rank: the handles' top critic experts differ",
        {"experiment": "two", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: d["critics_apart"],
    ),
    (
        "two_1e_fails_one",
        "two handles, 1E: <= 50 % on at least one handle",
        {"experiment": "two", "n_experts": 1},
        lambda d: d["min_success"] <= ONE_EXPERT_FAILS,
    ),
    (
        "two_1e_paper_pattern",
        "two handles, 1E: the paper's pattern (one >= 75 %, the other <= 25 %)",
        {"experiment": "two", "n_experts": 1},
        lambda d: (d["max_success"] >= PAPER_LEARNED) & (d["min_success"] <= PAPER_FAILED),
    ),
    (
        "two_4e_beats_1e",
        "two handles: 4E rank's worse handle above 1E's worse handle (same seed)",
        {},
        None,  # paired across models: see _beats
    ),
    (
        "three_4e_all_85",
        "three handles, 4E rank, eq. 10: every handle >= 85 %",
        {"experiment": "three", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: d["min_success"] >= SUCCESS,
    ),
    (
        "three_centre_hardest",
        "three handles, 4E rank, eq. 10: the centre handle is the worst",
        {"experiment": "three", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: d["success_centre"] < d[["success_left", "success_right"]].min(axis=1),
    ),
    (
        "three_left_centre_share",
        "three handles, 4E rank, eq. 10: left and centre share an actor expert, right another",
        {"experiment": "three", "n_experts": 4, "actor_gate_critic_mix": 0.0},
        lambda d: (d["actor_left"] == d["actor_centre"]) & (d["actor_right"] != d["actor_left"]),
    ),
    (
        "two_paired_actors_apart",
        "two handles, 4E rank, paired critic (not the paper): actor experts differ",
        {"experiment": "two", "n_experts": 4, "actor_gate_critic_mix": 0.5},
        lambda d: d["actors_apart"],
    ),
    (
        "two_paired_both_85",
        "two handles, 4E rank, paired critic (not the paper): both >= 85 %",
        {"experiment": "two", "n_experts": 4, "actor_gate_critic_mix": 0.5},
        lambda d: d["min_success"] >= SUCCESS,
    ),
    (
        "three_paired_all_85",
        "three handles, 4E rank, paired critic (not the paper): every handle >= 85 %",
        {"experiment": "three", "n_experts": 4, "actor_gate_critic_mix": 0.5},
        lambda d: d["min_success"] >= SUCCESS,
    ),
]


def _beats(seeds: pd.DataFrame) -> pd.Series:
    four = seeds[
        (seeds["experiment"] == "two")
        & (seeds["n_experts"] == 4)
        & (seeds["actor_gate_critic_mix"] == 0.0)
    ]
    one = seeds[(seeds["experiment"] == "two") & (seeds["n_experts"] == 1)]
    both = four.merge(one, on=[*GEOMETRY, "seed"], suffixes=("_4", "_1"))
    return both.set_index([*GEOMETRY, "seed"]).eval("min_success_4 > min_success_1")


def robustness_table(results: Results) -> pd.DataFrame:
    """Findings x geometries: k of n seeds where each holds, the fraction and its 95%
    Wilson interval, one row per (finding, geometry)."""
    seeds = per_seed(results)
    if seeds.empty or not set(GEOMETRY) <= set(seeds.columns):
        return pd.DataFrame()
    rows = []
    for key, claim, where, test in FINDINGS:
        if test is None:
            held = _beats(seeds)
            groups = held.groupby(level=list(range(len(GEOMETRY))))
        else:
            subset = seeds
            for column, value in where.items():
                subset = subset[subset[column] == value]
            subset = (
                subset[subset["gating"] == "rank"]
                if "n_experts" in where and where["n_experts"] > 1
                else subset
            )
            if subset.empty:
                continue
            held = pd.Series(
                test(subset).to_numpy(), index=pd.MultiIndex.from_frame(subset[[*GEOMETRY, "seed"]])
            )
            groups = held.groupby(level=list(range(len(GEOMETRY))))
        for geometry, mask in groups:
            p = stats.proportion(mask.to_numpy())
            rows.append(
                {
                    "finding": key,
                    "claim": claim,
                    **dict(zip(GEOMETRY, geometry, strict=True)),
                    "geometry": geometry_label(dict(zip(GEOMETRY, geometry, strict=True))),
                    "k": p.k,
                    "n": p.n,
                    "fraction": p.fraction,
                    "ci_low": p.ci_low,
                    "ci_high": p.ci_high,
                }
            )
    return pd.DataFrame(rows)


def robustness_matrix(table: pd.DataFrame) -> pd.DataFrame:
    """The robustness table as findings x geometries, each cell ``k/n [low, high] %``."""
    if table.empty:
        return pd.DataFrame()
    cell = table.apply(
        lambda r: f"{r['k']}/{r['n']} [{100 * r['ci_low']:.0f}, {100 * r['ci_high']:.0f}]", axis=1
    )
    wide = table.assign(cell=cell).pivot(index="claim", columns="geometry", values="cell")
    order = [c for _, c, _, _ in FINDINGS if c in wide.index]
    return wide.loc[order]


def verdicts(table: pd.DataFrame) -> pd.DataFrame:
    """Per finding: does it hold in most seeds in every geometry, in none, or does it
    depend on the geometry (and, where the CIs of two geometries do not overlap, say
    so)?"""
    if table.empty:
        return pd.DataFrame()
    rows = []
    for claim, g in table.groupby("claim", sort=False):
        most = g["fraction"] > 0.5
        separated = g["ci_low"].max() > g["ci_high"].min()
        if most.all():
            verdict = "holds in every geometry"
        elif not most.any():
            verdict = "holds in no geometry"
        else:
            verdict = "depends on the geometry"
        low, high = g.loc[g["fraction"].idxmin()], g.loc[g["fraction"].idxmax()]
        rows.append(
            {
                "claim": claim,
                "verdict": verdict,
                "lowest": f"{100 * low['fraction']:.0f} % ({low['geometry']})",
                "highest": f"{100 * high['fraction']:.0f} % ({high['geometry']})",
                "geometries_differ": bool(separated),
            }
        )
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ generalisation
def generalisation_frame(results: Results) -> pd.DataFrame:
    """generalisation.parquet of the done cells with their model and geometry columns
    (empty when the sweep ran no generalisation test)."""
    path = Path(results.directory) / "generalisation.parquet"
    if not path.exists():
        return pd.DataFrame()
    gen = pd.read_parquet(path)
    cells = results.done
    extra = [c for c in [*GEOMETRY, "actor_gate_critic_mix"] if c in cells]
    columns = ["cell_id", "experiment", "n_experts", "gating", "model", "seed", *extra]
    out = gen.merge(cells[columns], on="cell_id")
    out["kind"] = out.apply(model_kind, axis=1) if len(out) else pd.Series(dtype=str)
    return out


def generalisation_table(results: Results) -> pd.DataFrame:
    """Per (geometry, experiment, model, angle): IQM success over seeds [95% CI], the
    angle to the nearest trained handle and whether the arm can reach the handle."""
    gen = generalisation_frame(results)
    if gen.empty:
        return gen
    keys = [c for c in [*GEOMETRY, "experiment", "kind", "angle"] if c in gen]
    rows = []
    for key, g in gen.groupby(keys):
        agg = stats.aggregate(g["success"].to_numpy())
        rows.append(
            {
                **dict(zip(keys, key, strict=True)),
                "from_trained": float(g["from_trained"].iloc[0]),
                "reachable": bool(g["reachable"].all()),
                "seeds": len(g),
                "iqm": agg.iqm,
                "ci_low": agg.ci_low,
                "ci_high": agg.ci_high,
            }
        )
    return pd.DataFrame(rows)


def away_from_training(results: Results, away: float = AWAY) -> pd.DataFrame:
    """Per (geometry, experiment, model): the mean success over the reachable test
    handles at least ``away`` degrees from every trained handle, per seed, then IQM [CI]
    over seeds: how far each model's skill carries beyond its training."""
    gen = generalisation_frame(results)
    if gen.empty:
        return gen
    far = gen[(gen["from_trained"] >= away) & gen["reachable"]]
    keys = [c for c in [*GEOMETRY, "experiment", "kind"] if c in far]
    per_seed_mean = far.groupby([*keys, "seed"])["success"].mean().reset_index()
    rows = []
    for key, g in per_seed_mean.groupby(keys):
        agg = stats.aggregate(g["success"].to_numpy())
        rows.append(
            {
                **dict(zip(keys, key, strict=True)),
                "seeds": len(g),
                "iqm": agg.iqm,
                "ci_low": agg.ci_low,
                "ci_high": agg.ci_high,
            }
        )
    return pd.DataFrame(rows)


def away_matrix(away: pd.DataFrame) -> pd.DataFrame:
    """The 'away' table as (experiment, model) x geometry, ``IQM [low, high]`` in %."""
    if away.empty:
        return away
    cell = away.apply(
        lambda r: f"{100 * r['iqm']:.0f} [{100 * r['ci_low']:.0f}, {100 * r['ci_high']:.0f}]",
        axis=1,
    )
    labelled = away.assign(cell=cell, geometry=away.apply(geometry_label, axis=1))
    return labelled.pivot(index=["experiment", "kind"], columns="geometry", values="cell")


def generalisation_figure(results: Results, geometry: dict | None = None):
    """Polar plots of success against the handle's angle, a panel per experiment: the
    median over seeds per model with an interquartile band; the trained handles marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = generalisation_frame(results)
    if gen.empty:
        return None
    if geometry is not None:
        for column, value in geometry.items():
            gen = gen[np.isclose(gen[column], value)]
    experiments = sorted(gen["experiment"].unique())
    fig, axes = plt.subplots(
        1,
        len(experiments),
        subplot_kw={"projection": "polar"},
        figsize=(4.6 * len(experiments), 4.6),
    )
    axes = np.atleast_1d(axes)
    for ax, experiment in zip(axes, experiments, strict=True):
        g = gen[gen["experiment"] == experiment]
        for model, m in g.groupby("kind"):
            q = m.groupby("angle")["success"].quantile([0.25, 0.5, 0.75]).unstack()
            theta = np.radians(np.r_[q.index.to_numpy(), q.index.to_numpy()[:1]])
            ring = {c: np.r_[q[c].to_numpy(), q[c].to_numpy()[:1]] * 100 for c in q.columns}
            (line,) = ax.plot(theta, ring[0.5], marker="o", ms=3, label=model)
            ax.fill_between(theta, ring[0.25], ring[0.75], color=line.get_color(), alpha=0.2)
        trained = sorted(set(g.loc[g["from_trained"] == 0, "angle"]))
        for angle in trained:
            ax.axvline(np.radians(angle), color="k", lw=0.8, ls="--")
        ax.set_ylim(0, 100)
        ax.set_title(f"{experiment} handle(s) trained (dashed)", fontsize=9, pad=14)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(len(labels), 1), fontsize=8)
    fig.suptitle("Success (%) at handles around the cup: median over seeds, IQR band", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    return fig


def separation_curve(table: pd.DataFrame):
    """Fraction of seeds whose two handles' top actor experts differ against the handle
    distance (default cup), eq. 10 and the paired critic, with Wilson intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    default_cup = table[np.isclose(table["cup_y"], 0.25) & np.isclose(table["cup_x"], 0.04)]
    for key, label in (
        ("two_4e_actors_apart", "eq. 10 (the paper)"),
        ("two_paired_actors_apart", "paired critic (not the paper)"),
        ("two_4e_both_85", "eq. 10: both >= 85 %"),
    ):
        g = default_cup[default_cup["finding"] == key].sort_values("handle_distance")
        if g.empty:
            continue
        x = g["handle_distance"] * 100
        y = g["fraction"] * 100
        err = [y - g["ci_low"] * 100, g["ci_high"] * 100 - y]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
    ax.set_xlabel("handle distance from the cup's centre (cm)")
    ax.set_ylabel("seeds (%)")
    ax.set_ylim(-5, 105)
    ax.set_title("Two handles, 4E rank: actor experts apart", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
