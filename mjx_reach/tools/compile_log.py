"""Where a test suite's time goes, file by file: the programs JAX traces and compiles while
each test runs (issue 27: a cold ``make test`` is mostly compiling).

``tests/conftest.py`` turns the log on in every pytest process (each xdist worker writes
its own file) when :data:`ENV` names a directory; ``mjx-reach bench --suite`` sets it for
the suite it times and puts :func:`summarise`'s rows in its record. JAX reports each
compile through :mod:`jax.monitoring`: a backend compile's seconds, and whether the
persistent compilation cache served it (a hit costs only the reading) or XLA compiled it
(a miss); tracing and lowering to MLIR are reported apart, and every process pays them
for every program it runs, cache or not."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, TextIO

ENV = "MJX_REACH_COMPILE_LOG"
"""The environment variable naming the directory the log is written to."""

_COMPILE = "/jax/core/compile/backend_compile_duration"
_TRACE = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
)
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_OUTSIDE = "<outside a test>"


class CompileLog:
    """One process's log: JSON lines ``{"test", "kind", "seconds", "program"}``, ``kind``
    one of ``compiled`` (a miss), ``cache_hit``, ``traced`` or ``test`` (the test's own
    wall seconds, set-up and tear-down included)."""

    def __init__(self, out: TextIO):
        self._out = out
        self._test = _OUTSIDE
        self._hit = False

    def test_started(self, nodeid: str) -> None:
        self._test = nodeid

    def test_finished(self, seconds: float) -> None:
        """The running test took ``seconds``; what follows is outside a test."""
        self._write("test", seconds, "")
        self._test = _OUTSIDE

    def on_event(self, event: str, **_: Any) -> None:
        if event == _CACHE_HIT:  # comes just before the compile's duration
            self._hit = True

    def on_duration(self, event: str, seconds: float, **kwargs: Any) -> None:
        program = str(kwargs.get("fun_name", ""))
        if event == _COMPILE:
            self._write("cache_hit" if self._hit else "compiled", seconds, program)
            self._hit = False
        elif event in _TRACE:
            self._write("traced", seconds, program)

    def _write(self, kind: str, seconds: float, program: str) -> None:
        line = {"test": self._test, "kind": kind, "seconds": round(seconds, 4), "program": program}
        self._out.write(json.dumps(line) + "\n")
        self._out.flush()


def start(directory: str | Path, worker: str) -> CompileLog:
    """Log this process's compiles to ``directory/compiles_WORKER.jsonl`` (appended)."""
    import jax.monitoring

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    log = CompileLog(open(directory / f"compiles_{worker}.jsonl", "a"))  # noqa: SIM115
    jax.monitoring.register_event_listener(log.on_event)
    jax.monitoring.register_event_duration_secs_listener(log.on_duration)
    return log


def start_from_environment() -> CompileLog | None:
    """:func:`start` where :data:`ENV` is set (the worker named by pytest-xdist)."""
    directory = os.environ.get(ENV)
    if not directory:
        return None
    return start(directory, os.environ.get("PYTEST_XDIST_WORKER", "main"))


def summarise(directory: str | Path) -> list[dict[str, Any]]:
    """Per test file, the most time first: ``file``, ``tests_s`` (its tests' wall seconds,
    summed over the workers), ``compiled`` and ``compile_s`` (programs XLA compiled, and
    the seconds it took), ``cache_hits`` (programs the persistent cache served) and
    ``trace_s`` (tracing and lowering). Compiles outside any test (collection) are the
    row ``<outside a test>``."""
    rows: dict[str, dict[str, Any]] = defaultdict(
        lambda: {"tests_s": 0.0, "compiled": 0, "compile_s": 0.0, "cache_hits": 0, "trace_s": 0.0}
    )
    for path in sorted(Path(directory).glob("compiles_*.jsonl")):
        for line in path.read_text().splitlines():
            record = json.loads(line)
            row = rows[record["test"].split("::")[0]]
            kind, seconds = record["kind"], record["seconds"]
            if kind == "test":
                row["tests_s"] += seconds
            elif kind == "compiled":
                row["compiled"] += 1
                row["compile_s"] += seconds
            elif kind == "cache_hit":
                row["cache_hits"] += 1
            elif kind == "traced":
                row["trace_s"] += seconds
    out = [
        {"file": name, **{k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()}}
        for name, row in rows.items()
    ]
    return sorted(out, key=lambda r: (-r["tests_s"], -r["compile_s"], r["file"]))


def format_files(rows: list[dict[str, Any]], top: int = 12) -> str:
    """The ``top`` rows as a plain-text table (``bench --suite``'s printout)."""
    lines = [f"{'tests s':>8} {'compiled':>8} {'compile s':>9} {'hits':>5} {'trace s':>7}  file"]
    for r in rows[:top]:
        lines.append(
            f"{r['tests_s']:8.1f} {r['compiled']:8d} {r['compile_s']:9.1f} "
            f"{r['cache_hits']:5d} {r['trace_s']:7.1f}  {r['file']}"
        )
    return "\n".join(lines)
