"""Which gate keeps skills apart (issue 28): the gating kinds of docs/model.md section 3a
against the paper's rank gate, seed by seed.

Per seed of every multi-expert model with at least two handles: the final success of each
handle, whether the handles' top actor experts differ (*apart*) and whether they already
differed under the initial gate weights (*apart at step 0*, the allocation a gate that never
learns keeps), whether the final allocation is step 0's, and the fraction of success each
handle keeps when its top actor expert is knocked out. Per seed of the sequential protocol:
the forgetting of the first skill and the forward transfer to the second (Continual World's
definitions, :mod:`mjx_reach.analysis.continual`).

The comparisons with the reference model (rank, b = 6, the paper's) are the probability of
improvement (Mann-Whitney, with a percentile bootstrap CI resampling both groups' seeds) and,
for the k-of-n counts, Fisher's exact test; every count carries its Wilson interval.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats as sp_stats  # noqa: E402

from mjx_reach.analysis import allocation, continual, stats  # noqa: E402
from mjx_reach.analysis.format import fraction_of_seeds, iqm_ci  # noqa: E402
from mjx_reach.analysis.results import Results  # noqa: E402

REFERENCE = "rank_b6"
"""The model every other is compared with: the paper's rank gate at b = 6."""
SUCCESS = 0.85
"""A handle is learned at >= 85 % of the noise-free grid test (the worlds study's rule)."""
PROFILE_THRESHOLDS = np.linspace(0.0, 1.0, 101)


def model_name(cells: pd.DataFrame) -> pd.Series:
    """A cell's model: the results' model label (a ``[models]`` name, or ``"4E rank
    calibrated"`` of experts, gating and variant)."""
    return cells["model"]


def zoo_models(results: Results) -> list[str]:
    """The multi-expert models of the results, in the sweep's order."""
    done = results.done[results.done["n_experts"] > 1]
    return list(dict.fromkeys(model_name(done)))


def is_zoo(results: Results) -> bool:
    """A gating study: multi-expert cells of at least three gating kinds."""
    done = results.done[results.done["n_experts"] > 1]
    return done["gating"].nunique() >= 3


def seed_rows(results: Results) -> pd.DataFrame:
    """One row per (experiment, model, seed) of the multi-handle experiments (not
    sequences): success per handle, the worst, apart / apart at step 0 / unchanged
    allocation, and the knock-out's kept fraction (mean and worst over the handles)."""
    ev = results.final_eval()
    ev = ev[(ev["n_experts"] > 1) & (ev["n_conditions"] > 1) & (ev["phases"] == "")]
    if ev.empty:
        return pd.DataFrame()
    cells = results.done.set_index("cell_id")
    names = model_name(results.done).set_axis(results.done["cell_id"])
    world = None
    start = {}
    for _, group in ev.groupby("experiment", sort=False):
        if world is None:
            from mjx_reach.world.env import World, WorldConfig

            world = World(WorldConfig(**results.manifest["spec"]["world"]))
        ids = set(group["cell_id"])
        start.update(
            allocation.initial_allocation(results.done[results.done["cell_id"].isin(ids)], world)
            .to_dict(orient="index")
            .items()
        )
    knock = _kept(results)
    rows = []
    for cell_id, g in ev.groupby("cell_id", sort=False):
        conditions = cells.loc[cell_id, "conditions"].split("+")
        g = g.set_index("condition").loc[conditions]
        first = start[cell_id]
        kept = knock.get(cell_id, {})
        kept_values = [kept[c] for c in conditions if c in kept and np.isfinite(kept[c])]
        rows.append(
            {
                "experiment": cells.loc[cell_id, "experiment"],
                "model": names[cell_id],
                "gating": cells.loc[cell_id, "gating"],
                "seed": int(cells.loc[cell_id, "seed"]),
                "cell_id": cell_id,
                **{f"success_{c}": float(g.loc[c, "success"]) for c in conditions},
                **{f"actor_{c}": int(g.loc[c, "actor_expert"]) for c in conditions},
                "worst": float(g["success"].min()),
                "all_learned": bool((g["success"] >= SUCCESS).all()),
                "actors_apart": g["actor_expert"].nunique() == len(conditions),
                "critics_apart": g["critic_expert"].nunique() == len(conditions),
                "apart_at_step_0": len({first[c] for c in conditions}) == len(conditions),
                "allocation_unchanged": all(
                    int(g.loc[c, "actor_expert"]) == int(first[c]) for c in conditions
                ),
                "kept_mean": float(np.mean(kept_values)) if kept_values else np.nan,
                "kept_worst": float(np.min(kept_values)) if kept_values else np.nan,
            }
        )
    return pd.DataFrame(rows)


def _kept(results: Results) -> dict[str, dict[str, float]]:
    """``{cell_id: {condition: kept}}``: success with the condition's top actor expert
    knocked out over the intact success (NaN where the intact success is 0)."""
    k = results.knockouts
    if k.empty:
        return {}
    k = k[k["in_experiment"] & (k["network"] == "actor")]
    out: dict[str, dict[str, float]] = {}
    for _, row in k.iterrows():
        intact = float(row["intact_success"])
        kept = float(row["success"]) / intact if intact > 0 else np.nan
        out.setdefault(row["cell_id"], {})[row["condition"]] = kept
    return out


def sequential_rows(results: Results) -> pd.DataFrame:
    """One row per (sequence, model, seed) of the multi-expert two-phase sequences: the
    first skill's forgetting and the second skill's forward transfer."""
    t = continual.transfer_rows(results)
    if t.empty:
        return t
    t = t[t["n_experts"] > 1]
    names = model_name(results.done).set_axis(results.done["cell_id"])
    rows = []
    for cell_id, g in t.groupby("cell_id", sort=False):
        first = g[g["phase"] == 0].iloc[0]
        second = g[g["phase"] == 1].iloc[0]
        rows.append(
            {
                "sequence": first["experiment"],
                "model": names[cell_id],
                "seed": int(first["seed"]),
                "cell_id": cell_id,
                "first": first["condition"],
                "second": second["condition"],
                "first_at_switch": float(first["at_phase_end"]),
                "first_at_end": float(first["at_end"]),
                "forgetting": float(first["forgetting"]),
                "second_at_end": float(second["at_end"]),
                "forward_transfer": float(second["forward_transfer"]),
                # what FT's interval resamples: this seed's AUC and the baseline's seeds'
                "second_auc": float(second["auc"]),
                "baseline_aucs": continual.baseline_text(second["baseline_aucs"]),
            }
        )
    return pd.DataFrame(rows)


def improvement(x, y, seed: int = 0, n_resamples: int = 2000) -> tuple[float, float, float]:
    """P(X > Y) (ties one half) and its 95% percentile bootstrap CI, resampling the seeds
    of both groups independently (rliable's probability of improvement)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0 or y.size == 0:
        return float("nan"), float("nan"), float("nan")
    point = stats.probability_of_improvement(x, y)
    rng = np.random.default_rng(seed)
    xs = x[rng.integers(0, x.size, (n_resamples, x.size))]
    ys = y[rng.integers(0, y.size, (n_resamples, y.size))]
    greater = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
    ties = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
    boot = greater + 0.5 * ties
    low, high = np.percentile(boot, [2.5, 97.5])
    return point, float(low), float(high)


def _p(point: float, low: float, high: float) -> str:
    return "-" if not np.isfinite(point) else f"{point:.2f} [{low:.2f}, {high:.2f}]"


def headline_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per experiment and model: actor experts apart (and at step 0, the null of a gate that
    never learns), every handle learned, the worst handle's success and the knock-out's
    kept fraction, as k/n with Wilson intervals or IQM [95% CI] over seeds."""
    rows = []
    for (experiment, model), g in seeds.groupby(["experiment", "model"], sort=False):
        rows.append(
            {
                "experiment": experiment,
                "model": model,
                "actor experts apart": fraction_of_seeds(g["actors_apart"]),
                "apart at step 0": fraction_of_seeds(g["apart_at_step_0"]),
                "allocation = step 0's": fraction_of_seeds(g["allocation_unchanged"]),
                "every handle >= 85 %": fraction_of_seeds(g["all_learned"]),
                "worst handle %, IQM": iqm_ci(stats.aggregate(g["worst"]), n=False),
                "kept after knock-out, IQM": iqm_ci(
                    stats.aggregate(g["kept_mean"]), 1.0, n=False, digits=2
                ),
            }
        )
    return pd.DataFrame(rows)


def against_reference(seeds: pd.DataFrame, reference: str = REFERENCE) -> pd.DataFrame:
    """Per experiment, each model against the reference: P(model > reference) of the worst
    handle's success and of the kept fraction (bootstrap CIs), and Fisher's exact p of the
    actor-apart counts."""
    rows = []
    for experiment, e in seeds.groupby("experiment", sort=False):
        ref = e[e["model"] == reference]
        if ref.empty:
            continue
        for model, g in e.groupby("model", sort=False):
            if model == reference:
                continue
            table = [
                [int(g["actors_apart"].sum()), int((~g["actors_apart"]).sum())],
                [int(ref["actors_apart"].sum()), int((~ref["actors_apart"]).sum())],
            ]
            rows.append(
                {
                    "experiment": experiment,
                    "model": model,
                    f"P(worst handle > {reference})": _p(*improvement(g["worst"], ref["worst"])),
                    f"P(kept > {reference})": _p(*improvement(g["kept_mean"], ref["kept_mean"])),
                    "apart: model vs reference": f"{table[0][0]}/{len(g)} vs "
                    f"{table[1][0]}/{len(ref)}",
                    "Fisher's exact p (apart)": f"{sp_stats.fisher_exact(table).pvalue:.3f}",
                }
            )
    return pd.DataFrame(rows)


def _transfer(rows: pd.DataFrame) -> stats.Aggregate:
    """The second skill's forward transfer over the rows' seeds, its interval resampling
    the baseline's seeds too (``continual.pooled_transfer_interval``, one stratum per
    second skill); rows without the AUCs (hand-made tables) hold the baseline fixed."""
    if "second_auc" not in rows or "baseline_aucs" not in rows:
        return stats.aggregate(rows["forward_transfer"])
    return continual.stratified_transfer(rows, "second", auc="second_auc")


def sequential_table(sequential: pd.DataFrame, reference: str = REFERENCE) -> pd.DataFrame:
    """Per sequence and model: the first skill at the switch and at the end, its
    forgetting, the second skill's forward transfer (IQM [95% CI]), and P(less forgetting
    than the reference)."""
    rows = []
    for sequence, s in sequential.groupby("sequence", sort=False):
        ref = s[s["model"] == reference]
        for model, g in s.groupby("model", sort=False):
            row = {
                "sequence": sequence,
                "model": model,
                "first at the switch %": iqm_ci(stats.aggregate(g["first_at_switch"]), n=False),
                "first at the end %": iqm_ci(stats.aggregate(g["first_at_end"]), n=False),
                "forgetting, points": iqm_ci(stats.aggregate(g["forgetting"]), n=False),
                "forward transfer": iqm_ci(_transfer(g), 1.0, n=False, digits=2),
                f"P(forgets less than {reference})": "-",
            }
            if model != reference and not ref.empty:
                row[f"P(forgets less than {reference})"] = _p(
                    *improvement(-g["forgetting"], -ref["forgetting"])
                )
            rows.append(row)
    return pd.DataFrame(rows)


def verdict(seeds: pd.DataFrame, experiment: str = "two") -> list[str]:
    """Sentences from the per-seed rows: which gates separate the two handles' actor
    experts in most seeds (the Wilson interval's lower end above one half), and whether
    that separation is learned or the initial allocation kept."""
    e = seeds[seeds["experiment"] == experiment]
    lines = []
    most = []
    for model, g in e.groupby("model", sort=False):
        p = stats.proportion(g["actors_apart"])
        if p.ci_low > 0.5:
            most.append((model, p, g))
    if not most:
        best = e.groupby("model", sort=False)["actors_apart"].mean().sort_values(ascending=False)
        if best.empty:
            return lines
        model = best.index[0]
        g = e[e["model"] == model]
        lines.append(
            f"No gate separates the {experiment}-handle actor experts in most seeds under eq. 10 "
            f"(the Wilson interval's lower end above 50 %): the most is {model}, "
            f"{fraction_of_seeds(g['actors_apart'])}."
        )
        return lines
    for model, _, g in most:
        kept = fraction_of_seeds(g["allocation_unchanged"])
        start = fraction_of_seeds(g["apart_at_step_0"])
        lines.append(
            f"{model} separates the {experiment}-handle actor experts in "
            f"{fraction_of_seeds(g['actors_apart'])}; apart at step 0 in {start}; its final "
            f"allocation is step 0's in {kept}."
        )
    return lines


def profile_figure(seeds: pd.DataFrame):
    """Performance profiles (rliable): the fraction of seeds whose worst handle reaches at
    least tau, against tau, per model; one panel per experiment; a count of seeds, not an
    IQM."""
    experiments = list(dict.fromkeys(seeds["experiment"]))
    fig, axes = plt.subplots(1, len(experiments), figsize=(5.5 * len(experiments), 4.2))
    axes = np.atleast_1d(axes)
    for ax, experiment in zip(axes, experiments, strict=True):
        e = seeds[seeds["experiment"] == experiment]
        for model, g in e.groupby("model", sort=False):
            worst = g["worst"].to_numpy()
            fraction = (worst[None, :] >= PROFILE_THRESHOLDS[:, None]).mean(axis=1)
            style = {"linewidth": 2.5, "color": "black"} if model == REFERENCE else {}
            ax.step(100 * PROFILE_THRESHOLDS, fraction, where="post", label=model, **style)
        ax.set_xlabel("worst handle's success tau (%)")
        ax.set_ylabel("fraction of seeds with worst handle >= tau")
        ax.set_title(f"{experiment} handles, 4 experts (n = {e['seed'].nunique()} seeds)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return fig


def separation_figure(seeds: pd.DataFrame):
    """Per model and experiment: the count of seeds whose actor experts end apart, and of
    those apart at step 0 (a gate that never learns keeps that), with Wilson intervals."""
    experiments = list(dict.fromkeys(seeds["experiment"]))
    models = list(dict.fromkeys(seeds["model"]))
    fig, axes = plt.subplots(1, len(experiments), figsize=(6 * len(experiments), 4.2))
    axes = np.atleast_1d(axes)
    x = np.arange(len(models))
    for ax, experiment in zip(axes, experiments, strict=True):
        e = seeds[seeds["experiment"] == experiment]
        for offset, column, label in (
            (-0.2, "actors_apart", "apart at the end"),
            (0.2, "apart_at_step_0", "apart at step 0"),
        ):
            props = [stats.proportion(e.loc[e["model"] == m, column]) for m in models]
            y = np.array([p.fraction for p in props])
            err = np.array(
                [[p.fraction - p.ci_low for p in props], [p.ci_high - p.fraction for p in props]]
            )
            ax.bar(x + offset, y, width=0.4, label=label, alpha=0.8)
            ax.errorbar(x + offset, y, yerr=err, fmt="none", color="black", capsize=3)
        ax.axhline(0.5, color="grey", linestyle=":", linewidth=1)
        ax.set_xticks(x, models, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel("fraction of seeds (count / n, Wilson 95 %)")
        ax.set_title(f"{experiment} handles: top actor experts apart")
        ax.set_ylim(0, 1.05)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig
