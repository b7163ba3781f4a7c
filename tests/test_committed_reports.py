"""Issue 30: every committed report is what its committed per-seed rows give.

For each ``mjx-reach report`` and ``mjx-reach compare`` of sweeps/studies.toml, the same
command on the study's committed rows (``docs/results/REPORT/data/NAME``) in place of its
``results/`` directory writes every table of the committed report byte for byte. The world
search's report, a command of its own, has its test in test_world_search; the same-runs
table reads saved agents, which are not committed, so no rows rebuild it.

Each rebuild runs a report's bootstraps over a whole study (5-60 s), so all but the
smallest run in CI's integration tier.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest

from mjx_reach.cli import main
from mjx_reach.reproduce import load_studies, plan

REPO = Path(__file__).resolve().parents[1]
STUDIES = load_studies(REPO / "sweeps" / "studies.toml")
REBUILT = [s for s in plan(STUDIES) if s.kind in ("report", "compare")]
DEFAULT_TIER = {("critic_mix", "compare")}
"""The rebuild make test runs too (a few seconds): the others are CI's integration tier."""


def _rows_argv(argv: tuple[str, ...], out: Path) -> tuple[list[str], Path]:
    """The command on the committed rows, writing to ``out``; and where it wrote before."""
    rows = {s.results: s.rows_dir for s in STUDIES.study}
    args, committed, it = [], None, iter(argv[1:])
    for arg in it:
        if arg == "--out":
            committed = REPO / next(it)
            continue
        args.append(rows.get(arg, arg))
    assert committed is not None, argv
    assert not [a for a in args if a.startswith("results/")], args
    return [*args, "--out", str(out)], committed


@pytest.mark.parametrize(
    "step",
    [
        pytest.param(
            s,
            id=f"{s.study}-{s.kind}{s.index or ''}",
            marks=() if (s.study, s.kind) in DEFAULT_TIER else pytest.mark.integration,
        )
        for s in REBUILT
    ],
)
def test_a_committed_report_is_what_its_committed_rows_give(step, tmp_path):
    argv, committed = _rows_argv(step.argv, tmp_path)
    with contextlib.chdir(REPO):
        assert main(argv) == 0, step.command
    tables = sorted(p.name for p in tmp_path.glob("*.csv"))
    assert tables, f"{step.command} wrote no table"
    others = {REPO / c.creates for s in STUDIES.study for c in s.commands}
    committed_tables = sorted(p.name for p in committed.glob("*.csv") if p not in others)
    assert tables == committed_tables, step.command
    for name in tables:
        mine, theirs = (tmp_path / name).read_bytes(), (committed / name).read_bytes()
        assert mine == theirs, f"{committed.relative_to(REPO) / name} is not what its rows give"


def test_every_report_and_comparison_of_the_studies_is_rebuilt_here():
    """The list above is the studies file's: a new study's report cannot go unchecked."""
    kinds = {(s.study, s.kind) for s in REBUILT}
    assert DEFAULT_TIER <= kinds
    reports = {s.name for s in STUDIES.study if s.report}
    assert reports <= {name for name, kind in kinds if kind == "report"}
    assert sum(len(s.compare) for s in STUDIES.study) == len(
        [s for s in REBUILT if s.kind == "compare"]
    )
