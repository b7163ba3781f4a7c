"""Reports and notebooks from the smoke sweep's results; statistics by hand."""

import html
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest
from nbclient import NotebookClient

from mjx_reach.analysis import allocation, stats
from mjx_reach.analysis.report import build_report
from mjx_reach.cli import main as cli_main
from mjx_reach.core.names import MODEL_OPTIONS

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ statistics
def test_iqm_of_a_known_list():
    # IQM of 1..8 = mean of the middle half 3, 4, 5, 6
    assert stats.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    assert stats.iqm([0, 0, 0, 10]) == pytest.approx(0.0)


def test_bootstrap_ci_contains_the_mean_and_handles_degenerate_samples():
    values = np.random.default_rng(0).normal(0.6, 0.1, 32)
    low, high = stats.bootstrap_ci(values)
    assert low < values.mean() < high and high - low < 0.2
    assert stats.bootstrap_ci([0.5] * 10) == (0.5, 0.5)
    agg = stats.aggregate([1.0, 1.0, 1.0])
    assert agg.iqm == 1.0 and agg.ci_low == agg.ci_high == 1.0 and agg.n == 3


def test_probability_of_improvement():
    assert stats.probability_of_improvement([0.9, 0.8, 0.95], [0.1, 0.2, 0.3]) == 1.0
    assert stats.probability_of_improvement([0.1, 0.2], [0.9, 0.8]) == 0.0
    assert stats.probability_of_improvement([0.5, 0.6, 0.7], [0.5, 0.6, 0.7]) == 0.5


def test_specialisation_index_and_runner_up():
    separate = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert allocation.specialisation_index(separate) == pytest.approx(1.0, abs=1e-6)
    shared = np.array([[0.834, 0.166], [0.834, 0.166]])
    assert allocation.specialisation_index(shared) == pytest.approx(0.0, abs=1e-9)
    # rank gates shared by three handles: rounding must not make the information negative
    rank = np.tile(6.0 ** -np.arange(4.0), (3, 1))  # raw formula: -1.1e-16 here
    assert allocation.specialisation_index(rank / rank.sum(axis=1, keepdims=True)) == 0.0
    assert allocation.runner_up_gate(np.array([[0.834, 0.139, 0.023, 0.004]])) == pytest.approx(
        0.139
    )


def test_sharing_summary_three_handles():
    alloc = pd.DataFrame({"left": [0, 0, 1, 2], "centre": [0, 1, 1, 2], "right": [1, 2, 1, 2]})
    s = allocation.sharing_summary(alloc, ["left", "centre", "right"])
    assert s["left=centre!=right"] == 0.25
    assert s["all_share"] == 0.5 and s["all_separate"] == 0.25
    assert s["left=centre"] == 0.75


# ------------------------------------------------------------------ the report
def test_report_from_smoke_results(smoke_results, tmp_path):
    out = tmp_path / "report"
    assert cli_main(["report", str(smoke_results), "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    for fig in ("fig3_cumulative_reward", "fig4_success", "fig5_trajectories", "fig6_gates"):
        assert (out / f"{fig}.png").stat().st_size > 5000
        assert (out / f"{fig}.pdf").stat().st_size > 1000
        assert f"({fig}.png)" in text
    assert "Table 1" in text and "98.44" in text  # the paper's numbers beside ours
    assert "Expert allocation" in text
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["experiment"]) == {"one", "two"}
    claims = pd.read_csv(out / "claims.csv", keep_default_na=False)  # "n/a" is a verdict
    assert "The paper's claims" in text
    # the smoke sweep has one and two handles with 1 and 4 experts, not three handles
    assert any(claims["claim"].str.startswith("one handle, 1 expert(s)"))
    assert any(claims["claim"].str.contains("different actor experts for the two handles"))
    assert not any(claims["claim"].str.startswith("three handles"))
    assert set(claims["verdict"]) <= {"holds", "does NOT hold", "n/a"}
    # issue 22: numbers beside the text, Wilson intervals, the stability measure, the
    # Table 1 headline, tolerance intervals and the model in force
    numbers = {"value": float, "ci_low": float, "ci_high": float}
    seeds = claims[claims["kind"] == "seeds"].astype(numbers)
    assert (seeds["ci_low"] <= seeds["value"]).all() and (seeds["value"] <= seeds["ci_high"]).all()
    stable = claims[claims["claim"] == "one handle, 4 experts: mainly one actor expert"]
    assert stable["measure"].str.contains("last half's log windows").all()
    assert "A single seed gives the paper's Table 1 pattern" in text
    table1 = pd.read_csv(out / "table1.csv", keep_default_na=False)
    assert set(table1["ours 4E, 90% of seeds (95% conf.)"]) <= {"n too small (2 < 29)", "-"}
    assert "## The model this ran" in text
    model = pd.read_csv(out / "model.csv", keep_default_na=False)
    assert list(model["option (docs/model.md section 9)"]) == list(MODEL_OPTIONS)
    assert model.set_index("option (docs/model.md section 9)").loc["noise_reading", "default"] == (
        "calibrated"
    )
    # issue 20: the saved agents' section (a contact sheet per experiment, a policy field)
    assert "## Saved agents" in text
    for fig in ("contact_one", "contact_two", "policy_field"):
        assert (out / f"{fig}.png").stat().st_size > 5000 and f"({fig}.png)" in text


def test_report_picks_its_sections_from_what_the_results_hold(study_results, tmp_path):
    """A sweep with variants, knock-outs and sequences gets the readings table (and no
    Table 1: its rows would mix readings), knock-outs, and sequential training."""
    out = tmp_path / "report"
    assert cli_main(["report", str(study_results), "--out", str(out), "--no-agents"]) == 0
    text = (out / "report.md").read_text()
    assert "## Table 1" not in text
    for heading in (
        "## Readings: which open choice decides what",
        "## Knock-outs: does a runner-up expert take over?",
        "## Sequential training: forgetting and forward transfer",
        "## Gating ablation: rank against softmax",
    ):
        assert heading in text, heading
    readings = pd.read_csv(out / "readings.csv")
    assert set(readings["variant"]) == {"calibrated", "literal-75"}
    assert set(readings["gating"]) == {"rank", "softmax"}
    assert (out / "performance_profiles.png").stat().st_size > 5000
    assert (out / "sensitivity_noise_max.png").stat().st_size > 5000
    knockouts = pd.read_csv(out / "knockouts.csv")
    assert set(knockouts["removed"]) == {"actor", "critic", "both"}
    continual = pd.read_csv(out / "continual.csv")
    assert set(continual["skill"]) == {"left", "right"}
    assert (out / "forgetting.png").exists() and (out / "knockouts_actor.png").exists()


def test_claims_on_hand_made_results():
    """Two seeds of a two-handle experiment: seed 0 separates the actor experts, seed 1
    does not; 1-expert seeds fail one handle in one seed of two."""
    from mjx_reach.analysis.claims import claims_table
    from mjx_reach.analysis.results import Results

    cells, evals = [], []
    for n_experts, seed, alloc, succ in (
        (4, 0, {"left": 0, "right": 1}, {"left": 0.9, "right": 0.95}),
        (4, 1, {"left": 2, "right": 2}, {"left": 0.4, "right": 0.9}),
        (1, 0, {"left": 0, "right": 0}, {"left": 0.3, "right": 0.9}),
        (1, 1, {"left": 0, "right": 0}, {"left": 0.8, "right": 0.7}),
    ):
        cid = f"c{n_experts}{seed}"
        cells.append(
            {
                "cell_id": cid,
                "experiment": "two",
                "n_experts": n_experts,
                "gating": "rank",
                "seed": seed,
                "conditions": "left+right",
                "n_conditions": 2,
                "status": "done",
            }
        )
        for condition in ("left", "right"):
            gates = np.eye(n_experts)[alloc[condition]] * 0.834
            evals.append(
                {
                    "cell_id": cid,
                    "window": 3,
                    "condition": condition,
                    "in_experiment": True,
                    "success": succ[condition],
                    "actor_expert": alloc[condition],
                    "critic_expert": alloc[condition],
                    "actor_gates": gates,
                    "critic_gates": gates,
                }
            )
    results = Results(
        directory=Path("."),
        manifest={"spec": {"world": {"control_period": 0.05}}},
        cells=pd.DataFrame(cells),
        curves=pd.DataFrame(columns=["cell_id", "window", "step", "metric", "value"]),
        evals=pd.DataFrame(evals),
        trajectories=pd.DataFrame(),
    )
    table = claims_table(results).set_index("claim")
    row = table.loc["two handles, 4 experts: different actor experts for the two handles"]
    assert row["ours"] == "1/2 seeds (50% [9, 91])" and row["verdict"] == "does NOT hold"
    fails = table.loc["two handles, 1 expert: <= 50% on at least one handle in most seeds"]
    assert fails["ours"] == "1/2 seeds (50% [9, 91])" and fails["verdict"] == "does NOT hold"
    left = table.loc["two handles, 4 experts: left >= 85%"]
    assert left["verdict"] == "does NOT hold"  # IQM of (0.9, 0.4) = 0.65
    assert table.loc["two handles, 4 experts: right >= 85%", "verdict"] == "holds"


def test_compare_a_directory_with_itself(smoke_results, tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", str(smoke_results), str(smoke_results), "--out", str(out)]
    assert cli_main([*args, "--label-a", "default", "--label-b", "option"]) == 0
    text = (out / "comparison.md").read_text()
    assert "default against option" in text and "The paper's claims" in text
    success = pd.read_csv(out / "success_side_by_side.csv")
    assert len(success) > 0 and (success["P(option > default)"] == 0.5).all()
    side = pd.read_csv(out / "claims_side_by_side.csv", keep_default_na=False)
    assert (side["default verdict"] == side["option verdict"]).all()
    assert cli_main(["compare", str(smoke_results), str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "no such results directory" in capsys.readouterr().err


def test_partial_results_report_what_is_missing(smoke_results, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(smoke_results, partial)
    cells = pd.read_parquet(partial / "cells.parquet")
    cells.loc[cells["n_experts"] == 4, "status"] = "pending"
    cells.to_parquet(partial / "cells.parquet", index=False)
    report = build_report(partial, agents=False)
    text = report.read_text()
    assert "Missing cells" in text and "cells finished: 4 of 8" in text
    assert "| one | 4E rank | pending | 2 |" in text


def test_missing_or_foreign_directory(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "nothing")]) == 2
    assert "no such results directory" in capsys.readouterr().err
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "manifest.json").write_text('{"format": "other"}')
    assert cli_main(["report", str(tmp_path / "foreign")]) == 2
    assert "not an mjx-reach manifest" in capsys.readouterr().err


# ------------------------------------------------------------------ notebooks
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def test_notebooks_are_committed_without_outputs():
    assert [p.name for p in NOTEBOOKS] == [
        "01_paper_reproduction.ipynb",
        "02_gating_ablation.ipynb",
        "03_seed_robustness.ipynb",
        "04_readings.ipynb",
        "05_knockouts.ipynb",
        "06_sequential.ipynb",
        "07_capacity.ipynb",
        "08_worlds.ipynb",
        "09_accommodation.ipynb",
        "10_gating_zoo.ipynb",
    ]
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, path
                assert "def " not in cell.source  # no copied package code


def _html(cell) -> str:
    return "".join(o.get("data", {}).get("text/html", "") for o in cell.outputs)


def _text(cell) -> str:
    parts = [o.get("text", "") for o in cell.outputs if o.output_type == "stream"]
    parts += [o.get("data", {}).get("text/plain", "") for o in cell.outputs if "data" in o]
    return "".join(parts)


def _shows_table(cell, frame: pd.DataFrame) -> None:
    """The cell's HTML output is ``frame``: its columns, and one body row per row."""
    out = _html(cell)
    assert out, cell.source
    for column in frame.columns:
        assert html.escape(str(column)) in out, (column, cell.source)
    if len(frame) > pd.get_option("display.max_rows"):  # pandas shows head and tail
        assert f"{len(frame)} rows × {len(frame.columns)} columns" in out, cell.source
    else:
        body = out[out.index("<tbody>") : out.index("</tbody>")]
        assert body.count("<tr>") == len(frame), cell.source


def _expected_tables(results) -> dict:
    """Per notebook: the source of a cell -> the table the package gives for it."""
    from mjx_reach.analysis import capacity, claims, continual, knockouts, readings, report

    table = readings.readings_table(results)
    return {
        "01_paper_reproduction": {
            "report.table1(results)": report.table1(results),
            "claims.claims_table(results)": claims.claims_table(results),
            "report.allocation_table(results)": report.allocation_table(results),
        },
        "02_gating_ablation": {
            "report.allocation_table(results)": report.allocation_table(results)
        },
        "04_readings": {"readings.public(table)": readings.public(table)},
        "05_knockouts": {"knockouts.knockout_table(results)": knockouts.knockout_table(results)},
        "06_sequential": {
            "continual.phase_matrix(results)": continual.phase_matrix(results),
            "continual.continual_table(results)": continual.continual_table(results),
        },
        "07_capacity": {"capacity.capacity_table(results)": capacity.capacity_table(results)},
    }


STUDY_NOTEBOOKS = [p for p in NOTEBOOKS if p.stem not in ("09_accommodation", "10_gating_zoo")]
"""09 needs two stages of results (tests/test_accommodation.py runs it), 10 a gating study
(tests/test_gating_zoo.py runs it)."""


@pytest.mark.integration  # one kernel each, 10-20 s; make test runs notebook 09 (accommodation)
@pytest.mark.parametrize("path", STUDY_NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_against_study_results(path, study_results, monkeypatch):
    """Each notebook runs on the study's results and shows what the package computes
    from them: the first cell's count of finished cells, every table named in
    ``_expected_tables`` with its columns and rows, a figure (or its repr) for every
    figure cell, and notebook 01's Table 1 with the paper's numbers beside ours."""
    from mjx_reach.analysis.results import load_results

    monkeypatch.setenv("MJX_REACH_RESULTS", str(study_results))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()  # raises on the first error
    results = load_results(study_results)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code)
    finished = f"{len(results.done)} of {len(results.cells)} cells finished in {study_results}"
    assert _text(code[0]).strip() == finished
    expected = _expected_tables(results).get(path.stem, {})
    for source, frame in expected.items():
        (cell,) = [c for c in code if c.source.strip().splitlines()[-1] == source]
        if frame.empty:
            continue
        _shows_table(cell, frame)
    for cell in code:
        last = cell.source.strip().splitlines()[-1]
        if last.endswith(("_figure(results)", "profiles(results)")):
            shown = _text(cell) + "".join(
                "image/png" for o in cell.outputs if "image/png" in o.get("data", {})
            )
            assert "Figure" in shown or "image/png" in shown, cell.source
    if path.stem == "01_paper_reproduction":
        table1 = _html(next(c for c in code if c.source.strip() == "report.table1(results)"))
        assert "98.44" in table1 and "82.81" in table1
        from mjx_reach.analysis import report

        headline = next(c for c in code if "report.headline" in c.source)
        assert _text(headline).strip() == report.headline(results)


def test_analysis_imports_and_loads_results_without_jax(smoke_results):
    """Importing the analysis and loading a results directory (and its claims) import
    neither JAX nor MJX: a fresh interpreter has neither module afterwards."""
    script = (
        "import sys\n"
        "import mjx_reach.analysis, mjx_reach.analysis.report, mjx_reach.analysis.compare\n"
        "import mjx_reach.analysis.docs_tables\n"
        "from mjx_reach.analysis import claims\n"
        "from mjx_reach.analysis.results import load_results\n"
        f"r = load_results({str(smoke_results)!r})\n"
        "claims.claims_table(r)\n"
        "loaded = [m for m in ('jax', 'jaxlib', 'mujoco.mjx', 'mujoco') if m in sys.modules]\n"
        "print(loaded)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_a_saved_figure_is_the_same_bytes_every_time(tmp_path):
    """No creation date in the PDF: rebuilding a report from the same results does not
    rewrite its figures."""
    import matplotlib.pyplot as plt

    from mjx_reach.analysis import figures

    digests = []
    for attempt in range(2):
        fig, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        directory = tmp_path / str(attempt)
        directory.mkdir()
        names = figures.save(fig, directory, "f")
        digests.append([(directory / n).read_bytes() for n in names])
        if attempt == 0:
            import time

            time.sleep(1.1)  # a creation date would differ by now
    assert digests[0] == digests[1]


@pytest.mark.parametrize(
    "fixture, expected, curves",
    [
        # the paper study's rows keep the curves of Figs. 3 and 6 (sweeps/studies.toml)
        (
            "smoke_results",
            {"claims.csv", "table1.csv"},
            ("reward_sum", "actor_gate/", "critic_gate/", "steps"),
        ),
        # rows without curves, and the study's sections: CI's integration tier (20-60 s each)
        pytest.param(
            "smoke_results",
            {"claims.csv", "allocation_timeline.csv", "table1.csv"},
            (),
            marks=pytest.mark.integration,
        ),
        pytest.param(
            "study_results",
            {"readings.csv", "knockouts.csv", "continual.csv"},
            (),
            marks=pytest.mark.integration,
        ),
    ],
)
def test_the_report_from_its_committed_rows_writes_the_same_tables(
    fixture, expected, curves, request, tmp_path
):
    """Issue 30: the committed per-seed rows (mjx-reach export: no agents, no curves or
    only a figure's, and the numbers read off the curves under curve_numbers/) rebuild
    every table of the report, to the byte; the figures drawn from curves they do not
    keep are left out, with a line."""
    results = request.getfixturevalue(fixture)
    rows = tmp_path / "rows"
    kept = ["--curves", *curves] if curves else []
    assert cli_main(["export", str(results), "--out", str(rows), *kept]) == 0
    assert (rows / "curves.parquet").exists() == bool(curves)
    assert not (rows / "agents").exists()
    numbers = {p.stem for p in (rows / "curve_numbers").glob("*.parquet")}
    assert {"learning_speed", "early_touches", "stability", "early_allocation"} <= numbers
    build_report(results, tmp_path / "from_results", agents=False)
    text = build_report(rows, tmp_path / "from_rows", agents=False).read_text()
    assert "Built from committed per-seed rows" in text
    if curves:
        assert "not drawn" not in text
        assert (tmp_path / "from_rows" / "fig6_gates.png").exists()
        return _same_tables(tmp_path, expected)
    assert "not drawn, these rows hold no `reward_sum` curves" in text
    _same_tables(tmp_path, expected)
    if fixture == "smoke_results":  # without curve_numbers/ the claims cannot be rebuilt
        shutil.rmtree(rows / "curve_numbers")
        build_report(rows, tmp_path / "bare", agents=False)
        claims = (tmp_path / "bare" / "claims.csv").read_bytes()
        assert claims != (tmp_path / "from_results" / "claims.csv").read_bytes()


def test_the_ablation_table_does_not_depend_on_the_process_s_hash_seed():
    """The gating ablation's table from its committed rows, in two processes with other
    string hash seeds, is the same to the byte: its learning-speed interval once
    resampled the cells in the order of a set (4400 [4347, 4456] in one process,
    [4350, 4453] in another)."""
    import os

    rows = REPO / "docs" / "results" / "gating_ablation" / "data" / "gating_ablation"
    code = (
        "import sys; from mjx_reach.analysis.report import ablation_table; "
        "from mjx_reach.analysis.results import load_results; "
        f"ablation_table(load_results({str(rows)!r})).to_csv(sys.stdout, index=False)"
    )
    tables = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
        )
        tables.append(done.stdout)
    assert tables[0] == tables[1] and "seconds to half final touch rate" in tables[0]


def _same_tables(tmp_path: Path, expected: set[str]) -> None:
    tables = sorted(p.name for p in (tmp_path / "from_results").glob("*.csv"))
    assert expected <= set(tables)
    for name in tables:
        mine = (tmp_path / "from_rows" / name).read_bytes()
        assert mine == (tmp_path / "from_results" / name).read_bytes(), name


def test_every_figure_says_what_statistic_it_draws(smoke_results):
    """Issue 30: a figure's axes say whether they draw an IQM, a mean, a median or a count
    of seeds (one seed's curves say which seed)."""
    import matplotlib.pyplot as plt

    from mjx_reach.analysis import figures
    from mjx_reach.analysis.results import load_results

    results = load_results(smoke_results)
    words = ("IQM", "mean", "median", "seeds", "fraction", "seed ")
    for build in (figures.cumulative_reward, figures.success_bars, figures.gate_curves):
        fig = build(results)
        labels = [
            " ".join([ax.get_ylabel(), ax.get_title(), fig.get_suptitle()])
            for ax in fig.axes
            if ax.has_data()
        ]
        assert labels and all(any(w in text for w in words) for text in labels), (build, labels)
        plt.close(fig)
