"""`mjx-reach bench --suite`: a fresh clone's `make test` timed, install apart (issue 27).
The real suite is far too long for a test; here the clone is of a tiny repository whose
Makefile stands in for the package's, so every step of the timing runs for real."""

import json
import subprocess
from pathlib import Path

import pytest

from mjx_reach.cli import USER_ERROR
from mjx_reach.cli import main as cli_main
from mjx_reach.tools import suite


def test_pytest_s_summary_line_by_hand():
    output = "....\n=== 471 passed, 1 skipped, 1 warning in 850.29s (0:14:10) ===\n"
    counts, seconds = suite.pytest_counts(output)
    assert counts == {"passed": 471, "skipped": 1, "warning": 1} and seconds == 850.29
    # -q's bare line, and the last of several summaries wins
    counts, seconds = suite.pytest_counts(
        "2 failed, 3 passed in 1.5s\n4 passed, 2 warnings in 9.0s"
    )
    assert counts == {"passed": 4, "warning": 2} and seconds == 9.0
    with pytest.raises(suite.SuiteError, match="no pytest summary line"):
        suite.pytest_counts("collected 0 items")


def test_minutes_by_hand():
    assert suite.minutes(850.29) == "14 min 10 s"
    assert suite.minutes(59.6) == "1 min 0 s"
    assert suite.minutes(42.0) == "42 s"


def _repository(tmp_path: Path, test_recipe: str) -> Path:
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "Makefile").write_text(
        ".venv/.installed:\n\tmkdir -p .venv && touch .venv/.installed\n"
        f"test: .venv/.installed\n\t{test_recipe}\n"
    )
    for command in (
        ["git", "init", "--quiet"],
        ["git", "add", "Makefile"],
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "--quiet", "-m", "m"],
    ):
        subprocess.run(command, cwd=repo, check=True)
    return repo


def test_a_fresh_clone_is_installed_then_tested_with_an_empty_cache(tmp_path):
    # the stand-in suite writes one file into the cache it is given and prints a summary
    recipe = 'touch "$$MJX_REACH_CACHE_DIR/program" && echo "3 passed, 1 skipped in 0.10s"'
    repo = _repository(tmp_path, recipe)
    (repo / "uncommitted").write_text("not in HEAD")  # the clone is of HEAD only
    result = suite.time_fresh_clone(repo)
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert result["commit"] == head and result["target"] == "make test"
    assert result["counts"] == {"passed": 3, "skipped": 1} and result["pytest_s"] == 0.1
    assert result["cache_entries_written"] == 1
    assert result["install_s"] > 0 and result["tests_s"] > 0
    assert result["total_s"] == result["install_s"] + result["tests_s"]
    assert not (repo / ".venv").exists()  # the scratch clone, not the repository, was set up


def test_a_failing_suite_is_named_with_its_last_lines(tmp_path):
    repo = _repository(tmp_path, 'echo "1 failed, 2 passed in 0.10s" && false')
    with pytest.raises(suite.SuiteError, match=r"^suite \(make test\) exited 2: .*1 failed"):
        suite.time_fresh_clone(repo)


def test_bench_suite_writes_its_record_and_fails_in_one_line(tmp_path, capsys, monkeypatch):
    repo = _repository(tmp_path, 'echo "5 passed in 0.20s"')
    monkeypatch.chdir(repo)
    out = tmp_path / "out"
    assert cli_main(["bench", "--suite", "--out", str(out)]) == 0
    record = json.loads((out / "suite.json").read_text())
    assert record["suite"]["counts"] == {"passed": 5} and record["machine"]["cpu_count"] >= 1
    assert (out / "suite.txt").read_text().strip() == suite.format_suite(record)
    assert "make test on a fresh clone of" in capsys.readouterr().out
    (repo / "Makefile").write_text("test:\n\tfalse\n")
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "--quiet", "-am", "b"],
        cwd=repo,
        check=True,
    )
    before = (out / "suite.json").read_bytes()
    assert cli_main(["bench", "--suite", "--out", str(out)]) == USER_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith("mjx-reach: error: bench --suite: install") and "\n" not in err
    assert (out / "suite.json").read_bytes() == before  # nothing written is lost


def _commit(repo: Path, message: str) -> str:
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "--quiet", "-am", message],
        cwd=repo,
        check=True,
    )
    return subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
    ).stdout.strip()


def test_before_times_the_other_commit_first_in_the_same_run(tmp_path, capsys, monkeypatch):
    """--before REF: REF's suite is timed on its own fresh clone, then HEAD's; both in the
    record and its line; an unknown REF is refused in one line, writing nothing."""
    repo = _repository(tmp_path, 'echo "7 passed in 0.30s"')
    first = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
    ).stdout.strip()
    (repo / "Makefile").write_text((repo / "Makefile").read_text().replace("7 passed", "5 passed"))
    head = _commit(repo, "fewer tests")
    monkeypatch.chdir(repo)
    out = tmp_path / "out"
    assert cli_main(["bench", "--suite", "--before", "HEAD~1", "--out", str(out)]) == 0
    record = json.loads((out / "suite.json").read_text())
    assert record["before"]["commit"] == first and record["before"]["counts"] == {"passed": 7}
    assert record["suite"]["commit"] == head and record["suite"]["counts"] == {"passed": 5}
    line = suite.format_suite(record)
    assert f"; before, {first[:7]}: " in line and "7 passed" in line
    assert (out / "suite.txt").read_text().strip() == line
    capsys.readouterr()
    before = (out / "suite.json").read_bytes()
    assert cli_main(["bench", "--suite", "--before", "nowhere", "--out", str(out)]) == USER_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith("mjx-reach: error: bench --suite: checkout") and "\n" not in err
    assert (out / "suite.json").read_bytes() == before
    assert cli_main(["bench", "--before", "HEAD~1"]) == USER_ERROR
    assert "only with --suite" in capsys.readouterr().err


@pytest.mark.parametrize("total, word", [(599.4, "within"), (600.0, "within"), (601.0, "over")])
def test_readme_s_sentence_says_whether_the_suite_keeps_the_bound(tmp_path, total, word):
    from mjx_reach.analysis import docs_tables

    (tmp_path / "bench").mkdir()
    record = {
        "date": "2026-12-20 04:44:19 UTC",
        "machine": {"cpu_count": 2},
        "suite": {
            "commit": "637eae3443742dc0ccccbae7d8180df7615c19c0",
            "target": "make test",
            "install_s": 60.0,
            "tests_s": total - 60.0,
            "total_s": total,
            "counts": {"passed": 477, "skipped": 1},
        },
    }
    (tmp_path / "bench" / "suite.json").write_text(json.dumps(record))
    text = docs_tables.suite_readme(tmp_path / "results")
    assert f"**{suite.minutes(total)}**, {word} the project's bound of 10 min 0 s" in text
    assert "the tests " + suite.minutes(total - 60.0) in text and "`637eae3`" in text
    assert "In the same run" not in text
    record["before"] = {**record["suite"], "commit": "d3b3e9d" + "0" * 33, "total_s": 713.0}
    (tmp_path / "bench" / "suite.json").write_text(json.dumps(record))
    text = docs_tables.suite_readme(tmp_path / "results")
    assert "In the same run, just before, the suite of `d3b3e9d` took 11 min 53 s" in text
