"""`mjx-reach bench --suite`: a fresh clone's `make test` timed, install apart (issue 27).
The real suite is far too long for a test; here the clone is of a tiny repository whose
Makefile stands in for the package's, so every step of the timing runs for real."""

import json
import os
import subprocess
import sys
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


@pytest.mark.parametrize(
    "total, word", [(599.4, "within"), (600.4, "within"), (600.6, "over"), (601.0, "over")]
)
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


@pytest.mark.parametrize(
    "total, word", [(479.4, "met"), (480.4, "met"), (480.6, "not met"), (481.0, "not met")]
)
def test_the_bench_readme_says_whether_the_suite_meets_issue_27_s_target(tmp_path, total, word):
    from mjx_reach.analysis import docs_tables

    (tmp_path / "bench").mkdir()
    run = {"commit": "637eae3443742dc0ccccbae7d8180df7615c19c0", "total_s": total}
    record = {"date": "2026-12-24 03:13:02 UTC", "suite": run}
    (tmp_path / "bench" / "suite.json").write_text(json.dumps(record))
    text = docs_tables.suite_target(tmp_path / "results")
    assert "a cold `make test` of at most 8 min 0 s with the install: " in text
    assert f"{suite.minutes(total)} at `637eae3`, {word}, in the record of 2026-12-24" in text
    record["before"] = {"commit": "d3b3e9d" + "0" * 33, "total_s": 552.0}
    (tmp_path / "bench" / "suite.json").write_text(json.dumps(record))
    text = docs_tables.suite_target(tmp_path / "results")
    assert f"{word} (before, in the same run: 9 min 12 s at `d3b3e9d`, not met)" in text


# ------------------------------------------------------------------ where the time goes
def test_the_compile_log_by_hand(tmp_path):
    """Events fed by hand, two workers: a miss and a hit (the hit's event comes just
    before its duration), tracing, a test's seconds, a compile outside any test."""
    from mjx_reach.tools import compile_log

    with open(tmp_path / "compiles_gw0.jsonl", "w") as out:
        log = compile_log.CompileLog(out)
        log.on_duration(compile_log._COMPILE, 0.5, fun_name="jit(collect)")  # outside a test
        log.test_started("tests/test_a.py::test_one")
        log.on_duration(compile_log._TRACE[0], 1.5, fun_name="window")
        log.on_duration(compile_log._COMPILE, 12.0, fun_name="jit(window)")
        log.on_event(compile_log._CACHE_HIT)
        log.on_duration(compile_log._COMPILE, 0.1, fun_name="jit(init)")
        log.on_duration("/jax/some/other_event", 9.0)  # not counted
        log.test_finished(20.0)
    with open(tmp_path / "compiles_gw1.jsonl", "w") as out:
        log = compile_log.CompileLog(out)
        log.test_started("tests/test_b.py::test_two[x]")
        log.on_duration(compile_log._COMPILE, 3.0, fun_name="jit(step)")
        log.test_finished(4.0)
        log.test_started("tests/test_a.py::test_three")
        log.test_finished(1.0)
    rows = compile_log.summarise(tmp_path)
    assert rows == [
        {"file": "tests/test_a.py", "tests_s": 21.0, "compiled": 1, "compile_s": 12.0,
         "cache_hits": 1, "trace_s": 1.5},
        {"file": "tests/test_b.py", "tests_s": 4.0, "compiled": 1, "compile_s": 3.0,
         "cache_hits": 0, "trace_s": 0.0},
        {"file": "<outside a test>", "tests_s": 0.0, "compiled": 1, "compile_s": 0.5,
         "cache_hits": 0, "trace_s": 0.0},
    ]  # fmt: skip
    table = compile_log.format_files(rows, top=2).splitlines()
    assert len(table) == 3 and table[1].endswith("tests/test_a.py")
    assert compile_log.summarise(tmp_path / "absent") == []  # a commit without the log


def test_the_compile_log_sees_jax_compile_and_its_cache(tmp_path):
    """In a fresh process with the log on, a program never compiled before is a miss;
    the same program in a second process, from the persistent cache, a hit."""
    from mjx_reach.tools import compile_log

    script = (
        "import jax, jax.numpy as jnp, numpy as np\n"
        "from mjx_reach.core._cache import enable_compilation_cache\n"
        "from mjx_reach.tools import compile_log\n"
        "enable_compilation_cache()\n"
        "log = compile_log.start_from_environment()\n"
        "log.test_started('tests/test_x.py::test_x')\n"
        "x = np.arange(7.0, dtype=np.float32)\n"
        "jax.jit(lambda x: jnp.sin(x) * 1.2345678)(x).block_until_ready()\n"
        "log.test_finished(1.0)\n"
    )
    env = {
        **{k: v for k, v in os.environ.items() if k != "PYTEST_XDIST_WORKER"},  # "main"
        compile_log.ENV: str(tmp_path / "log"),
        "MJX_REACH_CACHE_DIR": str(tmp_path / "cache"),
        "JAX_PLATFORMS": "cpu",
    }
    for _ in range(2):
        subprocess.run([sys.executable, "-c", script], env=env, check=True)
    (row,) = [r for r in compile_log.summarise(tmp_path / "log") if r["file"] != "<outside a test>"]
    assert row["file"] == "tests/test_x.py" and row["tests_s"] == 2.0
    assert row["compiled"] == 1 and row["cache_hits"] == 1
    lines = (tmp_path / "log" / "compiles_main.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    (miss,) = [r for r in records if r["kind"] == "compiled"]
    assert miss["program"] == "jit(<lambda>)" and miss["seconds"] > 0
    assert {r["kind"] for r in records} == {"compiled", "cache_hit", "traced", "test"}


def test_the_record_names_where_the_suite_spent_its_time():
    rows = [
        {"file": "tests/test_a.py", "tests_s": 21.0, "compiled": 1, "compile_s": 12.0,
         "cache_hits": 1, "trace_s": 1.5},
    ]  # fmt: skip
    timed = {"commit": "abcdef0123", "target": "make test", "install_s": 60.0,
             "tests_s": 400.0, "total_s": 460.0, "pytest_s": 399.0, "counts": {"passed": 3},
             "cache_entries_written": 7}  # fmt: skip
    result = {"date": "d", "suite": {**timed, "files": rows}, "before": {**timed, "files": []}}
    text = suite.format_suite(result)
    assert "Where abcdef0's suite spent its time" in text and text.endswith("tests/test_a.py")
    result["suite"]["files"] = []  # a commit without the log: the line alone
    assert "\n" not in suite.format_suite(result)


def test_the_docs_table_of_the_suite_s_files_by_hand(tmp_path):
    from mjx_reach.analysis.docs_tables import suite_files

    rows = [
        {"file": f"tests/test_{c}.py", "tests_s": t, "compiled": n, "compile_s": s,
         "cache_hits": h, "trace_s": 1.25}
        for c, t, n, s, h in (
            ("a", 300.4, 7, 98.6, 2), ("b", 20.0, 3, 1.5, 0), ("c", 10.0, 1, 0.5, 4)
        )
    ]  # fmt: skip
    (tmp_path / "bench").mkdir()
    record = {"suite": {"files": rows}}
    (tmp_path / "bench" / "suite.json").write_text(json.dumps(record))
    table = suite_files(tmp_path / "results", top=1)
    assert table.iloc[0].tolist() == ["test_a.py", "300", "7", "99", "2", "1"]
    # the rest summed: 30 s of tests, 4 programs compiled in 2 s, 4 from the cache
    assert table.iloc[1].tolist() == ["the other 2 files", "30", "4", "2", "4", "2"]
    (tmp_path / "bench" / "suite.json").write_text(json.dumps({"suite": {}}))
    with pytest.raises(ValueError, match="no files: rerun mjx-reach bench --suite"):
        suite_files(tmp_path / "results")
