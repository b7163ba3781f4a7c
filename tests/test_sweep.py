"""Sweeps: spec validation, batching, results files, determinism, resume after SIGKILL,
devices, Dask, divergence."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

from mjx_reach.cli import main as cli_main
from mjx_reach.sweep import SweepRun, load_spec, parse_spec, plan_batches, status
from mjx_reach.sweep.store import ResultsError
from mjx_reach.training.parallel import MIN_REPLICATES_PER_DEVICE, padded_size

REPO = Path(__file__).resolve().parents[1]

TINY = """
name = "tiny"
train_seconds = {seconds}
window_steps = {window}
seeds = 2
experiments = ["one", "two"]
n_experts = [4]
gating = ["rank", "softmax"]
checkpoint_every = {ckpt}
eval_every = {eval_every}
max_batch = 4
{extra}
[trajectories]
seeds = [1]
"""


def write_spec(
    tmp_path, name="tiny.toml", seconds=20.0, window=100, ckpt=2, eval_every=2, extra=""
):
    path = tmp_path / name
    path.write_text(
        TINY.format(seconds=seconds, window=window, ckpt=ckpt, eval_every=eval_every, extra=extra)
    )
    return path


def run_sweep(spec_path, out, **kwargs):
    spec = load_spec(spec_path)
    return SweepRun(spec, Path(spec_path).read_text(), out, **kwargs).run(progress=False)


def tables(directory):
    return {
        name: pd.read_parquet(directory / f"{name}.parquet")
        for name in ("cells", "curves", "eval", "trajectories", "knockouts")
    }


def assert_same_results(a, b, exact=True):
    ta, tb = tables(a), tables(b)
    for name in ta:
        if exact:
            pd.testing.assert_frame_equal(ta[name], tb[name], check_exact=True)
        else:
            pd.testing.assert_frame_equal(
                ta[name], tb[name], check_exact=False, rtol=1e-4, atol=1e-5
            )


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tiny")
    spec = write_spec(tmp)
    out = tmp / "results"
    run_sweep(spec, out)
    return spec, out


# ------------------------------------------------------------------ specs
def test_cells_and_batches(tmp_path):
    spec = parse_spec(
        {
            "name": "grid",
            "seeds": [3, 5],
            "experiments": ["one", ["centre", "left"]],
            "n_experts": [1, 4],
            "gating": ["rank", "softmax"],
            "overrides": {"eta_actor_gate": [3.0, 1.0], "gamma": 0.95},
            "max_batch": 6,
        }
    )
    cells = spec.cells()
    # 4 experts: 2 experiments x 2 gating kinds x 2 eta_actor_gate x 2 seeds; 1 expert:
    # rank and the first eta only (its one gate is 1 whatever the gating network does, so
    # the other cells would repeat the same replicate)
    assert len(cells) == 2 * 2 * 2 * 2 + 2 * 2
    one = [c for c in cells if c.n_experts == 1]
    assert {c.gating for c in one} == {"rank"} and {c.overrides["eta_actor_gate"] for c in one} == {
        3.0
    }
    assert len({c.cell_id for c in cells}) == len(cells)
    assert {c.experiment for c in cells} == {"one", "left+centre"}
    assert all(c.overrides["gamma"] == 0.95 for c in cells)
    batches = plan_batches(spec)
    # two static shapes: 4 one-expert cells, 16 four-expert cells split 6 + 6 + 4
    assert [b.size for b in batches] == [4, 6, 6, 4]
    for b in batches:
        assert len({c.n_experts for c in b.cells}) == 1
    # rank and softmax share batches: gating is traced
    assert {c.gating for c in batches[1].cells} == {"rank", "softmax"}
    # the id is a function of the resolved config and seed
    again = parse_spec(spec.model_dump()).cells()
    assert [c.cell_id for c in again] == [c.cell_id for c in cells]


def test_variants_and_named_options():
    """``[variants.NAME]`` tables are one axis of named parameter sets; an option such as
    ``noise_reading`` is set by name and reaches the pytree as its integer code."""
    from mjx_reach.agent import noise
    from mjx_reach.sweep.plan import stack_params

    spec = parse_spec(
        {
            "name": "readings",
            "seeds": 2,
            "n_experts": [4],
            "variants": {
                "literal": {"noise_reading": "literal"},
                "literal-75": {"noise_reading": "literal", "noise_max": 75},
                "unit": {"noise_reading": "unit"},
            },
            "overrides": {"eta_actor_gate": [3.0, 1.0]},
        }
    )
    cells = spec.cells()
    assert len(cells) == 3 * 2 * 2
    assert [c.variant for c in cells[::4]] == ["literal", "literal-75", "unit"]
    resolved = {c.variant: c.resolved()["params"] for c in cells}
    assert resolved["literal-75"]["noise_reading"] == "literal"
    assert resolved["literal-75"]["noise_max"] == 75.0
    assert resolved["unit"]["noise_max"] == 10.0  # the default fills in
    params = stack_params(tuple(cells))
    codes = np.asarray(params.agent.noise_reading)
    assert codes.dtype == np.int32
    assert list(codes[::4]) == [noise.LITERAL, noise.LITERAL, noise.UNIT]
    assert np.allclose(np.asarray(params.agent.noise_max)[::4], [10.0, 75.0, 10.0])
    # without variants or overrides, the default reading is calibrated
    (plain,) = parse_spec({"name": "plain"}).cells()
    assert plain.resolved()["params"]["noise_reading"] == "calibrated"
    assert int(stack_params((plain,)).agent.noise_reading[0]) == noise.CALIBRATED


MALFORMED = {
    "syntax": ("name = 'x'\nseeds = [1,", "not valid TOML"),
    "unknown_top": ("name = 'x'\nnme = 3", "field 'nme': unknown field"),
    "missing_name": ("seeds = 2", "field 'name': required field is missing"),
    "experts_zero": ("name = 'x'\nn_experts = [0]", "field 'n_experts.0'"),
    "gating_kind": ("name = 'x'\ngating = ['max']", "field 'gating.0'"),
    "experiment_name": ("name = 'x'\nexperiments = ['four']", "unknown experiment 'four'"),
    "condition": ("name = 'x'\nexperiments = [['left', 'up']]", "unknown condition(s) ['up']"),
    "unknown_param": ("name = 'x'\n[overrides]\nalpha = 1.0", "unknown parameter 'alpha'"),
    "gamma_range": ("name = 'x'\n[overrides]\ngamma = 1.5", "gamma = 1.5 is outside [0.0, 1.0]"),
    "seeds_zero": ("name = 'x'\nseeds = 0", "field 'seeds"),
    "seeds_repeat": ("name = 'x'\nseeds = [1, 1]", "seeds are repeated"),
    "negative_time": ("name = 'x'\ntrain_seconds = -5", "field 'train_seconds'"),
    "substeps": ("name = 'x'\n[world]\nsubsteps = 0", "field 'world.substeps'"),
    "contact_mode": ("name = 'x'\n[world]\ncontact_mode = 'physx'", "field 'world.contact_mode'"),
    "nested_unknown": ("name = 'x'\n[trajectories]\nseed = [0]", "field 'trajectories.seed'"),
    "timeout": ("name = 'x'\n[overrides]\ntrial_timeout = 20.0", "field 'overrides.trial_timeout'"),
    "type": ("name = 'x'\nwindow_steps = 'many'", "field 'window_steps'"),
    "reading": (
        "name = 'x'\n[overrides]\nnoise_reading = 'loud'",
        "noise_reading = 'loud' is not one of 'literal', 'calibrated', 'unit'",
    ),
    "number_for_option": (
        "name = 'x'\n[overrides]\nnoise_reading = 1",
        "noise_reading = 1 is not one of",
    ),
    "name_for_number": ("name = 'x'\n[overrides]\ngamma = 'high'", "gamma = 'high' is outside"),
    "gating_by_override": (
        "name = 'x'\n[overrides]\ngating_kind = 'softmax'",
        "unknown parameter 'gating_kind' (set it with the `gating` axis)",
    ),
    "variant_param": (
        "name = 'x'\n[variants.a]\nnoise_maxx = 3.0",
        "field 'variants': Value error, variant 'a': unknown parameter 'noise_maxx'",
    ),
    "variant_twice": (
        "name = 'x'\n[variants.a]\nnoise_max = 3.0\n[variants.b]\nnoise_max = 3",
        "variants 'a' and 'b' set the same values",
    ),
    "variant_and_override": (
        "name = 'x'\n[overrides]\nnoise_max = 5.0\n[variants.a]\nnoise_max = 3.0",
        "variant 'a' sets 'noise_max', which overrides also sets",
    ),
    "phase_zero": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = ['left'], seconds = 0}]",
        "field 'sequences.a.phases.0.seconds': Input should be greater than 0",
    ),
    "phase_negative": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = ['left'], seconds = 50},"
        " {conditions = ['right'], seconds = -50}]",
        "field 'sequences.a.phases.1.seconds': Input should be greater than 0",
    ),
    "phase_condition": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = ['up'], seconds = 50}]",
        "field 'sequences.a.phases.0.conditions': Value error, unknown condition(s) ['up']",
    ),
    "phase_no_conditions": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = [], seconds = 50}]",
        "field 'sequences.a.phases.0.conditions'",
    ),
    "sequence_no_phases": ("name = 'x'\n[sequences.a]\nphases = []", "field 'sequences.a.phases'"),
    "phase_field": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = ['left'], secs = 50}]",
        "field 'sequences.a.phases.0.secs': unknown field",
    ),
    "phase_window": (
        "name = 'x'\n[sequences.a]\nphases = [{conditions = ['left'], seconds = 70}]",
        "field 'sequences.a.phases.0.seconds': 70 s is not a whole number of windows",
    ),
    "ability": (
        "name = 'x'\n[sequences.a]\nability = 'trial'\nphases = [{conditions = ['left'],"
        " seconds = 50}]",
        "field 'sequences.a.ability'",
    ),
    "not_utf8": ("name = 'caf\xe9'", "not UTF-8 text"),
    "infinite": ("name = 'x'\n[overrides]\nrank_base = inf", "rank_base = inf is outside"),
    "not_a_number": ("name = 'x'\n[overrides]\nnoise_max = nan", "noise_max = nan is outside"),
    "bool_for_number": (
        "name = 'x'\n[overrides]\neta_actor_gate = true",
        "field 'overrides.eta_actor_gate': Input should be a valid number",
    ),
    "bool_for_seeds": (
        "name = 'x'\nseeds = true",
        "field 'seeds': Input should be a valid integer",
    ),
    "too_short": ("name = 'x'\ntrain_seconds = 0.01", "field 'train_seconds': 0.01 s is shorter"),
    "sequence_named_like_experiment": (
        "name = 'x'\nexperiments = ['one']\n[sequences.one]\n"
        "phases = [{conditions = ['left'], seconds = 50}]",
        "field 'sequences.one': the name of an experiment too",
    ),
    "variant_timeout": (
        "name = 'x'\n[variants.a]\ntrial_timeout = 20.0",
        "field 'variants.a.trial_timeout': 20.0 s exceeds",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_sweep_files_fail_clearly_and_write_nothing(tmp_path, capsys, case):
    text, expected = MALFORMED[case]
    spec = tmp_path / f"{case}.toml"
    spec.write_bytes(text.encode("latin-1"))
    out = tmp_path / "out"
    code = cli_main(["sweep", str(spec), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert str(spec) in err and expected in err, err
    assert not out.exists()


def test_missing_spec_file(tmp_path, capsys):
    code = cli_main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    assert code == 2 and "no such sweep file" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["binary", "directory", "unreadable"])
def test_unreadable_sweep_files_are_refused_in_one_line(tmp_path, capsys, kind):
    """Not text, not a file, not readable: one line naming the file, exit 2, nothing
    written (every command that reads a sweep file goes through ``load_spec``)."""
    path = tmp_path / f"{kind}.toml"
    if kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
        expected = "not UTF-8 text"
    elif kind == "directory":
        path.mkdir()
        expected = "is a directory"
    else:
        path.write_text("name = 'x'")
        path.chmod(0)
        if os.access(path, os.R_OK):  # root reads anything: make the read fail instead
            path.chmod(0o644)
            path.unlink()
            path.symlink_to(path)  # a link to itself cannot be read
        expected = "cannot read"
    out = tmp_path / "out"
    for argv in (
        ["sweep", str(path), "--out", str(out), "--quiet"],
        ["bench", "--sweep", str(path)],
    ):
        assert cli_main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err
    assert not out.exists()


def test_bad_spec_leaves_existing_results_untouched(sequence_results, tmp_path, capsys):
    # the first sweep of this file: the sequences' (below), with knock-outs, so that this
    # worker compiles the knock-out tests early and test_report.py's study reads them
    _, out = sequence_results
    before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.rglob("*") if p.is_file()}
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[overrides]\nlam = -1")
    assert cli_main(["sweep", str(bad), "--out", str(out), "--resume", "--quiet"]) == 2
    after = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.rglob("*") if p.is_file()}
    assert before == after


def test_shipped_sweeps_are_valid():
    paper = load_spec(REPO / "sweeps" / "paper.toml")
    assert len(paper.cells()) == 3 * 2 * 32 and paper.train_seconds == 8000
    ablation = load_spec(REPO / "sweeps" / "gating_ablation.toml")
    assert {c.gating for c in ablation.cells()} == {"rank", "softmax"}
    assert len(ablation.cells()) == 3 * 2 * 32
    mix = load_spec(REPO / "sweeps" / "critic_mix.toml")
    assert {c.resolved()["params"]["actor_gate_critic_mix"] for c in mix.cells()} == {0.5}
    smoke = load_spec(REPO / "sweeps" / "smoke.toml")
    # the demo learns (one handle passes 80 % by 4000 s) yet stays within about 3 minutes
    assert smoke.train_seconds <= 4000 and len(smoke.cells()) <= 12
    # every shipped sweep parses; the search never uses a seed of the confirmation sweeps
    every = {
        p.stem: load_spec(p)
        for p in sorted((REPO / "sweeps").glob("*.toml"))
        if p.stem != "studies"  # the list of studies (mjx_reach.reproduce), not a sweep
    }
    assert {"paper", "gating_ablation", "critic_mix", "smoke", "readings_search"} <= set(every)
    search_seeds = set(every["readings_search"].seed_list)
    for confirmation in ("paper", "gating_ablation"):
        assert not search_seeds & set(every[confirmation].seed_list), confirmation
    world_seeds = set(every["world_search"].seed_list)
    for confirmation in ("world_search_confirm", "world_search_confirm_three", "paper_like"):
        assert not world_seeds & set(every[confirmation].seed_list), confirmation


# ------------------------------------------------------------------ results
def test_results_directory_schema(tiny_results):
    _, out = tiny_results
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["ended_at"]
    for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "mjx-reach"):
        assert manifest["environment"]["versions"][name]
    assert len(manifest["environment"]["devices"]) == 2
    code = manifest["environment"]["code"]
    if (Path(__file__).resolve().parents[1] / ".git").exists():  # a checkout: the commit
        assert len(code["commit"]) == 40 and isinstance(code["dirty"], bool)
    else:
        assert code == {"commit": None, "dirty": None}
    assert len(manifest["cell_ids"]) == 8 and set(manifest["resolved"]) == set(manifest["cell_ids"])

    t = tables(out)
    cells = t["cells"]
    assert len(cells) == 8 and set(cells["status"]) == {"done"}
    for column in (
        "cell_id",
        "batch_id",
        "experiment",
        "n_experts",
        "gating",
        "seed",
        "eta_actor_gate",
        "trial_timeout",
        "world.substeps",
        "diverged_step",
    ):
        assert column in cells
    assert cells["diverged_step"].isna().all()

    curves = t["curves"]
    assert list(curves.columns) == ["cell_id", "window", "step", "metric", "value"]
    n_windows = 400 // 100
    per_cell = curves.groupby("cell_id")["window"].nunique()
    assert (per_cell == n_windows).all()
    metrics = set(curves["metric"])
    assert {"reward_sum", "handle_touches", "cup_touches", "trials_ended", "timeouts"} <= metrics
    assert "actor_gate/right/0" in metrics and "critic_gate/left/1" in metrics
    steps = curves[curves["metric"] == "steps"].groupby("cell_id")["value"].sum()
    assert (steps == 400).all()

    ev = t["eval"]
    assert set(ev["window"]) == {2, 4}  # eval_every = 2 windows, and the final one
    assert len(ev) == 8 * 3 * 2
    final = ev[ev["window"] == 4]
    assert final["n_starts"].eq(64).all() and final["success"].between(0, 1).all()
    assert all(np.isclose(sum(g), 1.0) for g in final["actor_gates"])
    assert final["actor_expert"].between(0, 3).all()

    traj = t["trajectories"]
    assert set(traj.columns) >= {"cell_id", "condition", "start", "step", "x", "y", "success"}
    seeds = cells.set_index("cell_id").loc[traj["cell_id"].unique(), "seed"]
    assert set(seeds) == {1}
    assert traj.groupby(["cell_id", "condition", "start"])["step"].max().le(80).all()
    # the paths are those of the final tests (only they are kept): same successes
    per_start = traj.groupby(["cell_id", "condition", "start"])["success"].first()
    n_success = per_start.groupby(["cell_id", "condition"]).sum()
    expected = final.set_index(["cell_id", "condition"])["n_success"].loc[n_success.index]
    assert np.array_equal(n_success.to_numpy(), expected.to_numpy())


TINY_REFERENCE = Path(__file__).parent / "data" / "tiny_sweep_reference.csv"


def test_the_tiny_sweep_is_bitwise_its_committed_reference(tiny_results):
    """The tiny sweep's success counts, touch times, rewards and gates, to the last bit,
    as the code gave them at the commit that wrote ``tests/data/tiny_sweep_reference.csv``
    (issue 27, session 22, on 93067fb's training code; floats as exact hex, rows as
    tests/test_geometry.py's ``reference_rows``): a change that moves a training result
    fails here. (The older reference of tests/test_geometry.py, written before the
    geometry change with 2 experts in windows of 25 steps, runs in CI's integration
    tier.) To rewrite it after a change that is meant to move results:
    ``reference_rows(results).to_csv(TINY_REFERENCE, index=False)``."""
    from test_geometry import reference_rows

    _, out = tiny_results
    got = reference_rows(out)
    want = pd.read_csv(TINY_REFERENCE, keep_default_na=False, dtype={"condition": str})
    want = want[["cell", "window", "condition", "variable", "value", "table"]]
    pd.testing.assert_frame_equal(got.astype(str), want.astype(str), check_exact=True)


def test_rank_and_softmax_cells_share_a_batch_and_each_gets_its_own_gates(tiny_results):
    """The tiny sweep's first batch holds rank and softmax cells (gating is traced): the
    rank cells' final gates are exactly eq. 1's for four experts with b = 6 (216, 36, 6
    and 1 over 259: 0.834, 0.139, 0.023, 0.004), the softmax cells' are not."""
    _, out = tiny_results
    cells = pd.read_parquet(out / "cells.parquet")
    first = cells[cells["batch_id"] == cells["batch_id"].iloc[0]]
    assert set(first["gating"]) == {"rank", "softmax"}
    ev = pd.read_parquet(out / "eval.parquet").merge(first[["cell_id", "gating"]], on="cell_id")
    final = ev[ev["window"] == ev["window"].max()]
    for _, row in final.iterrows():
        gates = np.sort(np.asarray(row["actor_gates"]))
        rank_pattern = np.allclose(gates, np.array([1, 6, 36, 216]) / 259, atol=1e-6)
        assert rank_pattern == (row["gating"] == "rank"), (row["gating"], gates)


def test_same_spec_twice_is_bitwise_identical(tiny_results, tmp_path):
    spec, out = tiny_results
    again = tmp_path / "again"
    run_sweep(spec, again)
    assert_same_results(out, again, exact=True)


def test_padded_size_keeps_two_replicates_per_device():
    """Hand-worked: a multiple of the devices, and at least two a device where asked."""
    assert [padded_size(n, 2) for n in (1, 2, 3, 4, 5)] == [2, 2, 4, 4, 6]
    assert [padded_size(n, 2, 2) for n in (1, 2, 3, 4, 5)] == [4, 4, 4, 4, 6]
    assert [padded_size(n, 1, 2) for n in (1, 2, 3)] == [2, 2, 3]
    assert MIN_REPLICATES_PER_DEVICE == 2


def test_a_cell_gives_the_same_results_in_a_batch_of_two_as_in_one_of_eight(tiny_results, tmp_path):
    """Two of the tiny sweep's eight cells (one seed, one experiment) swept alone, on two
    devices: bit for bit the rows they have in the whole sweep (one replicate a device
    would have rounded otherwise: the reproduce-check's two seeds diverged so)."""
    spec_path, whole = tiny_results
    text = spec_path.read_text().replace("seeds = 2\n", "seeds = [0]\n", 1)
    text = text.replace('experiments = ["one", "two"]', 'experiments = ["two"]')
    small = tmp_path / "small.toml"
    small.write_text(text)
    assert len(load_spec(small).cells()) == 2
    run_sweep(small, tmp_path / "small")
    part, full = tables(tmp_path / "small"), tables(whole)
    ids = set(part["cells"]["cell_id"])
    assert ids <= set(full["cells"]["cell_id"])
    for name in ("cells", "curves", "eval", "trajectories"):
        mine = part[name]
        theirs = full[name][full[name]["cell_id"].isin(ids)]
        keys = [c for c in ("cell_id", "window", "step", "metric", "condition") if c in mine]
        mine = mine.sort_values(keys).reset_index(drop=True)
        theirs = theirs.sort_values(keys).reset_index(drop=True)
        if name == "cells":  # where and when it ran: not results
            drop = [c for c in mine.columns if c.startswith(("batch", "wall", "started"))]
            mine, theirs = mine.drop(columns=drop), theirs.drop(columns=drop)
        pd.testing.assert_frame_equal(mine, theirs, check_exact=True)


def _train_one_window_four_a_device(tmp_path, chunk: int | None):
    """The tiny sweep's 8 replicates trained one window 4 a device (``chunk`` at a time),
    and the same replicates trained 2 a device all at once by the sweep's own program:
    ``(paths, arrays 4 a device, arrays 2 a device)``, every array of the carry and
    every window metric, on the host."""
    from mjx_reach.sweep.plan import batch_inputs, max_trial_seconds
    from mjx_reach.sweep.runner import compiled_for
    from mjx_reach.training.parallel import replicate_map, shard_replicates

    devices = jax.local_devices()
    spec = load_spec(write_spec(tmp_path))
    batches = plan_batches(spec)
    assert [b.size for b in batches] == [4, 4] and len(devices) == 2
    fns = compiled_for(batches[0].train_config(max_trial_seconds(spec)), devices)

    def is_key(x):
        return jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key)

    def host(tree):
        return jax.tree.map(lambda x: np.asarray(jax.random.key_data(x) if is_key(x) else x), tree)

    starts, ends = [], []
    for batch in batches:  # 2 a device, all at once: the tiny sweep's own window program
        inputs = shard_replicates(batch_inputs(batch, len(devices), fns.trainer.world), devices)
        carry = fns.init(*inputs)
        keys = jax.tree.map(is_key, carry)
        starts.append(host((carry, *inputs[1:])))
        ends.append(host(fns.window(carry, *inputs[1:])))
    # batch 0's replicates on device 0 and batch 1's on device 1: 4 a device
    joined = jax.tree.map(lambda a, b: np.concatenate([a, b]), *starts)
    carry = jax.tree.map(lambda k, x: jax.random.wrap_key_data(x) if k else x, keys, joined[0])
    four = replicate_map(fns.trainer.run_window, devices, donate=True, chunk=chunk)
    mine = host(four(*shard_replicates((carry, *joined[1:]), devices)))
    alone = jax.tree.map(lambda a, b: np.concatenate([a, b]), *ends)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(alone)]
    return paths, jax.tree.leaves(mine), jax.tree.leaves(alone)


def test_training_a_device_s_replicates_in_chunks_changes_no_result(tmp_path):
    """The runner trains each device's replicates CPU_CHUNK at a time (issue 27: they stay
    in cache), through ``lax.map``. The tiny sweep's 8 replicates, 4 a device in chunks of
    2, end a window with every array of the carry and every window metric bit for bit
    those of the same replicates trained 2 a device at once (the sweep's own batches and
    program). That a replicate's training does not depend on how many share its vmap is
    the integration tier's test below, and the reproduce-check's at the sweeps' sizes."""
    from mjx_reach.training.parallel import chunk_size

    assert chunk_size(4, 2) == 2  # two chunks: the lax.map path
    paths, chunked, alone = _train_one_window_four_a_device(tmp_path, chunk=2)
    for path, a, b in zip(paths, chunked, alone, strict=True):
        assert np.array_equal(a, b), path


@pytest.mark.integration  # a window program of its own: 4 replicates a device, unchunked
def test_a_replicate_s_training_does_not_depend_on_how_many_share_its_device(tmp_path):
    """4 a device all at once (no chunks) against 2 a device: bit for bit, every array of
    the carry and every window metric (MIN_REPLICATES_PER_DEVICE: from two on)."""
    paths, four, two = _train_one_window_four_a_device(tmp_path, chunk=None)
    for path, a, b in zip(paths, four, two, strict=True):
        assert np.array_equal(a, b), path


def test_a_device_s_replicates_run_in_equal_chunks_near_the_wanted_size():
    from mjx_reach.training.parallel import chunk_size

    assert [chunk_size(n, 16) for n in (8, 16, 32, 40, 48, 17, 128)] == [8, 16, 16, 20, 16, 17, 16]
    assert chunk_size(128, None) == 128  # no chunk wanted (accelerators)
    assert chunk_size(6, 2) == 2 and chunk_size(9, 2) == 3  # never under two per device


@pytest.mark.slow  # the tiny sweep again on one device (every other test runs on two)
def test_one_device_against_two(tiny_results, tmp_path):
    """Two CPU devices shard the batch; one device runs it whole. Equal within 1e-4
    relative (XLA may vectorise differently); in practice bitwise here."""
    spec, out = tiny_results
    assert len(jax.local_devices()) == 2
    one = tmp_path / "one"
    run_sweep(spec, one, devices=jax.local_devices()[:1])
    assert_same_results(out, one, exact=False)


def test_directory_in_use_or_not_empty_is_refused(tiny_results, tmp_path):
    spec, out = tiny_results
    with pytest.raises(ResultsError, match="not empty"):
        run_sweep(spec, out)
    from mjx_reach.sweep.store import exclusive_lock

    busy = tmp_path / "busy"
    with exclusive_lock(busy):
        code = subprocess.run(
            [
                sys.executable,
                "-m",
                "mjx_reach.cli",
                "sweep",
                str(spec),
                "--out",
                str(busy),
                "--resume",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            cwd=REPO,
        )
    assert code.returncode == 2 and "in use by another sweep" in code.stderr


@pytest.mark.slow  # a second process compiles the batch again; resume is also tested in-process
def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path):
    spec = write_spec(tmp_path, "long.toml", seconds=60.0, window=100, ckpt=3, eval_every=0)
    reference = tmp_path / "reference"
    run_sweep(spec, reference)
    killed = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "mjx_reach.cli",
        "--devices",
        "2",
        "sweep",
        str(spec),
        "--out",
        str(killed),
        "--quiet",
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoints = killed / "checkpoints"
    deadline = time.time() + 300
    while time.time() < deadline and not (checkpoints.exists() and any(checkpoints.glob("*.npz"))):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert any(checkpoints.glob("*.npz")), "no checkpoint was written before the kill"
    assert not list((killed / "shards").glob("*/DONE"))  # killed mid-batch
    assert status(killed)["status"] == "running" and not status(killed)["running"]
    # no half-written files anywhere
    assert not [p for p in killed.rglob("*.tmp")]
    resumed = subprocess.run(cmd + ["--resume"], cwd=REPO, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert_same_results(reference, killed, exact=True)
    assert not any(checkpoints.glob("*.npz"))
    assert status(killed)["cells_done"] == 8


def test_divergent_replicate_is_flagged_and_the_others_finish(tmp_path):
    """A huge critic learning rate blows the weights up at the first non-zero TD error,
    i.e. at the first touch (weights start at 0, so every value is 0 until a reward).
    Exactly the eta = 1e9 cells that touched something are flagged; the rest finish."""
    spec = write_spec(tmp_path, extra="[overrides]\neta_critic_expert = [0.06, 1e9]\n")
    spec_text = spec.read_text().replace('gating = ["rank", "softmax"]', 'gating = ["rank"]')
    spec.write_text(spec_text)
    out = tmp_path / "div"
    run_sweep(spec, out)
    cells = pd.read_parquet(out / "cells.parquet").set_index("cell_id")
    curves = pd.read_parquet(out / "curves.parquet")
    touches = (
        curves[curves["metric"].isin(["handle_touches", "cup_touches"])]
        .groupby("cell_id")["value"]
        .sum()
        .reindex(cells.index, fill_value=0.0)
    )
    should_diverge = (cells["eta_critic_expert"] == 1e9) & (touches > 0)
    assert should_diverge.sum() >= 1, "no eta = 1e9 replicate touched anything; lengthen the run"
    assert ((cells["status"] == "diverged") == should_diverge).all()
    diverged = cells[should_diverge]
    assert diverged["diverged_step"].notna().all() and (diverged["diverged_step"] < 400).all()
    healthy = cells[~should_diverge]
    assert (healthy["status"] == "done").all() and healthy["diverged_step"].isna().all()
    ev = pd.read_parquet(out / "eval.parquet")
    ok = ev[ev["cell_id"].isin(healthy.index)]
    assert len(ok) > 0 and np.isfinite(ok["success"]).all()
    assert status(out)["diverged"] == int(should_diverge.sum())


@pytest.mark.slow  # a local Dask cluster whose workers compile the batch again
def test_dask_executor_equals_local(tmp_path):
    """Two batches on a local cluster of two worker processes (each with two CPU devices,
    as here, so that they compile the same program): the same tables as the local
    executor."""
    pytest.importorskip("distributed")
    spec = write_spec(tmp_path)
    local = tmp_path / "local"
    run_sweep(spec, local)
    dask_out = tmp_path / "dask"
    SweepRun(load_spec(spec), spec.read_text(), dask_out).run(
        executor="dask", progress=False, worker_devices=2
    )
    assert len(list((dask_out / "shards").glob("*/DONE"))) == 2
    assert_same_results(local, dask_out, exact=True)


def test_status_command(tiny_results, capsys, tmp_path):
    _, out = tiny_results
    assert cli_main(["status", str(out)]) == 0
    assert "cells 8/8 done" in capsys.readouterr().out
    assert cli_main(["status", str(tmp_path / "missing")]) == 2
    assert "no such results directory" in capsys.readouterr().err
    (tmp_path / "foreign").mkdir()
    assert cli_main(["status", str(tmp_path / "foreign")]) == 2
    assert "not an mjx-reach results directory" in capsys.readouterr().err


# ------------------------------------------------------------------ diagnosis
def test_diagnose_replays_the_sweep_replicate_exactly(tiny_results):
    """The tracer replays a cell's training step by step: its actor gates, averaged per
    condition over the first window, equal the sweep's logged window means."""
    from mjx_reach.tools.diagnose import summarise, trace_cell

    spec_path, out = tiny_results
    cell = next(
        c
        for c in load_spec(spec_path).cells()
        if c.experiment == "two" and c.gating == "rank" and c.seed == 0
    )
    trace = trace_cell(cell, steps=100)  # the first window
    assert trace.gates.shape == (100, 4) and trace.expert_actions.shape == (100, 4, 2)
    np.testing.assert_allclose(trace.gates.sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(trace.responsibility.sum(-1), 1.0, rtol=1e-5)
    curves = pd.read_parquet(out / "curves.parquet")
    first = curves[(curves["cell_id"] == cell.cell_id) & (curves["window"] == 0)]
    for c, condition in enumerate(("left", "centre", "right")):
        mask = trace.condition == c
        if not mask.any():
            continue
        for k in range(4):
            logged = first.loc[first["metric"] == f"actor_gate/{condition}/{k}", "value"].item()
            assert trace.gates[mask, k].mean() == pytest.approx(logged, rel=1e-5)
    table = summarise(trace, block=30)
    assert list(table["steps"].unique()) == ["0-30", "30-60", "60-90", "90-100"]
    assert (table[["distance_0", "distance_1", "executed_to_posture"]] >= 0).all().all()
    assert table["n"].sum() == 100


def test_diagnose_command(capsys):
    code = cli_main(
        [
            "diagnose",
            "--experiment",
            "one",
            "--experts",
            "4",
            "--seconds",
            "20",
            "--window-steps",
            "100",
            "--steps",
            "100",  # the replay test's length: the same traced program
            "--block",
            "30",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "top_expert" in printed and "0-30" in printed and "right" in printed
    assert cli_main(["diagnose", "--set", "nonsense=1", "--steps", "5"]) == 2
    assert "nonsense" in capsys.readouterr().err


# ------------------------------------------------------------------ sequences, knock-outs
SEQUENCES = """
name = "seq"
window_steps = 100
seeds = 2
n_experts = [4]
gating = ["rank", "softmax"]
experiments = [["right"]]
train_seconds = 20.0
knockouts = true
checkpoint_every = 1
max_batch = 4

[sequences.right-only]
phases = [{conditions = ["right"], seconds = 20.0}]

[sequences.left-then-right]
phases = [{conditions = ["left"], seconds = 10.0}, {conditions = ["right"], seconds = 10.0}]
"""


@pytest.fixture(scope="module")
def sequence_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("seq")
    spec = tmp / "seq.toml"
    spec.write_text(SEQUENCES)
    out = tmp / "results"
    run_sweep(spec, out)
    return spec, out


def test_a_one_phase_sequence_equals_the_experiment_bitwise(sequence_results):
    """The sequence of one phase on the right handle and the experiment ["right"] are
    the same training run: every curve and test value equal, seed by seed."""
    _, out = sequence_results
    t = tables(out)
    cells = t["cells"].set_index("cell_id")
    assert set(cells.loc[cells["experiment"] == "left-then-right", "phases"]) == {
        "left:10|right:10"
    }
    for name in ("curves", "eval"):
        frame = t[name].merge(cells[["experiment", "gating", "seed"]], on="cell_id")
        frame = frame[frame["window"] > 0] if name == "eval" else frame  # 0: sequences only
        keys = ["gating", "seed", *(["condition"] if name == "eval" else ["metric"]), "window"]
        plain = frame[frame["experiment"] == "right"].drop(columns=["cell_id", "experiment"])
        one = frame[frame["experiment"] == "right-only"].drop(columns=["cell_id", "experiment"])
        pd.testing.assert_frame_equal(
            plain.sort_values(keys).reset_index(drop=True),
            one.sort_values(keys).reset_index(drop=True),
            check_exact=True,
        )


def test_sequences_are_tested_at_the_start_and_every_phase_end(sequence_results):
    """Tests after window 0 (untrained), 2 (the end of the 10 s left phase: 200 steps),
    and the final one (4); the left phase's windows draw only left trials."""
    _, out = sequence_results
    t = tables(out)
    assert sorted(t["eval"]["window"].unique()) == [0, 2, 4]
    seq = t["cells"].loc[t["cells"]["experiment"] == "left-then-right", "cell_id"]
    curves = t["curves"][t["curves"]["cell_id"].isin(seq)]
    steps = curves.pivot_table(index=["cell_id", "window"], columns="metric", values="value")
    first = steps.xs(0, level="window")
    assert (first["condition_steps/left"] == 100).all() and (
        first["condition_steps/right"] == 0
    ).all()
    last = steps.xs(3, level="window")
    assert (last["condition_steps/left"] == 0).all()


def test_knockout_table(sequence_results):
    """A row per cell, condition and knocked-out network; the removed expert is the one
    that led the intact final test, and the success without it is what was measured."""
    _, out = sequence_results
    t = tables(out)
    k = t["knockouts"]
    assert set(k["network"]) == {"actor", "critic", "both"}
    assert len(k) == 3 * 3 * len(t["cells"])
    final = t["eval"][t["eval"]["window"] == 4].set_index(["cell_id", "condition"])
    actor = k[k["network"] == "actor"].set_index(["cell_id", "condition"])
    assert (actor["removed_actor_expert"] == final.loc[actor.index, "actor_expert"]).all()
    assert (actor["removed_critic_expert"] == -1).all()
    assert (actor["actor_expert"] != actor["removed_actor_expert"]).all()
    assert np.allclose(actor["intact_success"], final.loc[actor.index, "success"])
    assert ((k["success"] >= 0) & (k["success"] <= 1)).all()


def test_resume_across_a_phase_boundary_equals_the_uninterrupted_run(
    sequence_results, tmp_path, monkeypatch
):
    """Stopped right at the end of the first phase (window 2) and again one window into
    the second, resumed each time: every table equals the uninterrupted run's."""
    import functools

    from mjx_reach.sweep import runner

    spec_path, reference = sequence_results
    out = tmp_path / "resumed"
    run_batch = runner.run_batch
    for i, stop in enumerate((2, 1)):
        monkeypatch.setattr(
            runner, "run_batch", functools.partial(run_batch, stop_after_windows=stop)
        )
        run_sweep(spec_path, out, resume=i > 0)
        assert not list((out / "shards").glob("*/DONE")) and list(
            (out / "checkpoints").glob("*.npz")
        )
    monkeypatch.setattr(runner, "run_batch", run_batch)
    run_sweep(spec_path, out, resume=True)
    assert_same_results(reference, out)


def test_every_run_length_shares_one_init_program_and_gets_its_own_carry():
    """The runner compiles one ``init`` per static config, not per run length: the carry
    it gives a run of 20 s is bit for bit the carry of a program built for 20 s, and a run
    of 10 s of the same config uses the very same program (issue 27: fewer programs)."""
    import dataclasses

    import jax.numpy as jnp

    from mjx_reach.sweep.runner import compiled_for
    from mjx_reach.training.parallel import replicate_map, shard_replicates
    from mjx_reach.training.train import Params, TrainConfig, experiment_mask

    devices = jax.local_devices()
    config = TrainConfig(
        agent=TrainConfig().agent.__class__(n_experts=4), train_seconds=20.0, window_steps=100
    )
    short = dataclasses.replace(config, train_seconds=10.0)
    fns, fns_short = compiled_for(config, devices), compiled_for(short, devices)
    assert fns.init_any_length is fns_short.init_any_length
    n = 2 * len(devices)
    keys = jax.random.split(jax.random.key(3), n)
    params = jax.tree.map(lambda x: np.broadcast_to(x, (n, *np.shape(x))), Params())
    phases = np.broadcast_to(experiment_mask(["left", "right"]), (n, 3))
    keys, params, phases = shard_replicates((keys, params, phases), devices)
    carry = fns.init(keys, params, phases)
    own = replicate_map(fns.trainer.init, devices)(keys, params, phases)
    paths = [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_leaves_with_path(carry)]
    for path, a, b in zip(paths, jax.tree.leaves(carry), jax.tree.leaves(own), strict=True):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        assert a.sharding == b.sharding and np.array_equal(np.asarray(a), np.asarray(b)), path
    assert set(np.asarray(carry.total_steps)) == {config.total_steps}
    assert set(np.asarray(fns_short.init(keys, params, phases).total_steps)) == {200}


def test_damaged_and_foreign_checkpoints(tmp_path, capsys):
    """A truncated latest checkpoint falls back to the previous one (one line on stderr);
    one written for another carry is refused by name, never loaded."""
    from mjx_reach.sweep import checkpoint
    from mjx_reach.training.train import Params, TrainConfig, Trainer, experiment_mask

    trainer = Trainer(TrainConfig(train_seconds=1.0, window_steps=5))
    carry = jax.jit(trainer.init)(jax.random.key(0), Params(), experiment_mask(["right"]))
    path = tmp_path / "b.npz"
    checkpoint.save(path, carry, 1, {"steps": [np.zeros(2)]})
    moved = carry._replace(step=carry.step + 7)
    checkpoint.save(path, moved, 2, {"steps": [np.zeros(2), np.ones(2)]})
    assert checkpoint.previous_path(path).exists()
    restored = checkpoint.restore(path, carry, ["steps"])
    assert restored.next_window == 2 and int(restored.carry.step) == 7
    path.write_bytes(path.read_bytes()[:100])  # a truncated copy
    lines = []
    restored = checkpoint.restore(path, carry, ["steps"], warn=lines.append)
    assert restored.next_window == 1 and restored.source == checkpoint.previous_path(path)
    assert len(lines) == 1 and "damaged" in lines[0] and str(path) in lines[0]
    assert not path.exists()  # moved aside, out of the next save's way
    other = TrainConfig(agent=TrainConfig().agent.__class__(n_experts=2), train_seconds=1.0)
    template = jax.eval_shape(  # the carry's shapes are all a restore needs
        Trainer(other, trainer.world).init, jax.random.key(0), Params(), experiment_mask(["right"])
    )
    with pytest.raises(checkpoint.CheckpointMismatchError, match="carry.agent.actor_weights"):
        checkpoint.restore(checkpoint.previous_path(path), template, ["steps"])
    # the command line reports it in one line (a results directory that cannot be resumed)
    from mjx_reach.sweep.store import ResultsError

    assert issubclass(checkpoint.CheckpointMismatchError, ResultsError)


@pytest.mark.integration  # a trace program of its own; make test replays an experiment's cell
def test_diagnose_traces_a_sequence_cell_through_its_phases(sequence_results):
    """The tracer is the training loop: on a left-then-right cell, the first phase's
    trials are all left and the second's all right, and every window's mean gates equal
    the sweep's logged ones (the copy of the loop it replaced drew the first phase's
    conditions throughout)."""
    from mjx_reach.tools.diagnose import trace_cell

    spec_path, out = sequence_results
    cell = next(
        c
        for c in load_spec(spec_path).cells()
        if c.experiment == "left-then-right" and c.gating == "rank" and c.seed == 1
    )
    trace = trace_cell(cell, steps=400)
    later = trace.condition[200:]
    assert set(trace.condition[:200]) == {0} and 2 in later
    # the trial in progress at the boundary ends on the left; every later trial is right
    assert set(later[np.argmax(later == 2) :]) == {2}
    curves = pd.read_parquet(out / "curves.parquet")
    mine = curves[curves["cell_id"] == cell.cell_id]
    for window in range(4):
        steps = slice(100 * window, 100 * window + 100)
        for c in set(trace.condition[steps].tolist()):
            name = ("left", "centre", "right")[c]
            chosen = mine[(mine["window"] == window) & (mine["metric"] == f"actor_gate/{name}/0")]
            mask = trace.condition[steps] == c
            traced = trace.gates[steps, 0][mask].mean()
            assert traced == pytest.approx(chosen["value"].item(), rel=1e-5)
