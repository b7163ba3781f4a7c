"""Every claim of mjx_reach.analysis.claims on small hand-made results: one where it holds
and one where it fails (no JAX: the tables are built by hand)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_reach.analysis import claims
from mjx_reach.analysis.results import Results

MANIFEST = {"spec": {"world": {"control_period": 0.05}, "window_steps": 100}}  # 5 s windows
WINDOWS = 8
CONDITIONS = {"one": ("right",), "two": ("left", "right"), "three": ("left", "centre", "right")}


def rank_gates(order) -> np.ndarray:
    """Rank gates (b = 6) of experts in ``order`` (best first); one expert: [1]."""
    order = list(order)
    raw = 6.0 ** -np.arange(float(len(order)))
    g = np.zeros(len(order))
    g[order] = raw / raw.sum()
    return g


def cell(
    cid,
    experiment,
    seed,
    n_experts=4,
    success=None,
    actor=None,
    critic=None,
    windows=None,
    touches=None,
    kept=None,
):
    """A cell: final success, top actor / critic experts per condition, optional
    per-window top actor experts (``windows[condition]`` = [W] expert ids, rank gates
    window by window; critic gates follow the actor's), early handle touches, and the
    fraction of success kept without the top actor expert."""
    conditions = CONDITIONS[experiment]
    success = success or dict.fromkeys(conditions, 0.95)
    actor = actor or {c: i % n_experts for i, c in enumerate(conditions)}
    critic = critic or actor
    return {
        "cell": {
            "cell_id": cid,
            "experiment": experiment,
            "conditions": "+".join(conditions),
            "n_conditions": len(conditions),
            "n_experts": n_experts,
            "gating": "rank",
            "variant": "",
            "phases": "",
            "ability": "run",
            "seed": seed,
            "status": "done",
            "rank_base": 6.0,
        },
        "success": success,
        "actor": actor,
        "critic": critic,
        "windows": windows,
        "touches": touches,
        "kept": kept,
    }


def build(specs) -> Results:
    cells, evals, curves, knocks = [], [], [], []
    for s in specs:
        c = s["cell"]
        cells.append(c)
        n = c["n_experts"]
        for condition in c["conditions"].split("+"):
            ga = rank_gates(
                [s["actor"][condition]] + [k for k in range(n) if k != s["actor"][condition]]
            )
            gc = rank_gates(
                [s["critic"][condition]] + [k for k in range(n) if k != s["critic"][condition]]
            )
            evals.append(
                {
                    "cell_id": c["cell_id"],
                    "window": WINDOWS,
                    "condition": condition,
                    "in_experiment": True,
                    "success": s["success"][condition],
                    "actor_expert": s["actor"][condition],
                    "critic_expert": s["critic"][condition],
                    "actor_gates": list(ga),
                    "critic_gates": list(gc),
                }
            )
            tops = (s["windows"] or {}).get(condition)
            if tops is None:
                tops = [s["actor"][condition]] * WINDOWS
            for w, top in enumerate(tops):
                order = [top] + [k for k in range(n) if k != top]
                g = rank_gates(order)
                for net in ("actor", "critic"):
                    for k in range(n):
                        metric = f"{net}_gate/{condition}/{k}"
                        curves.append((c["cell_id"], w, (w + 1) * 100, metric, float(g[k])))
            if s["kept"] is not None:
                intact = s["success"][condition]
                knocks.append(
                    {
                        "cell_id": c["cell_id"],
                        "condition": condition,
                        "in_experiment": True,
                        "network": "actor",
                        "intact_success": intact,
                        "success": intact * s["kept"],
                    }
                )
        touches = s["touches"] if s["touches"] is not None else [5] * WINDOWS
        for w, t in enumerate(touches):
            curves.append((c["cell_id"], w, (w + 1) * 100, "handle_touches", float(t)))
        for w in range(WINDOWS):
            curves.append((c["cell_id"], w, (w + 1) * 100, "steps", float((w + 1) * 100)))
    return Results(
        directory=Path("."),
        manifest=MANIFEST,
        cells=pd.DataFrame(cells),
        curves=pd.DataFrame(curves, columns=["cell_id", "window", "step", "metric", "value"]),
        evals=pd.DataFrame(evals),
        trajectories=pd.DataFrame(),
        knockouts=pd.DataFrame(knocks),
    )


def rows(results: Results) -> dict[str, claims.ClaimRow]:
    return {r.key: r for r in claims.claim_rows(results)}


SEEDS = range(4)


# ------------------------------------------------------------------ one handle
@pytest.mark.parametrize("success,verdict", [(0.95, claims.HOLDS), (0.80, claims.FAILS)])
def test_one_handle_success(success, verdict):
    specs = [cell(f"a{s}", "one", s, 1, {"right": success}) for s in SEEDS]
    specs += [cell(f"b{s}", "one", s, 4, {"right": success}) for s in SEEDS]
    got = rows(build(specs))
    for key in ("one 1E >= 90%", "one 4E >= 90%"):
        assert got[key].verdict == verdict and got[key].kind == claims.IQM
        assert got[key].value == pytest.approx(success)
        assert got[key].k == (4 if success >= 0.9 else 0) and got[key].n == 4


@pytest.mark.parametrize("faster,verdict", [(True, claims.HOLDS), (False, claims.FAILS)])
def test_one_expert_learns_faster_early(faster, verdict):
    """Handle touches in the first eighth of training (1 window of 8)."""
    many, few = [9] + [5] * 7, [1] + [5] * 7
    specs = [cell(f"a{s}", "one", s, 1, touches=many if faster else few) for s in SEEDS]
    specs += [cell(f"b{s}", "one", s, 4, touches=few if faster else many) for s in SEEDS]
    row = rows(build(specs))["one: 1E faster early"]
    assert row.verdict == verdict and row.kind == claims.PROBABILITY
    assert row.value == (1.0 if faster else 0.0)


def test_mainly_one_expert_can_fail_under_rank_gating():
    """Every final test's largest gate is 0.834 in both cases (what the old claim read);
    the claim now holds where the top expert stays on top through the last half of
    training, and fails where the lead keeps changing hands."""
    stable = {"right": [2, 1, 0, 0, 0, 0, 0, 0]}  # settles before the last half
    switching = {"right": [0, 1, 0, 1, 0, 1, 0, 1]}  # 2 of the last 4 windows: 1
    for windows, verdict, k in ((stable, claims.HOLDS, 4), (switching, claims.FAILS, 0)):
        final = windows["right"][-1]
        specs = [cell(f"b{s}", "one", s, 4, actor={"right": final}, windows=windows) for s in SEEDS]
        results = build(specs)
        assert np.allclose(results.final_eval()["actor_gates"].map(max), 0.834, atol=1e-3)
        got = rows(results)
        for net in ("actor", "critic"):
            row = got[f"one 4E: one {net} expert"]
            assert row.verdict == verdict and (row.k, row.n) == (k, 4), row
            assert "rank ceiling 0.834" in row.ours
        assert 0 <= row.ci_low <= row.value <= row.ci_high <= 1


def test_mainly_one_expert_is_left_out_without_gate_curves():
    results = build([cell(f"b{s}", "one", s, 4) for s in SEEDS])
    results.curves = results.curves[~results.curves["metric"].str.contains("gate")]
    assert not any(k.startswith("one 4E: one") for k in rows(results))


@pytest.mark.parametrize("kept,k", [(0.2, 4), (0.98, 0)])
def test_skill_in_the_top_actor_expert_by_knockout(kept, k):
    """Removing the top actor expert keeps 20% (the skill lives in it: 4 of 4 seeds) or
    98% (a runner-up carries it: 0 of 4); reported without a threshold."""
    row = rows(build([cell(f"b{s}", "one", s, 4, kept=kept) for s in SEEDS]))[
        "one 4E: skill in the top actor"
    ]
    assert (row.k, row.n) == (k, 4) and row.verdict == claims.NOT_JUDGED


# ------------------------------------------------------------------ two handles
def _two(good_4e: bool, one_fails: bool, separate: bool):
    specs = []
    for s in SEEDS:
        success = {"left": 0.95, "right": 0.9} if good_4e else {"left": 0.5, "right": 0.9}
        actor = {"left": 0, "right": 1} if separate else {"left": 2, "right": 2}
        specs.append(cell(f"b{s}", "two", s, 4, success, actor))
        one = {"left": 0.3, "right": 0.9} if one_fails else {"left": 0.7, "right": 0.8}
        specs.append(cell(f"a{s}", "two", s, 1, one, {"left": 0, "right": 0}))
    return build(specs)


@pytest.mark.parametrize("good", [True, False])
def test_two_handles_success_claims(good):
    got = rows(_two(good, True, True))
    verdict = claims.HOLDS if good else claims.FAILS
    assert got["two 4E left >= 85%"].verdict == verdict
    assert got["two 4E right >= 85%"].verdict == claims.HOLDS
    assert got["two 4E both >= 85%"].verdict == verdict
    assert got["two 4E both >= 85%"].k == (4 if good else 0)


@pytest.mark.parametrize("separate", [True, False])
def test_two_handles_different_experts(separate):
    got = rows(_two(True, True, separate))
    verdict = claims.HOLDS if separate else claims.FAILS
    for key in ("two 4E actors differ", "two 4E critics differ", "two 4E both networks differ"):
        assert got[key].verdict == verdict, key


def test_two_handles_actor_and_critic_judged_apart():
    """The critic separates, the actor does not: only the critic claim holds."""
    specs = [
        cell(f"b{s}", "two", s, 4, actor={"left": 1, "right": 1}, critic={"left": 0, "right": 3})
        for s in SEEDS
    ]
    got = rows(build(specs))
    assert got["two 4E critics differ"].holds and not got["two 4E actors differ"].holds
    assert not got["two 4E both networks differ"].holds


@pytest.mark.parametrize("fails", [True, False])
def test_one_expert_fails_one_of_two_handles(fails):
    row = rows(_two(True, fails, True))["two 1E <= 50% on one"]
    assert row.verdict == (claims.HOLDS if fails else claims.FAILS)
    assert row.ours.startswith(f"{4 if fails else 0}/4 seeds (")


# ------------------------------------------------------------------ three handles
def _three(good: bool, pattern: bool, early_three: bool):
    specs = []
    for s in SEEDS:
        success = dict.fromkeys(CONDITIONS["three"], 0.9 if good else 0.6)
        actor = (
            {"left": 1, "centre": 1, "right": 3}
            if pattern
            else {"left": 0, "centre": 1, "right": 2}
        )
        first = (0, 1, 2) if early_three else (0, 0, 0)
        windows = {
            c: [first[i]] + [actor[c]] * (WINDOWS - 1) for i, c in enumerate(CONDITIONS["three"])
        }
        specs.append(cell(f"c{s}", "three", s, 4, success, actor, windows=windows))
    return build(specs)


@pytest.mark.parametrize("good", [True, False])
def test_three_handles_success(good):
    got = rows(_three(good, True, True))
    verdict = claims.HOLDS if good else claims.FAILS
    for condition in CONDITIONS["three"]:
        assert got[f"three 4E {condition} >= 85%"].verdict == verdict
    assert got["three 4E all >= 85%"].verdict == verdict


@pytest.mark.parametrize("pattern", [True, False])
def test_three_handles_left_centre_share(pattern):
    got = rows(_three(True, pattern, True))
    for net in ("actor", "critic"):
        row = got[f"three 4E {net}: left=centre!=right"]
        assert row.k == (4 if pattern else 0) and row.verdict == claims.NOT_JUDGED


@pytest.mark.parametrize("early", [True, False])
def test_three_handles_early_phase_of_three_experts(early):
    """The first 5% of 8 windows is window 0: three different top experts, or one."""
    row = rows(_three(True, True, early))["three 4E early 3 actors"]
    assert row.k == (4 if early else 0) and row.verdict == claims.NOT_JUDGED


# ------------------------------------------------------------------ Table 1 in one seed
def test_table1_pattern_in_one_seed_matches_seeds_by_number():
    """Seeds 0 and 1 give the pattern in every cell; seed 2's 4E three-handle centre
    fails; seed 3's 1E model learns both handles: 2 of 4. Under the lenient rule too, as
    the 1E model's failed handle is at 10 %."""
    specs = []
    for s in SEEDS:
        specs.append(cell(f"o{s}", "one", s, 4))
        specs.append(cell(f"t{s}", "two", s, 4))
        three = dict.fromkeys(CONDITIONS["three"], 0.9)
        if s == 2:
            three["centre"] = 0.5
        specs.append(cell(f"h{s}", "three", s, 4, three))
        one = {"left": 0.8, "right": 0.6} if s == 3 else {"left": 0.8, "right": 0.1}
        specs.append(cell(f"a{s}", "two", s, 1, one, {"left": 0, "right": 0}))
    row = rows(build(specs))["Table 1 in one seed"]
    assert (row.k, row.n) == (2, 4) and row.verdict == claims.NOT_JUDGED
    assert row.ci_low < 0.5 < row.ci_high
    assert "4E three centre" in row.measure
    assert (rows(build(specs))["Table 1 in one seed, lenient"].k, row.n) == (2, 4)


def test_table1_under_the_papers_rule_and_the_lenient_one():
    """The paper's 1E pattern is one handle >= 75 % and the other <= 25 %; the lenient
    rule asks only <= 50 % on one. Seed 0: the whole pattern; seed 1: its 1E model is at
    80 / 40 (lenient only); seed 2: the 4E three-handle centre fails; seed 3: the 1E model
    learns both. Paper 1/4, lenient 2/4, the 1E half 2/4 (seeds 0, 2), the 4E half 3/4."""
    specs = []
    ones = {0: (0.8, 0.1), 1: (0.8, 0.4), 2: (0.8, 0.1), 3: (0.8, 0.9)}
    for s in SEEDS:
        specs.append(cell(f"o{s}", "one", s, 4))
        specs.append(cell(f"t{s}", "two", s, 4))
        three = dict.fromkeys(CONDITIONS["three"], 0.9)
        if s == 2:
            three["centre"] = 0.5
        specs.append(cell(f"h{s}", "three", s, 4, three))
        left, right = ones[s]
        specs.append(
            cell(f"a{s}", "two", s, 1, {"left": left, "right": right}, {"left": 0, "right": 0})
        )
    table = rows(build(specs))
    got = {
        key: (table[key].k, table[key].n)
        for key in (
            "Table 1 in one seed",
            "Table 1 in one seed, lenient",
            "Table 1's 1-expert half",
            "Table 1's 4-expert half",
        )
    }
    assert got == {
        "Table 1 in one seed": (1, 4),
        "Table 1 in one seed, lenient": (2, 4),
        "Table 1's 1-expert half": (2, 4),
        "Table 1's 4-expert half": (3, 4),
    }
    assert all(table[k].verdict == claims.NOT_JUDGED for k in got)


def test_table1_pattern_absent_without_one_expert_cells():
    assert "Table 1 in one seed" not in rows(build([cell(f"t{s}", "two", s, 4) for s in SEEDS]))


def test_claims_table_carries_numbers():
    table = claims.claims_table(_two(True, True, True), numbers=True).set_index("claim")
    row = table.loc["two handles, 4 experts: both handles >= 85% in most seeds"]
    assert (row["k"], row["n"], row["kind"]) == (4, 4, claims.SEEDS)
    assert row["ci_low"] == pytest.approx(0.510, abs=1e-3)  # Wilson, 4 of 4
