"""The paper's findings (docs/model.md section 8), checked one by one against a results
directory, across seeds.

Each claim is a small function that returns its rows: what was measured, our value (IQM
[95% CI] over seeds, or a fraction of seeds), the paper's statement, whether it holds here
and, where the claim can be judged seed by seed, the fraction of seeds where it holds (the
readings table compares those fractions across readings). A claim whose cells are not in
the results is left out, so a partial or reduced sweep reports what it can.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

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


class ClaimRow(NamedTuple):
    key: str  # short name, a column of the readings table
    claim: str
    measure: str
    ours: str
    paper: str
    verdict: str
    seed_fraction: float  # fraction of seeds where it holds seed by seed; NaN if not so judged


Rows = list[ClaimRow]


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("holds" if ok else "does NOT hold")


def _cells(results: Results, experiment: str, n_experts: int, gating: str = "rank"):
    """Done cells of one model; one-expert cells whatever their gating label (with one
    expert the gating kind makes no difference, and the sweep runs them once)."""
    d = results.done
    keep = (d["experiment"] == experiment) & (d["n_experts"] == n_experts)
    return d[keep & ((d["gating"] == gating) | (n_experts == 1))]


def _success(results: Results, ev, experiment: str, n_experts: int, condition, gating="rank"):
    """Final success per seed [seeds] of one model and condition."""
    ids = set(_cells(results, experiment, n_experts, gating)["cell_id"])
    g = ev[ev["cell_id"].isin(ids) & (ev["condition"] == condition)]
    return g.set_index("seed")["success"].sort_index()


def _per_seed(key, claim, measure, mask: pd.Series, paper: str, threshold=True) -> ClaimRow:
    """A claim judged seed by seed; it holds when it holds in most seeds."""
    ok = bool(mask.mean() > 0.5) if threshold else None
    return ClaimRow(key, claim, measure, fraction_of_seeds(mask), paper, _verdict(ok), mask.mean())


def early_handle_touches(results: Results, cell_ids, fraction: float = EARLY_FRACTION):
    """Per cell: handle touches in the first ``fraction`` of training."""
    touches = results.curve("handle_touches")[list(cell_ids)]
    out = {}
    for cell_id in touches.columns:
        own = touches[cell_id].dropna()  # the cell's own windows (others may run longer)
        out[cell_id] = own.iloc[: max(1, int(round(len(own) * fraction)))].sum()
    return pd.Series(out)


def _last_step(results: Results, cell_id: str) -> int:
    """The cell's last control step (its run length)."""
    return int(results.curve("steps")[cell_id].dropna().index[-1])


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
                c = c.loc[: _last_step(results, cell_id)]  # the cell's own windows
                n = max(1, int(round(len(c) * fraction)))
                means.append(np.nanmean(c.iloc[:n].to_numpy()))
            row[condition] = int(np.nanargmax(means))
        rows[cell_id] = row
    return pd.DataFrame.from_dict(rows, orient="index")


# ------------------------------------------------------------------ one handle
def one_handle_success(results: Results, ev: pd.DataFrame, gating: str = "rank") -> Rows:
    rows = []
    for n_experts in (1, 4):
        s = _success(results, ev, "one", n_experts, "right", gating)
        if len(s):
            agg = stats.aggregate(s)
            rows.append(
                ClaimRow(
                    f"one {n_experts}E >= 90%",
                    f"one handle, {n_experts} expert(s): test success >= 90%",
                    "IQM success",
                    iqm_ci(agg, unit="%"),
                    "100%",
                    _verdict(bool(agg.iqm >= SUCCESS_ONE)),
                    float((s >= SUCCESS_ONE).mean()),
                )
            )
    return rows


def one_expert_learns_faster_early(
    results: Results, ev: pd.DataFrame, gating: str = "rank"
) -> list[ClaimRow]:
    one1, one4 = _cells(results, "one", 1, gating), _cells(results, "one", 4, gating)
    if not (len(one1) and len(one4)):
        return []
    e1 = early_handle_touches(results, one1["cell_id"])
    e4 = early_handle_touches(results, one4["cell_id"])
    p = stats.probability_of_improvement(e1.to_numpy(), e4.to_numpy())
    a1, a4 = stats.aggregate(e1.to_numpy()), stats.aggregate(e4.to_numpy())
    return [
        ClaimRow(
            "one: 1E faster early",
            "one handle: the 1-expert model learns faster early",
            f"handle touches in the first {100 * EARLY_FRACTION:.1f}% of training, "
            "1E vs 4E; P(1E > 4E)",
            f"{iqm_ci(a1, 1)} vs {iqm_ci(a4, 1)}; P = {p:.2f}",
            "faster early (Fig. 3)",
            _verdict(bool(p > 0.5)),
            float("nan"),
        )
    ]


def one_handle_one_expert(
    results: Results, ev: pd.DataFrame, gating: str = "rank"
) -> list[ClaimRow]:
    one4 = _cells(results, "one", 4, gating)
    if not len(one4):
        return []
    g = ev[ev["cell_id"].isin(set(one4["cell_id"]))]
    rows = []
    for net in ("actor", "critic"):
        top = g[f"{net}_gates"].map(lambda x: float(np.max(x)))
        agg = stats.aggregate(top.to_numpy())
        rows.append(
            ClaimRow(
                f"one 4E: one {net} expert",
                f"one handle, 4 experts: mainly one {net} expert",
                f"largest {net} gate in the test (rank gates top out at 0.834)",
                iqm_ci(agg, 1),
                "one expert (Fig. 6)",
                _verdict(bool(agg.iqm >= 0.5)),
                float((top >= 0.5).mean()),
            )
        )
    return rows


# ------------------------------------------------------------------ two handles
def two_handles_four_experts(
    results: Results, ev: pd.DataFrame, gating: str = "rank"
) -> list[ClaimRow]:
    two4 = _cells(results, "two", 4, gating)
    if not len(two4):
        return []
    rows = []
    per_handle = {}
    for condition in ("left", "right"):
        s = _success(results, ev, "two", 4, condition, gating)
        per_handle[condition] = s
        agg = stats.aggregate(s)
        rows.append(
            ClaimRow(
                f"two 4E {condition} >= 85%",
                f"two handles, 4 experts: {condition} >= 85%",
                "IQM success",
                iqm_ci(agg, unit="%"),
                "98.44% right, 90.62% left",
                _verdict(bool(agg.iqm >= SUCCESS_MULTI)),
                float((s >= SUCCESS_MULTI).mean()),
            )
        )
    both = (per_handle["left"] >= SUCCESS_MULTI) & (per_handle["right"] >= SUCCESS_MULTI)
    rows.append(
        _per_seed(
            "two 4E both >= 85%",
            "two handles, 4 experts: both handles >= 85% in most seeds",
            "seeds with both handles >= 85%",
            both,
            "98.44% right, 90.62% left",
        )
    )
    g = ev[ev["cell_id"].isin(set(two4["cell_id"]))]
    alloc = stats.allocation_by_seed(g).set_index(["cell_id", "network"])
    separate = {}
    for net in ("actor", "critic"):
        a = alloc.xs(net, level="network")
        separate[net] = a["left"] != a["right"]
        rows.append(
            _per_seed(
                f"two 4E {net}s differ",
                f"two handles, 4 experts: different {net} experts for the two handles",
                "seeds whose handles have different top experts",
                separate[net],
                "different (Fig. 6)",
            )
        )
    rows.append(
        _per_seed(
            "two 4E both networks differ",
            "two handles, 4 experts: different experts in actor AND critic",
            "seeds separating both networks",
            separate["actor"] & separate["critic"],
            "both (Fig. 6)",
        )
    )
    return rows


def two_handles_one_expert_fails_one(
    results: Results, ev: pd.DataFrame, gating: str = "rank"
) -> list[ClaimRow]:
    if not len(_cells(results, "two", 1, gating)):
        return []
    worst = pd.concat(
        [_success(results, ev, "two", 1, c, gating) for c in ("left", "right")], axis=1
    ).min(axis=1)
    return [
        _per_seed(
            "two 1E <= 50% on one",
            "two handles, 1 expert: <= 50% on at least one handle in most seeds",
            "seeds whose worse handle is <= 50%",
            worst <= ONE_EXPERT_FAILS,
            "14.06% right, 82.81% left",
        )
    ]


# ------------------------------------------------------------------ three handles
def three_handles_four_experts(
    results: Results, ev: pd.DataFrame, gating: str = "rank"
) -> list[ClaimRow]:
    three4 = _cells(results, "three", 4, gating)
    if not len(three4):
        return []
    paper = {"left": "90.62%", "centre": "98.43%", "right": "93.75%"}
    rows, per_handle = [], {}
    for condition in ("left", "centre", "right"):
        s = _success(results, ev, "three", 4, condition, gating)
        per_handle[condition] = s
        agg = stats.aggregate(s)
        rows.append(
            ClaimRow(
                f"three 4E {condition} >= 85%",
                f"three handles, 4 experts: {condition} >= 85%",
                "IQM success",
                iqm_ci(agg, unit="%"),
                paper[condition],
                _verdict(bool(agg.iqm >= SUCCESS_MULTI)),
                float((s >= SUCCESS_MULTI).mean()),
            )
        )
    every = pd.concat(per_handle.values(), axis=1).min(axis=1) >= SUCCESS_MULTI
    rows.append(
        _per_seed(
            "three 4E all >= 85%",
            "three handles, 4 experts: every handle >= 85% in most seeds",
            "seeds with all three handles >= 85%",
            every,
            "90.62-98.43%",
        )
    )
    g = ev[ev["cell_id"].isin(set(three4["cell_id"]))]
    alloc = stats.allocation_by_seed(g)
    for net in ("actor", "critic"):
        a = alloc[alloc["network"] == net]
        share = (a["left"] == a["centre"]) & (a["right"] != a["left"])
        rows.append(
            _per_seed(
                f"three 4E {net}: left=centre!=right",
                f"three handles, 4 experts: left and centre share one {net} expert, right another",
                "seeds with that allocation (the paper reports it; no threshold)",
                share.reset_index(drop=True),
                "yes (one seed)",
                threshold=False,
            )
        )
    early = early_actor_allocation(results, list(three4["cell_id"]), ["left", "centre", "right"])
    rows.append(
        _per_seed(
            "three 4E early 3 actors",
            "three handles, 4 experts: an early phase with three different actor experts",
            f"seeds whose mean actor gates over the first {100 * EARLY_PHASE_FRACTION:.0f}% "
            "of training pick three different experts",
            early.nunique(axis=1) == 3,
            "yes (Fig. 6, one seed)",
            threshold=False,
        )
    )
    return rows


CLAIMS: tuple[Callable[..., list[ClaimRow]], ...] = (
    one_handle_success,
    one_expert_learns_faster_early,
    one_handle_one_expert,
    two_handles_four_experts,
    two_handles_one_expert_fails_one,
    three_handles_four_experts,
)
"""Every claim of docs/model.md section 8, in the order of the paper."""


def claim_rows(results: Results, gating: str = "rank") -> list[ClaimRow]:
    """Every claim these results can test, for the multi-expert models of ``gating``."""
    ev = results.final_eval()
    return [row for claim in CLAIMS for row in claim(results, ev, gating)]


def claims_table(results: Results, gating: str = "rank") -> pd.DataFrame:
    """One row per claim that these results can test (columns claim, measure, ours,
    paper, verdict)."""
    rows = claim_rows(results, gating)
    columns = ["claim", "measure", "ours", "paper", "verdict"]
    return pd.DataFrame([r._asdict() for r in rows], columns=list(ClaimRow._fields))[columns]
