"""Issue 30: one command reproduces every study (``python -m mjx_reach.reproduce``): the
studies file and its dependency order, the expected time, a run into a scratch repository
(results, reports, a comparison, the record), a failing study that stops the run and a
rerun that resumes it, the dirty-tree refusal, and the reproduce-check passing against
rows of the same run and failing, at the first difference, against one altered value.

Two tiny studies share one compiled shape (that of tests/test_sweep.py's tiny sweep, so
the persistent cache serves both files): ``a``, and ``b`` trained from ``a``'s saved agents
(``init_from``); ``c`` is a sweep file with an error."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import signal
import subprocess
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from mjx_reach import reproduce as rp
from mjx_reach.core import provenance
from mjx_reach.core.interrupt import Interrupted

REPO = Path(__file__).resolve().parents[1]
RATE = 100.0  # replicate-steps/s of the scratch repository's benchmark

SWEEP = """
name = "{name}"
train_seconds = 20.0
window_steps = 100
seeds = 2
experiments = ["one", "two"]
n_experts = [4]
gating = ["rank", "softmax"]
checkpoint_every = 2
eval_every = 2
max_batch = 4
{extra}
[trajectories]
seeds = [1]
"""
STUDY_A = """
[[study]]
name = "a"
sweep = "sweeps/a.toml"
results = "results/a"
report = "docs/results/a"
no_agents = true
check_seeds = [0, 1]
"""
STUDY_B = """
[[study]]
name = "b"
sweep = "sweeps/b.toml"
results = "results/b"
report = "docs/results/b"
no_agents = true
after = ["a"]
compare = { a = "a", b = "b", out = "docs/results/a_vs_b", label_a = "first", label_b = "second" }
check_seeds = [0, 1]
"""
STUDY_C = """
[[study]]
name = "c"
sweep = "sweeps/c.toml"
results = "results/c"
after = ["b"]
check_seeds = [0, 1]
"""
TOP = 'docs = "docs/results"\nbench = "docs/bench/bench.json"\ndocs_tables = false\n'


def git(root: Path, *args: str) -> str:
    done = subprocess.run(
        ["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@example.org", *args],
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout.strip()


def scratch_repository(root: Path) -> Path:
    """Sweep files, studies files and a benchmark, committed in a fresh git repository."""
    (root / "sweeps").mkdir(parents=True)
    (root / "sweeps" / "a.toml").write_text(SWEEP.format(name="a", extra=""))
    extra = 'init_from = "results/a"\ninit_schedules = "restart"'
    (root / "sweeps" / "b.toml").write_text(SWEEP.format(name="b", extra=extra))
    (root / "sweeps" / "c.toml").write_text(SWEEP.format(name="c", extra="sedes = 3"))
    (root / "studies.toml").write_text(TOP + STUDY_A + STUDY_B)
    (root / "studies_abc.toml").write_text(TOP + STUDY_A + STUDY_B + STUDY_C)
    bench = {"summary": {"best_replicate_steps_per_s": RATE}, "machine": {"cpu_count": 2}}
    (root / "docs" / "bench").mkdir(parents=True)
    (root / "docs" / "bench" / "bench.json").write_text(json.dumps(bench))
    git(root, "init", "-q")
    git(root, "add", "-A")
    git(root, "commit", "-qm", "studies")
    return root


def reproduce(studies: rp.Studies, root: Path, **options) -> SimpleNamespace:
    out, err = io.StringIO(), io.StringIO()
    code = rp.run(studies, root, progress=False, out=out, err=err, **options)
    return SimpleNamespace(code=code, out=out.getvalue(), err=err.getvalue())


def checked(studies: rp.Studies, root: Path, **options) -> SimpleNamespace:
    out, err = io.StringIO(), io.StringIO()
    code = rp.check(studies, root, progress=False, out=out, err=err, **options)
    return SimpleNamespace(code=code, out=out.getvalue(), err=err.getvalue())


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    """The scratch repository after a run of a, b, c: a and b done, c failed."""
    root = scratch_repository(tmp_path_factory.mktemp("reproduce") / "repo")
    first = reproduce(rp.load_studies(root / "studies_abc.toml"), root)
    first.record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
    return SimpleNamespace(root=root, first=first, studies=rp.load_studies(root / "studies.toml"))


# ------------------------------------------------------------------ the studies file
def parse(text: str) -> rp.Studies:
    return rp.parse_studies(tomllib.loads(text), "studies.toml")


def test_the_order_follows_the_dependencies_and_else_the_file():
    z = STUDY_A.replace('name = "a"', 'name = "z"').replace('"results/a"', '"results/z"')
    studies = parse(STUDY_C + STUDY_B + STUDY_A + z)
    assert studies.order == ["a", "b", "c", "z"]
    assert [s.study for s in rp.plan(studies, ["c", "a"]) if s.kind == "sweep"] == ["a", "c"]
    assert studies.ancestors("c") == {"a", "b"}


@pytest.mark.parametrize(
    "text, names",
    [
        (STUDY_A.replace("check_seeds", 'after = ["c"]\ncheck_seeds') + STUDY_B + STUDY_C, "cycle"),
        (STUDY_A + STUDY_B.replace('after = ["a"]', 'after = ["x"]'), "study 'b': field 'after.0'"),
        (
            STUDY_A + STUDY_B.replace('b = "b", out', 'b = "q", out'),
            "study 'b': field 'compare.0.b'",
        ),
        (STUDY_A.replace("sweep =", "sweeep = 1\nsweep ="), "study 'a': field 'sweeep': unknown"),
        (STUDY_A.replace('"results/a"', '"/tmp/a"'), "study 'a': field 'results'"),
        (STUDY_A.replace("check_seeds = [0, 1]", ""), "study 'a': field 'check_seeds'"),
        (STUDY_A + STUDY_A, "study 'a': field 'name': listed twice"),
    ],
)
def test_a_bad_studies_file_is_one_line_naming_the_study(text, names):
    with pytest.raises(rp.StudiesError) as err:
        parse(text)
    message = str(err.value)
    assert "\n" not in message and message.startswith("studies.toml: ")
    assert names in message
    if names == "cycle":  # the cycle, named
        assert message.count(" -> ") == 3 and all(f"{n} -> " in message for n in "abc")


def test_the_committed_studies_file_lists_every_committed_study():
    studies = rp.load_studies(REPO / "sweeps" / "studies.toml")
    names = set(studies.by_name)
    assert "smoke" not in names
    # every sweep file is a committed study, but the demo and the plugin example: a new
    # study's sweep cannot be left out of the reproduction unnoticed
    not_studies = {"smoke", "plugin_example"}
    sweep_files = {p.stem for p in (REPO / "sweeps").glob("*.toml")} - {"studies"}
    assert names == sweep_files - not_studies
    assert {"paper", "accommodation_control_run", "paper_like", "world_search"} <= names
    order = studies.order
    assert order.index("accommodation_first") < order.index("accommodation")
    assert order.index("accommodation_first") < order.index("accommodation_control_run")
    assert order.index("accommodation_confirm_first") < order.index("accommodation_confirm")
    assert order.index("world_search_refine") < order.index("world_search_confirm")
    assert order.index("world_search_confirm_three") < order.index("paper_like")
    for s in studies.study:  # every sweep file that exists names its study
        path = REPO / s.sweep
        if path.exists():
            assert tomllib.loads(path.read_text())["name"] == s.name


# ------------------------------------------------------------------ run
def test_the_estimate_is_printed_first_and_is_steps_over_throughput(repo):
    """Before any run, the bench's best rate, said to be a lower bound; after it, each
    study's own measured rate from the record (its replicate-steps over its wall time)."""
    first_line = repo.first.out.splitlines()[0]
    assert first_line.startswith("expected time at docs/bench/bench.json: 100 replicate")
    assert first_line.endswith("a lower bound: no compiling, tests or reports")
    rows, rate, about = rp.estimate(
        rp.load_studies(repo.root / "studies_abc.toml"), None, repo.root
    )
    entries = repo.first.record["studies"]
    assert entries["a"]["replicate_steps_run"] == 3200  # all of a's sweep, run from nothing
    assert "replicate_steps_run" not in entries["c"]  # it failed: no rate of its own
    runs = rp.timed_runs(repo.root / "docs" / "results" / rp.RECORD)
    assert sorted(runs) == ["a", "b"] and runs["a"][0] == 3200
    pooled = sum(s for s, _ in runs.values()) / sum(t for _, t in runs.values())
    assert rate == pytest.approx(pooled)
    assert about.startswith("the measured rates of docs/results/REPRODUCTION.json: 2 studies'")
    a = {r.study: r for r in rows}["a"]
    assert (a.cells, a.replicate_steps) == (8, 8 * 400)  # 8 cells, 20 s of 0.05 s steps
    assert a.remaining_steps == 0 and a.state == "done"  # after the run
    assert {r.study: r for r in rows}["c"].state.startswith("sweep file error")
    table = repo.first.out.splitlines()
    assert table[2].split() == ["a", "8", "3,200", "3,200", "32", "s", "to", "run"]
    assert "total: 6,400 replicate-steps to run, 64 s (without c" in repo.first.out


def test_a_study_is_expected_at_its_own_measured_rate_and_others_at_the_pooled_one(tmp_path):
    """timed_runs: a study's entry that ran (or the earlier one a skipped entry keeps) with
    the replicate-steps it ran; an entry without them, or failed, gives no rate."""
    record = {
        "studies": {
            "fast": {"state": "ran", "replicate_steps_run": 1000, "wall_seconds": 10.0},
            "slow": {
                "state": "skipped",
                "wall_seconds": 1.0,
                "earlier": {"state": "ran", "replicate_steps_run": 1000, "wall_seconds": 40.0},
            },
            "old": {"state": "ran", "wall_seconds": 5.0},  # no replicate_steps_run
            "broke": {"state": "failed", "replicate_steps_run": 10, "wall_seconds": 3.0},
        }
    }
    path = tmp_path / rp.RECORD
    path.write_text(json.dumps(record))
    runs = rp.timed_runs(path)
    assert runs == {"fast": (1000, 10.0), "slow": (1000, 40.0)}
    own, rate, about = rp._rates(runs, (RATE, "bench"), path)
    assert own == {"fast": 100.0, "slow": 25.0}
    assert rate == 2000 / 50.0  # pooled: all the steps over all the seconds
    assert "2 studies' own runs" in about and "pooled 40 replicate-steps/s" in about
    assert rp.timed_runs(tmp_path / "missing.json") == {}
    assert rp._rates({}, (RATE, "bench"), path) == (
        {},
        RATE,
        "bench; a lower bound: no compiling, tests or reports",
    )


def test_a_run_writes_results_reports_comparison_and_the_record(repo):
    root = repo.root
    for name in ("a", "b"):
        assert rp.results_state(root / "results" / name) == "complete"
        assert (root / "docs" / "results" / name / "report.md").exists()
    assert (root / "docs" / "results" / "a_vs_b" / "comparison.md").exists()
    # each study's per-seed rows (mjx-reach export), a results directory of their own
    rows = root / "docs" / "results" / "a" / "data" / "a"
    assert json.loads((rows / "manifest.json").read_text())["exported_from"]["directory"] == (
        "results/a"
    )
    assert {p.name for p in rows.iterdir()} == {
        "manifest.json",
        "cells.parquet",
        "eval.parquet",
        "trajectories.parquet",
        "curve_numbers",  # the numbers the report reads off the curves, per cell
    }  # no agents, checkpoints, shards or curves
    assert (rows / "curve_numbers" / "stability.parquet").exists()
    assert [s.kind for s in rp.plan(repo.studies, ["a"])][:3] == ["sweep", "data", "report"]
    record = repo.first.record
    assert record["commit"] == git(root, "rev-parse", "HEAD")
    assert record["dirty"] is False and record["changed_files"] == []
    assert record["command"] == "python -m mjx_reach.reproduce run"
    assert record["status"] == "failed"
    assert record["studies"]["a"]["state"] == "ran" and record["studies"]["a"]["wall_seconds"] > 0
    assert record["machine"]["cpu_count"] and record["machine"]["jax"]


def test_a_failing_study_stops_the_run_naming_it_and_the_resume_command(repo):
    assert repo.first.code == 1
    lines = repo.first.err.strip().splitlines()
    assert len(lines) == 1
    assert "study 'c' failed: sweeps/c.toml: field 'sedes': unknown field" in lines[0]
    assert f"cd {repo.root} && mjx-reach sweep sweeps/c.toml --out results/c --resume" in lines[0]
    assert rp.results_state(repo.root / "results" / "a") == "complete"  # kept intact
    assert len(pd.read_parquet(repo.root / "results" / "a" / "cells.parquet")) == 8


def test_a_rerun_skips_finished_studies_and_rewrites_only_missing_reports(repo):
    root = repo.root
    report_a = root / "docs" / "results" / "a" / "report.md"
    report_b = root / "docs" / "results" / "b" / "report.md"
    before = report_b.stat().st_mtime_ns
    report_a.unlink()
    again = reproduce(repo.studies, root)
    assert again.code == 0, again.err
    assert "a: skipped" in again.out and "b: skipped" in again.out
    assert report_a.exists() and report_b.stat().st_mtime_ns == before
    record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
    assert record["status"] == "complete" and record["studies"]["b"]["state"] == "skipped"
    assert record["studies"]["b"]["earlier"]["state"] == "ran"  # with its wall time
    assert record["studies"]["b"]["earlier"]["wall_seconds"] > 0
    assert record["earlier_invocations"][-1]["status"] == "failed"
    # rows that are not those of the results (exported again): the report is rewritten
    manifest = root / "docs" / "results" / "b" / "data" / "b" / "manifest.json"
    manifest.unlink()
    assert reproduce(repo.studies, root).code == 0
    assert report_b.stat().st_mtime_ns != before and manifest.exists()


SITTING = "5eed5eed" * 5  # the commit a sitting's rows are stamped with below


def sitting_clone(repo, tmp_path) -> Path:
    """A later sitting's clone of the scratch repository: the committed rows, no results/,
    the rows' sweep stamped as run at :data:`SITTING` from a clean tree (the package's
    own checkout, which stamps them here, may have local changes)."""
    root = tmp_path / "clone"
    shutil.copytree(repo.root, root)
    shutil.rmtree(root / "results")
    for manifest in (root / "docs" / "results").glob("*/data/*/manifest.json"):
        data = json.loads(manifest.read_text())
        data["environment"]["code"].update(commit=SITTING, dirty=False)
        manifest.write_text(json.dumps(data))
    record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
    for entry in record["studies"].values():
        entry["results_code"] = f"{SITTING[:12]} (clean)"  # the record of that sitting
    (root / "docs" / "results" / rp.RECORD).write_text(json.dumps(record))
    return root


def test_a_sitting_without_results_writes_the_reports_from_the_committed_rows(repo, tmp_path):
    """A later sitting on another machine (a clone: the committed rows, no results/): the
    studies the rows hold whole run nothing, their reports are written from the rows, and
    the record keeps the wall time of the sitting that ran them; a stage whose follower
    has still to start from its agents is run again, since rows hold no agents."""
    root = sitting_clone(repo, tmp_path)
    studies = repo.studies
    report = root / "docs" / "results" / "b" / "report.md"
    report.unlink()
    later = reproduce(studies, root, force_reports=True, reuse_rows=SITTING[:7])
    assert later.code == 0, later.err
    assert f"a: {rp.FROM_ROWS}" in later.out and f"b: {rp.FROM_ROWS}" in later.out
    assert "total: 0 replicate-steps to run" in later.out
    assert not (root / "results").exists()  # no sweep ran, nothing exported again
    assert "Built from committed per-seed rows" in report.read_text()
    assert (root / "docs" / "results" / "a_vs_b" / "comparison.md").exists()
    record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
    entry = record["studies"]["b"]
    assert entry["state"] == rp.FROM_ROWS and entry["results"] == "docs/results/b/data/b"
    assert entry["earlier"]["state"] == "ran" and entry["earlier"]["wall_seconds"] > 0
    assert record["earlier_invocations"]  # the sittings before this one
    git(root, "commit", "-qm", "a later commit", "--allow-empty")
    assert reproduce(studies, root, only=["b"], reuse_rows=SITTING[:7]).code == 0
    record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
    assert record["studies"]["a"]["earlier"]["wall_seconds"] > 0  # kept, not rerun now
    assert record["studies"]["b"]["earlier"]["state"] == "ran"
    # b not committed yet: a's rows cannot stand in for the agents b starts from
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        spec_a = rp._spec_or_none("sweeps/a.toml")
        assert rp.needs_agents(studies, "a") == ["b"]
        head = SITTING
        source = rp.sweep_source(studies, "a", spec_a, ["a", "b"], head)
        assert source == "docs/results/a/data/a"
        assert rp.sweep_source(studies, "a", spec_a, ["a", "b"]) is None  # not asked to reuse
        (root / "docs" / "results" / "b" / "data" / "b" / "manifest.json").unlink()
        assert rp.sweep_source(studies, "a", spec_a, ["a", "b"], head) is None  # run a again
        assert rp.sweep_source(studies, "a", spec_a, ["a"], head) == "docs/results/a/data/a"
    rows, _, _ = rp.estimate(studies, None, root, reuse=head)
    assert [(r.study, r.state) for r in rows] == [("a", "to run"), ("b", "to run")]


def test_a_command_that_reads_agents_keeps_its_output_where_they_are_gone(tmp_path, capsys):
    """The same-runs table and the world search's mechanism read saved agents: their
    directory is passed as it is (not as its rows), and where its results are gone the
    committed output stands; without one, the step fails naming the directory."""
    studies = parse(
        STUDY_A + 'commands = [{ argv = ["mjx-reach", "x", "results/a"], creates = "out.csv", '
        'agents = ["results/a"] }]\n'
    )
    s = studies.by_name["a"]
    step = rp.Step("a", "command", tuple(s.commands[0].argv))
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        with pytest.raises(RuntimeError, match="saved agents of results/a, which are not here"):
            rp._output_step(studies, s, step, set(), True)
        Path("out.csv").write_text("kept\n")
        rp._output_step(studies, s, step, set(), True)
        assert Path("out.csv").read_text() == "kept\n"
    assert "out.csv: kept as committed" in capsys.readouterr().err


def test_rows_of_other_code_are_not_reused(repo, tmp_path):
    root = sitting_clone(repo, tmp_path)
    commit = SITTING
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        a = repo.studies.by_name["a"]
        spec = rp._spec_or_none(a.sweep)
        assert rp.reusable_rows(a, spec, commit[:7])
        assert not rp.reusable_rows(a, spec, "0000000")
        assert not rp.reusable_rows(a, spec, None)
        # a tree dirty at the sweep: reused only where the package was its commit's
        manifest = root / "docs" / "results" / "a" / "data" / "a" / "manifest.json"
        data = json.loads(manifest.read_text())
        data["environment"]["code"]["dirty"] = True
        manifest.write_text(json.dumps(data))
        assert not rp.reusable_rows(a, spec, commit[:7])
        digest = data["environment"]["code"]["source_digest"]
        mp.setattr(provenance, "commit_source_digest", lambda c: digest)
        assert rp.reusable_rows(a, spec, commit[:7])
    later = reproduce(repo.studies, root, reuse_rows="0000000")
    assert "a: ran" in later.out  # other code's rows: the sweep runs again


def test_an_interrupted_run_says_how_to_resume_and_records_the_stop(repo, monkeypatch):
    """A signal during study b (here: the Interrupted that a sweep raises at its next safe
    point, injected) stops the run with the shell's status and the resume commands."""
    real = rp._run_study

    def stop_at_b(studies, name, *args, **kwargs):
        if name == "b":
            raise Interrupted(signal.SIGINT)
        return real(studies, name, *args, **kwargs)

    monkeypatch.setattr(rp, "_run_study", stop_at_b)
    stopped = reproduce(repo.studies, repo.root)
    assert stopped.code == 130
    (line,) = stopped.err.strip().splitlines()
    assert f"study 'b' interrupted by SIGINT; resume with: cd {repo.root} && python -m" in line
    assert "mjx-reach sweep sweeps/b.toml --out results/b --resume" in line
    record = json.loads((repo.root / "docs" / "results" / rp.RECORD).read_text())
    assert record["status"] == "interrupted" and record["studies"]["b"]["state"] == "interrupted"
    assert record["studies"]["a"]["state"] == "skipped"


def test_only_a_study_whose_dependency_is_missing_names_the_dependency(tmp_path):
    root = scratch_repository(tmp_path / "fresh")
    result = reproduce(rp.load_studies(root / "studies.toml"), root, only=["b"])
    assert result.code == 2
    assert "study 'b' follows study 'a', whose results results/a is missing" in result.err
    assert not (root / "results").exists()


def test_a_dirty_tree_is_refused_unless_allowed_and_then_recorded(repo):
    root = repo.root
    notes = root / "notes.txt"
    notes.write_text("an edit nobody committed\n")
    try:
        refused = reproduce(repo.studies, root)
        assert refused.code == 2
        assert "uncommitted changes (notes.txt)" in refused.err and "--allow-dirty" in refused.err
        assert len(refused.err.strip().splitlines()) == 1 and refused.out == ""
        allowed = reproduce(repo.studies, root, allow_dirty=True)
        assert allowed.code == 0, allowed.err
        record = json.loads((root / "docs" / "results" / rp.RECORD).read_text())
        assert record["dirty"] is True and record["changed_files"] == ["notes.txt"]
        assert record["command"] == "python -m mjx_reach.reproduce run --allow-dirty"
    finally:
        notes.unlink()
    # what the run itself writes (results/, the docs directory) does not count as dirty
    assert rp.relevant_changes(["results/", "docs/results/a/report.md"], repo.studies) == []


# ------------------------------------------------------------------ check
def commit_rows(root: Path, name: str) -> None:
    """Every per-seed table of a study (the export's and the last tests), where the
    studies file puts its rows."""
    data = root / "docs" / "results" / name / "data" / name
    data.mkdir(parents=True, exist_ok=True)
    for table, frame in rp.derived_rows(root / "results" / name).items():
        frame.to_parquet(data / f"{table}.parquet", index=False)


def test_the_check_matches_its_own_run_and_names_the_first_difference(repo):
    root = repo.root
    for name in ("a", "b"):
        shutil.rmtree(root / "docs" / "results" / name / "data")
    no_data = checked(repo.studies, root)
    assert no_data.code == 1
    assert "study 'a': no committed data (docs/results/a/data/a/*.parquet)" in no_data.err
    for name in ("a", "b"):
        commit_rows(root, name)
    passed = checked(repo.studies, root)
    assert passed.code == 0, passed.err
    assert passed.out.startswith("expected time at")
    assert "a: match (8 cells" in passed.out and "b: match (8 cells" in passed.out
    assert rp.results_state(root / rp.CHECK_SCRATCH / "b") == "complete"
    # c has no committed data: a failure, unless skipped
    abc = rp.load_studies(root / "studies_abc.toml")
    assert checked(abc, root).code == 1
    assert checked(abc, root, skip_missing=True).code == 0
    # one committed value altered: the first difference, in one line
    path = root / "docs" / "results" / "b" / "data" / "b" / "eval_final.parquet"
    frame = pd.read_parquet(path)
    first = frame.sort_values(["cell_id", "window", "condition"]).index[0]
    old = float(frame.at[first, "success"])
    frame.at[first, "success"] = old + 1.0
    frame.to_parquet(path, index=False)
    failed = checked(repo.studies, root)
    assert failed.code == 1
    (line,) = [x for x in failed.err.splitlines() if "study 'b'" in x]
    cell, condition = frame.at[first, "cell_id"], frame.at[first, "condition"]
    assert f"table 'eval_final': row (cell_id='{cell}', window=" in line
    values = f"committed {old + 1.0!r}, rerun {old!r}"
    assert f"condition='{condition}'): column 'success': {values}" in line
    assert "a: match" in failed.out


def _studies_abd(root: Path) -> rp.Studies:
    """a and b with their rows committed, and d: a's sweep again, reading a's rows."""
    for name in ("a", "b"):
        commit_rows(root, name)
    study_d = STUDY_A.replace('name = "a"', 'name = "d"').replace("results/a", "results/d")
    study_d += 'rows = "docs/results/a/data/a"\n'  # a's sweep again: its rows
    (root / "studies_abd.toml").write_text(TOP + STUDY_A + STUDY_B + study_d)
    return rp.load_studies(root / "studies_abd.toml")


def test_the_check_splits_its_studies_over_workers_keeping_their_dependencies(repo):
    """--jobs 2: a study goes with the one whose agents it starts from (b with a)."""
    from mjx_reach.sweep import load_spec

    studies = _studies_abd(repo.root)
    with contextlib.chdir(repo.root):  # where the sweeps' init_from are
        specs = {n: load_spec(studies.by_name[n].sweep) for n in ("a", "b", "d")}
        rows = rp.estimate(studies, ["a", "b", "d"], ".", check=True)[0]
        groups = rp.check_groups(studies, ["a", "b", "d"], specs, rows, jobs=2)
        assert sorted(groups) == [["a", "b"], ["d"]]
        whole = rp.check_groups(studies, ["a", "b", "d"], specs, rows, jobs=1)
        assert whole == [["a", "b", "d"]]


def test_the_check_shares_its_studies_out_by_their_measured_times_where_it_has_them(repo):
    """With every study timed by the last recorded check, the workers' shares balance the
    measured seconds (compiling included), not the replicate-steps: d, measured ten times
    the others, gets a worker of its own; one study untimed and the steps decide again."""
    import dataclasses

    from mjx_reach.sweep import load_spec

    studies = _studies_abd(repo.root)
    text = (repo.root / "studies_abd.toml").read_text()
    study_e = text[text.index('[[study]]\nname = "d"') :].replace('name = "d"', 'name = "e"')
    (repo.root / "studies_abde.toml").write_text(text + study_e.replace("results/d", "results/e"))
    studies = rp.load_studies(repo.root / "studies_abde.toml")
    names = ["a", "b", "d", "e"]
    with contextlib.chdir(repo.root):
        specs = {n: load_spec(studies.by_name[n].sweep) for n in names}
        # a scratch no check filled (the repo is shared): each study's whole check to run
        rows = rp.estimate(studies, names, ".", check=True, scratch="results/_unrun")[0]
    by_steps = rp.check_groups(studies, names, specs, rows, jobs=2)
    assert sorted(by_steps) == [["a", "b"], ["d", "e"]]
    seconds = {"a": 1.0, "b": 1.0, "d": 10.0, "e": 1.0}
    timed = [dataclasses.replace(r, seconds=seconds[r.study]) for r in rows]
    by_time = rp.check_groups(studies, names, specs, timed, jobs=2, measured=names)
    assert sorted(by_time) == [["a", "b", "e"], ["d"]]
    partly = rp.check_groups(studies, names, specs, timed, jobs=2, measured=["a", "b", "d"])
    assert sorted(partly) == [["a", "b"], ["d", "e"]]


@pytest.mark.integration  # two worker processes, each starting JAX and tracing: 100 s cold
def test_the_check_in_two_workers_merges_their_outcomes(repo):
    """--jobs 2: the studies split over two worker processes; their lines and outcomes
    merged into the one summary, a difference in either worker's study named as in one
    process."""
    root = repo.root
    studies = _studies_abd(root)
    passed = checked(studies, root, jobs=2, record_times=True)
    assert passed.code == 0, passed.err
    for name in ("a", "b", "d"):
        assert f"{name}: match (8 cells" in passed.out
    assert "3 of 3 studies match" in passed.out
    assert "in 2 workers: about" in passed.out  # the larger share of the expected time
    # the times it measured, from which the next check's expected time is computed (a
    # study whose scratch an earlier check completed ran nothing now: d at least ran)
    times = json.loads((root / "docs" / "results" / rp.CHECK_TIMES).read_text())
    assert times["jobs"] == 2 and times["wall_seconds"] > 0
    assert times["compilation_cache"] in ("empty", "warm", "off")
    assert times["studies"]["d"]["replicate_steps_run"] == 3200
    assert times["studies"]["d"]["wall_seconds"] > 0
    with contextlib.chdir(root):
        about = rp.estimate(studies, ["a", "b", "d"], ".", check=True)[2]
    assert about.startswith("the measured rates of docs/results/CHECK_TIMES.json")
    path = root / "docs" / "results" / "b" / "data" / "b" / "eval_final.parquet"
    frame = pd.read_parquet(path)
    frame.loc[frame.index[0], "success"] += 1.0
    frame.to_parquet(path, index=False)
    failed = checked(studies, root, jobs=2)
    assert failed.code == 1
    assert "study 'b': table 'eval_final': row (cell_id=" in failed.err
    assert "2 of 3 studies match" in failed.out and "1 failed" in failed.out
    commit_rows(root, "b")


def test_first_difference_names_missing_rows_columns_and_dtypes():
    a = pd.DataFrame({"cell_id": ["x", "y"], "condition": ["left", "left"], "success": [0.5, 1.0]})
    assert rp.first_difference("eval", a, a.iloc[::-1].copy()) is None  # order is not content
    missing = rp.first_difference("eval", a, a.iloc[:1].copy())
    assert "row (cell_id='y', condition='left') is committed but not in the rerun" in str(missing)
    extra = rp.first_difference("eval", a, a.assign(n=1))
    assert "column 'n' is only in the rerun" in str(extra)
    typed = rp.first_difference("eval", a, a.astype({"success": "float32"}))
    assert typed is not None and typed.column == "success"
    only = rp.first_difference("eval", a, a.assign(success=[0.5, 0.25]), cell_ids={"x"})
    assert only is None  # rows of other cells are not the check's


def test_check_only_keeps_the_named_cells_of_two_seeds_and_names_an_unknown_one():
    """A study's check_only keeps those names of a named axis (the committed worlds study:
    two of its geometries), every other axis whole; an unknown name is one line naming the
    study and the field."""
    from mjx_reach.sweep import load_spec

    studies = rp.load_studies(REPO / "sweeps" / "studies.toml")
    worlds = studies.by_name["worlds"]
    spec = load_spec(REPO / worlds.sweep)
    kept = worlds.model_copy(update={"check_only": {"variants": ["d40mm", "cup_far"]}})
    rerun, ids = rp.check_spec(studies, kept, spec)
    assert {c.variant for c in rerun.cells()} == {"d40mm", "cup_far"}
    assert {c.seed for c in rerun.cells()} == set(worlds.check_seeds)
    every = {c.cell_id: c for c in spec.cells()}
    assert len(ids) == len(spec.cells()) * 2 // 6 // 8  # 2 of 6 geometries, 2 of 16 seeds
    assert all(every[b].variant in {"d40mm", "cup_far"} for b in ids.values())
    wrong = worlds.model_copy(update={"check_only": {"variants": ["d45mm"]}})
    with pytest.raises(rp.StudiesError, match=r"study 'worlds': field 'check_only.variants'"):
        rp.check_spec(studies, wrong, spec)
    # the committed file's choices name what its sweeps have
    for s in studies.study:
        if s.check_only:
            rp.check_spec(studies, s, load_spec(REPO / s.sweep))


def test_check_only_selects_experiments_numbers_of_experts_and_gating_kinds():
    """The check's other axes: experiments by label (sequences too), the numbers of
    experts, the gating kinds; a selection that makes a cell the sweep does not have (a
    gating kind without the first, which the one-expert cells run under) is refused in
    one line, and so is a number of experts given as a name."""
    from mjx_reach.sweep import load_spec

    studies = rp.load_studies(REPO / "sweeps" / "studies.toml")
    ablation = studies.by_name["gating_ablation"]
    spec = load_spec(REPO / ablation.sweep)
    kept = ablation.model_copy(
        update={"check_only": {"experiments": ["two", "three"], "gating": ["softmax"]}}
    )
    rerun, ids = rp.check_spec(studies, kept, spec)
    cells = rerun.cells()
    assert {(c.experiment, c.gating) for c in cells} == {("two", "softmax"), ("three", "softmax")}
    assert len(cells) == 4 and set(ids.values()) <= {c.cell_id for c in spec.cells()}
    sequential = studies.by_name["sequential"]
    spec = load_spec(REPO / sequential.sweep)
    kept = sequential.model_copy(
        update={"check_only": {"experiments": ["right-alone"], "n_experts": [1, 4]}}
    )
    cells = rp.check_spec(studies, kept, spec)[0].cells()
    assert {c.experiment for c in cells} == {"right-alone"}
    assert sorted({(c.n_experts, c.gating) for c in cells}) == [
        (1, "rank"),
        (4, "rank"),
        (4, "softmax"),
    ]
    unknown = sequential.model_copy(update={"check_only": {"experiments": ["two"]}})
    with pytest.raises(rp.StudiesError, match=r"field 'check_only.experiments': 'two'"):
        rp.check_spec(studies, unknown, spec)
    readings = studies.by_name["readings_search"]
    stray = readings.model_copy(update={"check_only": {"gating": ["softmax"]}})
    with pytest.raises(rp.StudiesError, match=r"field 'check_only': it makes a cell"):
        rp.check_spec(studies, stray, load_spec(REPO / readings.sweep))
    text = STUDY_A.replace(
        "check_seeds = [0, 1]", 'check_seeds = [0, 1]\ncheck_only = { n_experts = ["4"] }'
    )
    with pytest.raises(rp.StudiesError, match=r"n_experts: '4' is not one of the axis' numbers"):
        parse(TOP + text)


def test_hand_paths_may_differ_by_the_rollouts_rounding_and_no_more():
    """A rerun's hand paths within PATH_TOLERANCE_M of the committed ones (the float32
    rollouts of a smaller batch round otherwise); further is a difference naming the
    row, and every other column stays bit for bit."""
    committed = pd.DataFrame(
        {
            "cell_id": ["c", "c"],
            "step": [1, 2],
            "start": [0, 0],
            "condition": ["right", "right"],
            "x": pd.array([0.1, 0.2], dtype="float32"),
            "y": pd.array([0.3, 0.4], dtype="float32"),
            "success": [True, False],
        }
    )
    columns = rp.TOLERANT_COLUMNS["trajectories"]
    near = committed.assign(x=committed["x"] + np.float32(2e-5))
    worst, aligned = rp._within_tolerance("trajectories", committed, near, columns, {"c"})
    assert worst["metres"] == pytest.approx(2e-5, rel=0.1)
    assert rp.first_difference("trajectories", committed, aligned, {"c"}) is None
    far = committed.assign(y=committed["y"] - np.float32(1.5 * rp.PATH_TOLERANCE_M))
    difference, _ = rp._within_tolerance("trajectories", committed, far, columns, {"c"})
    assert "column 'y'" in str(difference) and "step=1" in str(difference)
    other = near.assign(success=[True, True])  # within tolerance on x, not elsewhere
    _, aligned = rp._within_tolerance("trajectories", committed, other, columns, {"c"})
    assert "column 'success'" in str(rp.first_difference("trajectories", committed, aligned))


def _gates(values) -> np.ndarray:
    return np.asarray(values, np.float32)


def test_relative_gap_by_hand():
    gap = rp._gap(
        np.array([1.0, 0.0, 2e-4, np.nan, np.nan]),
        np.array([1.5, 0.0, 1e-4, np.nan, 1.0]),
        "relative",
    )
    assert gap.tolist() == [pytest.approx(1 / 3), 0.0, pytest.approx(0.5), 0.0, np.inf]
    assert rp._gap(np.array([0.1]), np.array([0.3]), "metres").tolist() == [pytest.approx(0.2)]


def test_test_gates_may_differ_by_their_rounding_relative_to_their_size_and_no_more():
    """The tests' reported gates (arrays per row) within GATE_RELATIVE_TOLERANCE of their
    size, element by element, as the gating ablation's softmax gates came (a gate of
    9.729797e-4 against 9.729793e-4: 4.8e-7 of it); further is a difference naming the row
    and column, even on a gate too small to move a sum, and a success that differs is
    still found bit for bit."""
    gates = [[0.9985036850, 0.0009729798, 0.0001998632, 0.0003234871], [0.25, 0.25, 0.25, 0.25]]
    committed = pd.DataFrame(
        {
            "cell_id": ["c", "c"],
            "window": [80, 80],
            "condition": ["left", "right"],
            "success": [0.625, 0.328125],
            "actor_gates": [_gates(g) for g in gates],
            "critic_gates": [_gates(g) for g in gates],
        }
    )
    columns = rp.TOLERANT_COLUMNS["eval"]
    tol = rp.GATE_RELATIVE_TOLERANCE
    measured = _gates([0.9985036850, 0.0009729793, 0.0001998632, 0.0003234868])
    near = committed.assign(actor_gates=[measured, _gates(gates[1])])
    worst, aligned = rp._within_tolerance("eval", committed, near, columns, {"c"})
    assert 1e-7 < worst["relative"] < tol
    assert rp.first_difference("eval", committed, aligned, {"c"}) is None
    assert "of their size" in rp._tolerated(worst)
    small = _gates(gates[1]).copy()
    small[2] *= 1 + 3 * tol  # 7.5e-6 absolute: far inside any absolute bound on gates
    far = committed.assign(critic_gates=[_gates(gates[0]), small])
    difference, _ = rp._within_tolerance("eval", committed, far, columns, {"c"})
    assert isinstance(difference, rp.Difference)
    assert "column 'critic_gates'" in str(difference) and "condition='right'" in str(difference)
    moved = near.assign(success=[0.625, 0.34375])
    _, aligned = rp._within_tolerance("eval", committed, moved, columns, {"c"})
    assert "column 'success'" in str(rp.first_difference("eval", committed, aligned, {"c"}))
    # a shorter gate array is not tolerated: it is a difference
    short = committed.assign(actor_gates=[_gates(gates[0][:3]), _gates(gates[1])])
    difference, _ = rp._within_tolerance("eval", committed, short, columns, {"c"})
    assert "column 'actor_gates'" in str(difference)


def test_a_timing_says_which_compilation_cache_it_started_from(tmp_path, monkeypatch):
    from mjx_reach.core._cache import cache_state

    monkeypatch.setenv("MJX_REACH_CACHE_DIR", "off")
    assert cache_state() == "off"
    monkeypatch.setenv("MJX_REACH_CACHE_DIR", str(tmp_path / "absent"))
    assert cache_state() == "empty"
    (tmp_path / "absent").mkdir()
    assert cache_state() == "empty"
    (tmp_path / "absent" / "jit_train-0123").write_bytes(b"x")
    assert cache_state() == "warm"
