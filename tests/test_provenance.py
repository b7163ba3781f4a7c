"""Resume safety (issue 22): the code of every invocation and batch is recorded, a resume
under other code is refused in one line unless asked for, and a cell's identity does not
change when a parameter is added with its default."""

import functools
import json
import typing
from pathlib import Path

import pandas as pd
import pytest

from mjx_reach.cli import main as cli_main
from mjx_reach.core import provenance
from mjx_reach.core.parameters import Range
from mjx_reach.sweep import SweepRun, load_spec, parse_spec, runner
from mjx_reach.sweep import spec as spec_module
from mjx_reach.sweep.store import ResultsError

SPEC = """
name = "prov"
train_seconds = 10.0
window_steps = 100
seeds = 2
experiments = ["one", "two"]
n_experts = [4]
checkpoint_every = 1
max_batch = 4
"""
# Four cells of 4 experts in windows of 100 steps: the batch shape of the other test
# sweeps (tests/tiny_sweeps.py), so the compiled programs are shared.

OTHER_CODE = {"commit": "0" * 40, "dirty": False, "source_digest": "f" * 64}


def _run(spec_path: Path, out: Path, code: dict | None = None, monkeypatch=None, **kwargs):
    if code is not None:  # pretend to be another version of the package
        monkeypatch.setattr(provenance, "code_version", lambda: dict(code))
        monkeypatch.setattr("mjx_reach.sweep.executors.code_version", lambda: dict(code))
        monkeypatch.setattr(runner, "code_version", lambda: dict(code))
    spec = load_spec(spec_path)
    return SweepRun(spec, spec_path.read_text(), out, **kwargs).run(progress=False)


def test_same_code_and_its_description():
    here = provenance.code_version()
    assert len(here["source_digest"]) == 64
    assert provenance.same_code(here, dict(here))
    assert not provenance.same_code(here, OTHER_CODE)
    # without a digest, only the same clean commit is the same code
    a = {"commit": "a" * 40, "dirty": False}
    assert provenance.same_code(a, dict(a))
    assert not provenance.same_code(a, {**a, "dirty": True})
    assert provenance.describe(OTHER_CODE) == "000000000000 (clean)"
    assert "local changes" in provenance.describe({**OTHER_CODE, "dirty": True})


def test_resume_under_other_code_is_refused_then_recorded(tmp_path, monkeypatch, capsys):
    spec_path = tmp_path / "prov.toml"
    spec_path.write_text(SPEC)
    out = tmp_path / "results"
    # Code A trains one window and stops with a checkpoint.
    with monkeypatch.context() as m:
        m.setattr(runner, "run_batch", functools.partial(runner.run_batch, stop_after_windows=1))
        _run(spec_path, out, OTHER_CODE, m)
    assert list((out / "checkpoints").glob("*.npz"))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"}

    # This code refuses to resume it, in one line naming both versions; nothing changes.
    code = cli_main(["sweep", str(spec_path), "--out", str(out), "--resume", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "000000000000 (clean)" in err and provenance.describe(provenance.code_version()) in err
    assert "--allow-mixed-code" in err
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before

    # Asked for, the mix is run and recorded: per invocation, per batch, per cell.
    _run(spec_path, out, resume=True, allow_mixed_code=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["mixed_code"] is True
    assert [h["code"]["commit"] for h in manifest["code_history"]][0] == OTHER_CODE["commit"]
    assert manifest["code_history"][-1]["code"] == provenance.code_version()
    (batch_code,) = manifest["batch_code"].values()
    assert batch_code["checkpoint_code"] == "000000000000 (clean)"
    cells = pd.read_parquet(out / "cells.parquet")
    assert (cells["checkpoint_code"] == "000000000000 (clean)").all()
    assert (cells["code_digest"] == provenance.source_digest()).all()


def test_resume_under_the_same_code_records_no_mix(tmp_path, monkeypatch):
    spec_path = tmp_path / "prov.toml"
    spec_path.write_text(SPEC)
    out = tmp_path / "results"
    with monkeypatch.context() as m:
        m.setattr(runner, "run_batch", functools.partial(runner.run_batch, stop_after_windows=1))
        _run(spec_path, out)
    _run(spec_path, out, resume=True)
    manifest = json.loads((out / "manifest.json").read_text())
    # one entry per invocation (two within one second are one entry), all of this code
    assert manifest["mixed_code"] is False and 1 <= len(manifest["code_history"]) <= 2
    assert len({json.dumps(h["code"], sort_keys=True) for h in manifest["code_history"]}) == 1
    cells = pd.read_parquet(out / "cells.parquet")
    assert (cells["checkpoint_code"] == "").all() and (cells["code_dirty"].notna()).all()


def test_cell_identity_survives_a_new_parameter_with_its_default(monkeypatch):
    """Adding a parameter (with a default) to a parameter pytree leaves every cell id as it
    was; setting it away from its default gives a new id."""
    from mjx_reach.world.env import WorldParams

    raw = {"name": "ids", "seeds": 2, "experiments": ["one", "two"], "n_experts": [1, 4]}
    before = [c.cell_id for c in parse_spec(raw).cells()]

    class WiderWorldParams(typing.NamedTuple):
        trial_timeout: typing.Annotated[float, Range(0.0, low_open=True)] = 4.0
        new_knob: typing.Annotated[float, Range(0.0)] = 0.5

    assert set(WorldParams._fields) < set(WiderWorldParams._fields)
    types = {**spec_module.PARAMETER_TYPES, "world": WiderWorldParams}
    decls = dict(spec_module.DECLARATIONS)
    decls["new_knob"] = Range(0.0)
    monkeypatch.setattr(spec_module, "PARAMETER_TYPES", types)
    monkeypatch.setattr(spec_module, "DECLARATIONS", decls)
    monkeypatch.setattr(spec_module, "SETTABLE", (*spec_module.SETTABLE, "new_knob"))
    cells = parse_spec(raw).cells()
    assert "new_knob" in cells[0].resolved()["params"]
    assert [c.cell_id for c in cells] == before
    moved = parse_spec({**raw, "overrides": {"new_knob": 0.7}}).cells()
    assert not set(c.cell_id for c in moved) & set(before)


def test_resume_refusal_is_a_results_error(tmp_path, monkeypatch):
    spec_path = tmp_path / "prov.toml"
    spec_path.write_text(SPEC)
    out = tmp_path / "results"
    _run(spec_path, out, OTHER_CODE, monkeypatch)
    monkeypatch.undo()
    with pytest.raises(ResultsError, match="would mix two versions"):
        _run(spec_path, out, resume=True)


def test_the_package_as_committed_has_the_digest_of_the_package_on_disk(tmp_path):
    """commit_source_digest reads the package of a commit from git with the digest that
    source_digest computes on disk: in a scratch repository holding a copy of the package,
    its commit's digest is the copy's; an edit outside the package leaves it, and a sweep
    whose tree was dirty only there is described as its commit's package."""
    import shutil
    import subprocess

    repo = tmp_path / "repo"
    shutil.copytree(
        provenance.PACKAGE_ROOT, repo / "mjx_reach", ignore=shutil.ignore_patterns("__pycache__")
    )
    (repo / "notes.md").write_text("a doc\n")

    def git(*args):
        subprocess.run(
            ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@e", *args],
            check=True,
            capture_output=True,
        )

    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "package")
    head = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    digest = provenance.commit_source_digest(head, str(repo))
    assert digest == provenance.source_digest()  # the copy is the package on disk
    assert provenance.commit_source_digest("0" * 40, str(repo)) is None
    code = {"commit": head, "dirty": True, "source_digest": digest}
    provenance.commit_source_digest.cache_clear()
    (repo / "notes.md").write_text("edited\n")  # outside the package
    # describe() reads the package's own repository; here, that of the scratch copy
    assert provenance.commit_source_digest(head, str(repo)) == digest
    other = {**code, "source_digest": "f" * 64}
    assert provenance.describe(other).endswith("+ local changes (source ffffffffff)")


def test_a_tree_dirty_only_outside_the_package_is_described_as_its_commit(monkeypatch):
    code = {"commit": "9" * 40, "dirty": True, "source_digest": "a" * 64}
    monkeypatch.setattr(provenance, "commit_source_digest", lambda commit: "a" * 64)
    assert provenance.describe(code) == "999999999999 (package as committed; other files changed)"
