"""One command reproduces every committed study (issue 30).

``sweeps/studies.toml`` lists the studies whose reports live under ``docs/results/``: for
each, its sweep file, results directory, report directory, the studies it must follow
(``after``: a stage that starts from another's saved agents, a comparison of two), its
comparisons and other analysis commands, and two seeds for the reproduce-check::

    python -m mjx_reach.reproduce plan                  # the steps and the expected time
    python -m mjx_reach.reproduce run [--only NAME ...] [--allow-dirty] [--force-reports]
    python -m mjx_reach.reproduce check [--only NAME ...] [--skip-missing]

``run`` runs every study in dependency order (sweep, the export of its per-seed rows,
report, comparisons, commands, then the docs tables), resuming what an earlier run left:
a complete results directory is skipped (its rows and report rewritten only where
missing, or with ``--force-reports``), a partial one resumed. It refuses a working tree
with uncommitted changes (the results would come from code no commit holds) unless
``--allow-dirty``, and records in
``docs/results/REPRODUCTION.json`` what ran, where, at which commit and how long.

``check`` is the cheap test that the committed numbers still come out of the code: every
study's ``check_seeds`` (two seeds, every other axis of its sweep) rerun into a scratch
directory and compared, bit for bit, with the committed per-seed rows of those seeds
(its ``rows`` directory, ``docs/results/REPORT/data/NAME/*.parquet`` by default), but for
the hand paths, which come within :data:`PATH_TOLERANCE_M`, and the tests' reported gates,
within :data:`GATE_RELATIVE_TOLERANCE` of their size (smaller batches, other rounding of
the final tests' float32 arithmetic; measured and printed).

The sweeps run in this process, through the API ``mjx-reach sweep`` uses
(:class:`mjx_reach.sweep.SweepRun` inside :func:`mjx_reach.core.interrupt.stop_on_signals`),
not as subprocesses: Ctrl-C or SIGTERM then stops the sweep at its next safe point with a
checkpoint, exactly as ``mjx-reach sweep`` does, and this module, which sees the
:class:`~mjx_reach.core.interrupt.Interrupted`, prints the one command that resumes it
and records the stop; a failing sweep's error arrives as its one-line exception rather
than as a subprocess's stderr to parse; and one process compiles each program shape once
for every study that shares it. The analysis commands of ``commands`` (a study's own
``mjx-reach world-search``, ``python -m ...``) run as subprocesses: they are whole command
lines by design, and nothing of theirs needs resuming.

Paths in the studies file are relative to the repository root (``root``): the sweep files'
``init_from`` are relative to it too, so both run with it as the working directory.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import heapq
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Collection, Sequence
from graphlib import CycleError, TopologicalSorter
from importlib import metadata
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Annotated, Any, Literal, TextIO

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictInt,
    ValidationError,
    field_validator,
)

if TYPE_CHECKING:
    import pandas as pd

    from mjx_reach.sweep.spec import SweepSpec

STUDIES_FILE = "sweeps/studies.toml"
RECORD = "REPRODUCTION.json"
USER_ERROR = 2
FAILED = 1
PROG = "python -m mjx_reach.reproduce"
COMMAND_PROGRAMS = ("mjx-reach", "python")
"""What a ``commands`` entry may run: the package's command line or this Python."""
CHECK_SCRATCH = "results/_check"
"""Where ``check`` reruns the check seeds (under ``results/``, which git ignores)."""
PATH_TOLERANCE_M = 1e-4
"""How far (metres) the check lets a rerun's hand paths (``trajectories.x``, ``.y``) lie
from the committed ones. The check reruns two seeds in batches smaller than the sweep's,
and XLA's CPU code for the final tests' float32 rollouts differs with the batch size by a
rounding that grows along a trial: in the paper study's check at 0.2.0, 1.5e-5 m at most,
in the two trials that run to the time-out (80 steps); 1e-6 m or less in the rest (stop
35 had seen 2.1e-6 m with the rows of an earlier run). A tenth of a millimetre against a
handle 4 cm from its neighbour: the touches, successes and times, which decide every
result, are still compared bit for bit."""
GATE_RELATIVE_TOLERANCE = 1e-5
"""How far, relative to the larger of the two, the check lets a test's reported gates
(``eval`` and ``generalisation``: ``actor_gates``, ``critic_gates``) lie from the committed
ones. They are one noise-free forward pass at each condition's first test start, and a
smaller batch rounds its gate logits otherwise; under softmax gating a gate moves then
by about its own size times the logits' shift, so the tolerance is relative: 2.0e-6 at
most in the gating ablation's check at 0.2.0 (31 float32 steps of a gate of 3e-4, one of
a gate near 1), with the training itself bit for bit (every success, time and top expert
equal at every test, and the gates no further apart at the last test than at the first).
Rank gating's gates, set by the experts' ranks alone, come equal to the bit."""
TOLERANT_COLUMNS: dict[str, dict[str, str]] = {
    "trajectories": {"x": "metres", "y": "metres"},
    "eval": {"actor_gates": "relative", "critic_gates": "relative"},
    "generalisation": {"actor_gates": "relative", "critic_gates": "relative"},
}
"""The columns the check compares within a tolerance, by table, and the tolerance's unit:
``metres`` within :data:`PATH_TOLERANCE_M`, ``relative`` within
:data:`GATE_RELATIVE_TOLERANCE` of the larger value, element by element; every other
column bit for bit."""
TOLERANCES: dict[str, tuple[float, str, str]] = {
    "metres": (PATH_TOLERANCE_M, "hand paths", "m"),
    "relative": (GATE_RELATIVE_TOLERANCE, "test gates", "of their size"),
}
"""Each unit of :data:`TOLERANT_COLUMNS`: its bound, what it tolerates and the unit's
words, which the check prints."""


def _within_words(unit: str, gap: float, digits: str = ".2g") -> str:
    """``hand paths within 1.5e-05 m``, ``test gates equal``: a tolerated gap in words."""
    _, what, words = TOLERANCES[unit]
    return f"{what} within {gap:{digits}} {words}" if gap else f"{what} equal"


TOLERANCE_TEXT = ", ".join(_within_words(u, b, "g") for u, (b, _, _) in TOLERANCES.items())
"""The tolerances in words, as the check prints them."""
FROM_ROWS = "from committed rows"
"""A study's state when an earlier sitting (another machine, whose ``results/`` is gone)
ran its sweep and committed its rows: nothing is run, its reports are written from them."""
VOLATILE_COLUMNS = (
    "batch_id",
    "code_commit",
    "code_dirty",
    "code_digest",
    "checkpoint_code",
)
"""Columns that name how a row was computed, not what: the batch (a rerun of two seeds
batches them differently) and the code that ran (a check at a later commit); left out of
the bitwise comparison."""
ROW_KEYS = (
    "cell_id",
    "window",
    "step",
    "start",
    "condition",
    "metric",
    "network",
    "removed_actor_expert",
    "removed_critic_expert",
    "angle",
)
"""The columns that name a row of the per-seed tables (the order rows are sorted in)."""


class StudiesError(ValueError):
    """A studies file, or a request of it, that cannot be run: one line naming the file
    and the field (or the study)."""


# ==================================================================== the studies file
def _relative(value: str) -> str:
    """A path inside the repository, written the same on every machine."""
    path = PurePosixPath(value)
    if not value or path.is_absolute() or ".." in path.parts:
        raise ValueError("a path relative to the repository root, without '..'")
    return str(path)


RelPath = Annotated[str, AfterValidator(_relative)]
Name = Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.-]+$")]


class Compare(BaseModel):
    """``mjx-reach compare`` of two studies' results (each the study itself or one it
    follows), written to ``out``."""

    model_config = ConfigDict(extra="forbid")
    a: Name
    b: Name
    out: RelPath
    label_a: str = "A"
    label_b: str = "B"


class Command(BaseModel):
    """An analysis command a study's report needs beyond ``mjx-reach report`` (the world
    search's report, a same-runs table): its command line and the file it writes, whose
    absence makes a resumed run rerun it."""

    model_config = ConfigDict(extra="forbid")
    argv: Annotated[list[str], Field(min_length=1)]
    creates: RelPath
    agents: list[RelPath] = []
    """Results directories whose saved agents it reads (the same-runs table, the world
    search's mechanism): passed as they are, not as their rows; where one is gone (its
    rows reused from an earlier sitting), the committed output, written by the sitting
    that had the agents, is kept."""

    @field_validator("argv")
    @classmethod
    def _program(cls, argv: list[str]) -> list[str]:
        if argv[0] not in COMMAND_PROGRAMS:
            raise ValueError(f"runs {argv[0]!r}; a command runs one of {COMMAND_PROGRAMS}")
        return argv


class Study(BaseModel):
    """One committed study: a sweep, its results and what is written from them."""

    model_config = ConfigDict(extra="forbid")
    name: Name
    sweep: RelPath
    results: RelPath
    report: RelPath | None = None
    """``mjx-reach report RESULTS --out REPORT``; none for a stage whose report is
    another study's (``accommodation_first``'s is ``accommodation``'s)."""
    no_agents: bool = False
    """The report without the sections that re-run saved agents (``--no-agents``)."""
    rows: RelPath | None = None
    """Where this study's committed per-seed rows go (``mjx-reach export`` of its results:
    manifest, cells, every test, the curves of ``curves``), a results directory that
    ``mjx-reach report`` reads; default ``REPORT/data/NAME``. A stage without a report of
    its own commits them beside the report that reads it."""
    curves: list[Annotated[str, Field(min_length=1)]] = []
    """Curve metrics (prefixes) to commit with the rows; none by default. The numbers the
    reports read off the curves are committed instead, per cell
    (:mod:`mjx_reach.analysis.curve_numbers`): no curves beyond what some number needs."""
    after: list[Name] = []
    compare: list[Compare] = []
    commands: list[Command] = []
    check_seeds: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=1, max_length=2)]
    """The seeds the reproduce-check reruns: two (one where the sweep has only one)."""
    check_only: dict[
        Literal["variants", "models", "sequences", "experiments", "n_experts", "gating"],
        Annotated[list[Annotated[str, Field(min_length=1)] | StrictInt], Field(min_length=1)],
    ] = {}
    """For a study whose seeds are many cells each, the entries of its axes the check
    keeps (``{ experiments = ["two"], n_experts = [4] }``; experiments by their labels:
    ``"two"``, ``"h_a+h_b"``, a sequence's name), so that the whole check stays within its
    time; every other axis whole. The cells kept must be cells of the sweep (a gating
    kind kept without the sweep's first one moves its one-expert cells, which run under
    the first). A study started from another's agents keeps only cells whose source the
    other's check ran."""

    @field_validator("compare", mode="before")
    @classmethod
    def _one_or_many(cls, value):
        return [value] if isinstance(value, dict) else value

    @field_validator("check_seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError("seeds are repeated")
        return seeds

    @field_validator("check_only")
    @classmethod
    def _typed(cls, axes: dict[str, list]) -> dict[str, list]:
        for axis, entries in axes.items():
            wanted = int if axis == "n_experts" else str
            wrong = [e for e in entries if not isinstance(e, wanted)]
            if wrong:
                kind = "numbers of experts" if wanted is int else "names"
                raise ValueError(f"{axis}: {wrong[0]!r} is not one of the axis' {kind}")
        return axes

    @property
    def rows_dir(self) -> str | None:
        if self.rows is not None:
            return self.rows
        return None if self.report is None else str(PurePosixPath(self.report, "data", self.name))


class Studies(BaseModel):
    """The contents of ``sweeps/studies.toml``."""

    model_config = ConfigDict(extra="forbid")
    docs: RelPath = "docs/results"
    """The docs directory: its README's generated tables, and ``REPRODUCTION.json``."""
    bench: RelPath = "docs/bench/bench.json"
    """The benchmark whose measured throughput gives the expected times."""
    docs_tables: bool = True
    """Regenerate the docs tables (``python -m mjx_reach.analysis.docs_tables``) at the end."""
    study: Annotated[list[Study], Field(min_length=1)]
    _source: str = PrivateAttr("<studies>")
    _order: list[str] = PrivateAttr(default_factory=list)

    @property
    def source(self) -> str:
        return self._source

    @property
    def by_name(self) -> dict[str, Study]:
        return {s.name: s for s in self.study}

    @property
    def order(self) -> list[str]:
        """Every study, each after those it follows; otherwise in the file's order."""
        return list(self._order)

    def ancestors(self, name: str) -> set[str]:
        """The studies ``name`` follows, directly or through others."""
        by_name, seen, todo = self.by_name, set(), list(self.by_name[name].after)
        while todo:
            dep = todo.pop()
            if dep not in seen:
                seen.add(dep)
                todo.extend(by_name[dep].after)
        return seen


def load_studies(path: str | Path = STUDIES_FILE) -> Studies:
    """Read and check a studies file; :class:`StudiesError` in one line naming the file
    and the field. Sweep files are not read here: a missing one is an error of the study
    that needs it, when it runs."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise StudiesError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise StudiesError(f"{path}: not valid TOML: {err}") from None
    return parse_studies(raw, str(path))


def parse_studies(raw: dict, source: str = "<studies>") -> Studies:
    """Validate a studies table (``load_studies`` without the file)."""
    try:
        studies = Studies.model_validate(raw)
    except ValidationError as err:
        first = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")[0]
        message = {"extra_forbidden": "unknown field", "missing": "required field is missing"}
        text = message.get(first["type"], first["msg"].removeprefix("Value error, "))
        extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
        raise StudiesError(f"{source}: {_where(raw, first['loc'])}: {text}{extra}") from None
    studies._source = source
    _check_names(studies)
    studies._order = _topological(studies)
    return studies


def _where(raw: dict, loc: Sequence) -> str:
    """``study 'paper': field 'after.0'`` for an error inside a study's table (named when
    the table has a name), ``field 'docs'`` elsewhere."""
    parts = [str(p) for p in loc]
    if len(loc) >= 2 and loc[0] == "study" and isinstance(loc[1], int):
        tables = raw.get("study")
        entry = tables[loc[1]] if isinstance(tables, list) and loc[1] < len(tables) else {}
        name = entry.get("name") if isinstance(entry, dict) else None
        who = f"study {name!r}" if isinstance(name, str) else f"study #{loc[1] + 1}"
        rest = ".".join(parts[2:])
        return f"{who}: field '{rest}'" if rest else who
    return f"field '{'.'.join(parts) or '(top level)'}'"


def _check_names(studies: Studies) -> None:
    """Unique names and results directories; outputs where they belong; every name in
    ``after`` and ``compare`` a study (a comparison's sides: the study or one it follows)."""
    source, seen, results = studies.source, set(), {}
    docs = PurePosixPath(studies.docs)
    for s in studies.study:
        if s.name in seen:
            raise StudiesError(f"{source}: study {s.name!r}: field 'name': listed twice")
        seen.add(s.name)
        if s.results in results:
            raise StudiesError(
                f"{source}: study {s.name!r}: field 'results': {s.results} is also "
                f"study {results[s.results]!r}'s"
            )
        results[s.results] = s.name
        if PurePosixPath(s.results).parts[0] != "results":
            raise StudiesError(f"{source}: study {s.name!r}: field 'results': not under results/")
        outputs = {"report": s.report, "rows": s.rows}
        outputs.update({f"compare.{i}.out": c.out for i, c in enumerate(s.compare)})
        for field, value in outputs.items():
            if value is not None and not PurePosixPath(value).is_relative_to(docs):
                raise StudiesError(
                    f"{source}: study {s.name!r}: field '{field}': not under {studies.docs}/"
                )
    for s in studies.study:
        for i, dep in enumerate(s.after):
            if dep not in seen:
                raise StudiesError(
                    f"{source}: study {s.name!r}: field 'after.{i}': unknown study {dep!r}"
                )


def _topological(studies: Studies) -> list[str]:
    """The studies in dependency order (:class:`graphlib.TopologicalSorter`), the file's
    order wherever the dependencies leave a choice; a cycle is one line naming it. Then
    each comparison's sides are checked against the order."""
    index = {s.name: i for i, s in enumerate(studies.study)}
    sorter = TopologicalSorter({s.name: s.after for s in studies.study})
    try:
        sorter.prepare()
    except CycleError as err:
        cycle = " -> ".join(err.args[1])
        raise StudiesError(
            f"{studies.source}: the studies' 'after' lists form a cycle: {cycle}"
        ) from None
    order: list[str] = []
    ready: list[tuple[int, str]] = []
    while sorter.is_active():
        for name in sorter.get_ready():
            heapq.heappush(ready, (index[name], name))
        _, name = heapq.heappop(ready)
        order.append(name)
        sorter.done(name)
    for s in studies.study:
        allowed = {s.name} | studies.ancestors(s.name)
        for i, c in enumerate(s.compare):
            for side in ("a", "b"):
                other = getattr(c, side)
                if other not in studies.by_name:
                    raise StudiesError(
                        f"{studies.source}: study {s.name!r}: field 'compare.{i}.{side}': "
                        f"unknown study {other!r}"
                    )
                if other not in allowed:
                    raise StudiesError(
                        f"{studies.source}: study {s.name!r}: field 'compare.{i}.{side}': "
                        f"{other!r} is neither this study nor one it follows (add it to after)"
                    )
    return order


def select(studies: Studies, only: Sequence[str] | None = None) -> list[str]:
    """The studies to run, in dependency order: all (``only`` None), or those named in
    ``only``."""
    if only is None:
        return studies.order
    unknown = [n for n in only if n not in studies.by_name]
    if unknown:
        raise StudiesError(
            f"{studies.source}: no study {unknown[0]!r} (known: {', '.join(studies.order)})"
        )
    return [n for n in studies.order if n in set(only)]


# ==================================================================== plan
@dataclasses.dataclass(frozen=True)
class Step:
    """One step of a reproduction and the command line that does the same by hand."""

    study: str | None
    """None for the steps after every study (the docs tables)."""
    kind: str
    """``sweep``, ``report``, ``compare``, ``command`` or ``docs-tables``."""
    argv: tuple[str, ...]
    index: int = 0
    """Which of the study's comparisons or commands."""

    @property
    def command(self) -> str:
        return shlex.join(self.argv)


def plan(studies: Studies, only: Sequence[str] | None = None) -> list[Step]:
    """The ordered steps of ``run``: for each study its sweep, report, comparisons and
    commands; then the docs tables."""
    by_name, steps = studies.by_name, []
    for name in select(studies, only):
        s = by_name[name]
        steps.append(Step(name, "sweep", ("mjx-reach", "sweep", s.sweep, "--out", s.results)))
        if s.rows_dir is not None:
            argv = ("mjx-reach", "export", s.results, "--out", s.rows_dir)
            steps.append(Step(name, "data", argv + (("--curves", *s.curves) if s.curves else ())))
        if s.report is not None:
            argv = ("mjx-reach", "report", s.results, "--out", s.report)
            steps.append(Step(name, "report", argv + (("--no-agents",) if s.no_agents else ())))
        for i, c in enumerate(s.compare):
            argv = (
                "mjx-reach",
                "compare",
                by_name[c.a].results,
                by_name[c.b].results,
                "--out",
                c.out,
                "--label-a",
                c.label_a,
                "--label-b",
                c.label_b,
            )
            steps.append(Step(name, "compare", argv, i))
        for i, command in enumerate(s.commands):
            steps.append(Step(name, "command", tuple(command.argv), i))
    if studies.docs_tables:
        argv = ("python", "-m", "mjx_reach.analysis.docs_tables", studies.docs)
        steps.append(Step(None, "docs-tables", argv))
    return steps


# ==================================================================== estimate
CHECK_TIMES = "CHECK_TIMES.json"
"""The measured times of the last whole reproduce-check (``check --record-times``), in the
docs directory beside the record: what the check's expected time is computed from."""


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A study's expected time: the replicate-steps its sweep has still to run over the
    measured throughput (see :func:`estimate`)."""

    study: str
    cells: int | None
    replicate_steps: int | None
    """All of the sweep's (for ``check``: of its check seeds)."""
    remaining_steps: int | None
    """Those its results directory does not hold yet."""
    seconds: float | None
    state: str


def throughput(path: str | Path) -> tuple[float | None, str]:
    """The benchmark's best measured replicate-steps/s (``summary.best_replicate_steps_per_s``
    of ``docs/bench/bench.json``, ``mjx-reach bench``'s record) and where it was measured;
    ``None`` when there is no such benchmark (the times are then unknown, not guessed).
    A lower bound on a study's time: it counts no compiling, tests or reports."""
    path = Path(path)
    try:
        bench = json.loads(path.read_text())
        rate = float(bench["summary"]["best_replicate_steps_per_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None, f"{path}: no measured throughput"
    machine = bench.get("machine") or {}
    where = ", ".join(
        str(v)
        for v in (
            f"{machine['cpu_count']} CPUs" if "cpu_count" in machine else None,
            machine.get("platform"),
            bench.get("date"),
        )
        if v
    )
    return rate, f"{path}: {rate:,.0f} replicate-steps/s" + (f" ({where})" if where else "")


def timed_runs(path: str | Path) -> dict[str, tuple[int, float]]:
    """Every study's measured run in a record, ``{name: (replicate-steps run, seconds)}``:
    the reproduction's record (``REPRODUCTION.json``: a study's entry that ran, or the
    earlier one a skipped entry keeps) or the check's (:data:`CHECK_TIMES`). A run's
    seconds are its whole wall time (compiling, sweep, tests, rows and report); an entry
    that does not say how many replicate-steps it ran (``replicate_steps_run``), or ran
    none, is left out. Empty when there is no such record."""
    try:
        studies = json.loads(Path(path).read_text()).get("studies", {})
    except (OSError, ValueError, AttributeError):
        return {}
    runs = {}
    for name, entry in studies.items() if isinstance(studies, dict) else ():
        if not isinstance(entry, dict):
            continue
        if entry.get("state") != "ran" and isinstance(entry.get("earlier"), dict):
            entry = entry["earlier"]
        steps, seconds = entry.get("replicate_steps_run"), entry.get("wall_seconds")
        ran = entry.get("state", "ran") == "ran"
        if ran and isinstance(steps, int) and steps > 0 and isinstance(seconds, int | float):
            if seconds > 0:
                runs[name] = (steps, float(seconds))
    return runs


def _rates(
    runs: dict[str, tuple[int, float]], bench: tuple[float | None, str], record: Path
) -> tuple[dict[str, float], float | None, str]:
    """Each measured study's own rate, the rate for the others and what the header says:
    the pooled rate of the measured runs, or, without any, the bench's best (a lower bound
    on the time: :func:`throughput`)."""
    if not runs:
        rate, about = bench
        return {}, rate, about + ("; a lower bound: no compiling, tests or reports" if rate else "")
    own = {name: steps / seconds for name, (steps, seconds) in runs.items()}
    pooled = sum(s for s, _ in runs.values()) / sum(t for _, t in runs.values())
    about = (
        f"the measured rates of {record}: {len(runs)} studies' own runs (whole wall times), "
        f"the others at their pooled {pooled:,.0f} replicate-steps/s"
    )
    return own, pooled, about


def remaining_steps(spec: SweepSpec, directory: str | Path) -> tuple[int, int, int]:
    """(cells, replicate-steps of the sweep, those not yet in ``directory``), from the
    batches ``mjx-reach sweep`` would run (:func:`mjx_reach.sweep.plan.plan_batches`) and
    the shards the directory has finished."""
    from mjx_reach.sweep import plan_batches, store

    batches = plan_batches(spec)
    total = sum(b.replicate_steps for b in batches)
    left = sum(
        b.replicate_steps for b in batches if not store.shard_done(Path(directory), b.batch_id)
    )
    return sum(b.size for b in batches), total, left


def estimate(
    studies: Studies,
    only: Sequence[str] | None = None,
    root: str | Path = ".",
    check: bool = False,
    scratch: str = CHECK_SCRATCH,
    reuse: str | None = None,
) -> tuple[list[Estimate], float | None, str]:
    """Every selected study's expected time (``check``: of its check seeds' rerun into
    ``scratch``), the rate for studies without a measured run of their own, and where the
    rates come from. A study that ran before (the record's entry, or for ``check`` the
    last recorded check's, :data:`CHECK_TIMES`) is expected at its own measured rate,
    compiling, tests and reports included; another at the pooled rate of those; with no
    measured run at all, at the bench's best rate, a lower bound. A study whose sweep
    file cannot be read gets its state, not an error: the error is the study's, when it
    runs."""
    from mjx_reach.sweep import SpecError, load_spec

    names = select(studies, only)
    with contextlib.chdir(root):
        record = Path(studies.docs) / (CHECK_TIMES if check else RECORD)
        own, rate, about = _rates(timed_runs(record), throughput(studies.bench), record)
        rows = []
        for name in names:
            s = studies.by_name[name]
            try:
                spec = load_spec(s.sweep)
            except SpecError as err:
                missing = not Path(s.sweep).exists()
                state = "no sweep file" if missing else f"sweep file error: {err}"
                rows.append(Estimate(name, None, None, None, None, state))
                continue
            directory = s.results
            if check:
                spec = check_spec(studies, s, spec, scratch)[0]
                directory = str(Path(scratch) / name)
            cells, total, left = remaining_steps(spec, directory)
            state = "done" if left == 0 else "partial" if left < total else "to run"
            if not check and left and sweep_source(studies, name, spec, names, reuse):
                left, state = 0, FROM_ROWS
            study_rate = own.get(name, rate)
            seconds = left / study_rate if study_rate else None
            rows.append(Estimate(name, cells, total, left, seconds, state))
    return rows, rate, about


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def format_estimate(rows: list[Estimate], rate: float | None, about: str) -> str:
    """The table of expected times with a total (what ``run``, ``check`` and ``plan``
    print first, so that a long run says how long before it starts)."""
    header = ("study", "cells", "replicate-steps", "to run", "expected", "state")
    body = [
        (
            r.study,
            "-" if r.cells is None else f"{r.cells:,}",
            "-" if r.replicate_steps is None else f"{r.replicate_steps:,}",
            "-" if r.remaining_steps is None else f"{r.remaining_steps:,}",
            "-" if r.remaining_steps is None else _duration(r.seconds),
            r.state,
        )
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]

    def line(cells) -> str:
        return "  ".join(
            c.ljust(w) if i in (0, 5) else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    left = sum(r.remaining_steps or 0 for r in rows)
    unknown = [r.study for r in rows if r.remaining_steps is None]
    timed = [r.seconds for r in rows if r.remaining_steps is not None]
    seconds = sum(timed) if rate and None not in timed else None
    total = f"total: {left:,} replicate-steps to run, {_duration(seconds)}"
    if unknown:
        total += f" (without {', '.join(unknown)}: no sweep to measure)"
    lines = [f"expected time at {about}" if rate else about, line(header)]
    lines += [line(b) for b in body] + [total]
    return "\n".join(lines)


# ==================================================================== git and the record
@dataclasses.dataclass(frozen=True)
class GitState:
    """The checkout the reproduction runs from."""

    commit: str | None
    changes: list[str] | None
    """Changed paths (``git status --porcelain``); None: not a git checkout."""


def git_state(root: str | Path) -> GitState:
    """``git rev-parse HEAD`` and ``git status --porcelain`` of ``root``."""

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=60
        )

    try:
        status = git("status", "--porcelain")
        head = git("rev-parse", "HEAD")
    except (OSError, subprocess.TimeoutExpired):
        return GitState(None, None)
    if status.returncode != 0:
        return GitState(None, None)
    changes = []
    for entry in status.stdout.splitlines():
        path = entry[3:].split(" -> ")[-1].strip('"')
        changes.append(path)
    return GitState(head.stdout.strip() if head.returncode == 0 else None, changes)


def relevant_changes(changes: list[str], studies: Studies) -> list[str]:
    """The changes that could alter a result: everything but ``results/`` (results and the
    check's scratch, which git ignores) and the docs directory, which the reproduction
    itself rewrites (a resumed run would otherwise refuse the reports its first part
    wrote)."""
    ignored = (PurePosixPath("results"), PurePosixPath(studies.docs))
    return [
        c
        for c in changes
        if not any(PurePosixPath(c.rstrip("/")).is_relative_to(i) for i in ignored)
    ]


def machine() -> dict[str, Any]:
    """Where the reproduction ran."""

    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    out: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": version("jax"),
        "jaxlib": version("jaxlib"),
        "mujoco": version("mujoco"),
    }
    if "jax" in sys.modules:
        jax = sys.modules["jax"]
        out["devices"] = [str(d) for d in jax.local_devices()]
    return out


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def _commit_of(described: str | None) -> str | None:
    """The commit a record's ``results_code`` names (its first word), however described."""
    return described.split()[0] if described else None


class _Record:
    """``REPRODUCTION.json``, rewritten (atomically) after every study, so that a killed
    run leaves a record of what it did. A study's entry from an earlier invocation (a
    sitting, at this commit or another) is kept while its results are the ones there, so
    that the record of a reproduction run over several sittings has every wall time."""

    def __init__(self, path: Path, argv: list[str], git: GitState, dirty: list[str]):
        self.path = path
        old = {}
        if path.exists():
            with contextlib.suppress(OSError, ValueError):
                old = json.loads(path.read_text())
        # a study's entry outlives the commit: the sittings of one reproduction run the
        # sweeps at one commit and write the reports at a later one; study() keeps an
        # entry only while the results it describes are the ones there
        self.earlier = dict(old.get("studies", {}))
        started = time.time()
        self.data: dict[str, Any] = {
            "format": "mjx-reach-reproduction",
            "command": shlex.join(["python", "-m", "mjx_reach.reproduce", *argv]),
            "argv": list(argv),
            "commit": git.commit,
            "dirty": None if git.changes is None else bool(dirty),
            "changed_files": None if git.changes is None else list(dirty),
            "started_at": _iso(started),
            "ended_at": None,
            "status": "running",
            "machine": machine(),
            "studies": dict(old.get("studies", {})),
            "earlier_invocations": [
                *old.get("earlier_invocations", []),
                *(
                    [
                        {
                            k: old.get(k)
                            for k in ("command", "commit", "started_at", "ended_at", "status")
                        }
                    ]
                    if old
                    else []
                ),
            ],
        }
        self.write()

    def study(self, name: str, **entry) -> None:
        """A study's entry; a study skipped now keeps the entry of the run that made its
        results (``earlier``), with that run's wall time."""
        before = self.data["studies"].get(name) or self.earlier.get(name)
        same_results = before and _commit_of(before.get("results_code")) == _commit_of(
            entry.get("results_code")
        )
        if entry.get("state") in ("skipped", FROM_ROWS) and same_results:
            entry["earlier"] = before.get("earlier", before)
        self.data["studies"][name] = entry
        self.write()

    def end(self, status: str) -> None:
        self.data["status"] = status
        self.data["ended_at"] = _iso(time.time())
        self.write()

    def write(self) -> None:
        from mjx_reach.core.atomic import atomic_write_json

        atomic_write_json(self.path, self.data)


# ==================================================================== run
class _StudyFailedError(Exception):
    """A step of a study failed: the one line to print."""


def results_state(directory: str | Path, spec: SweepSpec | None = None) -> str:
    """``missing``, ``partial``, ``complete`` or ``other spec`` (a directory of another
    sweep spec than ``spec``), from the manifest ``mjx-reach sweep`` writes."""
    from mjx_reach.sweep import ResultsError, store

    directory = Path(directory)
    if not (directory / store.MANIFEST).exists():
        return "missing"
    try:
        manifest = store.read_manifest(directory)
    except ResultsError:
        return "partial"
    if spec is not None and manifest.get("spec_digest") != spec.digest():
        return "other spec"
    return "complete" if manifest.get("status") == "complete" else "partial"


def rows_state(study: Study, spec: SweepSpec | None = None) -> str:
    """:func:`results_state` of the study's committed rows (``missing`` without any)."""
    return "missing" if study.rows_dir is None else results_state(study.rows_dir, spec)


def sweep_code(directory: str | Path) -> dict | None:
    """The code a results directory's (or its rows') sweep ran at: the manifest's
    ``environment.code``; ``None`` where it mixes code or has no manifest."""
    from mjx_reach.sweep import ResultsError, store

    try:
        manifest = store.read_manifest(Path(directory))
    except (ResultsError, OSError):
        return None
    if manifest.get("mixed_code"):
        return None
    return (manifest.get("environment") or {}).get("code")


def reusable_rows(study: Study, spec: SweepSpec | None, commit: str | None) -> bool:
    """Whether the study's committed rows hold its whole sweep, run at ``commit`` (a
    prefix of it) from a clean tree: ``--reuse-rows COMMIT``, for a reproduction whose
    sweeps ran over several sittings on machines whose ``results/`` are gone. Rows of any
    other code are not reused (results of different code are different results)."""
    if commit is None or rows_state(study, spec) != "complete":
        return False
    code = sweep_code(study.rows_dir) or {}
    if not (code.get("commit") and code["commit"].startswith(commit)):
        return False
    from mjx_reach.core.provenance import package_as_committed

    return package_as_committed(code)


def needs_agents(studies: Studies, name: str) -> list[str]:
    """The studies that start from ``name``'s saved agents (their sweep's ``init_from`` is
    its results directory): rows hold no agents, so while one of these has still to run,
    ``name``'s committed rows cannot stand in for its results."""
    out, results = [], PurePosixPath(studies.by_name[name].results)
    for s in studies.study:
        spec = _spec_or_none(s.sweep) if name in s.after else None
        if spec is not None and spec.init_from and PurePosixPath(spec.init_from) == results:
            out.append(s.name)
    return out


def sweep_source(
    studies: Studies,
    name: str,
    spec: SweepSpec | None = None,
    running: Sequence[str] = (),
    reuse: str | None = None,
) -> str | None:
    """Where the study's sweep is read from: its results directory when complete, else
    (``reuse``: a commit) its committed rows when :func:`reusable_rows` and no study of
    ``running`` (those this invocation runs) has still to start from its agents; ``None``
    when the sweep has to run (or go on)."""
    s = studies.by_name[name]
    if results_state(s.results, spec) == "complete":
        return s.results
    if not reusable_rows(s, spec, reuse):
        return None
    for follower in needs_agents(studies, name):
        f_spec = _spec_or_none(studies.by_name[follower].sweep)
        if follower in running and sweep_source(studies, follower, f_spec, running, reuse) is None:
            return None
    return s.rows_dir


def _spec_or_none(path: str) -> SweepSpec | None:
    from mjx_reach.sweep import SpecError, load_spec

    try:
        return load_spec(path)
    except SpecError:
        return None


def _results_code(directory: Path) -> str | None:
    from mjx_reach.core.provenance import describe
    from mjx_reach.sweep import store

    with contextlib.suppress(Exception):
        return describe(store.read_manifest(directory).get("environment", {}).get("code"))
    return None


def _here(root: Path) -> str:
    """``cd ROOT && `` when the commands printed are not to be run from here."""
    return "" if root.resolve() == Path.cwd().resolve() else f"cd {shlex.quote(str(root))} && "


def run(
    studies: Studies,
    root: str | Path = ".",
    only: Sequence[str] | None = None,
    allow_dirty: bool = False,
    force_reports: bool = False,
    progress: bool = True,
    argv: Sequence[str] | None = None,
    reuse_rows: str | None = None,
    probe: Callable[[Path], GitState] = git_state,
    out: TextIO | None = None,
    err: TextIO | None = None,
) -> int:
    """Run the studies (all, or ``only``) in order; 0 when all are done, 1 when a step
    failed (one line naming the study and the command that resumes it), 2 when the run
    was refused (a dirty tree, a dependency of ``only`` not there), 130 / 143 when a
    signal stopped it. An interrupted run is continued by running it again."""
    from tqdm.auto import tqdm

    from mjx_reach.core import interrupt

    out, err = out or sys.stdout, err or sys.stderr
    root = Path(root)
    argv = (
        list(argv) if argv is not None else _run_argv(only, allow_dirty, force_reports, reuse_rows)
    )
    names = select(studies, only)
    steps = plan(studies, only)
    git = probe(root)
    if git.changes is None and not allow_dirty:
        return _fail(
            f"{root}: not a git checkout, so the code the results come from is not recorded; "
            "run from a clone, or pass --allow-dirty",
            err,
        )
    dirty = relevant_changes(git.changes or [], studies)
    if dirty and not allow_dirty:
        shown = ", ".join(dirty[:5]) + (f" and {len(dirty) - 5} more" if len(dirty) > 5 else "")
        return _fail(
            f"the working tree has uncommitted changes ({shown}): commit them, or pass "
            "--allow-dirty to run anyway (REPRODUCTION.json then lists them)",
            err,
        )
    with contextlib.chdir(root):
        for name in names:
            for dep in studies.by_name[name].after:
                if dep in names:
                    continue
                d = studies.by_name[dep]
                state = results_state(d.results)
                if state != "complete" and reusable_rows(d, _spec_or_none(d.sweep), reuse_rows):
                    # reused rows do, unless this study has still to start from its agents
                    spec = _spec_or_none(studies.by_name[name].sweep)
                    if name not in needs_agents(studies, dep) or sweep_source(
                        studies, name, spec, names, reuse_rows
                    ):
                        continue
                if state != "complete":
                    where = studies.by_name[dep].results
                    what = "is missing" if state == "missing" else "is not complete"
                    return _fail(
                        f"study {name!r} follows study {dep!r}, whose results {where} {what}: "
                        f"run {dep!r} first (add it to --only)",
                        err,
                    )
    rows, rate, about = estimate(studies, only, root, reuse=reuse_rows)
    print(format_estimate(rows, rate, about), file=out, flush=True)
    expected = {r.study: r.seconds for r in rows}
    to_run = {r.study: r.remaining_steps for r in rows}
    record = _Record(root / studies.docs / RECORD, argv, git, dirty)
    ran: set[str] = set()
    new_rows: set[str] = set()  # studies whose rows this invocation exported
    by_study: dict[str | None, list[Step]] = {}
    for step in steps:
        by_study.setdefault(step.study, []).append(step)
    here = _here(root)  # before the chdir: the commands printed are typed from here
    again = "" if "--root" in argv else here
    reproduce = again + shlex.join(["python", "-m", "mjx_reach.reproduce", *argv])
    with contextlib.chdir(root), interrupt.stop_on_signals():
        bar = tqdm(names, desc="studies", unit="study", disable=not progress, file=err)
        try:
            for name in bar:
                bar.set_postfix_str(name)
                t0 = time.time()
                try:
                    interrupt.check()
                    state = _run_study(
                        studies,
                        name,
                        by_study[name],
                        ran,
                        force_reports,
                        progress,
                        here,
                        names,
                        reuse_rows,
                        new_rows,
                    )
                except interrupt.Interrupted as stop:
                    record.study(name, state="interrupted", wall_seconds=time.time() - t0)
                    record.end("interrupted")
                    resume = _resume_line(studies.by_name[name], here)
                    print(
                        f"reproduce: study {name!r} interrupted by {stop.signal_name}; "
                        f"resume with: {reproduce} (or just this study: {resume})",
                        file=err,
                    )
                    return stop.exit_code
                except _StudyFailedError as failure:
                    record.study(name, state="failed", wall_seconds=time.time() - t0)
                    record.end("failed")
                    print(f"{failure}; after fixing it, rerun: {reproduce}", file=err)
                    return FAILED
                s = studies.by_name[name]
                source = s.rows_dir if state == FROM_ROWS else s.results
                record.study(
                    name,
                    state=state,
                    wall_seconds=round(time.time() - t0, 3),
                    expected_seconds=expected.get(name),
                    # what the wall time ran: the expected times of later runs use it
                    **({"replicate_steps_run": to_run.get(name)} if state == "ran" else {}),
                    results=source,
                    report=s.report,
                    results_code=_results_code(Path(source)),
                )
                tqdm.write(f"{name}: {state} ({time.time() - t0:.1f} s)", file=out)
            try:
                interrupt.check()
                # the record is complete before the documents are written from it (the
                # article's reproduction block reads it)
                record.end("complete")
                if by_study.get(None):
                    _docs_tables(studies.docs, out)
            except interrupt.Interrupted as stop:
                record.end("interrupted")
                print(f"reproduce: interrupted by {stop.signal_name}; rerun: {reproduce}", file=err)
                return stop.exit_code
            except Exception as error:  # noqa: BLE001 - one line, not a traceback
                record.end("failed")
                print(
                    f"reproduce: the docs tables failed: {_one_line(error)}; redo with: "
                    f"{here}{by_study[None][0].command}",
                    file=err,
                )
                return FAILED
        finally:
            bar.close()
    print(
        f"reproduced {len(names)} studies ({len(ran)} run now) -> {root / studies.docs / RECORD}",
        file=out,
    )
    return 0


def _run_argv(only, allow_dirty: bool, force_reports: bool, reuse: str | None) -> list[str]:
    return [
        "run",
        *(["--only", *only] if only else []),
        *(["--allow-dirty"] if allow_dirty else []),
        *(["--force-reports"] if force_reports else []),
        *(["--reuse-rows", reuse] if reuse else []),
    ]


def _resume_line(study: Study, here: str = "") -> str:
    """The command that resumes the study's sweep where it stopped (``here``: the
    ``cd ROOT && `` it needs)."""
    return here + shlex.join(
        ["mjx-reach", "sweep", study.sweep, "--out", study.results, "--resume"]
    )


def _one_line(error: BaseException) -> str:
    """An error's message on one line (with its type where the type is not ours)."""
    text = " ".join(str(error).split())
    if isinstance(error, ValueError | RuntimeError):
        return text
    return f"{type(error).__name__}: {text}"


def _run_study(
    studies: Studies,
    name: str,
    steps: list[Step],
    ran: set[str],
    force_reports: bool,
    progress: bool,
    here: str = "",
    running: Sequence[str] = (),
    reuse: str | None = None,
    new_rows: set[str] | None = None,
) -> str:
    """One study's steps (run from the repository root); returns ``ran``, ``skipped`` (its
    results were complete) or :data:`FROM_ROWS` (its committed rows hold its whole sweep,
    run by an earlier sitting: its reports are written from them). Raises
    :class:`_StudyFailedError` with the line to print (``here``: the ``cd ROOT && `` its
    commands need; ``running``: the studies of this invocation)."""
    from mjx_reach.core import interrupt
    from mjx_reach.sweep import SweepRun, load_spec, read_spec_text

    s = studies.by_name[name]
    try:
        spec = load_spec(s.sweep)
        source = sweep_source(studies, name, spec, running, reuse)
        if source is None:
            resume = Path(s.results).exists()
            sweep = SweepRun(spec, read_spec_text(s.sweep), Path(s.results), resume=resume)
            sweep.run(progress=progress)
            ran.add(name)
    except interrupt.Interrupted:
        raise
    except Exception as error:  # noqa: BLE001 - one line, not a traceback
        raise _StudyFailedError(
            f"reproduce: study {name!r} failed: {_one_line(error)}; resume it with: "
            f"{_resume_line(s, here)}"
        ) from None
    for step in steps[1:]:
        interrupt.check()
        try:
            _output_step(studies, s, step, ran, force_reports, _sources(studies, reuse), new_rows)
        except interrupt.Interrupted:
            raise
        except Exception as error:  # noqa: BLE001
            raise _StudyFailedError(
                f"reproduce: study {name!r}: {step.kind} failed: {_one_line(error)}; redo "
                f"it with: {here}{step.command}"
            ) from None
    if name in ran:
        return "ran"
    return FROM_ROWS if source == s.rows_dir and source != s.results else "skipped"


def _sources(studies: Studies, reuse: str | None = None) -> dict[str, str]:
    """Each study's results directory -> the directory its reports are written from: its
    committed rows where they are those of its results (the data step exported them) or,
    with ``reuse``, where its results are gone and :func:`reusable_rows`; so that every
    committed report is what the committed rows give, whichever sitting ran the sweep."""
    out = {}
    for s in studies.study:
        spec = _spec_or_none(s.sweep)
        if rows_state(s, spec) != "complete":
            continue
        if results_state(s.results, spec) == "complete":
            if _same_sweep(s.results, s.rows_dir):
                out[s.results] = s.rows_dir
        elif reusable_rows(s, spec, reuse):
            out[s.results] = s.rows_dir
    return out


def _same_sweep(results: str | Path, rows: str | Path) -> bool:
    """Whether the rows are an export of these results: the same code and the same run
    (its start and its last end)."""
    from mjx_reach.sweep import store

    try:
        a, b = store.read_manifest(Path(results)), store.read_manifest(Path(rows))
    except Exception:  # noqa: BLE001 - unreadable: not the same
        return False
    keys = ("spec_digest", "started_at", "ended_at", "status")
    same_run = all(a.get(k) == b.get(k) for k in keys)
    return same_run and sweep_code(results) == sweep_code(rows) is not None


def _output_step(
    studies: Studies,
    s: Study,
    step: Step,
    ran: set[str],
    force: bool,
    sources: dict[str, str] | None = None,
    new_rows: set[str] | None = None,
) -> None:
    """Rows, a report, comparison or command: written when its study ran in this
    invocation, when its output is missing, or with ``force``. ``sources``: a results
    directory -> the directory read in its place (:func:`_sources`); the rows of a study
    whose results are gone (an earlier sitting ran it) are not exported again."""
    sources = sources or {}
    new_rows = set() if new_rows is None else new_rows
    fresh = ran | new_rows  # what is written from these is written again

    def source(results: str) -> str:
        return sources.get(results, results)

    if step.kind == "data":
        from mjx_reach.sweep.store import MANIFEST, export_results

        if results_state(s.results) != "complete":
            return  # rows reused from an earlier sitting: nothing to export them from
        stale = not (Path(s.rows_dir) / MANIFEST).exists() or not _same_sweep(s.results, s.rows_dir)
        if force or s.name in ran or stale:
            new_rows.add(s.name)
            from mjx_reach.analysis import curve_numbers

            export_results(Path(s.results), Path(s.rows_dir), tuple(s.curves))
            curve_numbers.write(Path(s.results), Path(s.rows_dir))
    elif step.kind == "report":
        from mjx_reach.analysis.report import build_report

        if force or s.name in fresh or not (Path(s.report) / "report.md").exists():
            agents = not s.no_agents and source(s.results) == s.results
            build_report(Path(source(s.results)), Path(s.report), agents=agents)
    elif step.kind == "compare":
        from mjx_reach.analysis.compare import build_comparison

        c = s.compare[step.index]
        if force or {c.a, c.b} & fresh or not (Path(c.out) / "comparison.md").exists():
            a, b = source(studies.by_name[c.a].results), source(studies.by_name[c.b].results)
            build_comparison(a, b, c.out, c.label_a, c.label_b)
    elif step.kind == "command":
        command = s.commands[step.index]
        if force or s.name in fresh or not Path(command.creates).exists():
            gone = [a for a in command.agents if results_state(a) != "complete"]
            if gone and Path(command.creates).exists():
                print(
                    f"{command.creates}: kept as committed (its command reads the agents of "
                    f"{', '.join(gone)}, whose results are not here)",
                    file=sys.stderr,
                )
                return
            if gone:
                raise RuntimeError(
                    f"it reads the saved agents of {', '.join(gone)}, which are not here "
                    "(rows hold no agents): run that study's sweep"
                )
            program, *rest = [a if a in command.agents else source(a) for a in command.argv]
            prefix = [sys.executable, "-m", "mjx_reach.cli"] if program == "mjx-reach" else []
            done = subprocess.run(
                [*(prefix or [sys.executable]), *rest], capture_output=True, text=True
            )
            if done.returncode != 0:
                last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
                raise RuntimeError(f"exit status {done.returncode}: {last}")


def _docs_tables(docs: str, out: TextIO) -> None:
    """Rewrite the generated blocks of every document they live in (the docs README, the
    article, the bench's README and the repository's README) from the committed data."""
    from mjx_reach.analysis import docs_tables
    from mjx_reach.core.atomic import atomic_write_text

    for path in docs_tables.documents(Path(docs)):
        text = path.read_text()
        new = docs_tables.rewrite(Path(docs), text)
        if new != text:
            atomic_write_text(path, new)
        print(f"{path}: {len(docs_tables.BLOCK.findall(new))} generated blocks", file=out)


# ==================================================================== check
def committed_rows(rows_dir: str | Path) -> dict[str, pd.DataFrame]:
    """Every committed per-seed table of a study (its ``rows`` directory, as ``mjx-reach
    export`` wrote it): ``NAME.parquet`` by ``NAME`` (empty when it has none). Parquet,
    not the CSVs beside the reports: the check is bitwise, and only Parquet keeps every
    float and dtype as written."""
    import pandas as pd

    return {p.stem: pd.read_parquet(p) for p in sorted(Path(rows_dir).glob("*.parquet"))}


def derived_rows(
    results_dir: str | Path, names: Sequence[str] | None = None
) -> dict[str, pd.DataFrame]:
    """The per-seed tables of a results directory as they are committed: the tables of
    :data:`mjx_reach.sweep.store.TABLES` (cells, curves, eval, trajectories, knockouts,
    generalisation) and ``eval_final`` (each cell's last test); ``names``: these only
    (empty frames where the directory has none), else every one it has rows of."""
    from mjx_reach.analysis.results import last_tests
    from mjx_reach.sweep import store

    directory = Path(results_dir)
    out = {}
    for name in names or (*store.TABLES, "eval_final"):
        if name == "eval_final":
            frame = last_tests(store.read_table(directory, "eval"))
        elif name in store.TABLES:
            frame = store.read_table(directory, name)
        else:
            continue
        if names is None and frame.empty:
            continue
        out[name] = frame.reset_index(drop=True)
    return out


@dataclasses.dataclass(frozen=True)
class Difference:
    """The first place where a rerun's rows and the committed ones differ."""

    table: str
    row: str
    column: str | None
    committed: Any
    rerun: Any

    def __str__(self) -> str:
        if self.column is None:
            return f"table {self.table!r}: {self.row}"
        return (
            f"table {self.table!r}: row ({self.row}): column {self.column!r}: committed "
            f"{_show(self.committed)}, rerun {_show(self.rerun)}"
        )


def _show(value: Any) -> str:
    import numpy as np

    if isinstance(value, np.ndarray | list | tuple):
        return repr(np.asarray(value).tolist())
    if isinstance(value, np.generic):
        return repr(value.item())
    return repr(value)


def _prepared(frame: pd.DataFrame, cell_ids: set[str] | None) -> pd.DataFrame:
    frame = frame.drop(columns=[c for c in VOLATILE_COLUMNS if c in frame.columns])
    if cell_ids is not None and "cell_id" in frame.columns:
        frame = frame[frame["cell_id"].isin(cell_ids)]
    keys = [k for k in ROW_KEYS if k in frame.columns]
    if keys:
        frame = frame.sort_values(keys, kind="stable")
    return frame.reset_index(drop=True)


def _same_value(a: Any, b: Any) -> bool:
    import numpy as np
    import pandas as pd

    if isinstance(a, np.ndarray | list | tuple) or isinstance(b, np.ndarray | list | tuple):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape or x.dtype != y.dtype:
            return False
        try:
            return bool(np.array_equal(x, y, equal_nan=True))
        except TypeError:
            return bool(np.array_equal(x, y))
    na_a, na_b = pd.isna(a), pd.isna(b)
    if na_a or na_b:
        return bool(na_a and na_b)
    return bool(a == b)


def _unequal(a: pd.Series, b: pd.Series):
    """Row mask where two aligned columns differ (NaN equal to NaN: what
    ``assert_frame_equal`` allows)."""
    import numpy as np

    if a.dtype == b.dtype and isinstance(a.dtype, np.dtype) and a.dtype.kind in "biuf":
        x, y = a.to_numpy(), b.to_numpy()
        equal = x == y
        if a.dtype.kind == "f":
            equal |= np.isnan(x) & np.isnan(y)
        return ~equal
    return np.array([not _same_value(x, y) for x, y in zip(a, b, strict=True)], dtype=bool)


def first_difference(
    table: str, committed: pd.DataFrame, rerun: pd.DataFrame, cell_ids: set[str] | None = None
) -> Difference | None:
    """Where the rerun's rows of ``cell_ids`` first differ from the committed rows of the
    same cells (``pandas.testing.assert_frame_equal`` with ``check_exact=True``, after
    sorting both by the row keys); None when they are the same, bit for bit."""
    import pandas as pd

    c, r = _prepared(committed, cell_ids), _prepared(rerun, cell_ids)
    if table == "curves" and "metric" in c.columns and "metric" in r.columns:
        r = r[r["metric"].isin(set(c["metric"]))].reset_index(drop=True)
    only_c = [x for x in c.columns if x not in r.columns]
    only_r = [x for x in r.columns if x not in c.columns]
    if only_c or only_r:
        side, cols = ("committed rows", only_c) if only_c else ("rerun", only_r)
        return Difference(table, f"column {cols[0]!r} is only in the {side}", None, None, None)
    r = r[list(c.columns)]
    keys = [k for k in ROW_KEYS if k in c.columns]
    kc = list(c[keys].itertuples(index=False, name=None))
    kr = list(r[keys].itertuples(index=False, name=None))
    if kc != kr:
        missing, extra = set(kc) - set(kr), set(kr) - set(kc)
        if missing:
            key = next(k for k in kc if k in missing)
            where = "is committed but not in the rerun"
        elif extra:
            key = next(k for k in kr if k in extra)
            where = "is in the rerun but not committed"
        else:
            key, where = kc[0], "repeats in one of them"
        described = ", ".join(f"{k}={_show(v)}" for k, v in zip(keys, key, strict=True))
        return Difference(table, f"row ({described}) {where}", None, None, None)
    try:
        pd.testing.assert_frame_equal(c, r, check_exact=True)
        return None
    except AssertionError as error:
        detail = " ".join(str(error).split())
    first: tuple[int, int] | None = None
    for j, column in enumerate(c.columns):
        rows = _unequal(c[column], r[column]).nonzero()[0]
        if len(rows) and (first is None or rows[0] < first[0]):
            first = (int(rows[0]), j)
    if first is None:  # equal values of another dtype
        for column in c.columns:
            if c[column].dtype != r[column].dtype:
                return Difference(
                    table, "dtypes differ", column, str(c[column].dtype), str(r[column].dtype)
                )
        return Difference(table, detail, None, None, None)
    i, j = first
    column = c.columns[j]
    row = ", ".join(f"{k}={_show(c.at[i, k])}" for k in keys) or f"#{i}"
    return Difference(table, row, column, c.at[i, column], r.at[i, column])


def check_spec(
    studies: Studies, study: Study, spec: SweepSpec, scratch: str = CHECK_SCRATCH
) -> tuple[SweepSpec, dict[str, str]]:
    """The sweep of a study's check: its spec with only ``check_seeds`` (and of its named
    axes only ``check_only``'s names; every other axis whole), its ``init_from`` moved from
    a study's results to that study's check run in ``scratch``; and ``{rerun cell id:
    committed cell id}``, since a cell's id includes where it starts from (the same cells,
    in the same order, otherwise)."""
    seeds = list(study.check_seeds)
    missing = [x for x in seeds if x not in spec.seed_list]
    if missing:
        raise StudiesError(
            f"{studies.source}: study {study.name!r}: field 'check_seeds': seed {missing[0]} "
            f"is not one of {study.sweep}'s seeds"
        )
    update: dict[str, Any] = {"seeds": seeds}
    for axis, names in study.check_only.items():
        have = _check_axis(spec, axis)
        unknown = [n for n in names if n not in have]
        if unknown:
            raise StudiesError(
                f"{studies.source}: study {study.name!r}: field 'check_only.{axis}': "
                f"{unknown[0]!r} is not one of {study.sweep}'s {axis}"
            )
        kept = {n: v for n, v in have.items() if n in names}
        if axis == "experiments":  # the experiment axis: experiments, then sequences
            listed = [v for n, v in kept.items() if n not in spec.sequences]
            update["experiments"] = listed or None
            update["sequences"] = {n: v for n, v in kept.items() if n in spec.sequences}
        else:
            update[axis] = list(kept.values()) if axis in _LISTED_AXES else kept
    committed = spec.model_copy(update=update)
    whole = {c.cell_id for c in spec.cells()}
    strays = [c for c in committed.cells() if c.cell_id not in whole]
    if strays:
        raise StudiesError(
            f"{studies.source}: study {study.name!r}: field 'check_only': it makes a cell "
            f"{study.sweep} does not have ({strays[0].experiment}, {strays[0].n_experts} "
            f"expert(s), {strays[0].gating})"
        )
    rerun = committed
    source = _init_study(studies, spec)
    if source is not None:
        absent = [x for x in seeds if x not in studies.by_name[source].check_seeds]
        if absent:
            raise StudiesError(
                f"{studies.source}: study {study.name!r}: field 'check_seeds': seed {absent[0]} "
                f"is not among study {source!r}'s check seeds, whose agents it starts from"
            )
        rerun = committed.model_copy(update={"init_from": str(Path(scratch) / source)})
    ids = {a.cell_id: b.cell_id for a, b in zip(rerun.cells(), committed.cells(), strict=True)}
    return rerun, ids


_LISTED_AXES = ("experiments", "n_experts", "gating")
"""The axes of ``check_only`` that a sweep file gives as lists (the others are tables)."""


def _check_axis(spec: SweepSpec, axis: str) -> dict:
    """``{entry's name: entry}`` of one of a sweep's axes, in the file's order (an
    entry of the experiment axis by its label, experiments then sequences; the number of
    experts by itself)."""
    if axis == "experiments":
        entries = spec.experiments
        if entries is None:
            entries = [] if spec.sequences else ["one"]
        labels = [e.label for e in spec.experiment_list()]
        return dict(zip(labels, [*entries, *spec.sequences.values()], strict=True))
    if axis in _LISTED_AXES:
        return {entry: entry for entry in getattr(spec, axis)}
    return dict(getattr(spec, axis))


def _init_study(studies: Studies, spec: SweepSpec) -> str | None:
    """The study whose results a sweep's ``init_from`` names (run from the root)."""
    if spec.init_from is None:
        return None
    target = Path(spec.init_from).resolve()
    for s in studies.study:
        if Path(s.results).resolve() == target:
            return s.name
    return None


def check(
    studies: Studies,
    root: str | Path = ".",
    only: Sequence[str] | None = None,
    skip_missing: bool = False,
    scratch: str = CHECK_SCRATCH,
    progress: bool = True,
    out: TextIO | None = None,
    err: TextIO | None = None,
    jobs: int = 1,
    outcome_file: str | None = None,
    record_times: bool = False,
) -> int:
    """The reproduce-check: each study's check seeds rerun into ``scratch`` and compared
    bit for bit with its committed rows. 0 when every study matches; 1 when one differs
    (one line naming the study, the table, the first differing row and column and both
    values), has no committed data (unless ``skip_missing``) or cannot be rerun.

    ``jobs`` > 1 splits the studies over that many worker processes, each on its own
    share of the CPU cores (:func:`check_groups`: a study stays with those that start
    from its agents). A check's batches are small (two seeds), and a small batch leaves
    most of a core's time to per-op overhead, so that two workers of one core each rerun
    the studies in about half the time one process of two devices takes. A worker's
    outcome goes to ``outcome_file`` (JSON) for the parent to merge.

    ``record_times``: a check that passes writes each study's measured seconds (and the
    replicate-steps they ran) to :data:`CHECK_TIMES` in the docs directory, from which the
    next check's expected time is computed; a study this check did not rerun (its scratch
    was complete) keeps its earlier entry."""
    from tqdm.auto import tqdm

    from mjx_reach.core import interrupt
    from mjx_reach.core._cache import cache_state
    from mjx_reach.sweep import SpecError, load_spec

    out, err = out or sys.stdout, err or sys.stderr
    root = Path(root)
    names = select(studies, only)
    failures: list[str] = []
    results: dict[str, str] = {}
    seconds: dict[str, float] = {}
    started = time.time()
    cache = cache_state()  # before anything compiles: what the timing started from
    with contextlib.chdir(root):
        committed = {
            n: committed_rows(studies.by_name[n].rows_dir) if studies.by_name[n].rows_dir else {}
            for n in names
        }
        specs: dict[str, SweepSpec] = {}
        failed_runs: set[str] = set()
        wanted = [n for n in names if committed[n]]
        skipped = []
        for n in names:
            if not committed[n]:
                where = studies.by_name[n].rows_dir
                line = f"study {n!r}: no committed data"
                line += f" ({where}/*.parquet)" if where else " (no report directory)"
                results[n] = "no committed data"
                if skip_missing:
                    skipped.append(f"reproduce check: {line} (skipped)")
                else:
                    failures.append(line)
        needed, todo = set(), list(wanted)
        while todo:  # with the studies whose agents they start from
            n = todo.pop()
            if n in needed:
                continue
            needed.add(n)
            try:
                specs[n] = load_spec(studies.by_name[n].sweep)
            except SpecError as error:
                failures.append(f"study {n!r}: {error}")
                failed_runs.add(n)
                continue
            source = _init_study(studies, specs[n])
            if source is not None:
                todo.append(source)
        order = [n for n in studies.order if n in specs]
        rows, rate, about = estimate(studies, order, ".", check=True, scratch=scratch)
        if outcome_file is None:
            print(format_estimate(rows, rate, about), file=out, flush=True)
        for line in skipped:
            print(line, file=out)
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        timed = timed_runs(Path(studies.docs) / CHECK_TIMES)
        groups = check_groups(studies, order, specs, rows, min(jobs, cores), measured=timed)
        expected = {r.study: r.seconds for r in rows}
        if len(groups) > 1 and outcome_file is None and None not in expected.values():
            slowest = max(sum(expected[n] or 0.0 for n in g) for g in groups)
            print(
                f"in {len(groups)} workers: about {_duration(slowest)} (the largest share)",
                file=out,
                flush=True,
            )
        with interrupt.stop_on_signals():
            try:
                if len(groups) > 1:
                    reported = _check_in_workers(
                        groups, wanted, root, studies, skip_missing, scratch, progress, out, err
                    )
                    results.update(reported["results"])
                    failures.extend(reported["failures"])
                    seconds.update(reported["seconds"])
                else:
                    quiet = not progress or not order
                    bar = tqdm(order, desc="check", unit="study", disable=quiet, file=err)
                    try:
                        for n in bar:
                            bar.set_postfix_str(n)
                            t0 = time.time()
                            line = _check_study(
                                studies,
                                n,
                                specs[n],
                                committed.get(n, {}),
                                scratch,
                                failed_runs,
                                progress,
                            )
                            seconds[n] = round(time.time() - t0, 3)
                            if line is None:
                                continue
                            results[n] = line
                            if line.startswith("match"):
                                tqdm.write(f"{n}: {line}", file=out)
                            else:
                                failures.append(f"study {n!r}: {line}")
                    finally:
                        bar.close()
            except interrupt.Interrupted as stop:
                print(
                    f"reproduce check: interrupted by {stop.signal_name}; rerun the same "
                    "command to continue (finished reruns are kept)",
                    file=err,
                )
                return stop.exit_code
    if outcome_file is not None:  # a worker: the parent prints the outcome
        from mjx_reach.core.atomic import atomic_write_text

        outcome = {"results": results, "failures": failures, "seconds": seconds}
        atomic_write_text(Path(outcome_file), json.dumps(outcome, indent=1) + "\n")
        return FAILED if failures else 0
    for line in failures:
        print(f"reproduce check: {line}", file=err)
    matched = sum(1 for v in results.values() if v.startswith("match"))
    print(
        f"reproduce check: {matched} of {len(names)} studies match their committed rows "
        f"(bit for bit, {TOLERANCE_TEXT}); {len(failures)} failed"
        + (f", {len(skipped)} without committed data skipped" if skipped else "")
        + f" in {_duration(time.time() - started)}",
        file=out,
    )
    if record_times and not failures:
        ran = {r.study: r.remaining_steps or 0 for r in rows}
        path = root / studies.docs / CHECK_TIMES
        wall = time.time() - started
        commit = git_state(root).commit
        _record_check_times(path, seconds, ran, len(groups) or 1, wall, commit, cache)
        print(f"reproduce check: the times -> {path}", file=out)
    return FAILED if failures else 0


def _record_check_times(
    path: Path,
    seconds: dict[str, float],
    ran: dict[str, int],
    jobs: int,
    wall: float,
    commit: str | None,
    cache: str | None = None,
) -> None:
    """Merge this check's measured studies into :data:`CHECK_TIMES` (atomically);
    ``cache``: the compilation cache it started from (:func:`cache_state`)."""
    from mjx_reach.core.atomic import atomic_write_json

    try:
        old = json.loads(path.read_text()).get("studies", {})
    except (OSError, ValueError, AttributeError):
        old = {}
    entries = dict(old) if isinstance(old, dict) else {}
    for name, t in seconds.items():
        if ran.get(name):
            entries[name] = {"state": "ran", "replicate_steps_run": ran[name], "wall_seconds": t}
    atomic_write_json(
        path,
        {
            "format": "mjx-reach-check-times",
            "commit": commit,
            "date": _iso(time.time()),
            "machine": machine(),
            "jobs": jobs,
            "compilation_cache": cache,
            "wall_seconds": round(wall, 3),
            "studies": dict(sorted(entries.items())),
        },
    )


def check_groups(
    studies: Studies,
    order: Sequence[str],
    specs: dict[str, SweepSpec],
    rows: Sequence[Estimate],
    jobs: int,
    measured: Collection[str] = (),
) -> list[list[str]]:
    """The studies of a check split into at most ``jobs`` groups of about equal work, in
    ``order`` within each: a study and every study that starts from its agents (its
    ``init_from``, whose check run it needs) stay in one group. Where every study is in
    ``measured`` (the last recorded check timed it, :data:`CHECK_TIMES`), the work of a
    study is its expected seconds (its ``rows``' estimate, at its own measured rate:
    compiling included, which the replicate-steps leave out; the estimate below put the
    three accommodation studies against the other 23 and the check took 20.1 min where
    its studies summed to 21.8). Otherwise it is its check's replicate-steps, its tests
    counted in (every ``eval_every`` windows and the final one, of each of its
    conditions: the slot-streamed trials of a test cost about as much as 40 training
    steps per trial)."""
    if jobs <= 1 or len(order) <= 1:
        return [list(order)] if order else []
    from mjx_reach.world.env import GRID_SIZE  # a test's trials per condition: the grid

    component = {n: n for n in order}

    def root_of(n: str) -> str:
        while component[n] != n:
            n = component[n]
        return n

    for n in order:
        source = _init_study(studies, specs[n])
        if source in component:
            component[root_of(n)] = root_of(source)
    left = {r.study: (r.remaining_steps or 0, r.replicate_steps or 0) for r in rows}
    work: dict[str, float] = {}
    timed = {r.study: r.seconds for r in rows if r.study in measured and r.seconds is not None}
    by_time = all(n in timed for n in order)
    for n in order:
        if by_time:
            work[root_of(n)] = work.get(root_of(n), 0.0) + timed[n]
            continue
        spec, trials = specs[n], 0
        for cell in spec.cells():
            period = cell.world.get("control_period", 0.05)
            windows = max(1, round(cell.train_seconds / period / cell.window_steps))
            tests = 1 + (windows // spec.eval_every if spec.eval_every else 0)
            tests += 3 * spec.knockouts
            trials += tests * len(spec.condition_names) * GRID_SIZE**2
        remaining, total = left.get(n, (0, 0))
        share = remaining / total if total else 0.0  # a resumed check: what is left of it
        key = root_of(n)
        work[key] = work.get(key, 0.0) + remaining + share * trials * TEST_TRIAL_STEPS
    loads: list[tuple[float, int]] = [(0.0, i) for i in range(min(jobs, len(work)))]
    members: list[set[str]] = [set() for _ in loads]
    for key in sorted(work, key=lambda k: (-work[k], k)):  # the largest first, to the least
        load, i = heapq.heappop(loads)
        members[i].add(key)
        heapq.heappush(loads, (load + work[key], i))
    groups = [[n for n in order if root_of(n) in m] for m in members]
    return [g for g in groups if g]


TEST_TRIAL_STEPS = 40
"""A test trial's cost in training replicate-steps, for sharing out a check's work."""


def _check_in_workers(
    groups: list[list[str]],
    wanted: Sequence[str],
    root: Path,
    studies: Studies,
    skip_missing: bool,
    scratch: str,
    progress: bool,
    out: TextIO,
    err: TextIO,
) -> dict[str, Any]:
    """Run each group's check in a worker process (``python -m mjx_reach.reproduce check
    --only GROUP``) on its own share of the cores, echo the workers' lines as they come,
    and merge their outcomes. A signal stops the workers at their safe points (their
    finished reruns are kept) and is raised here as :class:`interrupt.Interrupted`."""
    import tempfile
    import threading

    from tqdm.auto import tqdm

    from mjx_reach.core import interrupt

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    share = max(1, len(cpus) // len(groups)) if cpus else 0
    bar = tqdm(
        total=sum(len([n for n in g if n in wanted]) for g in groups),
        desc="check",
        unit="study",
        disable=not progress,
        file=err,
    )
    lock = threading.Lock()
    outcome: dict[str, Any] = {"results": {}, "failures": [], "seconds": {}}
    with tempfile.TemporaryDirectory(prefix="mjx-reach-check-") as tmp:
        workers = []
        for i, group in enumerate(groups):
            mine = cpus[i * share : (i + 1) * share] if cpus else []
            argv = [sys.executable, "-m", "mjx_reach.reproduce", "check", "--quiet"]
            argv += ["--studies", str(Path(studies.source).resolve()), "--root", "."]
            argv += ["--scratch", scratch, "--outcome-file", str(Path(tmp, f"{i}.json"))]
            argv += ["--devices", str(max(1, len(mine))), "--only"]
            argv += [n for n in group if n in wanted]  # the worker reruns their sources
            if mine:
                argv += ["--cpus", ",".join(map(str, mine))]
            if skip_missing:
                argv.append("--skip-missing")
            with open(Path(tmp, f"{i}.err"), "w") as messages:  # a file: a pipe could fill
                proc = subprocess.Popen(
                    argv, cwd=root, stdout=subprocess.PIPE, stderr=messages, text=True
                )

            def echo(stream=proc.stdout) -> None:
                for line in stream:
                    with lock:
                        if ": match" in line:
                            bar.update(1)
                        if line.strip() and not line.startswith("reproduce check:"):
                            tqdm.write(line.rstrip("\n"), file=out)

            reader = threading.Thread(target=echo, daemon=True)
            reader.start()
            workers.append((group, proc, reader))
        stopped = None
        while any(p.poll() is None for _, p, _ in workers):
            signum = interrupt.requested()
            if signum is not None and stopped is None:
                stopped = signum
                for _, p, _ in workers:
                    if p.poll() is None:
                        p.send_signal(signum)
            time.sleep(0.2)
        bar.close()
        for i, (group, proc, reader) in enumerate(workers):
            reader.join()
            messages = Path(tmp, f"{i}.err").read_text()
            path = Path(tmp, f"{i}.json")
            if stopped is None and path.exists():
                done = json.loads(path.read_text())
                outcome["results"].update(done["results"])
                outcome["failures"].extend(done["failures"])
                outcome["seconds"].update(done.get("seconds", {}))
            elif stopped is None:
                last = messages.strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
                outcome["failures"].append(
                    f"the worker of {', '.join(group)} ended without an outcome: {last[0]}"
                )
        if stopped is not None:
            raise interrupt.Interrupted(stopped)
    return outcome


def _check_study(
    studies: Studies,
    name: str,
    spec: SweepSpec,
    committed: dict[str, pd.DataFrame],
    scratch: str,
    failed_runs: set[str],
    progress: bool,
) -> str | None:
    """Rerun one study's check seeds and compare; the outcome's line (``match ...`` or
    what differs), or None for a study rerun only as another's starting point."""
    from mjx_reach.core import interrupt
    from mjx_reach.core.provenance import code_version, same_code
    from mjx_reach.sweep import SweepRun, read_spec_text, store

    s = studies.by_name[name]
    source = _init_study(studies, spec)
    if source in failed_runs:
        failed_runs.add(name)
        return f"cannot rerun: study {source!r}'s check run, whose agents it starts from, failed"
    directory = Path(scratch) / name
    try:
        rerun, ids = check_spec(studies, s, spec, scratch)
        if (directory / store.MANIFEST).exists():  # our scratch: kept only if it fits
            manifest = store.read_manifest(directory)
            old_code = manifest.get("environment", {}).get("code")
            if manifest.get("spec_digest") != rerun.digest() or not same_code(
                old_code, code_version()
            ):
                shutil.rmtree(directory)
        if results_state(directory, rerun) != "complete":
            sweep = SweepRun(rerun, read_spec_text(s.sweep), directory, resume=directory.exists())
            sweep.run(progress=progress)
    except interrupt.Interrupted:
        raise
    except Exception as error:  # noqa: BLE001 - one line, not a traceback
        failed_runs.add(name)
        return f"cannot rerun the check seeds: {_one_line(error)}"
    if not committed:
        return None
    mine = derived_rows(directory, list(committed))
    for frame in mine.values():  # the committed ids (the dtype kept: it is compared too)
        if "cell_id" in frame.columns:
            column = frame["cell_id"]
            frame["cell_id"] = column.map(lambda v: ids.get(v, v)).astype(column.dtype)
    cells = set(ids.values())
    worst: dict[str, float] = {}
    for table, frame in committed.items():
        if table not in mine:
            return f"table {table!r}: the rerun gives no such table"
        rerun = mine[table]
        tolerant = {
            c: unit
            for c, unit in TOLERANT_COLUMNS.get(table, {}).items()
            if c in frame and c in rerun
        }
        if tolerant:
            gaps, rerun = _within_tolerance(table, frame, rerun, tolerant, cells)
            if isinstance(gaps, Difference):
                return str(gaps)
            for unit, gap in gaps.items():
                worst[unit] = max(worst.get(unit, 0.0), gap)
        difference = first_difference(table, frame, rerun, cells)
        if difference is not None:
            return str(difference)
    within = f"; {_tolerated(worst)}, all else bit for bit" if worst else ""
    cell_word = "cell" if len(cells) == 1 else "cells"
    return f"match ({len(cells)} {cell_word}, tables {', '.join(committed)}{within})"


def _gap(x, y, unit: str):
    """Elementwise distance of two float arrays in ``unit`` (``metres``: absolute;
    ``relative``: to the larger magnitude of the two, 0 where both are 0); NaN against
    NaN is 0, NaN against a number infinite."""
    import numpy as np

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    gap = np.atleast_1d(np.abs(x - y))
    if unit == "relative":
        size = np.atleast_1d(np.maximum(np.abs(x), np.abs(y)))
        gap = np.divide(gap, size, out=np.zeros_like(gap), where=gap > 0)
    gap[np.atleast_1d(np.isnan(x) & np.isnan(y))] = 0.0
    gap[np.atleast_1d(np.isnan(x) ^ np.isnan(y))] = np.inf
    return gap.reshape(np.shape(x))


def _row_gap(a, b, unit: str) -> float:
    """The largest elementwise distance of two rows' arrays; infinite (a difference)
    where their shapes differ or they are not floats."""
    import numpy as np

    x, y = np.asarray(a), np.asarray(b)
    if x.shape != y.shape or x.dtype.kind != "f" or y.dtype.kind != "f":
        return float("inf")
    return float(_gap(x, y, unit).max(initial=0.0))


def _within_tolerance(
    table: str, committed: pd.DataFrame, rerun: pd.DataFrame, columns: dict[str, str], cells
) -> tuple[dict[str, float] | Difference, pd.DataFrame]:
    """The largest distance of the rerun's tolerant ``columns`` (``{column: unit}``, as in
    :data:`TOLERANT_COLUMNS`) from the committed ones, by unit (rows matched by their
    keys), and the rerun with those columns set to the committed values where within the
    tolerance, so that the rest is compared bit for bit; a :class:`Difference` where one
    lies further. A column of arrays (the gates) is compared element by element; arrays
    of another shape are a difference."""
    import numpy as np

    c, r = _prepared(committed, cells), _prepared(rerun, cells)
    keys = [k for k in ROW_KEYS if k in c.columns and k in r.columns]
    if len(c) != len(r) or not c[keys].equals(r[keys]):
        return {}, rerun  # the rows themselves differ: first_difference names them
    worst: dict[str, float] = {}
    for column, unit in columns.items():
        if c[column].dtype.kind == "f" and r[column].dtype.kind == "f":  # one float a row
            gap = _gap(c[column].to_numpy(), r[column].to_numpy(), unit)
        else:  # an array a row (the gates): the largest gap of its elements
            gap = np.array(
                [_row_gap(a, b, unit) for a, b in zip(c[column], r[column], strict=True)]
            )
        far = np.flatnonzero(gap > TOLERANCES[unit][0])
        if len(far):
            i = int(far[0])
            row = ", ".join(f"{k}={_show(c.at[i, k])}" for k in keys)
            return Difference(table, row, column, c.at[i, column], r.at[i, column]), rerun
        worst[unit] = max(worst.get(unit, 0.0), float(gap.max(initial=0.0)))
        r[column] = c[column].to_numpy()
    return worst, r


def _tolerated(worst: dict[str, float]) -> str:
    """The largest tolerated distances of a study's check, in words."""
    return ", ".join(_within_words(unit, worst[unit]) for unit in TOLERANCES if unit in worst)


# ==================================================================== command line
def _fail(message: str, err: TextIO | None = None) -> int:
    print(f"reproduce: error: {message}", file=err or sys.stderr)
    return USER_ERROR


def _commit_prefix(value: str) -> str:
    if not re.fullmatch(r"[0-9a-f]{7,40}", value):
        raise argparse.ArgumentTypeError(f"{value!r} is not a commit (7 to 40 hex digits)")
    return value


def _positive(value: str) -> int:
    if not value.isdigit() or int(value) < 1:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of jobs (1 or more)")
    return int(value)


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--studies", default=STUDIES_FILE, help=f"the studies file (default {STUDIES_FILE})"
    )
    common.add_argument(
        "--root", default=".", help="the repository root its paths are relative to (default .)"
    )
    common.add_argument(
        "--devices", type=int, default=None, help="CPU devices to shard over (default: per core)"
    )
    common.add_argument("--quiet", action="store_true", help="no progress bars")
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Reproduce every committed study (sweeps/studies.toml): sweeps, reports, "
        "comparisons, docs tables; or check two seeds of each against the committed rows.",
        epilog=f"examples:\n  {PROG} plan\n  {PROG} run\n  {PROG} check --only paper",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    only = {"nargs": "+", "metavar": "NAME", "help": "only these studies (their dependencies "}
    p = sub.add_parser("run", parents=[common], help="run every study, resuming an earlier run")
    p.add_argument("--only", **{**only, "help": only["help"] + "must be complete)"})
    p.add_argument(
        "--allow-dirty",
        action="store_true",
        help="run from a tree with uncommitted changes (recorded in REPRODUCTION.json)",
    )
    p.add_argument(
        "--force-reports", action="store_true", help="rewrite the reports of finished studies too"
    )
    p.add_argument(
        "--reuse-rows",
        metavar="COMMIT",
        type=_commit_prefix,
        default=None,
        help="a study whose results/ are gone but whose committed rows hold its whole sweep, "
        "run at COMMIT from a clean tree, is not run again: its reports are written from the "
        "rows (a reproduction over several sittings, on machines that keep no results/)",
    )
    p = sub.add_parser(
        "check", parents=[common], help="rerun two seeds of each study, compare bit for bit"
    )
    p.add_argument("--only", **{**only, "help": only["help"] + "are rerun as needed)"})
    p.add_argument(
        "--skip-missing",
        action="store_true",
        help="a study without committed data is skipped, not a failure",
    )
    p.add_argument("--scratch", default=CHECK_SCRATCH, help="where the reruns go")
    p.add_argument(
        "--jobs",
        type=_positive,
        default=1,
        help="worker processes, each on its share of the cores (default 1; "
        "make reproduce-check uses 2)",
    )
    p.add_argument(
        "--record-times",
        action="store_true",
        help=f"a check that passes writes its measured times to DOCS/{CHECK_TIMES}, which the "
        "next check's expected time is computed from",
    )
    p.add_argument("--outcome-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--cpus", default=None, help=argparse.SUPPRESS)
    p = sub.add_parser("plan", parents=[common], help="the steps and the expected time")
    p.add_argument("--only", **{**only, "help": only["help"] + "are not listed)"})
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mjx_reach.reproduce``: 0 done, 1 a study failed, 2 a bad request."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    from mjx_reach.training.devices import configure_cpu_devices

    if getattr(args, "cpus", None):  # a check's worker: its share of the cores, before JAX
        os.sched_setaffinity(0, {int(c) for c in args.cpus.split(",")})
    configure_cpu_devices(args.devices)
    root = Path(args.root)
    try:
        studies = load_studies(root / args.studies)
        if args.command == "plan":
            rows, rate, about = estimate(studies, args.only, root)
            print(format_estimate(rows, rate, about))
            print()
            for i, step in enumerate(plan(studies, args.only), 1):
                print(f"{i:3d}. {step.study or '(all)'}: {step.command}")
            return 0
        if args.command == "run":
            return run(
                studies,
                root,
                only=args.only,
                allow_dirty=args.allow_dirty,
                force_reports=args.force_reports,
                progress=not args.quiet,
                argv=argv,
                reuse_rows=args.reuse_rows,
            )
        return check(
            studies,
            root,
            only=args.only,
            skip_missing=args.skip_missing,
            scratch=args.scratch,
            progress=not args.quiet,
            jobs=args.jobs,
            outcome_file=args.outcome_file,
            record_times=args.record_times,
        )
    except StudiesError as error:
        return _fail(str(error))
    except KeyboardInterrupt:
        print(f"reproduce {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
