"""How long ``make test`` takes on a fresh clone with an empty JAX cache (issue 27's suite
target; the brief's bound of 10 minutes): ``mjx-reach bench --suite``.

The clone is of the repository's committed ``HEAD`` (what CI clones), into a scratch
directory; its ``.venv`` is made and the package installed by the Makefile's own rule
(timed apart: the install), then ``make test`` runs the suite with ``MJX_REACH_CACHE_DIR``
set to an empty directory, so every program is compiled anew. The record
(``suite.json``) is what README's sentence on the suite's time is written from
(:func:`mjx_reach.analysis.docs_tables.suite_readme`)."""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from mjx_reach.tools import compile_log

BOUND_S = 600.0
"""The project's bound on a fresh clone's ``make test`` with an empty JAX cache, install
included: 10 minutes on this 2-core machine (issue 27 asks for 8)."""

TARGET_S = 480.0
"""Issue 27's target for the same run: at most 8 minutes, install included."""

INSTALL_TARGET = ".venv/.installed"
"""The Makefile's stamp of a finished install (``$(STAMP)``): making it makes ``.venv``."""

_SUMMARY = re.compile(r"^=*\s*((?:\d+ \w+(?:, )?)+) in ([\d.]+)s", re.MULTILINE)


class SuiteError(RuntimeError):
    """The clone, the install or the suite failed: the message names the step."""


def pytest_counts(output: str) -> tuple[dict[str, int], float]:
    """The last pytest summary line of ``output`` as counts by outcome and the seconds it
    gives: ``"471 passed, 1 skipped, 1 warning in 850.29s"`` ->
    ``({"passed": 471, "skipped": 1, "warning": 1}, 850.29)``."""
    found = _SUMMARY.findall(output)
    if not found:
        raise SuiteError("no pytest summary line in the suite's output")
    counts_text, seconds = found[-1]
    counts = {}
    for part in counts_text.split(", "):
        n, outcome = part.split(" ", 1)
        counts[outcome.rstrip("s") if outcome in ("warnings", "errors") else outcome] = int(n)
    return counts, float(seconds)


def _run(step: str, command: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    output = done.stdout + done.stderr
    if done.returncode != 0:
        tail = " | ".join(output.strip().splitlines()[-3:])
        raise SuiteError(f"{step} ({' '.join(command)}) exited {done.returncode}: {tail}")
    return wall, output


def time_fresh_clone(
    repository: Path | str = ".", target: str = "test", ref: str = "HEAD"
) -> dict[str, Any]:
    """Clone ``repository``, check out ``ref`` (its ``HEAD`` by default), install it and
    run ``make TARGET`` there with an empty JAX cache; returns the commit, the install's
    and the suite's wall seconds and the suite's counts. Raises :class:`SuiteError`
    naming the step that failed."""
    repository = Path(repository).resolve()
    with tempfile.TemporaryDirectory(prefix="mjx-reach-suite-") as scratch:
        clone, cache = Path(scratch) / "clone", Path(scratch) / "jax-cache"
        cache.mkdir()
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "VIRTUAL"))}
        env["MJX_REACH_CACHE_DIR"] = str(cache)
        log = Path(scratch) / "compile-log"
        env[compile_log.ENV] = str(log)  # tests/conftest.py logs where the time goes
        _run(
            "clone",
            ["git", "clone", "--quiet", "--no-hardlinks", str(repository), str(clone)],
            repository,
            env,
        )
        if ref != "HEAD":
            _run("checkout", ["git", "checkout", "--quiet", ref], clone, env)
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=clone, capture_output=True, text=True, check=True
        ).stdout.strip()
        install_s, _ = _run("install", ["make", INSTALL_TARGET], clone, env)
        tests_s, output = _run("suite", ["make", target], clone, env)
        counts, pytest_s = pytest_counts(output)
        compiled = sum(1 for _ in cache.rglob("*") if _.is_file())
        files = compile_log.summarise(log)  # none from a commit without the log
    return {
        "commit": commit,
        "target": f"make {target}",
        "install_s": install_s,
        "tests_s": tests_s,
        "total_s": install_s + tests_s,
        "pytest_s": pytest_s,
        "counts": counts,
        "cache_entries_written": compiled,
        "files": files,
    }


def counts_text(counts: dict[str, int]) -> str:
    """``{"passed": 477, "skipped": 1}`` -> ``"477 passed, 1 skipped"``."""
    return ", ".join(f"{n} {outcome}" for outcome, n in counts.items())


def _timed_text(s: dict[str, Any]) -> str:
    return (
        f"{minutes(s['total_s'])} (install {minutes(s['install_s'])}, tests "
        f"{minutes(s['tests_s'])}: {counts_text(s['counts'])}; "
        f"{s['cache_entries_written']} files written to the cache)"
    )


def format_suite(result: dict[str, Any]) -> str:
    """The record's line; with ``before`` (``bench --suite --before REF``), that commit's
    suite, timed first in the same run."""
    s = result["suite"]
    line = (
        f"mjx-reach bench --suite, {result['date']}: {s['target']} on a fresh clone of "
        f"{s['commit'][:7]} with an empty JAX cache: {_timed_text(s)}"
    )
    if "before" in result:
        line += f"; before, {result['before']['commit'][:7]}: {_timed_text(result['before'])}"
    if s.get("files"):
        line += (
            f"\n\nWhere {s['commit'][:7]}'s suite spent its time, by test file (its tests' "
            "seconds summed over the workers):\n" + compile_log.format_files(s["files"])
        )
    return line


def minutes(seconds: float) -> str:
    """``850.3`` -> ``"14 min 10 s"``; under a minute, ``"42 s"``."""
    whole = int(round(seconds))
    return f"{whole // 60} min {whole % 60} s" if whole >= 60 else f"{whole} s"
