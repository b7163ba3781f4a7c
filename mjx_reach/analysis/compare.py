"""``mjx-reach compare A B``: two results directories side by side (a default and an
option, say): the paper's claims as measured in each, and the success of every model and
condition they share, with the probability that B's seeds beat A's."""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from mjx_reach.analysis import claims, stats
from mjx_reach.analysis.format import markdown_table
from mjx_reach.analysis.format import percent as pct
from mjx_reach.analysis.results import load_results
from mjx_reach.core.atomic import atomic_write_bytes


def claims_side_by_side(a, b, label_a: str, label_b: str) -> pd.DataFrame:
    ca = claims.claims_table(a).set_index("claim")
    cb = claims.claims_table(b).set_index("claim")
    order = list(ca.index) + [c for c in cb.index if c not in ca.index]
    rows = []
    for claim in order:
        row = {"claim": claim}
        for label, table in ((label_a, ca), (label_b, cb)):
            row[label] = table.loc[claim, "ours"] if claim in table.index else "-"
            row[f"{label} verdict"] = table.loc[claim, "verdict"] if claim in table.index else "-"
        row["the paper says"] = (ca if claim in ca.index else cb).loc[claim, "paper"]
        rows.append(row)
    return pd.DataFrame(rows)


def success_side_by_side(a, b, label_a: str, label_b: str) -> pd.DataFrame:
    keys = ["experiment", "n_experts", "gating", "condition"]
    ea, eb = a.final_eval(), b.final_eval()
    rows = []
    for key, ga in ea.groupby(keys, sort=False):
        gb = eb
        for column, value in zip(keys, key, strict=True):
            gb = gb[gb[column] == value]
        if gb.empty:
            continue
        sa, sb = ga["success"].to_numpy(), gb["success"].to_numpy()
        rows.append(
            {
                **dict(zip(keys, key, strict=True)),
                f"{label_a} IQM %": pct(stats.aggregate(sa)),
                f"{label_b} IQM %": pct(stats.aggregate(sb)),
                f"P({label_b} > {label_a})": f"{stats.probability_of_improvement(sb, sa):.2f}",
            }
        )
    return pd.DataFrame(rows)


def build_comparison(
    dir_a: str | Path,
    dir_b: str | Path,
    out: str | Path,
    label_a: str = "A",
    label_b: str = "B",
) -> Path:
    """Write ``comparison.md`` (and the two tables as CSV) under ``out``; returns its path."""
    a, b = load_results(dir_a), load_results(dir_b)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    claim_rows = claims_side_by_side(a, b, label_a, label_b)
    success = success_side_by_side(a, b, label_a, label_b)
    lines = [
        f"# {label_a} against {label_b}",
        "",
        f"- {label_a}: `{a.directory}` (sweep `{a.manifest['spec']['name']}`, "
        f"{len(a.done)} of {len(a.cells)} cells done)",
        f"- {label_b}: `{b.directory}` (sweep `{b.manifest['spec']['name']}`, "
        f"{len(b.done)} of {len(b.cells)} cells done)",
        f"- built {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; IQM [95% bootstrap "
        "CI] over seeds; P(B > A) = probability that a seed of B beats a seed of A "
        "(Mann-Whitney U / n_a n_b)",
        "",
        "## The paper's claims",
        "",
        markdown_table(claim_rows),
        "",
        "## Test success of the models both contain",
        "",
        markdown_table(success) if not success.empty else "(no model in common)",
        "",
    ]
    atomic_write_bytes(out / "claims_side_by_side.csv", claim_rows.to_csv(index=False).encode())
    atomic_write_bytes(out / "success_side_by_side.csv", success.to_csv(index=False).encode())
    path = out / "comparison.md"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
