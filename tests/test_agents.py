"""Saved agents (issue 20): files, the loader, re-tests that reproduce the sweep's tests,
videos, and training that starts from saved agents (to the last digit)."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import mjx_reach
from mjx_reach.cli import main as cli_main
from mjx_reach.sweep import SweepRun, parse_spec
from mjx_reach.sweep import agent_files as agents_lib

BASE = """
name = "{name}"
train_seconds = {seconds}
window_steps = 100
seeds = 2
experiments = {experiments}
n_experts = [4]
gating = ["rank"]
checkpoint_every = 1
{extra}
[trajectories]
seeds = []
"""


def sweep(tmp_path: Path, name: str, seconds=10.0, experiments='["one", "two"]', extra=""):
    text = BASE.format(name=name, seconds=seconds, experiments=experiments, extra=extra)
    import tomllib

    out = tmp_path / name
    SweepRun(parse_spec(tomllib.loads(text)), text, out).run(progress=False)
    return out


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agents")
    return sweep(tmp, "saved", seconds=20.0, extra="save_every = 2\nknockouts = true")


def test_every_finished_replicate_is_saved_with_its_config_and_code(saved):
    cells = pd.read_parquet(saved / "cells.parquet")
    files = sorted((saved / "agents").glob("*.npz"))
    assert sorted(p.stem for p in files) == sorted(cells["cell_id"])
    snapshots = sorted(p.name for p in (saved / "agents" / "snapshots").glob("*.npz"))
    assert snapshots == sorted(f"{c}.w0002.npz" for c in cells["cell_id"])
    with np.load(files[0]) as data:  # plain NumPy reads it, keyed by tree paths
        meta = json.loads(str(data["meta"]))
        names = set(data.files)
    assert {
        "carry.agent.actor_weights",
        "carry.agent.actor_traces",
        "carry.agent.noise_buffer",
        "carry.key",
        "carry.step",
        "carry.agent.critic_gate_weights",
    } <= names
    assert meta["window"] == 4 and meta["cell_id"] == files[0].stem
    assert meta["cell"]["n_experts"] == 4 and meta["cell"]["seed"] in (0, 1)
    assert meta["code"]["source_digest"]


def test_load_agents_selects_and_checks(saved):
    loaded = mjx_reach.load_agents(saved, experiment="two", n_experts=4)
    assert len(loaded) == 2 and {a.cell.seed for a in loaded} == {0, 1}
    agent = loaded[0]
    assert agent.carry.agent.actor_weights.shape[:2] == (4, 2)
    assert int(agent.carry.step) == 400 and agent.window == 4
    assert agent.params["noise_reading"] == "calibrated" and agent.cell.gating == "rank"
    snap = mjx_reach.load_agents(saved, window=2, cell_id=agent.cell_id)[0]
    assert int(snap.carry.step) == 200
    assert not np.array_equal(snap.carry.agent.actor_weights, agent.carry.agent.actor_weights)


@pytest.mark.parametrize(
    "selection, words",
    [
        ({"colour": "red"}, "no column 'colour'"),
        ({"seed": 99}, "no cell matches"),
        ({"cell_id": "nope"}, "no cell 'nope'"),
    ],
)
def test_load_agents_bad_selection(saved, selection, words):
    with pytest.raises(agents_lib.AgentError, match=words):
        mjx_reach.load_agents(saved, **selection)


def test_a_damaged_or_foreign_agent_file_is_one_clear_error(saved, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(saved, copy)
    cell_id = pd.read_parquet(copy / "cells.parquet").query("n_experts == 4")["cell_id"].iloc[0]
    path = agents_lib.agent_path(copy, cell_id)
    arrays, meta = agents_lib.read_agent_file(path)
    arrays["carry.agent.actor_weights"] = arrays["carry.agent.actor_weights"][:1]
    agents_lib.save_agent(path, arrays, meta)
    with pytest.raises(agents_lib.AgentError, match="actor_weights is float32"):
        mjx_reach.load_agents(copy, cell_id=cell_id)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(agents_lib.AgentError, match="damaged agent file"):
        mjx_reach.load_agents(copy, cell_id=cell_id)


def test_retest_reproduces_the_sweeps_tests_exactly(saved, tmp_path, capsys):
    """The re-test of the trained conditions gives the final test's success, and the
    top-expert knock-outs give knockouts.parquet's, to the last trial."""
    out = tmp_path / "retest.parquet"
    code = cli_main(
        ["test", str(saved), "--knockout", "none", "actor:top", "critic:top", "--out", str(out)]
    )
    assert code == 0, capsys.readouterr().err
    table = pd.read_parquet(out)
    assert {"cell_id", "condition", "success", "knockout"} <= set(table.columns)
    ev = pd.read_parquet(saved / "eval.parquet")
    final = ev[(ev["window"] == ev["window"].max()) & ev["in_experiment"]]
    intact = table[table["knockout"] == "none"].merge(final, on=["cell_id", "condition"])
    assert len(intact) == len(final) and (intact["success_x"] == intact["success_y"]).all()
    ko = pd.read_parquet(saved / "knockouts.parquet")
    ko = ko[ko["in_experiment"] & (ko["network"] != "both")]
    ko = ko.assign(knockout=ko["network"] + ":top")
    both = table.merge(ko, on=["cell_id", "condition", "knockout"])
    assert len(both) == len(ko) > 0
    assert (both["success_x"] == both["success_y"]).all()
    assert (both["removed_actor_expert_x"] == both["removed_actor_expert_y"]).all()


def test_retest_on_untrained_conditions_and_expert_indices(saved, tmp_path):
    out = tmp_path / "t.parquet"
    cell_id = pd.read_parquet(saved / "cells.parquet").query("n_experts == 4")["cell_id"].iloc[0]
    assert (
        cli_main(
            [
                "test",
                str(saved),
                "--cells",
                cell_id,
                "--conditions",
                "centre,a135",
                "--knockout",
                "both:1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = pd.read_parquet(out)
    assert list(table["condition"]) == ["centre", "a135"]
    assert list(table["angle"]) == [270.0, 135.0] and not table["trained"].any()
    assert (table["removed_actor_expert"] == 1).all() and (table["actor_expert"] != 1).all()
    assert (table["removed_critic_expert"] == 1).all() and (table["critic_expert"] != 1).all()


def test_more_handles_than_the_world_has_conditions_go_in_several_calls(saved, tmp_path):
    """The re-test runs on the sweep's test program, three handles a call (the world's
    conditions): five handles take two calls, and each row, top-expert knock-outs
    included, is what the handle gives in a call of its own group."""
    from mjx_reach.trained.retest import retest

    cell_id = pd.read_parquet(saved / "cells.parquet").query("experiment == 'two'")["cell_id"]
    selection = {"cell_id": cell_id.iloc[0]}
    knockouts = ["none", "actor:top", "critic:1"]
    five = ["right", "a135", "left", "a300", "centre"]
    together = retest(saved, conditions=five, knockouts=knockouts, **selection)
    assert list(together["condition"]) == five * 3  # the padding's copies dropped
    alone = pd.concat(
        [
            retest(saved, conditions=five[:3], knockouts=knockouts, **selection),
            retest(saved, conditions=five[3:], knockouts=knockouts, **selection),
        ]
    )
    key = ["knockout", "condition"]
    pd.testing.assert_frame_equal(
        together.sort_values(key).reset_index(drop=True),
        alone.sort_values(key).reset_index(drop=True),
    )
    top = together[together["knockout"] == "actor:top"].set_index("condition")
    intact = together[together["knockout"] == "none"].set_index("condition")
    assert (top["removed_actor_expert"] == intact["actor_expert"]).all()
    assert (together.loc[together["knockout"] == "critic:1", "removed_critic_expert"] == 1).all()


def test_a_knock_out_that_removes_every_expert_is_refused():
    from mjx_reach.trained.retest import parse_knockout

    assert parse_knockout("actor:top", 2) == ("actor", "top")
    with pytest.raises(agents_lib.AgentError, match="removes every expert"):
        parse_knockout("actor:top", 1)
    with pytest.raises(agents_lib.AgentError, match="removes every expert"):
        parse_knockout("both:0,1", 2)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--cells", "0000000000000000"], "no cell '0000000000000000'"),
        (["--conditions", "nowhere"], "unknown condition 'nowhere'"),
        (["--knockout", "actor:9"], "no expert 9"),
        (["--out", "{tmp}/missing/t.parquet"], "no directory"),
    ],
)
def test_test_command_bad_input_is_one_line(saved, tmp_path, capsys, args, words):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "t.parquet")]
    assert cli_main(["test", str(saved), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not list(tmp_path.rglob("*.parquet"))


def test_without_agents_and_missing_directories(tmp_path, capsys):
    plain = sweep(tmp_path, "plain", extra="save_agents = false")
    assert not (plain / "agents").exists()
    assert cli_main(["test", str(plain), "--out", str(tmp_path / "t.parquet")]) == 2
    assert "no saved agents" in capsys.readouterr().err
    assert cli_main(["test", str(tmp_path / "nowhere"), "--out", str(tmp_path / "t.parquet")]) == 2
    assert "no such results directory" in capsys.readouterr().err


@pytest.mark.integration  # the clip's trials are checked in make test (below); this encodes
def test_watch_writes_a_video_of_the_trials(saved, tmp_path, capsys):
    import imageio.v3 as iio

    cell_id = pd.read_parquet(saved / "cells.parquet").query("n_experts == 4")["cell_id"].iloc[0]
    out = tmp_path / "clip.gif"
    code = cli_main(
        [
            "watch",
            str(saved),
            "--cell",
            cell_id,
            "--condition",
            "right",
            "--starts",
            "2",
            "--snapshot",
            "2",
            "--out",
            str(out),
        ]
    )
    printed = capsys.readouterr()
    assert code == 0, printed.err
    frames = iio.imread(out, index=None)
    n = int(printed.out.split(" frames")[0])
    assert frames.shape[0] == n and n >= 2
    assert (
        cli_main(
            [
                "watch",
                str(saved),
                "--cell",
                cell_id,
                "--condition",
                "right",
                "--out",
                str(tmp_path / "no" / "clip.mp4"),
            ]
        )
        == 2
    )
    assert "no directory" in capsys.readouterr().err
    assert (
        cli_main(
            [
                "watch",
                str(saved),
                "--cell",
                "bad",
                "--condition",
                "right",
                "--out",
                str(tmp_path / "c.mp4"),
            ]
        )
        == 2
    )
    assert "no cell 'bad'" in capsys.readouterr().err


def test_watch_clip_matches_the_test(saved):
    """The clip's trials are the grid test's: their outcomes are those of the re-test
    of the same starts (a touch ends each trial on the handle)."""
    from mjx_reach.trained.watch import rollout_clip

    agent = mjx_reach.load_agents(saved, experiment="one", n_experts=4, seed=0)[0]
    clip = rollout_clip(agent, "right", starts=64)
    tested = pd.read_parquet(saved / "eval.parquet")
    final = tested[(tested["cell_id"] == agent.cell_id) & (tested["condition"] == "right")]
    assert clip.outcome.count("handle") == int(final["n_success"].iloc[-1])
    assert clip.qpos.shape[1] == 2 and clip.actor_gates.shape[1] == 4


def test_training_from_a_snapshot_ends_with_the_uninterrupted_agent(saved, tmp_path):
    """Started from the snapshot after window 2 of a 4-window run, schedules continuing,
    the run ends with the very agent (every array, to the last bit) and the same curves
    (the same cells in the same batches: each cell matched by its own experiment)."""
    out = sweep(
        tmp_path,
        "continued",
        seconds=20.0,
        extra=f'init_from = "{saved}"\ninit_window = 2\nknockouts = true',
    )
    ref_cells = pd.read_parquet(saved / "cells.parquet")
    new_cells = pd.read_parquet(out / "cells.parquet")
    key = ["experiment", "seed", "n_experts"]
    pairs = ref_cells.merge(new_cells, on=key, suffixes=("_ref", "_new"))
    assert len(pairs) == 4
    for _, row in pairs.iterrows():
        a, _ = agents_lib.read_agent_file(agents_lib.agent_path(saved, row["cell_id_ref"]))
        b, _ = agents_lib.read_agent_file(agents_lib.agent_path(out, row["cell_id_new"]))
        assert a.keys() == b.keys()
        differ = [name for name in a if not np.array_equal(a[name], b[name])]
        assert not differ, (row["experiment"], row["n_experts"], row["seed"], differ)
    curves_ref = pd.read_parquet(saved / "curves.parquet")
    curves_new = pd.read_parquet(out / "curves.parquet")
    assert sorted(set(curves_new["window"])) == [2, 3]
    row = pairs.iloc[-1]
    ref = curves_ref[(curves_ref["cell_id"] == row["cell_id_ref"]) & (curves_ref["window"] >= 2)]
    new = curves_new[curves_new["cell_id"] == row["cell_id_new"]]
    pd.testing.assert_frame_equal(
        ref.drop(columns="cell_id").reset_index(drop=True),
        new.drop(columns="cell_id").reset_index(drop=True),
        check_exact=True,
    )
    manifest = json.loads((out / "manifest.json").read_text())
    (resolved,) = [r for r in manifest["resolved"].values()][:1]
    assert resolved["init"]["schedules"] == "continue" and resolved["init"]["window"] == 2


def test_restart_keeps_the_weights_and_starts_the_schedules_anew(saved, tmp_path):
    import tomllib

    import jax

    from mjx_reach.sweep.init import initial_carry
    from mjx_reach.sweep.plan import batch_inputs, plan_batches
    from mjx_reach.sweep.runner import compiled_for
    from mjx_reach.training.parallel import shard_replicates

    text = BASE.format(
        name="r",
        seconds=10.0,
        experiments='["two"]',
        extra=f'init_from = "{saved}"\ninit_schedules = "restart"\ninit_experiment = "one"',
    )
    spec = parse_spec(tomllib.loads(text))
    batch = [b for b in plan_batches(spec) if b.cells[0].n_experts == 4][0]
    fns = compiled_for(batch.train_config(4.0), jax.local_devices())  # the sweeps' program
    config = fns.trainer.config
    inputs = batch_inputs(batch, len(jax.local_devices()), fns.trainer.world)
    fresh = jax.device_get(fns.init(*shard_replicates(inputs, jax.local_devices())))
    carry, first = initial_carry(spec, list(batch.cells), fresh, config.total_steps, 100)
    assert first == 0 and (np.asarray(carry.step) == 0).all()
    source = mjx_reach.load_agents(saved, experiment="one", n_experts=4, seed=0)[0]
    np.testing.assert_array_equal(carry.agent.actor_weights[0], source.carry.agent.actor_weights)
    np.testing.assert_array_equal(carry.agent.actor_traces, fresh.agent.actor_traces)


@pytest.mark.parametrize(
    "experiments, extra, words",
    [
        ('["three"]', 'init_from = "{saved}"', "choose one with init_experiment"),
        ('["two"]', 'init_from = "{saved}"\ninit_experiment = "three"', "has no agent for cell"),
        ('["two"]', 'init_from = "{saved}"\ninit_window = 3', "missing, needed by"),
        ('["two"]', 'init_from = "{tmp}/nowhere"', "no such results directory"),
        ('["two"]', "init_window = 2", "set only with init_from"),
    ],
)
def test_init_from_bad_sources_are_refused_in_one_line(
    saved, tmp_path, capsys, experiments, extra, words
):
    spec = tmp_path / "init.toml"
    body = BASE.format(name="i", seconds=20.0, experiments=experiments, extra=extra)
    spec.write_text(body.replace("{saved}", str(saved)).replace("{tmp}", str(tmp_path)))
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_init_from_an_agent_of_another_shape_names_the_cell(saved, tmp_path, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(saved, copy)
    cells = pd.read_parquet(copy / "cells.parquet")
    target = cells.query("n_experts == 4 and experiment == 'two' and seed == 0")["cell_id"].item()
    path = agents_lib.agent_path(copy, target)
    arrays, meta = agents_lib.read_agent_file(path)
    arrays["carry.agent.critic_weights"] = arrays["carry.agent.critic_weights"][:, :10]
    agents_lib.save_agent(path, arrays, meta)
    spec = tmp_path / "init.toml"
    spec.write_text(
        BASE.format(
            name="i",
            seconds=20.0,
            experiments='["two"]',
            extra=f'init_from = "{copy}"\ninit_schedules = "restart"',
        )
    )
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "critic_weights" in err and "init_from: cell" in err
    assert not out.exists()
