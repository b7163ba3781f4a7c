"""``mjx-reach report DIR``: figures (PNG + PDF), tables and ``report.md`` from a results
directory. The report picks its sections from what the directory holds; a partial
directory reports on its finished cells and lists what is missing.

Sections: Table 1 and the paper's claims (sweeps of the paper's models), the readings
table (sweeps with variants), success per condition, expert allocation, the gating
ablation (rank and softmax), knock-outs, sequential training (forgetting and transfer),
numbers of experts and rank bases, and the paper's Figs. 3-6.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_reach.analysis import (
    allocation,
    capacity,
    claims,
    continual,
    figures,
    knockouts,
    readings,
    sections,
    stats,
)
from mjx_reach.analysis.format import markdown_table, tolerance
from mjx_reach.analysis.format import percent as pct
from mjx_reach.analysis.paper import (
    PAPER_EXPERTS,
    TABLE1,
    TOLERANCE_CONFIDENCE,
    TOLERANCE_COVERAGE,
)
from mjx_reach.analysis.results import Results, condition_order, load_results
from mjx_reach.core.atomic import atomic_write_bytes
from mjx_reach.core.names import (
    ABILITY_SCHEDULES,
    EXPERIMENTS,
    GATING_KINDS,
    MODEL_OPTIONS,
    NETWORKS,
    RANK,
    RANK_AND_SOFTMAX,
    SOFTMAX,
)

TOLERANCE_HEADER = (
    f"{100 * TOLERANCE_COVERAGE:.0f}% of seeds ({100 * TOLERANCE_CONFIDENCE:.0f}% conf.)"
)


def tolerance_text(values) -> str:
    """Where 90% of seeds lie with 95% confidence, distribution-free (order statistics):
    the two-sided interval where n allows one (n >= 46), else the one-sided lower bound
    (n >= 29), else "n too small"."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    args = (TOLERANCE_COVERAGE, TOLERANCE_CONFIDENCE)
    two = stats.tolerance_interval(values, *args, two_sided=True)
    if two is not None:
        return tolerance(two, values.size, 0)
    needed_two = stats.smallest_n(*args, two_sided=True)
    one = stats.tolerance_interval(values, *args, two_sided=False)
    if one is not None:
        return f"{tolerance(one, values.size, 0)} (one-sided; two-sided needs n >= {needed_two})"
    return tolerance(None, values.size, stats.smallest_n(*args, two_sided=False))


def table1(results: Results) -> pd.DataFrame:
    """The paper's Table 1 beside ours (rank gating): IQM [95% CI] over seeds, and the
    distribution-free tolerance interval holding 90% of seeds with 95% confidence."""
    ev = results.final_eval()
    ev = ev[(ev["gating"] == RANK) | (ev["n_experts"] == 1)]
    rows = []
    for (experiment, condition), paper in TABLE1.items():
        row = {"experiment": experiment, "condition": condition}
        for n_experts in (1, PAPER_EXPERTS):
            values = ev[
                (ev["experiment"] == experiment)
                & (ev["condition"] == condition)
                & (ev["n_experts"] == n_experts)
            ]["success"]
            row[f"paper {n_experts}E"] = (
                "-" if paper[n_experts] is None else f"{paper[n_experts]:.2f}"
            )
            row[f"ours {n_experts}E"] = pct(stats.aggregate(values))
            row[f"ours {n_experts}E, {TOLERANCE_HEADER}"] = (
                tolerance_text(values) if len(values) else "-"
            )
        rows.append(row)
    return pd.DataFrame(rows)


def headline(results: Results) -> str | None:
    """One line: the probability, with its Wilson 95% CI over seeds, that a single seed
    gives the paper's Table 1 pattern under the paper's 1-expert rule (one handle >= 75 %,
    the other <= 25 %), beside the lenient rule (<= 50 % on one) and each half on its own;
    None where the results cannot say."""
    ev = results.final_eval()
    pattern, used = claims.table1_pattern_by_seed(results, ev, rule="paper")
    if pattern is None or not len(pattern):
        return None
    lenient, _ = claims.table1_pattern_by_seed(results, ev, rule="lenient")
    one = claims.one_expert_half(results, ev, "paper")
    four, _ = claims.four_expert_half(results, ev)

    def share(mask) -> str:
        p = stats.proportion(np.asarray(mask, bool))
        return (
            f"{p.k} of {p.n} seeds ({100 * p.fraction:.0f}% [95% Wilson CI "
            f"{100 * p.ci_low:.0f}, {100 * p.ci_high:.0f}])"
        )

    return (
        f"**A single seed gives the paper's Table 1 pattern** (every 4-expert cell >= 85% "
        f"and the 1-expert model >= 75% on one of two handles and <= 25% on the other; cells: "
        f"{', '.join(used)}; seeds matched by number) in {share(pattern)}; with the lenient "
        f"1-expert rule (<= 50% on one handle) in {share(lenient)}. The halves alone: the "
        f"1-expert model learns one handle and not the other in {share(one)}, every 4-expert "
        f"cell reaches 85% in {share(four)}."
    )


# ------------------------------------------------------------------ the model in force
def parameter_defaults(results: Results) -> dict:
    """Every parameter's default (options by name): the manifest's ``defaults`` where the
    sweep recorded them, else the package's own (``sweep.spec.default_settings``, which
    imports the model, and with it JAX)."""
    recorded = results.manifest.get("defaults")
    if recorded:
        return dict(recorded)
    from mjx_reach.sweep.spec import default_settings

    return default_settings()


def cell_settings(results: Results) -> pd.DataFrame:
    """Per done cell (index cell_id): every resolved parameter, from the manifest's
    ``resolved`` configs (the cells table's parameter columns where a cell has none
    there), with its gating kind and ability schedule."""
    resolved = results.manifest.get("resolved", {})
    done = results.done.set_index("cell_id")
    rows = {}
    params = results.parameters
    for cell_id, cell in done.iterrows():
        config = resolved.get(cell_id)
        row = dict(config["params"]) if config else {p: cell[p] for p in params}
        row["gating"] = cell["gating"]
        row["ability"] = cell.get("ability", ABILITY_SCHEDULES[0])
        row["n_experts"] = cell["n_experts"]
        rows[cell_id] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def _values(series: pd.Series) -> str:
    values = list(dict.fromkeys(series.dropna().tolist()))
    return ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)


def model_in_force(results: Results) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The readings and options of docs/model.md section 9 in force (every one, with its
    default), and every parameter whose value differs from its default in some cell
    (with the models where it does), from the resolved configs of the cells."""
    settings = cell_settings(results)
    defaults = {
        **parameter_defaults(results),
        "gating": GATING_KINDS[0],
        "ability": ABILITY_SCHEDULES[0],
    }
    multi = settings[settings["n_experts"] > 1]
    sequences = results.done.set_index("cell_id")["phases"].reindex(settings.index) != ""
    options = []
    for name in MODEL_OPTIONS:
        frame = settings
        if name in ("gating", "rank_base"):
            frame = multi  # no gate with one expert
        if name == "ability":
            frame = settings[sequences]  # only sequential training has phases
        value = _values(frame[name]) if name in frame and len(frame) else "- (no such cells)"
        default = defaults.get(name, "-")
        options.append(
            {
                "option (docs/model.md section 9)": name,
                "in force": value or "-",
                "default": f"{default:g}" if isinstance(default, float) else str(default),
            }
        )
    models = results.done.set_index("cell_id")["model"].reindex(settings.index)
    differing = []
    for name in settings.columns:
        if name in ("n_experts",) or name not in defaults:
            continue
        default = defaults[name]
        column = settings[name]
        if name in ("gating", "rank_base"):
            column = column[settings["n_experts"] > 1]
        if name == "ability":
            column = column[sequences]
        if isinstance(default, float):
            off = pd.Series(~np.isclose(column.astype(float), default), index=column.index)
        else:
            off = column.astype(str) != str(default)
        if off.any():
            differing.append(
                {
                    "parameter": name,
                    "default": f"{default:g}" if isinstance(default, float) else str(default),
                    "values here": _values(column[off]),
                    "cells": f"{int(off.sum())} of {len(column)}",
                    "models": ", ".join(dict.fromkeys(models[off.index[off.to_numpy()]])),
                }
            )
    return pd.DataFrame(options), pd.DataFrame(differing)


def success_table(results: Results) -> pd.DataFrame:
    """Per experiment, model and condition: final success over seeds."""
    ev = results.final_eval()
    rows = []
    for (experiment, model, condition), group in ev.groupby(
        ["experiment", "model", "condition"], sort=False
    ):
        agg = stats.aggregate(group["success"])
        rows.append(
            {
                "experiment": experiment,
                "model": model,
                "condition": condition,
                "seeds": agg.n,
                "mean %": f"{100 * agg.mean:.1f}",
                "IQM % [95% CI]": pct(agg),
                "seeds >= 85%": int((group["success"] >= 0.85).sum()),
                "seeds <= 50%": int((group["success"] <= 0.5).sum()),
            }
        )
    return pd.DataFrame(rows)


def allocation_table(results: Results) -> pd.DataFrame:
    ev = results.final_eval()
    ev = ev[(ev["n_experts"] > 1) & (ev["n_conditions"] > 1)]
    if ev.empty:
        return pd.DataFrame()
    alloc = allocation.allocation_by_seed(ev)
    metrics = allocation.allocation_metrics(ev)
    config = results.done.set_index("cell_id")
    rows = []
    for (experiment, model), group in ev.groupby(["experiment", "model"], sort=False):
        conditions = config.loc[group["cell_id"].iloc[0], "conditions"].split("+")
        ids = set(group["cell_id"])
        for net in NETWORKS:
            a = alloc[(alloc["cell_id"].isin(ids)) & (alloc["network"] == net)]
            m = metrics[(metrics["cell_id"].isin(ids)) & (metrics["network"] == net)]
            share = allocation.sharing_summary(a, conditions)
            spec = stats.aggregate(m["specialisation_bits"])
            row = {
                "experiment": experiment,
                "model": model,
                "network": net,
                "seeds": share["seeds"],
                "all separate": f"{100 * share['all_separate']:.0f}%",
                "all share": f"{100 * share['all_share']:.0f}%",
                "specialisation bits IQM [CI]": (
                    f"{spec.iqm:.2f} [{spec.ci_low:.2f}, {spec.ci_high:.2f}]"
                ),
                "runner-up gate": f"{m['runner_up_gate'].mean():.3f}",
            }
            pattern = allocation.PAPER_THREE_HANDLE_PATTERN
            if pattern in share:
                row[pattern] = f"{100 * share[pattern]:.0f}%"
            rows.append(row)
    return pd.DataFrame(rows).fillna("")


def ablation_table(results: Results) -> pd.DataFrame:
    """Rank against softmax gating for every experiment and variant with both: success,
    probability of improvement, specialisation, runner-up gate, learning speed."""
    ev = results.final_eval()
    ev = ev[ev["n_experts"] > 1]
    if not set(RANK_AND_SOFTMAX) <= set(ev["gating"]):
        return pd.DataFrame()
    ev = ev[ev["gating"].isin(RANK_AND_SOFTMAX)]
    speed = figures.learning_speed(results)
    metrics = allocation.allocation_metrics(ev)
    rows = []
    pairs = results.pairs()
    ev = ev.assign(pair=ev["cell_id"].map(pairs))
    for (experiment, label), group in ev.groupby(["experiment", "pair"], sort=False):
        if set(group["gating"]) != set(RANK_AND_SOFTMAX):
            continue
        for condition in condition_order(group["condition"]):
            g = group[group["condition"] == condition]
            rank = g[g["gating"] == RANK].sort_values("seed")["success"]
            soft = g[g["gating"] == SOFTMAX].sort_values("seed")["success"]
            rows.append(
                {
                    "experiment": experiment,
                    "model": label,
                    "condition": condition,
                    "rank IQM %": pct(stats.aggregate(rank)),
                    "softmax IQM %": pct(stats.aggregate(soft)),
                    "P(rank > softmax)": f"{stats.probability_of_improvement(rank, soft):.2f}",
                }
            )
        for gating in RANK_AND_SOFTMAX:
            ids = set(group.loc[group["gating"] == gating, "cell_id"])
            row = {"experiment": experiment, "model": label, "condition": f"({gating})"}
            # in the cells' sorted order: a set's order changes with the process's hash
            # seed, and the bootstrap's draws with the order of what it resamples
            s = stats.aggregate(speed.reindex(sorted(ids)).dropna())
            row["seconds to half final touch rate, IQM [CI]"] = (
                f"{s.iqm:.0f} [{s.ci_low:.0f}, {s.ci_high:.0f}]" if s.n else "-"
            )
            m = metrics[metrics["cell_id"].isin(ids) & (metrics["network"] == "actor")]
            if not m.empty:
                row["actor specialisation bits (IQM)"] = (
                    f"{stats.iqm(m['specialisation_bits']):.2f}"
                )
                row["actor runner-up gate (latent duplication)"] = (
                    f"{m['runner_up_gate'].mean():.3f}"
                )
            rows.append(row)
    return pd.DataFrame(rows).fillna("")


def _code_line(code: dict | None) -> str:
    """The commit the sweep ran at (results directories before it was recorded: unknown)."""
    if not code or not code.get("commit"):
        return "commit not recorded"
    return f"commit {code['commit'][:12]}" + (" with uncommitted changes" if code["dirty"] else "")


# ------------------------------------------------------------------ sections
class _Report:
    """The lines of report.md and the files beside it, section by section."""

    def __init__(self, results: Results, out: Path):
        self.results, self.out, self.lines = results, out, []

    def add(self, *lines: str) -> None:
        self.lines += list(lines)

    def table(self, frame: pd.DataFrame, csv: str | None = None) -> None:
        self.add(markdown_table(frame), "")
        if csv:
            atomic_write_bytes(self.out / csv, frame.to_csv(index=False).encode())

    def figure(self, name: str, title: str, fig) -> None:
        files = figures.save(fig, self.out, name)
        self.add(f"### {title}", "", f"![{title}]({files[0]})", f"([PDF]({files[1]}))", "")


def _has_variants(results: Results) -> bool:
    return results.done["variant"].nunique() > 1


def _one_model_per_kind(results: Results) -> bool:
    """Each (experiment, experts, gating) holds one model (no other swept axis): Table 1
    and the claims would otherwise pool models."""
    models = results.done.groupby(["experiment", "n_experts", "gating"])["model"].nunique()
    return bool((models <= 1).all())


def _paper_models(report: _Report) -> None:
    results = report.results
    paper_experiments = results.done["experiment"].isin(list(EXPERIMENTS))
    if _has_variants(results) or not paper_experiments.any() or not _one_model_per_kind(results):
        return
    report.add(
        "## Table 1: test success (%) against the paper",
        "",
        "Paper: one seed. Ours: rank gating, IQM [95% CI] over seeds; beside each, where "
        f"{TOLERANCE_HEADER.split(' (')[0]} lie with {100 * TOLERANCE_CONFIDENCE:.0f}% "
        "confidence: a distribution-free tolerance interval from order statistics (Wilks: "
        "the coverage of the interval from the r-th smallest to the s-th largest of n seeds "
        "is Beta(n - r - s + 1, r + s)), two-sided where n >= "
        f"{stats.smallest_n(TOLERANCE_COVERAGE, TOLERANCE_CONFIDENCE)}, else one-sided (a "
        f"lower bound) where n >= "
        f"{stats.smallest_n(TOLERANCE_COVERAGE, TOLERANCE_CONFIDENCE, two_sided=False)}, "
        "else 'n too small'.",
        "",
    )
    report.table(table1(results), "table1.csv")
    line = headline(results)
    if line:
        report.add(line, "")
    rows = claims.claims_table(results)
    if not rows.empty:
        report.add(
            "## The paper's claims (docs/model.md section 8), across seeds",
            "",
            "Each claim as measured here; k/n seeds come with the 95% Wilson interval of the "
            "fraction; 'n/a' = the paper states it for one seed and we report the fraction "
            "of seeds without a threshold. `claims.csv` holds the numbers too (kind, value, "
            "ci_low, ci_high, k, n).",
            "",
        )
        report.add(markdown_table(rows), "")
        frame = claims.claims_table(results, numbers=True)
        atomic_write_bytes(report.out / "claims.csv", frame.to_csv(index=False).encode())


def _readings(report: _Report) -> None:
    results = report.results
    if not _has_variants(results):
        return
    per_variant = results.done.groupby(["variant", "experiment", "n_experts", "gating"])
    if (per_variant["model"].nunique() > 1).any():
        # another axis beside the variants (a geometry study's options): a readings row
        # would pool models; the geometry section reports such sweeps
        return
    table = readings.readings_table(results)
    ranked = readings.choose_reading(table)
    report.add(
        "## Readings: which open choice decides what",
        "",
        "A row per variant and gating kind of the multi-expert models; a column per claim of "
        "docs/model.md section 8: the fraction of seeds where the claim holds seed by seed "
        "(a claim on a mean shows its IQM), `+` where the claim holds (in most seeds, or on "
        "the IQM), `-` where it does not. `claims held` counts the claims with a threshold.",
        "",
    )
    report.table(readings.public(table), "readings.csv")
    if not ranked.empty:
        order = ", ".join(
            f"{r['variant']} ({r['claims held']}, mean fraction {r['_mean_fraction']:.2f})"
            for _, r in ranked.iterrows()
        )
        report.add(
            "Ranked by the criterion (most claims held; then the mean fraction of seeds over "
            f"the claims judged seed by seed; then N^max = 10), rank gating: {order}.",
            "",
        )
    if results.done["noise_max"].nunique() > 1:
        report.figure(
            "sensitivity_noise_max",
            "Sensitivity: success against N^max, per reading",
            readings.sensitivity_figure(results),
        )
    report.figure(
        "performance_profiles",
        "Performance profiles: fraction of seeds whose worst handle exceeds a threshold",
        readings.performance_profiles(results),
    )


def _success_and_allocation(report: _Report) -> None:
    report.add("## Success per condition", "")
    report.table(success_table(report.results), "summary.csv")
    alloc = allocation_table(report.results)
    if not alloc.empty:
        report.add(
            "## Expert allocation",
            "",
            "Which expert each condition uses (argmax of the noise-free gates), across "
            "seeds; specialisation = mutual information between condition and gates "
            "(bits); runner-up gate = latent duplication.",
            "",
        )
        report.table(alloc)
        separation = allocation.separation_table(report.results)
        if not separation.empty:
            report.add(
                "What decides whether a seed's actor gates keep the handles apart: the top "
                "actor expert of each handle under the initial gate weights (step 0, from "
                "the seed) against the final test's.",
                "",
            )
            report.table(separation, "separation.csv")
        timeline = allocation.timeline_table(report.results)
        if not timeline.empty:
            report.add(
                "When the two-handle allocation settles: the last log window whose top actor "
                "experts changed, and the share of windows in which both handles had the "
                "same top actor expert.",
                "",
            )
            report.table(timeline, "allocation_timeline.csv")
    ablation = ablation_table(report.results)
    if not ablation.empty:
        report.add("## Gating ablation: rank against softmax", "")
        report.table(ablation, "ablation.csv")


def _knockouts(report: _Report) -> None:
    table = knockouts.knockout_table(report.results)
    if table.empty:
        return
    report.add(
        "## Knock-outs: does a runner-up expert take over?",
        "",
        "The final test again with each condition's top expert removed from the mixture "
        "(its gate 0, the others renormalised; no retraining). `kept` = knocked-out / "
        "intact success per seed (seeds with intact success 0 left out).",
        "",
    )
    report.table(table, "knockouts.csv")
    report.figure(
        "knockouts_actor",
        "Intact against top actor expert removed",
        knockouts.knockout_figure(report.results),
    )


def _sequential(report: _Report) -> None:
    table = continual.continual_table(report.results)
    if table.empty:
        return
    report.add(
        "## Sequential training: forgetting and forward transfer",
        "",
        "Continual World's metrics: F = success at the end of the skill's phase minus at "
        "the end of training; FT = (AUC - AUC_b) / (1 - AUC_b) against the same model "
        "trained on the skill alone for as long. IQM [95% CI] over seeds. Ability "
        "schedule: "
        + ", ".join(sorted(set(report.results.done["ability"])))
        + " ('run' = A rises once over the whole run).",
        "",
    )
    report.table(table, "continual.csv")
    report.add("Success (%) after each phase, mean over seeds:", "")
    report.table(continual.phase_matrix(report.results), "phase_matrix.csv")
    report.figure(
        "forgetting", "Forgetting per skill and model", continual.forgetting_figure(report.results)
    )


def _capacity(report: _Report) -> None:
    done = report.results.done
    if done["n_experts"].nunique() < 3 and done["rank_base"].nunique() < 2:
        return
    report.add(
        "## How many experts, and how sharp a gate",
        "",
        "Against the paper's E = 4 and b = 6. Experts in use = distinct top experts across "
        "the experiment's handles (per seed).",
        "",
    )
    report.table(capacity.capacity_table(report.results), "capacity.csv")
    against = "E" if capacity.swept_axis(report.results) == "n_experts" else "the rank base b"
    report.figure(
        "capacity",
        f"Success and experts in use against {against}",
        capacity.capacity_figure(report.results),
    )


def _paper_figures(report: _Report) -> None:
    results = report.results
    report.add("## Figures", "")
    for name, title, build, curves in (
        (
            "fig3_cumulative_reward",
            "Fig. 3: cumulative reward",
            figures.cumulative_reward,
            "reward_sum",
        ),
        ("fig4_success", "Fig. 4: test success per condition", figures.success_bars, None),
        ("fig5_trajectories", "Fig. 5: hand trajectories", figures.trajectories, None),
        (
            "fig6_gates",
            "Fig. 6: gate activations over training",
            figures.gate_curves,
            "actor_gate/",
        ),
    ):
        if curves is not None and not results.has_curves(curves):
            report.add(f"({title}: not drawn, these rows hold no `{curves}` curves.)", "")
            continue
        report.figure(name, title, build(results))


def _model(report: _Report) -> None:
    options, differing = model_in_force(report.results)
    report.add(
        "## The model this ran",
        "",
        "The readings and options of docs/model.md section 9 in force (from the resolved "
        "configuration of every finished cell; gating and rank base: the multi-expert "
        "cells; ability: sequential training), with their defaults:",
        "",
    )
    report.table(options, "model.csv")
    if differing.empty:
        report.add("Every parameter has its default value in every cell.", "")
    else:
        report.add("Every parameter whose value differs from its default:", "")
        report.table(differing, "parameters.csv")


SECTIONS: tuple[Callable[[_Report], None], ...] = (
    _model,
    sections.code_mix,
    _paper_models,
    _readings,
    _success_and_allocation,
    _knockouts,
    _sequential,
    _capacity,
    sections.geometries,
    sections.accommodation,
    sections.gating_zoo,
    _paper_figures,
)
AGENT_SECTIONS: tuple[Callable[[_Report], None], ...] = (sections.saved_agents,)
"""Sections that re-run saved agents (they import JAX): skipped with ``agents=False``."""


def build_report(directory: str | Path, out: str | Path | None = None, agents: bool = True) -> Path:
    """Write the figures and ``report.md``; returns the path of ``report.md``. ``agents``:
    also the sections that re-run the saved agents (contact sheets, the policy field)."""
    results = load_results(directory)
    out = Path(out) if out else Path(directory) / "report"
    out.mkdir(parents=True, exist_ok=True)
    spec = results.manifest["spec"]
    done, total = len(results.done), len(results.cells)
    report = _Report(results, out)
    report.add(
        f"# Report: sweep `{spec['name']}`",
        "",
        f"{spec.get('description', '')}".strip(),
        "",
        f"- results: `{results.directory}`; "
        f"built {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
        f"- cells finished: {done} of {total}; sweep status: {results.manifest.get('status')}",
        "- versions: "
        + ", ".join(
            f"{k} {v}" for k, v in results.manifest["environment"]["versions"].items() if v
        ),
        f"- code: {_code_line(results.manifest['environment'].get('code'))}",
        f"- training: {spec['train_seconds']:g} s simulated per replicate, windows of "
        f"{spec['window_steps']} control steps of {results.control_period * 1000:.0f} ms",
        "",
        "Statistics are over seeds: IQM = interquartile mean, [95% bootstrap CI], n = seeds.",
        "",
    )
    exported = results.manifest.get("exported_from")
    if exported is not None:
        kept = ", ".join(f"`{m}`" for m in exported.get("curve_metrics", [])) or "none"
        report.add(
            f"Built from committed per-seed rows (`mjx-reach export` of "
            f"`{exported.get('directory')}`): no agents; curves kept: {kept}. What needs "
            "other curves or the agents is left out.",
            "",
        )
    if done < total:
        missing = results.missing.groupby(["experiment", "model", "status"]).size()
        report.add("## Missing cells", "", "This report covers the finished cells only.", "")
        report.table(missing.rename("cells").reset_index())
    if done == 0:
        report.add("No cell has finished yet: nothing to report.")
    else:
        for section in SECTIONS + (AGENT_SECTIONS if agents else ()):
            section(report)
    path = out / "report.md"
    atomic_write_bytes(path, ("\n".join(report.lines) + "\n").encode())
    return path
