"""Every numeric parameter declares what it admits, beside its definition."""

import math
from typing import NamedTuple

import pytest

from mjx_reach.agent import AgentParams
from mjx_reach.core.parameters import Choice, Range, declarations
from mjx_reach.sweep.spec import DECLARATIONS, SETTABLE
from mjx_reach.world.env import WorldParams
from mjx_reach.world.geometry import GeometryParams
from mjx_reach.world.perception import PerceptionParams

PARAMETER_TYPES = (AgentParams, WorldParams, PerceptionParams, GeometryParams)


@pytest.mark.parametrize("params_type", PARAMETER_TYPES, ids=lambda t: t.__name__)
def test_every_field_declares_what_it_admits_and_admits_its_default(params_type):
    declared = declarations(params_type)
    assert list(declared) == list(params_type._fields)
    for field, declaration in declared.items():
        default = params_type._field_defaults[field]
        if isinstance(declaration, Choice):
            assert declaration.admits(declaration.name(default)), field
        else:
            assert declaration.admits(default), field


def test_the_sweep_validates_against_exactly_these_declarations():
    fields = [f for t in PARAMETER_TYPES for f in t._fields]
    assert sorted(DECLARATIONS) == sorted(fields)
    assert "gating_kind" not in SETTABLE and "noise_reading" in SETTABLE
    assert sorted(SETTABLE) == sorted(set(fields) - {"gating_kind"})


def test_a_field_without_a_declaration_is_refused():
    class Loose(NamedTuple):
        rate: float = 1.0

    with pytest.raises(TypeError, match="Loose.rate declares no Range or Choice"):
        declarations(Loose)


def test_range_and_choice_admit_what_they_say():
    open_low = Range(0.0, 1.0, low_open=True)
    assert not open_low.admits(0.0) and open_low.admits(1e-9) and open_low.admits(1.0)
    assert not open_low.admits(1.5) and not open_low.admits(True) and not open_low.admits("1")
    assert Range(0.0).admits(1e300) and Range(0.0).high == math.inf
    assert open_low.describe() == "(0.0, 1.0]"
    choice = Choice({"a": 0, "b": 1})
    assert choice.admits("a") and not choice.admits("c") and not choice.admits(0)
    assert choice.code("b") == 1 and choice.name(1) == "b"
