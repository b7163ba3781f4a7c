"""The paper's findings (docs/model.md section 8), checked one by one against a results
directory, across seeds.

Each claim is a small function that returns its rows: what was measured, our value (IQM
[95% CI] over seeds, or k of n seeds with the 95% Wilson interval of the fraction), the
paper's statement, whether it holds here and, as numbers, the value, its interval, the
seeds where it holds seed by seed (the readings table reads those, never the text). A
claim whose cells (or whose data: log-window gates, knock-out tests) are not in the
results is left out, so a partial or reduced sweep reports what it can.

Every claim can fail under the model it judges. "One handle, 4 experts: mainly one
expert" is judged on the stability of the allocation over training, not on the size of
the largest gate: under rank gating (eq. 1) the largest gate is ``b^(E-1) / sum_k b^k``
(0.834 for b = 6, E = 4) whatever was learned.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pandas as pd

from mjx_reach.analysis import allocation, stats
from mjx_reach.analysis.format import fraction_of_seeds, iqm_ci
from mjx_reach.analysis.paper import (
    EARLY_FRACTION,
    EARLY_PHASE_FRACTION,
    ONE_EXPERT_FAILS,
    PAPER_EXPERTS,
    PAPER_FAILED,
    PAPER_LEARNED,
    SKILL_LOST,
    STABLE_SHARE,
    SUCCESS_MULTI,
    SUCCESS_ONE,
    TABLE1,
    paper_success,
)
from mjx_reach.analysis.results import Results
from mjx_reach.core.names import CONDITIONS, EXPERIMENTS, NETWORKS, RANK

HOLDS, FAILS, NOT_JUDGED = "holds", "does NOT hold", "n/a"

IQM, SEEDS, PROBABILITY = "iqm", "seeds", "probability"
"""What a claim's ``value`` is: an IQM over seeds, a fraction of seeds, or a probability
of improvement."""


class ClaimRow(NamedTuple):
    key: str  # short name, a column of the readings table
    claim: str
    measure: str
    ours: str  # the value as text (for tables only; nothing parses it)
    paper: str
    verdict: str  # HOLDS, FAILS or NOT_JUDGED (the paper states it without a threshold)
    seed_fraction: float  # fraction of seeds where it holds seed by seed; NaN if not so judged
    kind: str = SEEDS  # IQM, SEEDS or PROBABILITY: what ``value`` is
    value: float = float("nan")  # the IQM (a fraction of 1), the fraction of seeds, or P
    ci_low: float = float("nan")  # its 95% interval (bootstrap for an IQM, Wilson for seeds)
    ci_high: float = float("nan")
    k: int = -1  # seeds where it holds seed by seed (-1: not judged seed by seed)
    n: int = 0  # seeds

    @property
    def judged(self) -> bool:
        return self.verdict in (HOLDS, FAILS)

    @property
    def holds(self) -> bool:
        return self.verdict == HOLDS


Rows = list[ClaimRow]


def _verdict(ok: bool | None) -> str:
    return NOT_JUDGED if ok is None else (HOLDS if ok else FAILS)


def _cells(results: Results, experiment: str, n_experts: int, gating: str = RANK):
    """Done cells of one model; one-expert cells whatever their gating label (with one
    expert the gating kind makes no difference, and the sweep runs them once)."""
    d = results.done
    keep = (d["experiment"] == experiment) & (d["n_experts"] == n_experts)
    return d[keep & ((d["gating"] == gating) | (n_experts == 1))]


def _success(results: Results, ev, experiment: str, n_experts: int, condition, gating=RANK):
    """Final success per seed [seeds] of one model and condition, indexed by (variant,
    seed): seeds match across models by number within a variant."""
    ids = set(_cells(results, experiment, n_experts, gating)["cell_id"])
    g = ev[ev["cell_id"].isin(ids) & (ev["condition"] == condition)]
    return g.set_index(["variant", "seed"])["success"].sort_index()


def _on_mean(key, claim, values: pd.Series, threshold: float, paper: str) -> ClaimRow:
    """A claim on the IQM over seeds: it holds when the IQM reaches ``threshold``; the
    seeds that reach it seed by seed come with it."""
    agg = stats.aggregate(values)
    reach = values >= threshold
    return ClaimRow(
        key,
        claim,
        "IQM success",
        iqm_ci(agg, unit="%"),
        paper,
        _verdict(bool(agg.iqm >= threshold)),
        float(reach.mean()),
        IQM,
        agg.iqm,
        agg.ci_low,
        agg.ci_high,
        int(reach.sum()),
        int(agg.n),
    )


def _per_seed(key, claim, measure, mask: pd.Series, paper: str, threshold=True) -> ClaimRow:
    """A claim judged seed by seed; it holds when it holds in most seeds."""
    p = stats.proportion(np.asarray(mask, bool))
    ok = bool(p.fraction > 0.5) if threshold else None
    return ClaimRow(
        key,
        claim,
        measure,
        fraction_of_seeds(mask),
        paper,
        _verdict(ok),
        p.fraction,
        SEEDS,
        p.fraction,
        p.ci_low,
        p.ci_high,
        p.k,
        p.n,
    )


def early_handle_touches(results: Results, cell_ids, fraction: float = EARLY_FRACTION):
    """Per cell: handle touches in the first ``fraction`` of training."""
    pre = results.precomputed("early_touches")
    if pre is not None and fraction == EARLY_FRACTION:
        values = pre.set_index("cell_id")["value"]
        return pd.Series({c: values[c] for c in cell_ids})
    touches = results.curve("handle_touches")
    if touches.empty:  # rows without the curves or their numbers: not known
        return pd.Series(np.nan, index=list(cell_ids), dtype=float)
    touches = touches[list(cell_ids)]
    out = {}
    for cell_id in touches.columns:
        own = touches[cell_id].dropna()  # the cell's own windows (others may run longer)
        out[cell_id] = own.iloc[: max(1, int(round(len(own) * fraction)))].sum()
    return pd.Series(out)


def _has_gate_curves(results: Results, condition: str, net: str) -> bool:
    pre = results.precomputed("stability")
    if pre is not None:  # committed rows: the numbers read off the gate curves
        return bool(((pre["condition"] == condition) & (pre["network"] == net)).any())
    curves = results.curves
    return "metric" in curves and bool((curves["metric"] == f"{net}_gate/{condition}/0").any())


def early_actor_allocation(results: Results, cell_ids, conditions, fraction=EARLY_PHASE_FRACTION):
    """Per cell: the top actor expert of each condition, from the mean actor gates over the
    first ``fraction`` of training (the early phase of Fig. 6). [cells x conditions]"""
    pre = results.precomputed("early_allocation")
    if pre is not None and fraction == EARLY_PHASE_FRACTION:
        top = pre.set_index(["cell_id", "condition"])["top"]
        return pd.DataFrame.from_dict(
            {c: {k: int(top[(c, k)]) for k in conditions} for c in cell_ids}, orient="index"
        )
    rows = {}
    for cell_id in cell_ids:
        row = {}
        for condition in conditions:
            gates = allocation.gate_matrix(results, cell_id, condition, "actor")  # [E, W]
            n = max(1, int(round(gates.shape[1] * fraction)))
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a condition not yet seen
                means = np.nanmean(gates[:, :n], axis=1)
            row[condition] = int(np.argmax(np.nan_to_num(means, nan=-1.0)))
        rows[cell_id] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def rank_ceiling(rank_base: float, n_experts: int) -> float:
    """The largest gate eq. 1 can give: ``b^(E-1) / sum_k b^k`` (0.834 for b = 6, E = 4)."""
    powers = float(rank_base) ** np.arange(n_experts)
    return float(powers[-1] / powers.sum())


# ------------------------------------------------------------------ one handle
def one_handle_success(results: Results, ev: pd.DataFrame, gating: str = RANK) -> Rows:
    rows = []
    for n_experts in (1, PAPER_EXPERTS):
        s = _success(results, ev, "one", n_experts, EXPERIMENTS["one"][0], gating)
        if len(s):
            rows.append(
                _on_mean(
                    f"one {n_experts}E >= 90%",
                    f"one handle, {n_experts} expert(s): test success >= 90%",
                    s,
                    SUCCESS_ONE,
                    paper_success("one", EXPERIMENTS["one"][0], n_experts),
                )
            )
    return rows


def one_expert_learns_faster_early(
    results: Results, ev: pd.DataFrame, gating: str = RANK
) -> list[ClaimRow]:
    one1, one4 = _cells(results, "one", 1, gating), _cells(results, "one", PAPER_EXPERTS, gating)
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
            PROBABILITY,
            p,
            n=min(a1.n, a4.n),
        )
    ]


def one_handle_one_expert(results: Results, ev: pd.DataFrame, gating: str = RANK) -> list[ClaimRow]:
    """ "Mainly one expert", seed by seed: the expert on top of the handle's gates in the
    last log window is on top in at least ``STABLE_SHARE`` of the last half's windows.
    The gates see only the gaze on the handle, so within a condition they change only as
    the gate weights learn: a seed fails when the lead changes hands late in training.
    The mean largest gate over those windows is reported beside it (under rank gating it
    stays at its ceiling only where one expert led every window throughout)."""
    one4 = _cells(results, "one", PAPER_EXPERTS, gating)
    condition = EXPERIMENTS["one"][0]
    rows = []
    for net in NETWORKS:
        if not len(one4) or not _has_gate_curves(results, condition, net):
            continue
        stab = allocation.allocation_stability(results, list(one4["cell_id"]), [condition], net)
        if stab.empty:
            continue
        row = _per_seed(
            f"one 4E: one {net} expert",
            f"one handle, 4 experts: mainly one {net} expert",
            f"seeds whose top {net} expert at the end leads in >= {100 * STABLE_SHARE:.0f}% "
            "of the last half's log windows",
            stab["stable"] >= STABLE_SHARE,
            "one expert (Fig. 6)",
        )
        top = stats.aggregate(stab["top_gate"])
        ceiling = ""
        if gating == RANK:
            b = float(one4["rank_base"].iloc[0]) if "rank_base" in one4 else 6.0
            ceiling = f", rank ceiling {rank_ceiling(b, PAPER_EXPERTS):.3f}"
        rows.append(row._replace(ours=f"{row.ours}; mean top gate {top.iqm:.3f}{ceiling}"))
    return rows


def one_handle_skill_in_top_expert(
    results: Results, ev: pd.DataFrame, gating: str = RANK
) -> list[ClaimRow]:
    """Where the sweep ran knock-outs: seeds that keep less than ``SKILL_LOST`` of their
    success without the handle's top actor expert (the skill lives in that expert). The
    paper also says rank gating keeps a runner-up learning "in background", which would
    make this fail, so it is reported without a threshold."""
    k = results.knockouts
    one4 = _cells(results, "one", PAPER_EXPERTS, gating)
    if k.empty or not len(one4):
        return []
    k = k[k["cell_id"].isin(set(one4["cell_id"])) & (k["network"] == "actor")]
    k = k[k["in_experiment"] & (k["intact_success"] > 0)]
    if k.empty:
        return []
    kept = k["success"] / k["intact_success"]
    return [
        _per_seed(
            "one 4E: skill in the top actor",
            "one handle, 4 experts: the skill lives in the top actor expert (knock-out)",
            f"seeds keeping < {100 * SKILL_LOST:.0f}% of their success without the top "
            "actor expert (the paper reports no knock-out; no threshold)",
            kept < SKILL_LOST,
            "one expert (Fig. 6), a runner-up learning in background",
            threshold=False,
        )
    ]


# ------------------------------------------------------------------ two handles
def two_handles_four_experts(
    results: Results, ev: pd.DataFrame, gating: str = RANK
) -> list[ClaimRow]:
    two4 = _cells(results, "two", PAPER_EXPERTS, gating)
    if not len(two4):
        return []
    rows = []
    per_handle = {}
    conditions = EXPERIMENTS["two"]
    paper = ", ".join(f"{paper_success('two', c, PAPER_EXPERTS)} {c}" for c in conditions)
    for condition in conditions:
        s = _success(results, ev, "two", PAPER_EXPERTS, condition, gating)
        per_handle[condition] = s
        rows.append(
            _on_mean(
                f"two 4E {condition} >= 85%",
                f"two handles, 4 experts: {condition} >= 85%",
                s,
                SUCCESS_MULTI,
                paper_success("two", condition, PAPER_EXPERTS),
            )
        )
    both = pd.concat(per_handle.values(), axis=1).min(axis=1) >= SUCCESS_MULTI
    rows.append(
        _per_seed(
            "two 4E both >= 85%",
            "two handles, 4 experts: both handles >= 85% in most seeds",
            "seeds with both handles >= 85%",
            both,
            paper,
        )
    )
    g = ev[ev["cell_id"].isin(set(two4["cell_id"]))]
    alloc = allocation.allocation_by_seed(g).set_index(["cell_id", "network"])
    separate = {}
    first, second = conditions
    for net in NETWORKS:
        a = alloc.xs(net, level="network")
        separate[net] = a[first] != a[second]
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
    results: Results, ev: pd.DataFrame, gating: str = RANK
) -> list[ClaimRow]:
    if not len(_cells(results, "two", 1, gating)):
        return []
    conditions = EXPERIMENTS["two"]
    worst = pd.concat([_success(results, ev, "two", 1, c, gating) for c in conditions], axis=1).min(
        axis=1
    )
    return [
        _per_seed(
            "two 1E <= 50% on one",
            "two handles, 1 expert: <= 50% on at least one handle in most seeds",
            "seeds whose worse handle is <= 50%",
            worst <= ONE_EXPERT_FAILS,
            ", ".join(f"{paper_success('two', c, 1)} {c}" for c in conditions),
        )
    ]


# ------------------------------------------------------------------ three handles
def three_handles_four_experts(
    results: Results, ev: pd.DataFrame, gating: str = RANK
) -> list[ClaimRow]:
    three4 = _cells(results, "three", PAPER_EXPERTS, gating)
    if not len(three4):
        return []
    conditions = EXPERIMENTS["three"]
    rows, per_handle = [], {}
    for condition in conditions:
        s = _success(results, ev, "three", PAPER_EXPERTS, condition, gating)
        per_handle[condition] = s
        rows.append(
            _on_mean(
                f"three 4E {condition} >= 85%",
                f"three handles, 4 experts: {condition} >= 85%",
                s,
                SUCCESS_MULTI,
                paper_success("three", condition, PAPER_EXPERTS),
            )
        )
    every = pd.concat(per_handle.values(), axis=1).min(axis=1) >= SUCCESS_MULTI
    papers = [TABLE1[("three", c)][PAPER_EXPERTS] for c in conditions]
    rows.append(
        _per_seed(
            "three 4E all >= 85%",
            "three handles, 4 experts: every handle >= 85% in most seeds",
            "seeds with all three handles >= 85%",
            every,
            f"{min(papers):.2f}-{max(papers):.2f}%",
        )
    )
    g = ev[ev["cell_id"].isin(set(three4["cell_id"]))]
    alloc = allocation.allocation_by_seed(g)
    left, centre, right = CONDITIONS
    for net in NETWORKS:
        a = alloc[alloc["network"] == net]
        rows.append(
            _per_seed(
                f"three 4E {net}: {allocation.PAPER_THREE_HANDLE_PATTERN}",
                f"three handles, 4 experts: {left} and {centre} share one {net} expert, "
                f"{right} another",
                "seeds with that allocation (the paper reports it; no threshold)",
                allocation.paper_pattern(a).reset_index(drop=True),
                "yes (one seed)",
                threshold=False,
            )
        )
    if _has_gate_curves(results, conditions[0], "actor"):
        early = early_actor_allocation(results, list(three4["cell_id"]), conditions)
        rows.append(
            _per_seed(
                "three 4E early 3 actors",
                "three handles, 4 experts: an early phase with three different actor experts",
                f"seeds whose mean actor gates over the first {100 * EARLY_PHASE_FRACTION:.0f}% "
                "of training pick three different experts",
                early.nunique(axis=1) == len(conditions),
                "yes (Fig. 6, one seed)",
                threshold=False,
            )
        )
    return rows


# ------------------------------------------------------------------ Table 1 in one seed
TABLE1_RULES = ("paper", "lenient")
"""How a seed's 1-expert model must fail one of two handles: ``paper``, the paper's own
pattern (one handle >= 75 %, the other <= 25 %: Table 1's 82.81 / 14.06); ``lenient``,
<= 50 % on one handle (the rule of the claims before issue 30, which nearly every seed
passes)."""


SUPPLEMENTARY = (
    "Table 1 in one seed, lenient",
    "Table 1's 1-expert half",
    "Table 1's 4-expert half",
)
"""Rows beside the headline that readings tables leave out (they repeat its parts)."""


def one_expert_half(results: Results, ev: pd.DataFrame, rule: str = "paper", gating=RANK):
    """Per seed: whether the 1-expert model of two handles fails one of them under ``rule``
    (:data:`TABLE1_RULES`); None without that cell."""
    if rule not in TABLE1_RULES:
        raise ValueError(f"rule must be one of {TABLE1_RULES}, got {rule!r}")
    if not len(_cells(results, "two", 1, gating)):
        return None
    success = pd.concat(
        [_success(results, ev, "two", 1, c, gating) for c in EXPERIMENTS["two"]], axis=1
    )
    if rule == "lenient":
        return (success.min(axis=1) <= ONE_EXPERT_FAILS).rename("1E two fails one")
    return ((success.max(axis=1) >= PAPER_LEARNED) & (success.min(axis=1) <= PAPER_FAILED)).rename(
        "1E two: one learned, one not"
    )


def four_expert_half(results: Results, ev: pd.DataFrame, gating: str = RANK):
    """Per seed: whether every 4-expert cell of Table 1 these results hold is >= 85 %,
    with the cells used; ``(None, [])`` without any."""
    columns, used = [], []
    for (experiment, condition), paper in TABLE1.items():
        if paper[PAPER_EXPERTS] is None:
            continue
        s = _success(results, ev, experiment, PAPER_EXPERTS, condition, gating)
        if len(s):
            columns.append((s >= SUCCESS_MULTI).rename(f"{experiment} {condition}"))
            used.append(f"4E {experiment} {condition}")
    if not columns:
        return None, []
    return pd.concat(columns, axis=1, join="inner").all(axis=1), used


def _rule_words(rule: str) -> str:
    if rule == "paper":
        return (
            f"the 1-expert model >= {100 * PAPER_LEARNED:.0f}% on one of two handles and "
            f"<= {100 * PAPER_FAILED:.0f}% on the other"
        )
    return f"the 1-expert model <= {100 * ONE_EXPERT_FAILS:.0f}% on one of two handles"


def table1_pattern_by_seed(
    results: Results, ev: pd.DataFrame, gating: str = RANK, rule: str = "paper"
):
    """Per seed (matched by seed number across the cells): whether it gives the paper's
    Table 1 pattern, every 4-expert cell >= 85% and the 1-expert model failing one of the
    two handles under ``rule`` (:data:`TABLE1_RULES`); with the Table 1 cells used (those
    these results hold). ``(None, [])`` without the two-handle models of both sizes."""
    if not (len(_cells(results, "two", 1, gating)) and len(_cells(results, "two", 4, gating))):
        return None, []
    four, used = four_expert_half(results, ev, gating)
    one = one_expert_half(results, ev, rule, gating)
    used = [
        *used,
        "1E two: " + ("one >= 75%, other <= 25%" if rule == "paper" else "<= 50% on one"),
    ]
    frame = pd.concat([four, one], axis=1, join="inner")  # the seeds every cell has
    return frame.all(axis=1), used


def table1_in_one_seed(results: Results, ev: pd.DataFrame, gating: str = RANK) -> Rows:
    """The probability that one seed gives the paper's Table 1 pattern (the paper ran
    one), k of n seeds with its Wilson interval, under the paper's rule and the lenient
    one, and each half on its own; reported without a threshold."""
    pattern, used = table1_pattern_by_seed(results, ev, gating, "paper")
    if pattern is None:
        return []
    lenient, _ = table1_pattern_by_seed(results, ev, gating, "lenient")
    four, four_used = four_expert_half(results, ev, gating)
    return [
        _per_seed(
            "Table 1 in one seed",
            "the paper's Table 1 pattern in a single seed",
            f"seeds with every 4-expert cell >= 85% and {_rule_words('paper')} "
            f"(cells: {', '.join(used)})",
            pattern,
            "one seed, that pattern",
            threshold=False,
        ),
        _per_seed(
            "Table 1 in one seed, lenient",
            "the same with the lenient 1-expert rule",
            f"seeds with every 4-expert cell >= 85% and {_rule_words('lenient')}",
            lenient,
            "one seed, that pattern",
            threshold=False,
        ),
        _per_seed(
            "Table 1's 1-expert half",
            "two handles, 1 expert: one learned, the other not",
            f"seeds with {_rule_words('paper')}",
            one_expert_half(results, ev, "paper", gating),
            "one learned, one not",
            threshold=False,
        ),
        _per_seed(
            "Table 1's 4-expert half",
            "every 4-expert cell >= 85%",
            f"seeds with every 4-expert cell >= 85% (cells: {', '.join(four_used)})",
            four,
            "all >= 85%",
            threshold=False,
        ),
    ]


CLAIMS: tuple[Callable[..., list[ClaimRow]], ...] = (
    one_handle_success,
    one_expert_learns_faster_early,
    one_handle_one_expert,
    one_handle_skill_in_top_expert,
    two_handles_four_experts,
    two_handles_one_expert_fails_one,
    three_handles_four_experts,
    table1_in_one_seed,
)
"""Every claim of docs/model.md section 8, in the order of the paper, then the headline:
the paper's Table 1 in a single seed."""


def claim_rows(results: Results, gating: str = RANK) -> list[ClaimRow]:
    """Every claim these results can test, for the multi-expert models of ``gating``."""
    ev = results.final_eval()
    return [row for claim in CLAIMS for row in claim(results, ev, gating)]


TABLE_COLUMNS = ["claim", "measure", "ours", "paper", "verdict"]
NUMERIC_COLUMNS = ["kind", "value", "ci_low", "ci_high", "k", "n"]


def claims_frame(results: Results, gating: str = RANK) -> pd.DataFrame:
    """Every field of every claim row, text and numbers."""
    rows = claim_rows(results, gating)
    return pd.DataFrame([r._asdict() for r in rows], columns=list(ClaimRow._fields))


def claims_table(results: Results, gating: str = RANK, numbers: bool = False) -> pd.DataFrame:
    """One row per claim that these results can test (columns claim, measure, ours,
    paper, verdict; with ``numbers`` also kind, value, ci_low, ci_high, k, n)."""
    frame = claims_frame(results, gating)
    return frame[TABLE_COLUMNS + (NUMERIC_COLUMNS if numbers else [])]
