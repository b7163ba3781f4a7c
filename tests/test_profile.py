"""`mjx-reach bench --profile`: every executed thunk is charged to one part of the step, by
the named scopes and MJX's function names in the compiled program's metadata."""

import json

import pytest

from mjx_reach.cli import main as cli_main
from mjx_reach.tools import profile

STEP = "jit(f)/vmap()/while/body/closed_call/world/while/body/closed_call/step/forward"
LOOP = "jit(f)/vmap()/while/body"
SUBSTEPS = f'metadata={{op_name="{LOOP}/closed_call/world/while"}}'
HLO = f"""\
%body.1 (p: f32[4]) -> f32[4] {{
  %p = f32[4]{{0}} parameter(0)
  %ls = f32[4]{{0}} multiply(%p, %p), metadata={{op_name="{STEP}/solve/while/body/while/body/mul"}}
  %newton = f32[4]{{0}} add(%ls, %p), metadata={{op_name="{STEP}/solve/while/body/add"}}
  %kin = f32[4]{{0}} sine(%newton), metadata={{op_name="{STEP}/fwd_position/sin"}}
  %agent_op = f32[4]{{0}} add(%kin, %kin), metadata={{op_name="{LOOP}/closed_call/agent/add"}}
  %dot.7 = f32[4]{{0}} dot(%agent_op, %agent_op)
  %eyes = f32[4]{{0}} exp(%dot.7), metadata={{op_name="jit(f)/vmap(perception)/exp"}}
  ROOT %glue = f32[4]{{0}} select(%eyes, %eyes), metadata={{op_name="{LOOP}/jit(_where)/select_n"}}
}}

ENTRY %main (a: f32[4]) -> f32[4] {{
  %a = f32[4]{{0}} parameter(0)
  %draw = f32[4]{{0}} add(%a, %a), metadata={{op_name="jit(f)/vmap(draws)/add"}}
  ROOT %while.3 = f32[4]{{0}} while(%draw), condition=%cond.1, body=%body.1, {SUBSTEPS}
}}
"""


def test_ops_are_charged_to_the_parts_their_metadata_names():
    names = profile.op_names(HLO)
    parts = {name: profile.part_of(op_name) for name, op_name in names.items() if op_name}
    assert parts["ls"] == "world: constraint solver, line search"
    assert parts["newton"] == "world: constraint solver, Newton step"
    assert parts["kin"] == "world: rest of the physics"
    assert parts["agent_op"] == "agent"
    assert parts["dot.7"] == "perception"  # no metadata of its own: its user's
    assert parts["eyes"] == "perception"
    assert parts["draw"] == "draws"
    assert parts["glue"] == "loop and metrics"
    assert profile.loops(HLO) == {"while.3"}


def test_attribute_sums_the_trace_by_part_and_skips_the_loops():
    events = [
        {"ph": "X", "name": "ls", "dur": 3000.0},
        {"ph": "X", "name": "ls", "dur": 1000.0},
        {"ph": "X", "name": "agent_op", "dur": 4000.0},
        {"ph": "X", "name": "while.3", "dur": 99000.0},  # encloses the others
        {"ph": "X", "name": "not an op", "dur": 5.0},
        {"ph": "i", "name": "glue", "dur": 7.0},  # not a duration event
    ]
    result = profile.attribute(events, HLO, control_steps=2)
    by_part = {p["part"]: p for p in result["parts"]}
    assert by_part["world: constraint solver, line search"]["ms"] == pytest.approx(4.0)
    assert by_part["world: constraint solver, line search"]["share"] == pytest.approx(0.5)
    assert by_part["world: constraint solver, line search"]["thunks_per_control_step"] == 1.0
    assert by_part["agent"]["share"] == pytest.approx(0.5)
    assert by_part["loop and metrics"]["ms"] == 0.0
    assert [p["part"] for p in result["parts"]] == list(profile.PARTS)


@pytest.mark.integration  # the bench's own program; make test parses a written-out HLO above
def test_profile_of_a_small_window_charges_every_part(tmp_path, capsys):
    assert cli_main(["bench", "--profile", "--quick", "--batch", "2", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "profile.json").read_text())
    assert "Where a training step's time goes" in capsys.readouterr().out
    assert result["control_steps_recorded"] == result["window_steps"] == 20
    parts = {p["part"]: p for p in result["parts"]}
    assert sum(p["share"] for p in parts.values()) == pytest.approx(1.0)
    for part in ("world: constraint solver, Newton step", "world: rest of the physics", "agent"):
        assert parts[part]["thunks_per_control_step"] > 0, part
    # the draws are made once per window, the physics at every step
    draws = parts["draws"]["thunks_per_control_step"]
    assert 0 < draws < parts["world: rest of the physics"]["thunks_per_control_step"]


def test_profile_refuses_an_empty_batch(capsys):
    assert cli_main(["bench", "--profile", "--batch", "0"]) != 0
    assert "--batch" in capsys.readouterr().err
