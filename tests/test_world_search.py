"""The world search (issue 29): worlds as variants that move the sweep's own conditions,
their refusals, the pattern's rule seed by seed, the committed report from its committed
rows, and the report end to end on a tiny search (two worlds, one seed, seconds of
training; CI's integration tier)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_reach.analysis import world_search as ws
from mjx_reach.sweep import SpecError, SweepRun
from mjx_reach.sweep.plan import plan_batches
from mjx_reach.sweep.spec import parse_spec

REPO = Path(__file__).resolve().parents[1]

TINY = """
name = "tiny_search"
train_seconds = 2.5
window_steps = 25
seeds = [7]
experiments = [["h_a", "h_b"]]
n_experts = [1, 2]
[conditions]
h_a = { angle = 20 }
h_b = { angle = 200 }
[trajectories]
seeds = []
[variants.wide]
handle_distance = 0.06
angles = { h_a = 300, h_b = 120 }
[variants.narrow]
handle_distance = 0.06
angles = { h_a = 240, h_b = 300 }
"""
# Two experts, not the search's four (the analysis reads any n_experts > 1 as the
# multi-expert half): the tiny search then runs on the programs of
# tests/test_geometry.py's named sweep, the same static world (tests/conftest.py).


def test_pair_shape_by_hand():
    assert ws.pair_shape(180.0, 0.0) == (180.0, 270.0) or ws.pair_shape(180.0, 0.0) == (
        180.0,
        90.0,
    )
    assert ws.pair_shape(225.0, 315.0) == (90.0, 270.0)
    assert ws.pair_shape(315.0, 225.0) == (90.0, 270.0)
    assert ws.pair_shape(60.0, 225.0) == (165.0, 142.5)
    assert ws.pair_shape(350.0, 10.0) == (20.0, 0.0)
    assert ws.arc_angles(350.0, 10.0, 3) == [350.0, 0.0, 10.0]


def _ev(rows):
    """Final tests by hand: (variant, seed, n_experts, condition, success, actor)."""
    return pd.DataFrame(
        [
            {
                "variant": v,
                "seed": s,
                "n_experts": n,
                "conditions": "h_a+h_b",
                "condition": c,
                "success": x,
                "actor_expert": e,
            }
            for v, s, n, c, x, e in rows
        ]
    )


def test_the_patterns_rule_seed_by_seed():
    """1E: one >= 75 % and the other <= 25 %; 4E: both >= 85 % with actors apart; the
    whole pattern needs both halves in the same seed."""
    ev = _ev(
        [
            # seed 0: the whole pattern
            ("w", 0, 1, "h_a", 0.80, 0),
            ("w", 0, 1, "h_b", 0.20, 0),
            ("w", 0, 4, "h_a", 0.90, 1),
            ("w", 0, 4, "h_b", 0.86, 2),
            # seed 1: 1E half only (4E actors shared)
            ("w", 1, 1, "h_a", 0.10, 0),
            ("w", 1, 1, "h_b", 0.75, 0),
            ("w", 1, 4, "h_a", 0.95, 3),
            ("w", 1, 4, "h_b", 0.95, 3),
            # seed 2: lenient 1E (<= 50 %) but not the paper's (the other is 74 %)
            ("w", 2, 1, "h_a", 0.74, 0),
            ("w", 2, 1, "h_b", 0.40, 0),
            ("w", 2, 4, "h_a", 0.85, 0),
            ("w", 2, 4, "h_b", 0.90, 1),
            # seed 3: the 4E misses a handle by a hair
            ("w", 3, 1, "h_a", 0.90, 0),
            ("w", 3, 1, "h_b", 0.25, 0),
            ("w", 3, 4, "h_a", 0.849, 0),
            ("w", 3, 4, "h_b", 0.90, 1),
        ]
    )
    seeds = ws.seeds_of(ev).set_index("seed")
    assert seeds["one_expert_pattern"].tolist() == [True, True, False, True]
    assert seeds["one_expert_lenient"].tolist() == [True, True, True, True]
    assert seeds["four_expert_half"].tolist() == [True, False, True, False]
    assert seeds["whole_pattern"].tolist() == [True, False, False, False]
    shapes = pd.DataFrame(
        [
            {
                "world": "w",
                "handle_distance": 0.06,
                "separation": 90.0,
                "rotation": 270.0,
                "gaze_inside_min": 4.0,
            }
        ]
    )
    table = ws.world_table(seeds.reset_index(), shapes)
    row = table.iloc[0]
    assert (row["whole_pattern"], row["one_expert_pattern"], row["four_expert_half"]) == (1, 3, 2)
    # 1 of 4 with its Wilson interval
    np.testing.assert_allclose(
        [row["whole_pattern_low"], row["whole_pattern_high"]], [0.0456, 0.6994], atol=1e-4
    )
    assert ws.k_of_n(1, 4) == "1/4 (25 %, [5, 70])"


def _spec(text):
    return parse_spec(tomllib.loads(text), "tiny.toml")


def test_worlds_of_one_shape_share_one_batch():
    batches = plan_batches(_spec(TINY))
    # 1E and 4E: two programs, each running both worlds
    assert sorted(b.size for b in batches) == [2, 2]
    assert all({c.variant for c in b.cells} == {"wide", "narrow"} for b in batches)


@pytest.mark.parametrize(
    ("angles", "words"),
    [
        ("{ h_a = 240, h_b = 270 }", "closer than their touch zones allow"),
        ("{ h_x = 240 }", "field 'variants.bad.angles.h_x'"),
    ],
)
def test_a_bad_world_is_refused_naming_it(angles, words):
    text = TINY + f"[variants.bad]\nhandle_distance = 0.06\nangles = {angles}\n"
    with pytest.raises(SpecError) as err:
        _spec(text)
    message = str(err.value)
    assert words in message and "\n" not in message
    if "touch" in words:
        assert "in world 'bad'" in message and "variants.bad.angles.h_b" in message


def test_a_handle_out_of_reach_or_inside_the_cup_is_refused():
    far = TINY + "[variants.far]\ncup_y = 0.38\nangles = { h_a = 90, h_b = 180 }\n"
    with pytest.raises(SpecError, match="out of the arm's reach"):
        _spec(far)
    inside = TINY + "[variants.inside]\nhandle_distance = 0.01\nangles = { h_a = 90, h_b = 0 }\n"
    with pytest.raises(SpecError, match="inside the cup"):
        _spec(inside)


def test_the_eye_window_check_measures_in_grid_spacings():
    """The canonical left and right handles sit 3.3 spacings inside the window along its
    long axis (0.25 / 1.5 of 20); a handle far beyond them falls outside."""
    from mjx_reach.world.geometry import Arm, GeometryError, GeometryParams, check_geometry

    arm = Arm.from_mjcf()
    inside = arm.gaze_inside(GeometryParams(), [180.0, 0.0])
    np.testing.assert_allclose(inside, [20 * 0.25 / 1.5] * 2, atol=1e-9)
    # 15 cm from the cup, towards the robot's right: the handle is seen 1.6 spacings in
    far = GeometryParams(handle_distance=0.15)
    np.testing.assert_allclose(arm.gaze_inside(far, [310.0]), [1.58], atol=0.01)
    with pytest.raises(GeometryError, match="1.6 grid spacings inside the eye map's window"):
        check_geometry(arm, far, {"h": 310.0})
    check_geometry(arm, GeometryParams(handle_distance=0.1), {"h": 310.0})  # 2.44 spacings


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("search") / "results"
    SweepRun(_spec(TINY), TINY, out).run(progress=False)
    return out


@pytest.mark.integration  # its sweep compiles the 1-expert programs of a world of its own
def test_the_report_of_a_tiny_search(tiny_results, tmp_path):
    report = ws.build([tiny_results], tmp_path, mechanism="wide", mechanism_dir=tiny_results)
    text = report.read_text()
    assert "## The search" in text and "wide" in text and "narrow" in text
    table = pd.read_csv(tmp_path / "search_worlds.csv").set_index("world")
    assert table.loc["wide", "separation"] == 180.0 and table.loc["narrow", "separation"] == 60.0
    assert table.loc["narrow", "rotation"] == 270.0
    assert (table["seeds"] == 1).all()
    seeds = pd.read_csv(tmp_path / "search_seeds.csv")
    assert set(seeds["world"]) == {"wide", "narrow"} and len(seeds) == 2
    # the table's counts are the per-seed rows' counts
    for world, g in seeds.groupby("world"):
        assert table.loc[world, "whole_pattern"] == g["whole_pattern"].sum()
    assert (tmp_path / "world_search_map.png").stat().st_size > 0
    fields = pd.read_csv(tmp_path / "mechanism_fields.csv")
    assert (
        set(fields["shown"]) == {"h_a", "h_b"}
        and (fields[["to_h_a_cm", "to_h_b_cm"]] > 0).all().all()
    )
    arc = pd.read_csv(tmp_path / "mechanism_arc.csv")
    np.testing.assert_allclose(sorted(arc["angle"]), sorted(ws.arc_angles(300.0, 120.0)))
    # the exported per-seed data alone give the same tables (no curves, no agents there)
    data = tmp_path / "data" / "results"
    assert {p.name for p in data.iterdir()} == {"manifest.json", "cells.parquet", "eval.parquet"}
    again = tmp_path / "again"
    ws.build([data], again)
    for name in ("search_seeds.csv", "search_worlds.csv"):
        assert (again / name).read_bytes() == (tmp_path / name).read_bytes()


def test_the_committed_report_s_tables_are_what_its_committed_rows_give(tmp_path):
    """The world search's committed report against its committed per-seed rows: its
    command in sweeps/studies.toml, run on the rows in place of the results, writes every
    table byte for byte, the mechanism's left out (it reads saved agents, which are not
    committed). This runs the report's code in make test; the tiny search above runs it
    on a sweep's own results, mechanism included, in CI's integration tier."""
    import contextlib

    from mjx_reach.cli import main
    from mjx_reach.reproduce import load_studies

    studies = load_studies(REPO / "sweeps" / "studies.toml")
    (command,) = [c for s in studies.study for c in s.commands if c.argv[1] == "world-search"]
    rows = {s.results: s.rows for s in studies.study if s.rows}
    argv, args = [], iter(command.argv[1:])
    for arg in args:
        if arg in ("--mechanism", "--mechanism-dir", "--out"):
            next(args)
            continue
        argv.append(rows.get(arg, arg))
    assert [a for a in argv if a.startswith("results/")] == []
    with contextlib.chdir(REPO):
        assert main([*argv, "--out", str(tmp_path)]) == 0
    committed = REPO / "docs" / "results" / "world_search"
    tables = sorted(p.name for p in tmp_path.glob("*.csv"))
    assert {"search_worlds.csv", "confirmation_worlds.csv", "table1_paper_like.csv"} <= set(tables)
    for name in tables:
        assert (tmp_path / name).read_bytes() == (committed / name).read_bytes(), name


def test_a_directory_that_is_no_search_is_refused(tmp_path, capsys):
    from mjx_reach.cli import main

    assert main(["world-search", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing" in capsys.readouterr().err

    class NoPair:
        directory = "results/paper"

        def final_eval(self):
            return _ev([("", 0, 1, "left", 0.5, 0)]).assign(conditions="left+right")

    with pytest.raises(
        ws.SearchError, match="results/paper: no finished cells of the experiment h_a"
    ):
        ws.seed_rows(NoPair())


def test_a_pruned_4e_half_is_not_run_and_the_whole_follows_the_1e_half():
    """The coarse grid ran the 4E model only where the 1E half appeared: a world without
    it has the whole pattern at 0 of n (implied) and its 4E half 'not run'; a world with
    the 1E half but no 4E run has neither."""
    ev = _ev(
        [
            ("none", 0, 1, "h_a", 0.5, 0), ("none", 0, 1, "h_b", 0.5, 0),
            ("none", 1, 1, "h_a", 0.9, 0), ("none", 1, 1, "h_b", 0.9, 0),
            ("some", 0, 1, "h_a", 0.9, 0), ("some", 0, 1, "h_b", 0.1, 0),
            ("some", 1, 1, "h_a", 0.9, 0), ("some", 1, 1, "h_b", 0.9, 0),
        ]
    )  # fmt: skip
    shapes = pd.DataFrame(
        [
            {"world": w, "handle_distance": 0.06, "separation": 90.0, "rotation": 270.0,
             "gaze_inside_min": 4.0}
            for w in ("none", "some")
        ]
    )  # fmt: skip
    table = ws.world_table(ws.seeds_of(ev), shapes).set_index("world")
    assert table.loc["none", "whole_pattern"] == 0 and np.isnan(
        table.loc["none", "four_expert_half"]
    )
    assert table.loc["some", "one_expert_pattern"] == 1
    assert np.isnan(table.loc["some", "whole_pattern"]) and table.loc["some", "4E_seeds"] == 0
    shown = ws.display_table(table.reset_index()).set_index("world")
    assert shown.loc["none", ws.HALVES["four_expert_half"]] == "not run"
    assert shown.loc["some", ws.HALVES["whole_pattern"]] == "not run"


NAMED = """
name = "named"
world = "paper_like"
seeds = [6000, 6031]
experiments = [["h_a", "h_b"], ["h_a", "h_b", "h_c"]]
n_experts = [1, 4]
train_seconds = 8000.0
window_steps = 1000
[trajectories]
seeds = []
"""


def test_the_named_world_is_the_confirmed_world_exactly():
    """``world = "paper_like"`` resolves, cell for cell, to the confirmation's configurations
    (the search's d6_s180_r180 on the same seeds): the same parameters, world and program,
    only the variant's label differs. So its results are the confirmation's."""
    from mjx_reach.sweep import load_spec

    named = {(c.experiment, c.n_experts, c.seed): c for c in _spec(NAMED).cells()}
    confirmed = [
        *load_spec("sweeps/world_search_confirm.toml").cells(),
        *load_spec("sweeps/world_search_confirm_three.toml").cells(),
    ]
    matched = 0
    for cell in confirmed:
        mine = named.get((cell.experiment, cell.n_experts, cell.seed))
        if mine is None:
            continue
        theirs = cell.resolved()
        assert theirs.pop("variant") == "d6_s180_r180"
        assert mine.resolved() == theirs and mine.static_key == cell.static_key
        matched += 1
    assert matched == 6  # two seeds x (1E, 4E two handles; 4E three handles)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (
            'world = "nowhere"',
            "field 'world': unknown world 'nowhere'; named worlds: ['paper_like']",
        ),
        (
            'world = "paper_like"\n[conditions]\nh_a = { angle = 45 }',
            "field 'conditions.h_a': world 'paper_like' sets it",
        ),
        (
            'world = "paper_like"\n[overrides]\nhandle_distance = 0.05',
            "field 'overrides.handle_distance': world 'paper_like' sets it",
        ),
    ],
)
def test_a_named_world_is_refused_naming_the_field(text, words):
    body = 'name = "n"\nseeds = 1\nexperiments = [["h_a", "h_b"]]\n'
    with pytest.raises(SpecError) as err:
        _spec(text.split("\n", 1)[0] + "\n" + body + "\n".join(text.split("\n")[1:]))
    assert words in str(err.value) and "\n" not in str(err.value)


def test_the_default_world_is_not_the_named_one():
    spec = _spec('name = "d"\nseeds = 1\nexperiments = ["two"]\n')
    assert spec.named_world is None and spec.condition_names == ["left", "centre", "right"]
    (cell, *_) = spec.cells()
    assert cell.geometry.handle_distance == 0.04
