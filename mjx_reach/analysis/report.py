"""``mjx-reach report DIR``: figures (PNG + PDF), tables and ``report.md`` from a results
directory. A partial directory reports on its finished cells and lists what is missing."""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from mjx_reach.analysis import claims, figures, stats
from mjx_reach.analysis.format import markdown_table
from mjx_reach.analysis.format import percent as pct
from mjx_reach.analysis.results import Results, load_results
from mjx_reach.io import atomic_write_bytes

# MODEL.md section 8 (the paper's Table 1), success in %.
PAPER_TABLE1 = {
    ("one", "right"): {1: 100.0, 4: 100.0},
    ("two", "right"): {1: 14.06, 4: 98.44},
    ("two", "left"): {1: 82.81, 4: 90.62},
    ("three", "right"): {1: None, 4: 93.75},
    ("three", "left"): {1: None, 4: 90.62},
    ("three", "centre"): {1: None, 4: 98.43},
}


def table1(results: Results) -> pd.DataFrame:
    """The paper's Table 1 beside ours (rank gating), IQM [95% CI] over seeds."""
    ev = results.final_eval()
    ev = ev[ev["gating"] == "rank"]
    rows = []
    for (experiment, condition), paper in PAPER_TABLE1.items():
        row = {"experiment": experiment, "condition": condition}
        for n_experts in (1, 4):
            values = ev[
                (ev["experiment"] == experiment)
                & (ev["condition"] == condition)
                & (ev["n_experts"] == n_experts)
            ]["success"]
            row[f"paper {n_experts}E"] = (
                "-" if paper[n_experts] is None else f"{paper[n_experts]:.2f}"
            )
            row[f"ours {n_experts}E"] = pct(stats.aggregate(values))
        rows.append(row)
    return pd.DataFrame(rows)


def success_table(results: Results) -> pd.DataFrame:
    ev = results.final_eval()
    rows = []
    for (experiment, n_experts, gating, condition), group in ev.groupby(
        ["experiment", "n_experts", "gating", "condition"], sort=False
    ):
        agg = stats.aggregate(group["success"])
        rows.append(
            {
                "experiment": experiment,
                "experts": n_experts,
                "gating": gating,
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
    alloc = stats.allocation_by_seed(ev)
    metrics = stats.allocation_metrics(ev)
    config = results.done.set_index("cell_id")
    rows = []
    for (experiment, n_experts, gating), group in ev.groupby(
        ["experiment", "n_experts", "gating"], sort=False
    ):
        conditions = config.loc[group["cell_id"].iloc[0], "conditions"].split("+")
        ids = set(group["cell_id"])
        for net in ("actor", "critic"):
            a = alloc[(alloc["cell_id"].isin(ids)) & (alloc["network"] == net)]
            m = metrics[(metrics["cell_id"].isin(ids)) & (metrics["network"] == net)]
            share = stats.sharing_summary(a, conditions)
            spec = stats.aggregate(m["specialisation_bits"])
            row = {
                "experiment": experiment,
                "experts": n_experts,
                "gating": gating,
                "network": net,
                "seeds": share["seeds"],
                "all separate": f"{100 * share['all_separate']:.0f}%",
                "all share": f"{100 * share['all_share']:.0f}%",
                "specialisation bits IQM [CI]": (
                    f"{spec.iqm:.2f} [{spec.ci_low:.2f}, {spec.ci_high:.2f}]"
                ),
                "runner-up gate": f"{m['runner_up_gate'].mean():.3f}",
            }
            if "left=centre!=right" in share:
                row["left=centre!=right"] = f"{100 * share['left=centre!=right']:.0f}%"
            rows.append(row)
    return pd.DataFrame(rows)


def ablation_table(results: Results) -> pd.DataFrame:
    """Rank against softmax gating for every experiment with both: success, probability
    of improvement, specialisation, runner-up gate, learning speed."""
    ev = results.final_eval()
    if not {"rank", "softmax"} <= set(ev["gating"]):
        return pd.DataFrame()
    speed = figures.learning_speed(results)
    metrics = (
        stats.allocation_metrics(ev[ev["n_experts"] > 1]) if (ev["n_experts"] > 1).any() else None
    )
    rows = []
    for (experiment, n_experts), group in ev.groupby(["experiment", "n_experts"], sort=False):
        if set(group["gating"]) != {"rank", "softmax"}:
            continue
        for condition in [c for c in ("left", "centre", "right") if c in set(group["condition"])]:
            g = group[group["condition"] == condition]
            rank = g[g["gating"] == "rank"].sort_values("seed")["success"]
            soft = g[g["gating"] == "softmax"].sort_values("seed")["success"]
            rows.append(
                {
                    "experiment": experiment,
                    "experts": n_experts,
                    "condition": condition,
                    "rank IQM %": pct(stats.aggregate(rank)),
                    "softmax IQM %": pct(stats.aggregate(soft)),
                    "P(rank > softmax)": f"{stats.probability_of_improvement(rank, soft):.2f}",
                }
            )
        for gating in ("rank", "softmax"):
            ids = set(group.loc[group["gating"] == gating, "cell_id"])
            row = {"experiment": experiment, "experts": n_experts, "condition": f"({gating})"}
            s = stats.aggregate(speed.reindex(list(ids)).dropna())
            row["seconds to half final touch rate, IQM [CI]"] = (
                f"{s.iqm:.0f} [{s.ci_low:.0f}, {s.ci_high:.0f}]" if s.n else "-"
            )
            if metrics is not None and not metrics.empty:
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


def build_report(directory: str | Path, out: str | Path | None = None) -> Path:
    """Write the figures and ``report.md``; returns the path of ``report.md``."""
    results = load_results(directory)
    out = Path(out) if out else Path(directory) / "report"
    out.mkdir(parents=True, exist_ok=True)
    spec = results.manifest["spec"]
    done, total = len(results.done), len(results.cells)
    lines = [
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
    ]
    if done < total:
        missing = results.missing.groupby(["experiment", "n_experts", "gating", "status"]).size()
        lines += ["## Missing cells", "", "This report covers the finished cells only.", ""]
        lines += [markdown_table(missing.rename("cells").reset_index()), ""]
    if done == 0:
        lines += ["No cell has finished yet: nothing to report."]
        report = out / "report.md"
        atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
        return report

    lines += [
        "## Table 1: test success (%) against the paper",
        "",
        "Paper: one seed. Ours: rank gating, IQM [95% CI] over seeds.",
        "",
        markdown_table(table1(results)),
        "",
    ]
    claim_rows = claims.claims_table(results)
    if not claim_rows.empty:
        lines += [
            "## The paper's claims (MODEL.md section 8), across seeds",
            "",
            "Each claim as measured here; 'n/a' = the paper states it for one seed and we "
            "report the fraction of seeds without a threshold.",
            "",
            markdown_table(claim_rows),
            "",
        ]
        atomic_write_bytes(out / "claims.csv", claim_rows.to_csv(index=False).encode())
    lines += ["## Success per condition", "", markdown_table(success_table(results)), ""]
    alloc = allocation_table(results)
    if not alloc.empty:
        lines += [
            "## Expert allocation",
            "",
            "Which expert each condition uses (argmax of the noise-free gates), across "
            "seeds; specialisation = mutual information between condition and gates "
            "(bits); runner-up gate = latent duplication.",
            "",
            markdown_table(alloc),
            "",
        ]
    ablation = ablation_table(results)
    if not ablation.empty:
        lines += ["## Gating ablation: rank against softmax", "", markdown_table(ablation), ""]

    lines += ["## Figures", ""]
    for name, title, fig in (
        ("fig3_cumulative_reward", "Fig. 3: cumulative reward", figures.cumulative_reward(results)),
        ("fig4_success", "Fig. 4: test success per condition", figures.success_bars(results)),
        ("fig5_trajectories", "Fig. 5: hand trajectories", figures.trajectories(results)),
        ("fig6_gates", "Fig. 6: gate activations over training", figures.gate_curves(results)),
    ):
        files = figures.save(fig, out, name)
        lines += [f"### {title}", "", f"![{title}]({files[0]})", f"([PDF]({files[1]}))", ""]
    csv = success_table(results).to_csv(index=False).encode()
    atomic_write_bytes(out / "summary.csv", csv)
    report = out / "report.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report
