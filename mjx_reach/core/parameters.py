"""What a numeric parameter may be set to, declared beside the parameter itself.

Every field of the parameter pytrees (``WorldParams``, ``PerceptionParams``,
``AgentParams``) is annotated ``Annotated[<type>, Range(...)]`` or ``Annotated[<type>,
Choice(...)]``; :func:`declarations` reads them back, so the sweep file's validation
(``mjx_reach.sweep.spec``) and the tests see one list with no copy to keep in step::

    class WorldParams(NamedTuple):
        trial_timeout: Annotated[jax.Array | float, Range(0.0, inf, low_open=True)] = 4.0

A ``Choice`` is a named integer option (the gating kind, the reading of eq. 14): sweep
files name it, the pytree holds its traced integer, so its values share a compiled batch.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping


@dataclasses.dataclass(frozen=True)
class Range:
    """A real interval ``[low, high]``, open at ``low`` if ``low_open``."""

    low: float
    high: float = math.inf
    low_open: bool = False

    def admits(self, value) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if not math.isfinite(value):  # TOML has inf and nan; no parameter takes them
            return False
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    def describe(self) -> str:
        return f"{'(' if self.low_open else '['}{self.low}, {self.high}]"


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of a fixed set of named options, held in the pytree as its integer code."""

    codes: Mapping[str, int]
    settable: bool = True
    """False where a sweep file sets the option through its own axis (``gating``)."""

    def admits(self, value) -> bool:
        return isinstance(value, str) and value in self.codes

    def describe(self) -> str:
        return "one of " + ", ".join(repr(n) for n in self.codes)

    def code(self, name: str) -> int:
        return self.codes[name]

    def name(self, code: int) -> str:
        return {c: n for n, c in self.codes.items()}[int(code)]


Declaration = Range | Choice


def declarations(params_type: type) -> dict[str, Declaration]:
    """``{field: Range | Choice}`` of a parameter NamedTuple, in field order; a field
    without a declaration is a TypeError (every parameter must say what it admits)."""
    hints = typing.get_type_hints(params_type, include_extras=True)
    out: dict[str, Declaration] = {}
    for field in params_type._fields:
        metadata = getattr(hints[field], "__metadata__", ())
        found = [m for m in metadata if isinstance(m, Range | Choice)]
        if len(found) != 1:
            raise TypeError(f"{params_type.__name__}.{field} declares no Range or Choice")
        out[field] = found[0]
    return out
