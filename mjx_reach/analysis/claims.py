"""The paper's findings (MODEL.md section 8), checked one by one against a results
directory, across seeds.

Each claim becomes a row: what was measured, our value (IQM [95% CI] over seeds, or a
fraction of seeds), the paper's statement, and whether it holds here. A claim whose cells
are not in the results is left out, so a partial or reduced sweep reports what it can.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from mjx_reach.analysis import stats
from mjx_reach.analysis.format import fraction_of_seeds, iqm_ci
from mjx_reach.analysis.results import Results

SUCCESS_ONE = 0.90  # "both models reach at least 90 %" (one handle)
SUCCESS_MULTI = 0.85  # "at least 85 % on every handle" (two and three handles)
ONE_EXPERT_FAILS = 0.50  # "the 1-expert model stays at or below 50 % on one handle"
EARLY_FRACTION = 0.125  # "early" = the first eighth of training (1000 s of 8000 s)
EARLY_PHASE_FRACTION = 0.05  # Fig. 6's early phase: the first 5 % of training


def _cells(results: Results, experiment: str, n_experts: int, gating: str = "rank"):
    d = results.done
    return d[
        (d["experiment"] == experiment) & (d["n_experts"] == n_experts) & (d["gating"] == gating)
    ]


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("holds" if ok else "does NOT hold")


def early_handle_touches(results: Results, cell_ids, fraction: float = EARLY_FRACTION):
    """Per cell: handle touches in the first ``fraction`` of training."""
    touches = results.curve("handle_touches")[list(cell_ids)]
    n = max(1, int(round(len(touches) * fraction)))
    return touches.iloc[:n].sum()


def early_actor_allocation(results: Results, cell_ids, conditions, fraction=EARLY_PHASE_FRACTION):
    """Per cell: the top actor expert of each condition, from the mean actor gates over the
    first ``fraction`` of training (the early phase of Fig. 6). [cells x conditions]"""
    rows = {}
    n_experts = int(results.done.set_index("cell_id").loc[list(cell_ids)[0], "n_experts"])
    for cell_id in cell_ids:
        row = {}
        for condition in conditions:
            means = []
            for k in range(n_experts):
                c = results.curve(f"actor_gate/{condition}/{k}")[cell_id]
                n = max(1, int(round(len(c) * fraction)))
                means.append(np.nanmean(c.iloc[:n].to_numpy()))
            row[condition] = int(np.nanargmax(means))
        rows[cell_id] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def claims_table(results: Results) -> pd.DataFrame:
    """One row per claim of MODEL.md section 8 that these results can test."""
    ev = results.final_eval()
    rows: list[dict] = []

    def success(experiment, n_experts, condition):
        ids = set(_cells(results, experiment, n_experts)["cell_id"])
        g = ev[ev["cell_id"].isin(ids) & (ev["condition"] == condition)]
        return g.set_index("seed")["success"].sort_index()

    def add(claim, measure, value, paper, ok):
        rows.append(
            {
                "claim": claim,
                "measure": measure,
                "ours": value,
                "paper": paper,
                "verdict": _verdict(ok),
            }
        )

    # ---- one handle
    for n_experts in (1, 4):
        s = success("one", n_experts, "right")
        if len(s):
            agg = stats.aggregate(s)
            add(
                f"one handle, {n_experts} expert(s): test success >= 90%",
                "IQM success",
                iqm_ci(agg, unit="%"),
                "100%",
                bool(agg.iqm >= SUCCESS_ONE),
            )
    one1, one4 = _cells(results, "one", 1), _cells(results, "one", 4)
    if len(one1) and len(one4):
        e1 = early_handle_touches(results, one1["cell_id"])
        e4 = early_handle_touches(results, one4["cell_id"])
        p = stats.probability_of_improvement(e1.to_numpy(), e4.to_numpy())
        a1, a4 = stats.aggregate(e1.to_numpy()), stats.aggregate(e4.to_numpy())
        add(
            "one handle: the 1-expert model learns faster early",
            f"handle touches in the first {100 * EARLY_FRACTION:.1f}% of training, "
            "1E vs 4E; P(1E > 4E)",
            f"{iqm_ci(a1, 1)} vs {iqm_ci(a4, 1)}; P = {p:.2f}",
            "faster early (Fig. 3)",
            bool(p > 0.5),
        )
    if len(one4):
        g = ev[ev["cell_id"].isin(set(one4["cell_id"]))]
        for net in ("actor", "critic"):
            top = g[f"{net}_gates"].map(lambda x: float(np.max(x)))
            agg = stats.aggregate(top.to_numpy())
            add(
                f"one handle, 4 experts: mainly one {net} expert",
                f"largest {net} gate in the test (rank gates top out at 0.834)",
                iqm_ci(agg, 1),
                "one expert (Fig. 6)",
                bool(agg.iqm >= 0.5),
            )

    # ---- two handles
    two4, two1 = _cells(results, "two", 4), _cells(results, "two", 1)
    if len(two4):
        for condition in ("left", "right"):
            agg = stats.aggregate(success("two", 4, condition))
            add(
                f"two handles, 4 experts: {condition} >= 85%",
                "IQM success",
                iqm_ci(agg, unit="%"),
                "98.44% right, 90.62% left",
                bool(agg.iqm >= SUCCESS_MULTI),
            )
    if len(two1):
        worst = pd.concat([success("two", 1, c) for c in ("left", "right")], axis=1).min(axis=1)
        fails = worst <= ONE_EXPERT_FAILS
        add(
            "two handles, 1 expert: <= 50% on at least one handle in most seeds",
            "seeds whose worse handle is <= 50%",
            fraction_of_seeds(fails),
            "14.06% right, 82.81% left",
            bool(fails.mean() > 0.5),
        )
    if len(two4):
        g = ev[ev["cell_id"].isin(set(two4["cell_id"]))]
        alloc = stats.allocation_by_seed(g).set_index(["cell_id", "network"])
        separate = {}
        for net in ("actor", "critic"):
            a = alloc.xs(net, level="network")
            separate[net] = a["left"] != a["right"]
            add(
                f"two handles, 4 experts: different {net} experts for the two handles",
                "seeds whose handles have different top experts",
                fraction_of_seeds(separate[net]),
                "different (Fig. 6)",
                bool(separate[net].mean() > 0.5),
            )
        both = separate["actor"] & separate["critic"]
        add(
            "two handles, 4 experts: different experts in actor AND critic",
            "seeds separating both networks",
            fraction_of_seeds(both),
            "both (Fig. 6)",
            bool(both.mean() > 0.5),
        )

    # ---- three handles
    three4 = _cells(results, "three", 4)
    if len(three4):
        paper = {"left": "90.62%", "centre": "98.43%", "right": "93.75%"}
        for condition in ("left", "centre", "right"):
            agg = stats.aggregate(success("three", 4, condition))
            add(
                f"three handles, 4 experts: {condition} >= 85%",
                "IQM success",
                iqm_ci(agg, unit="%"),
                paper[condition],
                bool(agg.iqm >= SUCCESS_MULTI),
            )
        g = ev[ev["cell_id"].isin(set(three4["cell_id"]))]
        alloc = stats.allocation_by_seed(g)
        for net in ("actor", "critic"):
            a = alloc[alloc["network"] == net]
            share = (a["left"] == a["centre"]) & (a["right"] != a["left"])
            add(
                f"three handles, 4 experts: left and centre share one {net} expert, right another",
                "seeds with that allocation (the paper reports it; no threshold)",
                fraction_of_seeds(share.reset_index(drop=True)),
                "yes (one seed)",
                None,
            )
        early = early_actor_allocation(
            results, list(three4["cell_id"]), ["left", "centre", "right"]
        )
        distinct = early.nunique(axis=1) == 3
        add(
            "three handles, 4 experts: an early phase with three different actor experts",
            f"seeds whose mean actor gates over the first {100 * EARLY_PHASE_FRACTION:.0f}% "
            "of training pick three different experts",
            fraction_of_seeds(distinct),
            "yes (Fig. 6, one seed)",
            None,
        )
    return pd.DataFrame(rows)
