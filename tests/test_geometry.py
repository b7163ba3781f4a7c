"""The world's geometry as sweep parameters (issue 19): layouts, named conditions, bad
geometry refused, the generalisation test, and the defaults bitwise as before."""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pandas as pd
import pytest

from mjx_reach.cli import main as cli_main
from mjx_reach.sweep import SweepRun, load_spec, parse_spec, plan_batches
from mjx_reach.sweep.plan import stack_params
from mjx_reach.world.env import World, gaze_angles
from mjx_reach.world.geometry import Arm, GeometryParams, angle_grid, cos_sin_degrees

REFERENCE = Path(__file__).parent / "data" / "default_geometry_reference.csv"
REFERENCE_SPEC = """
name = "geomref"
train_seconds = 5.0
window_steps = 25
seeds = 2
experiments = ["one", "two", "three"]
n_experts = [2]
gating = ["rank", "softmax"]
eval_every = 2
max_batch = 4
[trajectories]
seeds = []
"""


def reference_rows(out: Path) -> pd.DataFrame:
    """The rows of ``tests/data/default_geometry_reference.csv`` from a results directory
    (written by the same code at the commit before the geometry change, 7d0a0f9's parent
    a0f99ac; floats as exact hex)."""
    cells = pd.read_parquet(out / "cells.parquet")
    key = dict(
        zip(
            cells.cell_id,
            cells.experiment + "|" + cells.gating + "|" + cells.seed.astype(str),
            strict=True,
        )
    )
    ev = pd.read_parquet(out / "eval.parquet")
    ev = ev.assign(cell=ev.cell_id.map(key))[
        ["cell", "window", "condition", "n_success", "mean_time_to_touch", "cup_touches"]
    ]
    cu = pd.read_parquet(out / "curves.parquet")
    keep = [
        "reward_sum",
        "handle_touches",
        "actor_gate/left/0",
        "actor_gate/right/1",
        "critic_gate/right/0",
    ]
    cu = cu[cu.metric.isin(keep)]
    cu = cu.assign(cell=cu.cell_id.map(key))[["cell", "window", "metric", "value"]]
    rows = pd.concat(
        [
            ev.melt(id_vars=["cell", "window", "condition"]).assign(table="eval"),
            cu.rename(columns={"metric": "variable"}).assign(condition="", table="curves"),
        ]
    )
    rows = rows.sort_values(["table", "cell", "window", "condition", "variable"]).reset_index(
        drop=True
    )
    rows["value"] = rows["value"].astype(float).map(lambda v: v.hex())
    return rows[["cell", "window", "condition", "variable", "value", "table"]]


# CI's integration tier: the reference was written with 2 experts in windows of 25 steps,
# programs that no other test sweep compiles (they all share 4 experts in windows of 100).
@pytest.mark.integration
def test_the_default_geometry_is_bitwise_the_world_before_it(tmp_path):
    """A small sweep at the default geometry gives, to the last bit, the success counts,
    touch times, rewards and gates that the code before the geometry change gave."""
    spec_path = tmp_path / "ref.toml"
    spec_path.write_text(REFERENCE_SPEC)
    out = tmp_path / "results"
    SweepRun(load_spec(spec_path), REFERENCE_SPEC, out).run(progress=False)
    got = reference_rows(out)
    want = pd.read_csv(REFERENCE, keep_default_na=False, dtype={"condition": str})
    want = want[["cell", "window", "condition", "variable", "value", "table"]]
    pd.testing.assert_frame_equal(got.astype(str), want.astype(str), check_exact=True)


def test_default_layout_is_the_mjcf_sites(world):
    m = world.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for c, name in enumerate(("left", "centre", "right")):
        site = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"handle_{name}")]
        np.testing.assert_array_equal(world.handle_poses[c], site)
        np.testing.assert_array_equal(
            world.default_layout.handle_pos[c], site[:2].astype(np.float32)
        )
    np.testing.assert_array_equal(
        world.default_layout.cup_pos, world.mjcf_cup_pos[:2].astype(np.float32)
    )
    assert GeometryParams() == GeometryParams(*world.mjcf_cup_pos[:2], 0.04)
    assert cos_sin_degrees(270.0) == (0.0, -1.0) and angle_grid(90) == (0.0, 90.0, 180.0, 270.0)


def test_another_geometry_moves_handles_grid_and_gaze(world):
    geometry = GeometryParams(cup_x=0.0, cup_y=0.28, handle_distance=0.06)
    layout = world.layout(geometry, (180.0, 270.0, 0.0, 135.0))
    np.testing.assert_allclose(
        layout.handle_pos,
        [[-0.06, 0.28], [0.0, 0.22], [0.06, 0.28], [-0.06 / 2**0.5, 0.28 + 0.06 / 2**0.5]],
        atol=1e-7,
    )
    np.testing.assert_array_equal(layout.cup_pos, np.float32([0.0, 0.28]))
    # every test start is clear of every touch zone of this geometry
    for c in range(4):
        gap_handle, gap_cup = world.planar_gaps(
            np.asarray(world.planar_hand_position(jnp.asarray(layout.test_grid[c]))),
            layout.handle_pos[c],
            layout.cup_pos,
        )
        assert gap_handle.min() >= world.config.grid_clearance - 1e-5
        assert gap_cup.min() >= world.config.grid_clearance - 1e-5
    assert not np.array_equal(layout.test_grid[0], world.default_layout.test_grid[0])
    # the eye fixates the handle of the trial's condition
    state = world.reset_to(None, layout.test_grid[3, 0], 3, layout)
    want = gaze_angles(world.eye_pos, np.array([*layout.handle_pos[3], world.handle_height]))
    np.testing.assert_allclose(np.asarray(state.gaze), want, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(state.cup_pos), layout.cup_pos)
    # the eye map's window follows the geometry (centred on its three canonical handles)
    assert not np.allclose(layout.gaze_low, world.default_layout.gaze_low)


def test_touch_uses_the_layout_cup(world):
    """A hand placed on the moved cup touches it (reward -0.2); at the MJCF's cup it does
    not."""
    geometry = GeometryParams(cup_x=0.1, cup_y=0.22)
    layout = world.layout(geometry)
    hand_target = np.array([0.1 - 0.02, 0.22])  # 2 cm from the moved cup's centre
    q = world.posture_for_hand(hand_target)
    state = world.reset_to(None, q, 2, layout)
    step = world.jitted.step  # compiled once per world (the session's world fixture)
    _, reward, terminated, _ = step(world_params(), state, jnp.asarray(q, jnp.float32))
    assert bool(terminated) and float(reward) == pytest.approx(-0.2)
    plain = world.reset_to(None, q, 2)
    _, reward, _, _ = step(world_params(), plain, jnp.asarray(q, jnp.float32))
    assert float(reward) == 0.0


def world_params():
    from mjx_reach.world.env import WorldParams

    return WorldParams()


BAD = {
    "cup over the shoulder": (
        "[overrides]\ncup_x = 0.0\ncup_y = 0.03",
        "overrides.cup_x",
        "shoulder",
    ),
    "handle inside the cup": (
        "[overrides]\nhandle_distance = 0.01",
        "overrides.handle_distance",
        "inside the cup",
    ),
    "out of reach": ("[overrides]\ncup_y = 0.38", "overrides.cup_y", "out of the arm's reach"),
    "handle too far": (
        "[overrides]\nhandle_distance = 0.18",
        "overrides.handle_distance",
        "out of the arm's reach",
    ),
    "far condition out of reach": (
        "[conditions]\nback = { angle = 90 }\n[overrides]\ncup_y = 0.33",
        "conditions.back.angle",
        "out of the arm's reach",
    ),
    "variant out of reach": ("[variants.far]\ncup_y = 0.38", "variants.far.cup_y", "reach"),
    "unknown condition": ('experiments = [["left", "far_left"]]', "experiments.0", "far_left"),
    "duplicate angle": (
        "[conditions]\nalso_left = { angle = -180 }",
        "conditions.also_left.angle",
        "same angle",
    ),
    "a paper name redefined": (
        "[conditions]\nleft = { angle = 170 }",
        "conditions",
        "paper's conditions",
    ),
    "mjx contact with a moved cup": (
        '[world]\ncontact_mode = "mjx"\n[overrides]\ncup_y = 0.27',
        "overrides.cup_y",
        "mjx",
    ),
    "generalisation without angles": (
        "[generalisation]\nangles = []",
        "generalisation",
        "every_degrees",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_geometry_is_refused_in_one_line_and_writes_nothing(tmp_path, capsys, case):
    text, field, words = BAD[case]
    experiments = "" if text.startswith("experiments") else 'experiments = ["two"]\n'
    spec = tmp_path / "bad.toml"
    spec.write_text(f'name = "bad"\ntrain_seconds = 1.0\n{experiments}{text}\n')
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(spec) in err and field in err and words in err, err
    assert not out.exists()


NAMED = """
name = "named"
train_seconds = 2.5
window_steps = 25
seeds = 1
experiments = [["left", "h_a"]]
n_experts = [2]
max_batch = 4
[conditions]
h_a = { angle = 100 }
h_b = { angle = 200 }
[variants.as_named]
trial_timeout = 4.0
[variants.turned]
angles = { h_a = 60 }
[sequences.left-then-h_a]
phases = [{ conditions = ["left"], seconds = 1.25 }, { conditions = ["h_a"], seconds = 1.25 }]
[overrides]
handle_distance = [0.04, 0.05]
[generalisation]
angles = [0, 180, 45]
[trajectories]
seeds = [0]
"""
# The world search's tiny sweep (tests/test_world_search.py) has the same static world
# (conditions h_a and h_b after the paper's three), 2 experts, windows of 25 steps and
# batches of 2 replicates per device: its 2-expert programs are these (tests/conftest.py
# runs the two files on one worker, this one first).


@pytest.fixture(scope="module")
def named_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("named")
    out = tmp / "results"
    SweepRun(parse_spec_text(NAMED), NAMED, out).run(progress=False)
    return out


def parse_spec_text(text):
    import tomllib

    return parse_spec(tomllib.loads(text))


def test_named_conditions_and_geometries_share_one_batch():
    """The plan and the layouts, without running the sweep (make test); the sweep's
    results are checked below, in CI's integration tier (the named world's programs are
    its own: five conditions)."""
    spec = parse_spec_text(NAMED)
    assert spec.condition_names == ["left", "centre", "right", "h_a", "h_b"]
    batches = plan_batches(spec)
    # two geometries x two experiments x two worlds (h_a at 100 and at 60 degrees): one
    # static shape, so one program, in batches of max_batch cells
    assert len({c.static_key for b in batches for c in b.cells}) == 1
    assert [b.size for b in batches] == [4, 4]
    world = World(batches[0].train_config(4.0).world)
    assert world.condition_names == ("left", "centre", "right", "h_a", "h_b")
    cells = tuple(c for b in batches for c in b.cells)
    params = stack_params(cells, world)
    assert params.layout.handle_pos.shape == (8, 5, 2)
    offset = np.asarray(params.layout.handle_pos[:, 3] - params.layout.cup_pos, np.float64)
    distances = np.linalg.norm(offset, axis=-1)
    np.testing.assert_allclose(sorted(set(np.round(distances, 6))), [0.04, 0.05], atol=1e-6)
    angles = np.degrees(np.arctan2(offset[:, 1], offset[:, 0]))
    want = [60.0 if c.variant == "turned" else 100.0 for c in cells]
    np.testing.assert_allclose(angles, want, atol=1e-4)
    # the canonical handles stay where they were in every world
    left = np.asarray(params.layout.handle_pos[:, 0] - params.layout.cup_pos)
    np.testing.assert_allclose(left[:, 1], 0.0, atol=1e-7)


@pytest.mark.integration
def test_a_sweep_trains_and_tests_its_named_conditions(named_results):
    cells = pd.read_parquet(named_results / "cells.parquet")
    assert (cells["status"] == "done").all()
    ev = pd.read_parquet(named_results / "eval.parquet")
    assert set(ev["condition"]) == {"left", "centre", "right", "h_a", "h_b"}
    trained = ev[ev["in_experiment"]].groupby("cell_id")["condition"].apply(set)
    assert all(s == {"left", "h_a"} for s in trained)
    curves = pd.read_parquet(named_results / "curves.parquet")
    assert "condition_steps/h_a" in set(curves["metric"])
    traj = pd.read_parquet(named_results / "trajectories.parquet")
    assert "h_a" in set(traj["condition"])


@pytest.mark.integration
def test_generalisation_at_a_trained_angle_is_the_test_itself(named_results):
    """The generalisation test runs the grid test's trials: at the left handle's angle
    (180) it gives exactly the final test's success on left."""
    gen = pd.read_parquet(named_results / "generalisation.parquet")
    assert sorted(set(gen["angle"])) == [0.0, 45.0, 180.0]
    assert gen["reachable"].all() and (gen["n_starts"] == 64).all()
    ev = pd.read_parquet(named_results / "eval.parquet")
    final = ev[ev["window"] == ev["window"].max()]
    left = final[final["condition"] == "left"].set_index("cell_id")["success"]
    at_left = gen[gen["angle"] == 180.0].set_index("cell_id")["success"]
    pd.testing.assert_series_equal(at_left.sort_index(), left.sort_index(), check_names=False)
    assert (gen[gen["angle"] == 180.0]["from_trained"] == 0).all()
    cells = pd.read_parquet(named_results / "cells.parquet").set_index("cell_id")
    turned = cells.loc[gen["cell_id"], "variant"].to_numpy() == "turned"
    at_0 = gen["angle"].to_numpy() == 0.0
    # from the nearest trained handle: h_a at 60 (turned) or 100 degrees
    np.testing.assert_allclose(gen["from_trained"][at_0 & turned], 60.0, atol=0)
    np.testing.assert_allclose(gen["from_trained"][at_0 & ~turned], 100.0, atol=0)


@pytest.mark.integration
def test_report_on_a_sweep_with_its_own_conditions(named_results, tmp_path):
    """The report runs on conditions of the sweep's own (issue 29's found-on-the-way
    crash in initial_allocation), and its step-0 allocation is each world's own."""
    from mjx_reach.analysis.allocation import initial_allocation, separation_table
    from mjx_reach.analysis.report import build_report
    from mjx_reach.analysis.results import load_results

    out = build_report(named_results, tmp_path / "report", agents=False)
    text = out.read_text() if out.is_file() else (out / "report.md").read_text()
    assert "left+h_a" in text
    results = load_results(named_results)
    table = separation_table(results)
    assert set(table["experiment"]) == {"left+h_a"}
    assert table["seeds"].sum() == 4  # 2 distances x 2 worlds, one seed
    # step 0's top expert of h_a: computed in the cell's world, so it may differ
    # between the worlds; each equals the one the cell's eye map gives (checked against
    # training's own initialisation in test_analysis)
    cells = results.done[results.done["experiment"] == "left+h_a"]
    start = initial_allocation(cells)
    assert list(start.columns) == ["left", "h_a"] and start.notna().all().all()


def test_arm_reach_check(world):
    arm = Arm.from_mjcf()
    assert arm.link_lengths == pytest.approx(world.link_lengths)
    assert arm.reachable(world.default_layout.handle_pos[2], world.default_layout.cup_pos)
    assert not arm.reachable(np.array([0.0, 0.6]), np.array([0.0, 0.65]))


def test_a_jax_user_can_vmap_over_layouts(world):
    """Two geometries in one vmapped reset: each replicate's handle is its own."""
    layouts = [world.layout(GeometryParams(handle_distance=d)) for d in (0.03, 0.06)]
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *layouts)
    states = jax.jit(jax.vmap(world.reset, in_axes=(None, 0, None, 0)))(
        world_params(), jax.random.split(jax.random.key(0), 2), 2, stacked
    )
    np.testing.assert_allclose(np.asarray(states.handle_pos)[:, 0], [0.07, 0.10], atol=1e-6)
