"""Issue 21: the ``[models]`` axis, a moved handle trained from saved agents (the very run
the whole sequence gives), and the accommodation analysis on hand-worked numbers."""

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from notebook_runs import run_notebook, shown_text, shows_figure, table_rows

from mjx_reach.analysis import accommodation as acc
from mjx_reach.analysis import continual, stats
from mjx_reach.analysis.results import load_results
from mjx_reach.sweep import SweepRun, parse_spec
from mjx_reach.sweep.spec import SpecError

REPO = Path(__file__).resolve().parents[1]

# The shapes of the other test sweeps (4 experts, windows of 100 steps, batches of 4, the
# paper's world): the compiled programs are shared. The move is right -> left (180 deg).
HEAD = """
name = "{name}"
window_steps = 100
seeds = 2
knockouts = true
checkpoint_every = 1
eval_every = 1
max_batch = 4
{top}
[models.4E-rank]
n_experts = 4
gating = "rank"

[models.4E-softmax]
n_experts = 4
gating = "softmax"

[trajectories]
seeds = []
"""
FIRST = """
[sequences.alone-right]
ability = "phase"
phases = [{ conditions = ["right"], seconds = 10.0 }]

[sequences.alone-left]
ability = "phase"
phases = [{ conditions = ["left"], seconds = 10.0 }]
"""
MOVED = """
[sequences.d180]
ability = "phase"
phases = [{ conditions = ["right"], seconds = 10.0 }, { conditions = ["left"], seconds = 10.0 }]
"""
CONTROL = """
[sequences.d000-run]
ability = "run"
phases = [{ conditions = ["right"], seconds = 10.0 }, { conditions = ["right"], seconds = 10.0 }]
"""


def run(tmp: Path, name: str, body: str, top: str = "") -> Path:
    text = HEAD.format(name=name, top=top) + body
    out = tmp / name
    SweepRun(parse_spec(tomllib.loads(text)), text, out).run(progress=False)
    return out


@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("accommodation")
    first = run(tmp, "first", FIRST)
    top = f'init_from = "{first}"\ninit_experiment = "alone-right"'
    moved = run(tmp, "moved", MOVED, top)
    whole = run(tmp, "whole", MOVED)
    run(tmp, "control", CONTROL, top)  # beside moved: its delta-0 control under "run"
    return first, moved, whole


def test_models_axis_names_each_model(stages):
    first, _, _ = stages
    cells = load_results(first).cells
    assert sorted(cells["model"]) == ["4E-rank"] * 4 + ["4E-softmax"] * 4
    assert set(zip(cells["variant"], cells["gating"], strict=True)) == {
        ("4E-rank", "rank"),
        ("4E-softmax", "softmax"),
    }
    text = (REPO / "sweeps" / "accommodation_first.toml").read_text()
    spec = parse_spec(tomllib.loads(text))
    settings = {c.variant: (c.n_experts, c.gating, c.overrides) for c in spec.cells()}
    assert settings == {
        "1E": (1, "rank", {}),
        "4E-rank-b6": (4, "rank", {}),
        "4E-rank-b20": (4, "rank", {"rank_base": 20.0}),
        "4E-softmax": (4, "softmax", {}),
        "4E-rank-paired": (4, "rank", {"actor_gate_critic_mix": 0.5}),
    }
    assert len(spec.cells()) == 5 * 7 * 16


@pytest.mark.parametrize(
    "extra, field",
    [
        ("n_experts = [4]\n[models.a]\nn_experts = 4", "set either models or n_experts"),
        ("[models.a]\nn_experts = 4\nrank_bse = 20", "unknown parameter 'rank_bse'"),
        ("[models.a]\nn_experts = 4\nrank_base = 0.5", "rank_base"),
        ("[models.a]\nn_experts = 4\n[models.b]\nn_experts = 4", "'a' and 'b' are the same"),
        ('[models.a]\nn_experts = 4\ngating = "soft"', "models.a.gating"),
        ("[overrides]\nrank_base = 9\n[models.a]\nn_experts = 4\nrank_base = 20", "overrides"),
    ],
)
def test_a_bad_models_table_is_one_line_naming_the_field(extra, field):
    with pytest.raises(SpecError) as err:
        parse_spec(tomllib.loads(f'name = "x"\n{extra}\n'), "bad.toml")
    message = str(err.value)
    assert "\n" not in message and message.startswith("bad.toml: field 'models")
    assert field in message


def test_the_moved_run_from_saved_agents_is_the_whole_sequence(stages, tmp_path):
    """Stage 2 started from stage 1's agents equals, array by array and test by test,
    the two-phase sequence trained from scratch; a changed array is caught."""
    first, moved, whole = stages
    table = acc.same_runs(moved, whole)
    assert len(table) == 4
    assert (table["arrays"] > 10).all() and (table["test rows"] >= 2 * 3).all()
    assert (table["arrays differing"] == 0).all() and (table["test rows differing"] == 0).all()
    # the continued run is tested where it starts: the stage-1 run's final test
    ev = load_results(moved).evals
    assert ev["window"].min() == 2
    assert acc.switch_agreement(acc.load_study(moved)) == (4, 4)
    # the check can fail: one weight changed in a copy
    broken = tmp_path / "broken"
    shutil.copytree(whole, broken)
    path = sorted((broken / "agents").glob("*.npz"))[0]
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["carry.agent.actor_weights"] = arrays["carry.agent.actor_weights"] + np.float32(1e-6)
    np.savez(path, **arrays)
    table = acc.same_runs(moved, broken)
    assert table["arrays differing"].tolist().count(1) == 1
    assert acc.main(["same-runs", str(moved), str(broken)]) == 1
    assert acc.main(["same-runs", str(moved), str(whole)]) == 0


def test_seed_rows_read_both_stages(stages):
    """The rows from both stages' tables; issue 30 added the prior class, the ability and
    the baseline's seeds, which FT's interval resamples."""
    first, moved, _ = stages
    study = acc.load_study(moved)  # the stage-1 directory found from init_from
    assert study.first is not None and Path(study.first.directory) == first
    rows = acc.seed_rows(study)
    assert len(rows) == 4 and set(rows["delta"]) == {180.0}
    assert set(rows["class"]) <= set(acc.CLASSES)
    final = load_results(first).evals
    alone = study.first.done[study.first.done["experiment"] == "alone-right"]
    sources = alone.set_index(["model", "seed"])["cell_id"]
    for _, row in rows.iterrows():
        source = sources.loc[(row["model"], row["seed"])]
        gates = final[(final["cell_id"] == source) & (final["condition"] == "right")]
        assert row["old_top"] == int(np.argmax(gates["actor_gates"].iloc[-1]))
        assert row["forgetting"] == pytest.approx(row["old_at_switch"] - row["old_at_end"])
    # the baseline: the same model's fresh 'left' runs, AUC over [0, 10 s], mean of seeds
    fresh = acc.fresh_rows(study.first)
    assert len(fresh) == 8 and set(fresh["condition"]) == {"left", "right"}
    for _, row in rows.iterrows():
        f = fresh[(fresh["model"] == row["model"]) & (fresh["condition"] == "left")]
        assert row["baseline_auc"] == pytest.approx(f["auc"].mean())
        seeds = np.array(row["baseline_aucs"].split(), float)
        assert seeds == pytest.approx(f.sort_values("seed")["auc"].to_numpy())
        if row["baseline_auc"] < 1:
            expected = (row["auc"] - row["baseline_auc"]) / (1 - row["baseline_auc"])
            assert row["forward_transfer"] == pytest.approx(expected)
    # class and knock-out from the raw tables
    moved_ev = load_results(moved).evals
    knock = load_results(moved).knockouts
    row = rows.iloc[0]
    final = moved_ev[(moved_ev["cell_id"] == row["cell_id"]) & (moved_ev["window"] == 4)]
    gates = final.loc[final["condition"] == "left", "actor_gates"].iloc[0]
    assert row["new_top"] == int(np.argmax(gates))
    ranking = [int(x) for x in row["old_ranking"].split()]
    assert row["class"] == acc.recruitment_class(ranking, row["new_top"])
    # the class under the new handle's own ranking at the switch (the run's first test)
    mine = moved_ev[(moved_ev["cell_id"] == row["cell_id"]) & (moved_ev["condition"] == "left")]
    prior = mine.loc[mine["window"] == mine["window"].min(), "actor_gates"].iloc[0]
    prior_ranking = [int(i) for i in np.argsort(-np.asarray(prior, float), kind="stable")]
    assert row["prior_ranking"] == " ".join(map(str, prior_ranking))
    assert row["prior_class"] == acc.prior_class(prior_ranking, row["new_top"])
    assert row["ability"] == "phase"
    k = knock[(knock["cell_id"] == row["cell_id"]) & (knock["condition"] == "left")]
    k = k[k["network"] == "actor"].iloc[0]
    if k["intact_success"] > 0:
        assert row["new_kept"] == pytest.approx(k["success"] / k["intact_success"])
    transfer = acc.transfer_table(rows, fresh)
    assert list(transfer["seeds"]) == [2, 2]
    assert (transfer["fresh reached 85 %"] != "-").all()


def test_without_stage_1_or_the_switch_test(stages, tmp_path):
    """No stage 1: classes and forgetting, no transfer (its claims untested). A stage 2
    without its test at the switch reads the switch from stage 1's final test."""
    first, moved, _ = stages
    alone = acc.seed_rows(acc.Study(load_results(moved), None))
    assert len(alone) == 4 and alone["forward_transfer"].isna().all()
    verdicts = acc.verdicts(alone).set_index(["model", "id"])["verdict"]
    assert set(verdicts.xs("near-transfer", level="id")) == {"untested"}
    assert set(verdicts.xs("background", level="id")) == {"untested"}
    with_first = acc.seed_rows(acc.load_study(moved))
    copy = tmp_path / "moved"
    shutil.copytree(moved, copy)
    ev = pd.read_parquet(copy / "eval.parquet")
    ev[ev["window"] != 2].to_parquet(copy / "eval.parquet")
    fallback = acc.seed_rows(acc.load_study(copy, first))
    columns = ["old_ranking", "new_top", "class", "old_at_switch", "new_at_switch", "auc"]
    pd.testing.assert_frame_equal(fallback[columns], with_first[columns])


def test_the_report_has_the_section(stages, tmp_path):
    from mjx_reach.analysis.report import build_report

    _, moved, _ = stages
    text = build_report(moved, tmp_path / "report", agents=False).read_text()
    assert "## New skills from old" in text
    assert "to the last digit, in 4 of 4 cells" in text
    for name in ("recruitment", "transfer", "verdicts", "seeds", "fractions", "by_class"):
        assert (tmp_path / "report" / f"accommodation_{name}.csv").exists()
    assert (tmp_path / "report" / "accommodation_recruitment.png").exists()
    # the ability-run control beside it is found and is a row of the control's table
    assert acc.find_controls(load_results(moved)) == [moved.parent / "control"]
    assert "### The classes against the delta-0 control" in text
    against = pd.read_csv(tmp_path / "report" / "accommodation_against_control.csv")
    assert set(zip(against["delta (deg)"], against["ability"], strict=True)) == {
        (180, "phase"),
        (0, "run"),
    }
    assert (tmp_path / "report" / "accommodation_prior_against_control.csv").exists()
    # neither the stage-1 directory nor the moved study itself is a control
    assert acc.find_controls(load_results(moved.parent / "control")) == []


def test_the_report_from_the_committed_rows_alone(stages, tmp_path):
    """The stages exported (mjx-reach export: no agents, no checkpoints, no curves) into
    one data directory, as sweeps/studies.toml commits them: the report built from them
    finds its stage 1 and its control beside it (not the results they came from) and
    writes the same tables as the report built from the results."""
    from mjx_reach.analysis.report import build_report
    from mjx_reach.sweep.store import export_results

    first, moved, _ = stages
    data = tmp_path / "data"
    for directory in (first, moved, moved.parent / "control"):
        export_results(directory, data / directory.name)
    assert (
        not any((data / "moved").glob("agents"))
        and not (data / "moved" / "curves.parquet").exists()
    )
    study = acc.load_study(data / "moved")
    assert Path(study.first.directory) == data / "first"
    assert acc.find_controls(load_results(data / "moved")) == [data / "control"]
    build_report(moved, tmp_path / "from_results", agents=False)
    build_report(data / "moved", tmp_path / "from_rows", agents=False)
    tables = sorted(p.name for p in (tmp_path / "from_results").glob("accommodation_*.csv"))
    assert "accommodation_against_control.csv" in tables
    for name in tables:
        assert (tmp_path / "from_rows" / name).read_bytes() == (
            tmp_path / "from_results" / name
        ).read_bytes(), name


# ------------------------------------------------------------------ hand-worked numbers
def test_recruitment_class_against_the_old_ranking():
    ranking = [2, 0, 3, 1]  # the old handle's experts from the largest gate down
    assert acc.recruitment_class(ranking, 2) == acc.ASSIMILATION
    assert acc.recruitment_class(ranking, 0) == acc.DUPLICATION
    assert acc.recruitment_class(ranking, 3) == acc.ACCOMMODATION
    assert acc.recruitment_class(ranking, 1) == acc.ACCOMMODATION


def test_chance_and_faster_than_fresh():
    assert acc.chance(4) == {acc.ASSIMILATION: 0.25, acc.DUPLICATION: 0.25, acc.ACCOMMODATION: 0.5}
    assert acc.chance(2)[acc.DUPLICATION] == 0.5 and acc.chance(2)[acc.ACCOMMODATION] == 0.0
    # moved seeds reach 85 % at 100 and 200 s, fresh ones at 3000 s and never (4000)
    assert acc._faster(pd.Series([100.0, 200.0]), pd.Series([3000.0, 4000.0])) == "1.00"
    assert acc._faster(pd.Series([4000.0, 4000.0]), pd.Series([4000.0, 4000.0])) == "0.50"


def test_time_to_criterion_interpolates_between_tests():
    t = np.array([4000.0, 4400.0, 4800.0, 5200.0])
    assert acc.time_to_criterion(t, [0.0, 0.5, 0.9, 1.0], 4000, 5200) == pytest.approx(750.0)
    assert acc.time_to_criterion(t, [0.9, 0.5, 0.9, 1.0], 4000, 5200) == 0.0
    assert np.isnan(acc.time_to_criterion(t, [0.0, 0.5, 0.8, 0.84], 4000, 5200))
    # tests outside the phase do not count
    assert np.isnan(acc.time_to_criterion(t, [0.0, 0.5, 0.8, 0.9], 4000, 4800))
    assert acc.angular_distance(350.0, 10.0) == 20.0


def _rows(
    classes: dict[float, list[str]], ft=0.3, forgetting=0.0, kept=0.9, ability="phase"
) -> pd.DataFrame:
    rows = []
    for delta, seeds in classes.items():
        for seed, c in enumerate(seeds):
            rows.append(
                {
                    "model": "4E",
                    "n_experts": 4,
                    "delta": delta,
                    "ability": ability,
                    "seed": seed,
                    "class": c,
                    "forward_transfer": ft + 0.01 * seed,
                    "forgetting": forgetting,
                    "old_kept_at_switch": kept + 0.001 * seed,
                }
            )
    return pd.DataFrame(rows)


def _judged(rows, fresh=None):
    return acc.verdicts(rows, fresh).set_index("id")["verdict"].to_dict()


def _evidence(rows, key):
    return acc.verdicts(rows).set_index("id").loc[key, "evidence (per delta)"]


def test_verdicts_hold_and_fail_by_their_criteria():
    """Issue 30 changed the duplication route's test: the old runner-up's share of the
    seeds whose new top is not the old top, against 1/(E-1) = 1/3 (exact two-sided
    binomial test, Holm over the deltas: the smallest p times their number), no longer
    its share of all seeds against 1/E. The three tables below keep their verdicts, now for
    these reasons. (These rows have no AUCs: FT's interval holds the baseline fixed.)"""
    a, d, c = acc.ASSIMILATION, acc.DUPLICATION, acc.ACCOMMODATION

    rows = _rows({15.0: [a] * 12 + [d] * 4, 30.0: [a] * 8 + [c] * 8, 180.0: [c] * 7 + [d] * 9})
    v = _judged(rows)
    assert v["near-assimilated"] == "holds"  # 12/16 and 8/16: at least half
    assert v["far-accommodated"] == "fails"  # 7/16 < half
    # at 15 deg the runner-up wins all 4 seeds the old top lost: p = (1/3)^4 = 0.0123,
    # times 3 deltas = 0.037 < 0.05 (9/16 at 180 deg alone: p = 0.064, not above 1/3)
    assert v["duplication-route"] == "holds" and v["duplication-transfer"] == "holds"
    assert v["near-transfer"] == "holds" and v["old-kept"] == "holds"
    assert v["background"] == "holds"
    assert v["far-vs-control"] == "untested"  # no delta 0
    rows = _rows(
        {15.0: [a] * 7 + [d] * 9, 180.0: [c] * 12 + [d] * 4}, ft=-0.2, forgetting=0.2, kept=0.3
    )
    v = _judged(rows)
    # 9/9 of the others at 15 deg: p = (1/3)^9 = 5.1e-5 (4/16 at 180 deg: p = 0.79)
    assert v["near-assimilated"] == "fails" and v["far-accommodated"] == "holds"
    assert v["duplication-route"] == "holds" and v["duplication-transfer"] == "fails"
    assert v["near-transfer"] == "fails" and v["old-kept"] == "fails"
    assert v["background"] == "fails"
    # 2/2 of the others at 15 deg: p = (1/3)^2 = 0.111, times 2 = 0.22; 4/16 at 180
    rows = _rows({15.0: [a] * 14 + [d] * 2, 180.0: [c] * 12 + [d] * 4})
    assert _judged(rows)["duplication-route"] == "fails"
    assert "15: 12/16 [51, 90]" in _evidence(
        _rows({15.0: [a] * 12 + [d] * 4}), "near-assimilated"
    )  # every k/n with its Wilson interval
    f = acc.fractions(rows)
    row = f[(f["delta"] == 180.0) & (f["class"] == d)].iloc[0]
    assert (row["k"], row["n"]) == (4, 16)
    assert row["ci_low"] == pytest.approx(0.1018, abs=1e-3)
    assert row["ci_high"] == pytest.approx(0.4950, abs=1e-3)


def test_runner_up_is_tested_against_one_in_e_minus_one():
    """With 4 experts and the old top lost, a new top drawn at random is the old runner-up
    with chance 1/3. 9 runner-ups and 7 others of 16: 9/16 of the others, Wilson [33.2,
    76.9] %, exact two-sided binomial p (n = 16, 1/3) = P(X >= 9) = 0.0500 plus the
    outcomes below no likelier than 9, P(X <= 1) = 0.0137: 0.064, not above chance, though the
    first reading (9/16 of all seeds, Wilson above 25 %) called it a route. 14/16: p =
    1.2e-5. 2 old tops, 9 runner-ups, 5 others: the denominator is the 14 seeds the old top
    lost, 9/14: p = 0.0174 + (2/3)^14 = 0.021."""
    a, d, c = acc.ASSIMILATION, acc.DUPLICATION, acc.ACCOMMODATION
    assert acc.chance_among_others(4) == pytest.approx(1 / 3)
    r = acc.runner_up_test([d] * 9 + [c] * 7, 4)
    assert (r.among_others.k, r.among_others.n) == (9, 16)
    assert r.among_others.ci_low == pytest.approx(0.3318, abs=1e-4)
    assert r.among_others.ci_low < r.chance  # the Wilson interval holds 1/3 too
    assert r.p == pytest.approx(0.0637, abs=1e-4) and not r.above_chance
    assert r.of_all.ci_low > r.chance_all == 0.25  # what the first reading judged on
    r = acc.runner_up_test([d] * 14 + [c] * 2, 4)
    assert r.p == pytest.approx(1.19e-5, rel=1e-2) and r.above_chance
    r = acc.runner_up_test([a] * 2 + [d] * 9 + [c] * 5, 4)
    assert (r.among_others.k, r.among_others.n) == (9, 14) and (r.of_all.k, r.of_all.n) == (9, 16)
    assert r.p == pytest.approx(0.0209, abs=1e-4) and r.above_chance
    # the verdict: 9/16 fails, 14/16 holds; 9/14 at one delta of two holds (0.021 x 2 =
    # 0.042), at one of three fails (x 3 = 0.063: Holm over the deltas)
    assert _judged(_rows({180.0: [d] * 9 + [c] * 7}))["duplication-route"] == "fails"
    assert _judged(_rows({180.0: [d] * 14 + [c] * 2}))["duplication-route"] == "holds"
    nine_of_14, six = [a] * 2 + [d] * 9 + [c] * 5, [d] * 6 + [c] * 10
    assert _judged(_rows({15.0: nine_of_14, 180.0: six}))["duplication-route"] == "holds"
    three = _rows({15.0: nine_of_14, 90.0: six, 180.0: six})
    assert _judged(three)["duplication-route"] == "fails"
    assert "Holm-adjusted smallest p = 0.063" in _evidence(three, "duplication-route")
    table = acc.runner_up_table(three).set_index("delta (deg)")
    assert table.loc[15, "runner-up of the others"] == "9/14 (64% [39, 84])"
    assert table.loc[15, "runner-up of all seeds"] == "9/16 (56% [33, 77])"
    assert table.loc[15, "p (binomial, two-sided)"] == "0.021"
    # two experts: the runner-up is the only other expert, nothing to test
    two = _rows({180.0: [d] * 9 + [a] * 7}).assign(n_experts=2)
    assert _judged(two)["duplication-route"] == "untested"


def test_classes_against_the_delta_0_control():
    """The control (delta 0, ability phase): 0 old tops, 5 runner-ups, 11 others of 16
    (rank b = 6 in the study). A delta with the same classes: Fisher p = 1 for every class
    and the permutation p = 1 (chi-square 0, which every permutation reaches). 16 old tops
    of 16: Fisher p for assimilation = 2 / C(32, 16) = 3.3e-9, and the permutation p is
    its floor, 1 / (9999 + 1) (chi-square 32 = n, reached only by the 2 of C(32, 16)
    arrangements that keep the 16 old tops together). The ability-run control, 6 old tops,
    4 runner-ups, 6 others: assimilation 6/16 against 0/16, Fisher p = 2 C(16, 6) / C(32,
    6) = 2 x 8008 / 906192 = 0.0177."""
    a, d, c = acc.ASSIMILATION, acc.DUPLICATION, acc.ACCOMMODATION
    control = [d] * 5 + [c] * 11
    rows = _rows({0.0: control, 15.0: list(control), 60.0: [a] * 16, 180.0: list(control)})
    run = _rows({0.0: [a] * 6 + [d] * 4 + [c] * 6}, ability="run")
    table = acc.class_against_control(rows, run).set_index(["delta (deg)", "ability"])
    assert list(table.index) == [
        (0, "phase"),
        (15, "phase"),
        (60, "phase"),
        (180, "phase"),
        (0, "run"),
    ]
    assert table.loc[(0, "phase"), "against"] == "(the control)"
    assert np.isnan(table.loc[(0, "phase"), "p against the control (permutation)"])
    same = table.loc[(15, "phase")]
    assert same[c] == "11/16 (69% [44, 86])"
    assert [same[f"Fisher p: {k}"] for k in acc.CLASSES] == [1.0, 1.0, 1.0]
    assert same["p against the control (permutation)"] == 1.0
    apart = table.loc[(60, "phase")]
    assert apart[f"Fisher p: {a}"] == pytest.approx(2 / 601080390, rel=1e-3)
    assert apart["p against the control (permutation)"] == pytest.approx(1e-4)
    reset = table.loc[(0, "run")]
    assert reset["against"] == "delta 0, ability phase"
    assert reset[f"Fisher p: {a}"] == pytest.approx(2 * 8008 / 906192, abs=1e-4)
    # the class against delta over the study's deltas (the run control left out)
    overall = acc.class_against_delta(pd.concat([rows, run]))
    assert overall["seeds"].tolist() == [64] and overall["deltas"].tolist() == [4]
    p = float(overall["p (class against delta, permutation)"].iloc[0])
    assert (
        p == pytest.approx(1e-4)
        and (table["p class against delta (permutation, model)"] == float(f"{p:.4g}")).all()
    )
    # the verdicts follow the tests: far moves counted as accommodated (11/16) without
    # differing from the control (p = 1); the class depends on delta (p = 1e-4)
    v = _judged(pd.concat([rows, run]))
    assert v["far-accommodated"] == "holds" and v["far-vs-control"] == "fails"
    assert v["class-depends-on-delta"] == "holds"
    # where nothing differs the claim fails with its p: no "does not depend" anywhere
    flat = _rows({0.0: control, 15.0: list(control)})
    assert _judged(flat)["class-depends-on-delta"] == "fails"
    assert _evidence(flat, "class-depends-on-delta").startswith("p = 1.000")
    text = acc.verdicts(flat).to_string()
    assert "does not depend" not in text


def _transfer_rows(moved, baseline, delta=15.0):
    return pd.DataFrame(
        {
            "model": "4E",
            "n_experts": 4,
            "delta": delta,
            "ability": "phase",
            "seed": range(len(moved)),
            "class": acc.ACCOMMODATION,
            "new": "a015",
            "phase_seconds": 4000.0,
            "auc": moved,
            "baseline_auc": float(np.mean(baseline)),
            "baseline_aucs": " ".join(repr(float(x)) for x in baseline),
            "forward_transfer": (np.asarray(moved) - np.mean(baseline)) / (1 - np.mean(baseline)),
            "forgetting": 0.0,
            "old_kept_at_switch": 0.9,
        }
    )


def test_transfer_interval_resamples_the_baseline():
    """A near-perfect fresh model: baseline AUCs 0.92, 0.94, 0.96, 0.98 (AUC_b = 0.95, 1 -
    AUC_b = 0.05). Moved AUCs 0.96 ... 0.995 by 0.005: FT = (AUC - 0.95) / 0.05 = 0.2 ...
    0.9 by 0.1, IQM = (0.4 + 0.5 + 0.6 + 0.7) / 4 = 0.55 either way. A resampled AUC_b
    anywhere in [0.92, 0.98] scales every FT by 0.05 / (1 - AUC_b) (0.6 to 2.5) and shifts
    it, so the two-sample interval is wider than the one that holds AUC_b fixed. A baseline
    without spread adds nothing. Moved AUCs 0.955, 0.96, 0.96, 0.965, 0.965, 0.97, 0.975,
    0.98 (FT 0.1 ... 0.6, IQM 0.30): the fixed interval lies above 0 and near transfer
    holds; resampling the baseline puts 0 inside and it fails."""
    base = np.array([0.92, 0.94, 0.96, 0.98])
    moved = np.arange(0.96, 0.9951, 0.005)
    ft = (moved - 0.95) / 0.05
    fixed = stats.aggregate(ft)
    both = acc.transfer_interval(moved, base)
    assert both.n == 8 and both.iqm == pytest.approx(0.55) and fixed.iqm == pytest.approx(0.55)
    assert both.ci_high - both.ci_low > 1.5 * (fixed.ci_high - fixed.ci_low)
    assert both.ci_low < fixed.ci_low
    flat = acc.transfer_interval(moved, [0.95])
    assert (flat.ci_low, flat.ci_high) == pytest.approx(
        acc.transfer_interval(moved, [0.95] * 4)[3:]
    )
    assert flat.ci_high - flat.ci_low == pytest.approx(fixed.ci_high - fixed.ci_low, abs=0.05)
    assert acc.transfer_interval(moved, base) == both  # a fixed seed
    # undefined: a perfect baseline, or fewer than two moved seeds
    assert acc.transfer_interval(moved, [1.0, 1.0]).n == 0
    assert np.isnan(acc.transfer_interval(moved[:1], base).ci_low)
    # pooled strata: each delta's own baseline
    pooled = continual.pooled_transfer_interval([(moved, base), (moved, [0.95])])
    assert pooled.n == 16 and pooled.iqm == pytest.approx(0.55)
    # strata far apart (FT 0.2 ... 0.9 at one delta, -1.5 ... -0.8 at another, as the
    # latent-duplication seeds of a near and a far move): how many seeds fall in each is an
    # outcome, so the pooled seeds are resampled together, and resampling the baselines
    # too can only widen the interval that holds them fixed (resampled within their
    # strata, the seeds gave [-0.37, -0.18] where the fixed interval was [-0.82, 0.29])
    far = 0.95 + 0.05 * np.linspace(-1.5, -0.8, 6)
    strata = [(moved, base), (far, base)]
    ft_all = np.concatenate([(m - 0.95) / 0.05 for m, _ in strata])
    held = stats.aggregate(ft_all)
    spread = continual.pooled_transfer_interval(strata)
    assert spread.iqm == pytest.approx(held.iqm)
    assert spread.ci_low <= held.ci_low and spread.ci_high >= held.ci_high
    # the verdict and the tables use it
    low = np.array([0.955, 0.96, 0.96, 0.965, 0.965, 0.97, 0.975, 0.98])
    assert stats.aggregate((low - 0.95) / 0.05).ci_low > 0
    rows = _transfer_rows(low, base)
    assert acc.transfer_interval(low, base).ci_low < 0
    assert _judged(rows)["near-transfer"] == "fails"
    assert _evidence(rows, "near-transfer") == "15: " + acc._ft_text(
        acc.transfer_interval(low, base)
    )
    fresh = pd.DataFrame(
        {"model": "4E", "condition": "a015", "seed": range(4), "seconds": 4000.0, "auc": base}
    )
    assert _judged(rows, fresh)["near-transfer"] == "fails"
    # with the baseline held fixed (rows without AUCs) it would have held
    assert _judged(rows.drop(columns=["auc", "baseline_aucs"]))["near-transfer"] == "holds"


def test_prior_class_against_the_new_handles_ranking():
    """The new top read against the new handle's own ranking at the switch: with the new
    handle's experts [1, 3, 0, 2] from the largest gate down, a new top 1 kept its prior
    top, 3 is the prior runner-up, 0 or 2 another. At 180 deg, 12 seeds whose new top was
    the new handle's prior top (all ranked 3rd or lower for the old handle: accommodation)
    and 4 its prior runner-up: 12/16, Wilson [51, 90] %, and 4/16 [10, 49] %."""
    prior = [1, 3, 0, 2]
    assert acc.prior_class(prior, 1) == acc.PRIOR_TOP
    assert acc.prior_class(prior, 3) == acc.PRIOR_RUNNER_UP
    assert {acc.prior_class(prior, e) for e in (0, 2)} == {acc.PRIOR_OTHER}
    rows = _rows({180.0: [acc.ACCOMMODATION] * 16})
    rows["prior_class"] = [acc.PRIOR_TOP] * 12 + [acc.PRIOR_RUNNER_UP] * 4
    rows["kept_prior_top"] = rows["prior_class"] == acc.PRIOR_TOP
    table = acc.recruitment_table(rows).iloc[0]
    assert table[acc.ACCOMMODATION] == "16/16 (100% [81, 100])"
    assert table["new top = prior top of the new handle"] == "12/16 (75% [51, 90])"
    assert table["new top = prior runner-up of the new handle"] == "4/16 (25% [10, 49])"
    assert table["new top = other for the new handle"] == "0/16 (0% [0, 19])"
    under_prior = acc.class_against_control(rows, column="prior_class").iloc[0]
    assert under_prior[acc.PRIOR_TOP] == "12/16 (75% [51, 90])"


def test_the_control_run_sweep_is_d000_with_ability_run():
    """sweeps/accommodation_control_run.toml: the study's delta-0 control, every model and
    seed of sweeps/accommodation.toml, from the same stage-1 agents, differing from d000's
    cells only in the experiment's name and the ability (run, not phase)."""
    control = parse_spec(
        tomllib.loads((REPO / "sweeps" / "accommodation_control_run.toml").read_text())
    )
    study = parse_spec(tomllib.loads((REPO / "sweeps" / "accommodation.toml").read_text()))
    d000 = {(c.variant, c.seed): c for c in study.cells() if c.experiment == "d000"}
    cells = control.cells()
    assert len(cells) == len(d000) == 5 * 16
    assert control.seed_list == list(range(3000, 3016))
    for cell in cells:
        assert cell.ability == "run" and cell.phase_label == "right:4000|right:4000"
        mine, theirs = cell.resolved(), d000[(cell.variant, cell.seed)].resolved()
        assert theirs["ability"] == "phase"
        for key in ("experiment", "ability"):
            mine.pop(key), theirs.pop(key)
        assert mine == theirs  # init (from, experiment, schedules), world, parameters


def test_notebook_09_runs_on_both_stages(stages, monkeypatch):
    """The notebook finds stage 1 from stage 2's init_from and shows the package's tables
    (their rows) and both figures."""
    _, moved, _ = stages
    cells = run_notebook(REPO / "notebooks" / "09_accommodation.ipynb", moved, monkeypatch)
    assert shown_text(cells[None][0]).strip() == f"4 of 4 cells finished in {moved}"
    rows = acc.seed_rows(acc.load_study(moved))
    for source, frame in (
        ("acc.recruitment_table(rows)", acc.recruitment_table(rows)),
        ("acc.verdicts(rows)", acc.verdicts(rows)),
    ):
        assert table_rows(cells[source]) == len(frame) > 0, source
    for source in ("acc.recruitment_figure(rows)", "acc.transfer_figure(rows)"):
        assert shows_figure(cells[source]), source
