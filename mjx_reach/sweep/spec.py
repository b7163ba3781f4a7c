"""Sweep files: a TOML file of axes, validated with pydantic, resolved into cells.

A cell is one (static config, numeric parameters, experiment, seed); its id is a hash of
all of them. Example (``sweeps/smoke.toml``)::

    name = "smoke"
    train_seconds = 20.0
    window_steps = 100
    seeds = 2                        # a count (0..n-1) or a list of seeds
    experiments = ["one", "two"]     # one/two/three handles, or lists of conditions
    n_experts = [1, 4]
    gating = ["rank"]                # rank and/or softmax

    [overrides]                      # any numeric parameter; a list is an axis
    eta_actor_gate = [3.0, 1.0]

    [world]                          # static world settings
    substeps = 5

Every unknown key, wrong type or out-of-range value is a :class:`SpecError` whose message
names the file and the field.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from mjx_reach.agent import GATING_KINDS, AgentParams
from mjx_reach.parameters import Choice, Declaration, declarations
from mjx_reach.perception import PerceptionParams
from mjx_reach.world import CONDITIONS, WorldParams

NAMED_EXPERIMENTS: dict[str, tuple[str, ...]] = {
    "one": ("right",),
    "two": ("left", "right"),
    "three": ("left", "centre", "right"),
}
"""The paper's experiments (Table 1: one condition is the right handle)."""

PARAMETER_TYPES = {"agent": AgentParams, "world": WorldParams, "perception": PerceptionParams}
"""The parameter pytrees, by the group name of ``Params``."""
PARAMETER_GROUPS: dict[str, str] = {
    field: group for group, cls in PARAMETER_TYPES.items() for field in cls._fields
}
DECLARATIONS: dict[str, Declaration] = {
    field: declaration
    for cls in PARAMETER_TYPES.values()
    for field, declaration in declarations(cls).items()
}
"""What each parameter admits, as declared beside it (:mod:`mjx_reach.parameters`)."""
SETTABLE = tuple(
    f for f, d in DECLARATIONS.items() if not (isinstance(d, Choice) and not d.settable)
)
"""The parameters a sweep's ``overrides`` or ``variants`` may set."""


class SpecError(ValueError):
    """A sweep file that cannot be run; the message is one line naming file and field."""


class WorldSpec(BaseModel):
    """Static world settings (they set the compiled program)."""

    model_config = ConfigDict(extra="forbid")
    control_period: Annotated[float, Field(gt=0, le=1.0)] = 0.05
    substeps: Annotated[int, Field(ge=1, le=1000)] = 5
    contact_mode: Literal["geometric", "mjx"] = "geometric"


class TrajectorySpec(BaseModel):
    """Which replicates keep their noise-free hand trajectories (Fig. 5)."""

    model_config = ConfigDict(extra="forbid")
    seeds: list[Annotated[int, Field(ge=0)]] = [0]


Number = float | int
Setting = Number | str
"""A parameter's value in a sweep file: a number, or an option's name (``Choice``)."""
ExperimentEntry = str | list[str]


class SweepSpec(BaseModel):
    """The contents of a sweep file."""

    model_config = ConfigDict(extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    train_seconds: Annotated[float, Field(gt=0, le=1e6)] = 8000.0
    window_steps: Annotated[int, Field(ge=1, le=1_000_000)] = 1000
    seeds: Annotated[int, Field(ge=1, le=100_000)] | list[Annotated[int, Field(ge=0)]] = 1
    experiments: Annotated[list[ExperimentEntry], Field(min_length=1)] = ["one"]
    n_experts: Annotated[list[Annotated[int, Field(ge=1, le=64)]], Field(min_length=1)] = [4]
    gating: Annotated[list[Literal["rank", "softmax"]], Field(min_length=1)] = ["rank"]
    overrides: dict[str, Setting | list[Setting]] = {}
    variants: dict[
        Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.+-]+$")],
        dict[str, Setting],
    ] = {}
    """Named sets of parameter values, one axis: ``[variants.literal-75]`` then ``noise_reading
    = "literal"`` and ``noise_max = 75`` run every other cell of the sweep once under each
    set (for settings that a product of ``overrides`` axes would waste cells on)."""
    world: WorldSpec = WorldSpec()
    trajectories: TrajectorySpec = TrajectorySpec()
    checkpoint_every: Annotated[int, Field(ge=1)] = 10
    """Windows between two checkpoints of a batch."""
    eval_every: Annotated[int, Field(ge=0)] = 0
    """Windows between two intermediate evaluations (0: only after training)."""
    max_batch: Annotated[int, Field(ge=1, le=65536)] = 256
    """Largest number of cells in one compiled batch (bounds memory)."""

    @field_validator("seeds")
    @classmethod
    def _unique_seeds(cls, value):
        if isinstance(value, list):
            if not value:
                raise ValueError("the list of seeds is empty")
            if len(set(value)) != len(value):
                raise ValueError("seeds are repeated")
        return value

    @field_validator("experiments")
    @classmethod
    def _known_experiments(cls, value):
        for entry in value:
            if isinstance(entry, str):
                if entry not in NAMED_EXPERIMENTS:
                    raise ValueError(
                        f"unknown experiment {entry!r}; use one of {sorted(NAMED_EXPERIMENTS)}"
                        " or a list of conditions"
                    )
            else:
                if not entry:
                    raise ValueError("an experiment's list of conditions is empty")
                bad = [c for c in entry if c not in CONDITIONS]
                if bad:
                    raise ValueError(f"unknown condition(s) {bad}; use {list(CONDITIONS)}")
                if len(set(entry)) != len(entry):
                    raise ValueError(f"condition repeated in {entry}")
        return value

    @field_validator("n_experts", "gating")
    @classmethod
    def _no_repeats(cls, value):
        if len(set(value)) != len(value):
            raise ValueError("values are repeated")
        return value

    @field_validator("overrides")
    @classmethod
    def _known_parameters(cls, value):
        for name, setting in value.items():
            values = setting if isinstance(setting, list) else [setting]
            if not values:
                raise ValueError(f"{name}: empty list")
            if len(set(values)) != len(values):
                raise ValueError(f"{name}: values are repeated")
            for v in values:
                _check_setting(name, v)
        return value

    @field_validator("variants")
    @classmethod
    def _known_variant_parameters(cls, value):
        seen: dict[tuple, str] = {}
        for variant, settings in value.items():
            for name, v in settings.items():
                try:
                    _check_setting(name, v)
                except ValueError as err:
                    raise ValueError(f"variant {variant!r}: {err}") from None
            key = tuple(sorted(settings.items()))
            if key in seen:
                raise ValueError(f"variants {seen[key]!r} and {variant!r} set the same values")
            seen[key] = variant
        return value

    @model_validator(mode="after")
    def _variants_apart_from_overrides(self):
        for variant, settings in self.variants.items():
            both = sorted(set(settings) & set(self.overrides))
            if both:
                raise ValueError(f"variant {variant!r} sets {both[0]!r}, which overrides also sets")
        return self

    # ---------------------------------------------------------------- resolution
    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

    def experiment_list(self) -> list[tuple[str, tuple[str, ...]]]:
        """(label, conditions) of each experiment, conditions in canonical order."""
        out = []
        for entry in self.experiments:
            if isinstance(entry, str):
                out.append((entry, NAMED_EXPERIMENTS[entry]))
            else:
                conditions = tuple(c for c in CONDITIONS if c in entry)
                out.append(("+".join(conditions), conditions))
        return out

    def override_grid(self) -> list[dict[str, Setting]]:
        names = sorted(self.overrides)
        axes = [
            self.overrides[n] if isinstance(self.overrides[n], list) else [self.overrides[n]]
            for n in names
        ]
        return [
            {n: _canonical(v) for n, v in zip(names, combo, strict=True)}
            for combo in itertools.product(*axes)
        ]

    def variant_list(self) -> list[tuple[str, dict[str, Setting]]]:
        """(name, settings) of each variant; one unnamed empty variant if there are none."""
        if not self.variants:
            return [("", {})]
        return [(n, {k: _canonical(v) for k, v in s.items()}) for n, s in self.variants.items()]

    def cells(self) -> list[Cell]:
        """Every cell of the sweep, in a fixed order.

        With one expert every gate is exactly 1 under either gating kind, so rank and
        softmax would train bitwise the same replicate twice: one-expert cells run once,
        under the first kind of ``gating``."""
        cells = []
        for (label, conditions), n_experts, gating, (
            variant,
            settings,
        ), overrides, seed in itertools.product(
            self.experiment_list(),
            self.n_experts,
            self.gating,
            self.variant_list(),
            self.override_grid(),
            self.seed_list,
        ):
            if n_experts == 1 and gating != self.gating[0]:
                continue
            cells.append(
                Cell(
                    experiment=label,
                    conditions=conditions,
                    n_experts=n_experts,
                    gating=gating,
                    variant=variant,
                    overrides={**settings, **overrides},
                    seed=seed,
                    train_seconds=self.train_seconds,
                    window_steps=self.window_steps,
                    world=self.world.model_dump(),
                )
            )
        ids = [c.cell_id for c in cells]
        if len(set(ids)) != len(ids):
            raise SpecError(f"{self.name}: two cells resolve to the same configuration")
        return cells

    def digest(self) -> str:
        """Hash of the resolved sweep (what --resume checks)."""
        return _hash(self.model_dump(mode="json"))


class Cell(BaseModel):
    """One replicate: static config, numeric parameters, experiment and seed."""

    model_config = ConfigDict(frozen=True)
    experiment: str
    conditions: tuple[str, ...]
    n_experts: int
    gating: str
    variant: str = ""
    overrides: dict[str, Setting]
    seed: int
    train_seconds: float
    window_steps: int
    world: dict[str, Any]

    @property
    def static_key(self) -> tuple:
        """Cells with equal static keys share one compiled batch."""
        return (
            self.n_experts,
            self.train_seconds,
            self.window_steps,
            tuple(sorted(self.world.items())),
        )

    def resolved(self) -> dict[str, Any]:
        """Every parameter value of the cell, defaults filled in (options by name)."""
        params: dict[str, Any] = {}
        for cls in PARAMETER_TYPES.values():
            for name, default in cls._field_defaults.items():
                declared = DECLARATIONS[name]
                if isinstance(declared, Choice):
                    if declared.settable:
                        params[name] = self.overrides.get(name, declared.name(default))
                else:
                    params[name] = float(self.overrides.get(name, default))
        out = {
            "experiment": self.experiment,
            "conditions": list(self.conditions),
            "n_experts": self.n_experts,
            "gating": self.gating,
            "seed": self.seed,
            "train_seconds": self.train_seconds,
            "window_steps": self.window_steps,
            "world": dict(sorted(self.world.items())),
            "params": params,
        }
        if self.variant:
            out["variant"] = self.variant
        return out

    @property
    def cell_id(self) -> str:
        return _hash(self.resolved())[:16]

    @property
    def gating_kind(self) -> int:
        return GATING_KINDS[self.gating]


def _check_setting(name: str, value) -> None:
    """ValueError naming ``name`` unless ``value`` is admissible for that parameter."""
    if name not in SETTABLE:
        hint = " (set it with the `gating` axis)" if name in DECLARATIONS else ""
        raise ValueError(f"unknown parameter {name!r}{hint}")
    declared = DECLARATIONS[name]
    if not declared.admits(value):
        where = "not" if isinstance(declared, Choice) else "outside"
        raise ValueError(f"{name} = {value!r} is {where} {declared.describe()}")


def _canonical(value: Setting) -> Setting:
    """Numbers as floats (so 75 and 75.0 are one cell), option names as they are."""
    return value if isinstance(value, str) else float(value)


def _hash(obj) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _field_path(loc: Sequence) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file; raises :class:`SpecError` with one clear line."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SpecError(f"{path}: no such sweep file") from None
    except OSError as err:
        raise SpecError(f"{path}: cannot read ({err.strerror})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"{path}: not valid TOML: {err}") from None
    return parse_spec(raw, source=str(path))


def parse_spec(raw: dict, source: str = "<spec>") -> SweepSpec:
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as err:
        first = err.errors()[0]
        field = _field_path(first["loc"])
        message = first["msg"]
        if first["type"] == "extra_forbidden":
            message = "unknown field"
        elif first["type"] == "missing":
            message = "required field is missing"
        extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
        raise SpecError(f"{source}: field '{field}': {message}{extra}") from None
    try:
        cells = spec.cells()
    except SpecError as err:
        raise SpecError(f"{source}: {err}") from None
    longest = max(c.resolved()["params"]["trial_timeout"] for c in cells)
    if longest > MAX_TRIAL_SECONDS:
        raise SpecError(
            f"{source}: field 'overrides.trial_timeout': {longest} s exceeds the "
            f"supported maximum of {MAX_TRIAL_SECONDS} s"
        )
    return spec


MAX_TRIAL_SECONDS = 10.0
"""Longest trial time-out a sweep may set (it sizes the noise-free test's scan)."""
