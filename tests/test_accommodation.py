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
from mjx_reach.analysis.results import load_results
from mjx_reach.sweep import SweepRun, parse_spec
from mjx_reach.sweep.spec import SpecError

REPO = Path(__file__).resolve().parents[1]

# The shapes of the other test sweeps (2 experts, windows of 25 steps, batches of 4, the
# paper's world): the compiled programs are shared. The move is right -> left (180 deg).
HEAD = """
name = "{name}"
window_steps = 25
seeds = 2
knockouts = true
checkpoint_every = 1
eval_every = 1
max_batch = 4
{top}
[models.2E-rank]
n_experts = 2
gating = "rank"

[models.2E-softmax]
n_experts = 2
gating = "softmax"

[trajectories]
seeds = []
"""
FIRST = """
[sequences.alone-right]
ability = "phase"
phases = [{ conditions = ["right"], seconds = 2.5 }]

[sequences.alone-left]
ability = "phase"
phases = [{ conditions = ["left"], seconds = 2.5 }]
"""
MOVED = """
[sequences.d180]
ability = "phase"
phases = [{ conditions = ["right"], seconds = 2.5 }, { conditions = ["left"], seconds = 2.5 }]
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
    return first, moved, whole


def test_models_axis_names_each_model(stages):
    first, _, _ = stages
    cells = load_results(first).cells
    assert sorted(cells["model"]) == ["2E-rank"] * 4 + ["2E-softmax"] * 4
    assert set(zip(cells["variant"], cells["gating"], strict=True)) == {
        ("2E-rank", "rank"),
        ("2E-softmax", "softmax"),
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
    # the baseline: the same model's fresh 'left' runs, AUC over [0, 2.5 s], mean of seeds
    fresh = acc.fresh_rows(study.first)
    assert len(fresh) == 8 and set(fresh["condition"]) == {"left", "right"}
    for _, row in rows.iterrows():
        f = fresh[(fresh["model"] == row["model"]) & (fresh["condition"] == "left")]
        assert row["baseline_auc"] == pytest.approx(f["auc"].mean())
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


def _rows(classes: dict[float, list[str]], ft=0.3, forgetting=0.0, kept=0.9) -> pd.DataFrame:
    rows = []
    for delta, seeds in classes.items():
        for seed, c in enumerate(seeds):
            rows.append(
                {
                    "model": "4E",
                    "n_experts": 4,
                    "delta": delta,
                    "seed": seed,
                    "class": c,
                    "forward_transfer": ft + 0.01 * seed,
                    "forgetting": forgetting,
                    "old_kept_at_switch": kept + 0.001 * seed,
                }
            )
    return pd.DataFrame(rows)


def test_verdicts_hold_and_fail_by_their_criteria():
    a, d, c = acc.ASSIMILATION, acc.DUPLICATION, acc.ACCOMMODATION

    def judged(rows):
        return acc.verdicts(rows).set_index("id")["verdict"].to_dict()

    rows = _rows({15.0: [a] * 12 + [d] * 4, 30.0: [a] * 8 + [c] * 8, 180.0: [c] * 7 + [d] * 9})
    v = judged(rows)
    assert v["near-assimilated"] == "holds"  # 12/16 and 8/16: at least half
    assert v["far-accommodated"] == "fails"  # 7/16 < half
    # 9/16 duplication: Wilson [33, 77] % lies above 25 %
    assert v["duplication-route"] == "holds" and v["duplication-transfer"] == "holds"
    assert v["near-transfer"] == "holds" and v["old-kept"] == "holds"
    assert v["background"] == "holds"
    rows = _rows(
        {15.0: [a] * 7 + [d] * 9, 180.0: [c] * 12 + [d] * 4}, ft=-0.2, forgetting=0.2, kept=0.3
    )
    v = judged(rows)
    # 4/16 duplication: Wilson [10, 50] % does not clear 25 %; 9/16 at 15 deg does
    assert v["near-assimilated"] == "fails" and v["far-accommodated"] == "holds"
    assert v["duplication-route"] == "holds" and v["duplication-transfer"] == "fails"
    assert v["near-transfer"] == "fails" and v["old-kept"] == "fails"
    assert v["background"] == "fails"
    rows = _rows({15.0: [a] * 14 + [d] * 2, 180.0: [c] * 12 + [d] * 4})
    assert judged(rows)["duplication-route"] == "fails"
    f = acc.fractions(rows)
    row = f[(f["delta"] == 180.0) & (f["class"] == d)].iloc[0]
    assert (row["k"], row["n"]) == (4, 16)
    assert row["ci_low"] == pytest.approx(0.1018, abs=1e-3)
    assert row["ci_high"] == pytest.approx(0.4950, abs=1e-3)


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
