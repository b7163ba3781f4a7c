"""Sweep files: a TOML file of axes, validated with pydantic, resolved into cells.

A cell is one (static config, numeric parameters, experiment, seed); its id is a hash of
all of them. Example (``sweeps/smoke.toml``)::

    name = "smoke"
    train_seconds = 20.0
    window_steps = 100
    seeds = 2                        # a count (0..n-1) or a list of seeds
    experiments = ["one", "two"]     # one/two/three handles, or lists of conditions
    n_experts = [1, 4]
    gating = ["rank"]                # rank, softmax, top_k, ... (docs/model.md 3a)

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
from typing import Annotated, Any, Literal, NamedTuple

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
    model_validator,
)

from mjx_reach.agent import GATING_KINDS, AgentParams
from mjx_reach.core.names import CONDITIONS, EXPERIMENTS
from mjx_reach.core.parameters import Choice, Declaration, declarations
from mjx_reach.training.train import MAX_PHASES
from mjx_reach.world.env import WorldConfig, WorldParams, check_world_setting
from mjx_reach.world.geometry import (
    CANONICAL_ANGLES,
    NAMED_WORLDS,
    Arm,
    GeometryError,
    GeometryParams,
    angle_grid,
    check_angles,
)
from mjx_reach.world.geometry import check_geometry as check_arm_geometry
from mjx_reach.world.perception import PerceptionParams

NAMED_EXPERIMENTS: dict[str, tuple[str, ...]] = EXPERIMENTS
"""The paper's experiments (Table 1: one condition is the right handle)."""

PARAMETER_TYPES = {
    "agent": AgentParams,
    "world": WorldParams,
    "perception": PerceptionParams,
    "geometry": GeometryParams,
}
"""The parameter groups: the pytrees of ``Params`` by their names, and the geometry,
resolved on the host into ``Params.layout`` (:mod:`mjx_reach.world.geometry`)."""
GEOMETRY_FIELDS = GeometryParams._fields
ANGLES_KEY = "angles"
"""The key of a variant that moves the sweep's own conditions (``{name: degrees}``)."""
PARAMETER_GROUPS: dict[str, str] = {
    field: group for group, cls in PARAMETER_TYPES.items() for field in cls._fields
}
DECLARATIONS: dict[str, Declaration] = {
    field: declaration
    for cls in PARAMETER_TYPES.values()
    for field, declaration in declarations(cls).items()
}
"""What each parameter admits, as declared beside it (:mod:`mjx_reach.core.parameters`)."""
GATE_ONLY = (
    "rank_base",
    "softmax_temperature",
    "eta_actor_gate",
    "eta_critic_gate",
    "actor_gate_critic_mix",
    "init_gate_scale",
    "top_k",
    "gate_noise_scale",
    "anneal_temperature_start",
    "anneal_temperature_end",
)
"""Parameters that act only through the gates (no effect with one expert, whose gate is 1;
the gate weights still learn, but nothing reads them)."""
SETTABLE = tuple(
    f for f, d in DECLARATIONS.items() if not (isinstance(d, Choice) and not d.settable)
)
"""The parameters a sweep's ``overrides`` or ``variants`` may set."""


class SpecError(ValueError):
    """A sweep file that cannot be run; the message is one line naming file and field."""


class WorldSpec(BaseModel):
    """Static world settings (they set the compiled program), checked by the world's own
    ``check_world_setting``."""

    model_config = ConfigDict(extra="forbid")
    control_period: float = WorldConfig.control_period
    substeps: int = WorldConfig.substeps
    contact_mode: str = WorldConfig.contact_mode

    @field_validator("control_period", "substeps", "contact_mode")
    @classmethod
    def _admissible(cls, value, info):
        check_world_setting(info.field_name, value)
        return value


class PhaseSpec(BaseModel):
    """One phase of sequential training: its conditions and how long it lasts."""

    model_config = ConfigDict(extra="forbid")
    conditions: Annotated[list[str], Field(min_length=1)]
    seconds: Annotated[float, Field(gt=0, le=1e6)]

    @field_validator("conditions")
    @classmethod
    def _no_repeated_condition(cls, value):
        if len(set(value)) != len(value):
            raise ValueError(f"condition repeated in {value}")
        return value


class ConditionSpec(BaseModel):
    """A handle condition named by its angle around the cup (degrees counter-clockwise
    from +x: right 0, left 180, centre 270)."""

    model_config = ConfigDict(extra="forbid")
    angle: Annotated[float, Field(ge=-360.0, le=360.0)]


class GeneralisationSpec(BaseModel):
    """The noise-free grid test after training at handles never trained: every
    ``every_degrees`` around the cup, and/or at the listed ``angles`` (issue 19)."""

    model_config = ConfigDict(extra="forbid")
    every_degrees: Annotated[float, Field(gt=0.0, le=180.0)] | None = None
    angles: list[Annotated[float, Field(ge=-360.0, le=360.0)]] = []

    @model_validator(mode="after")
    def _some_angles(self):
        if self.every_degrees is None and not self.angles:
            raise ValueError("give every_degrees or angles")
        return self

    def angle_list(self) -> tuple[float, ...]:
        grid = angle_grid(self.every_degrees) if self.every_degrees else ()
        extra = tuple(float(a) % 360.0 for a in self.angles)
        return tuple(sorted(set(grid) | set(extra)))


class SequenceSpec(BaseModel):
    """Sequential training: phases run one after the other in one replicate; ``ability``
    says whether eq. 14's ability A rises once over the whole run (``"run"``, the default)
    or anew over each phase (``"phase"``)."""

    model_config = ConfigDict(extra="forbid")
    phases: Annotated[list[PhaseSpec], Field(min_length=1, max_length=MAX_PHASES)]
    ability: Literal["run", "phase"] = "run"

    @property
    def seconds(self) -> float:
        return float(sum(p.seconds for p in self.phases))


class ModelSpec(BaseModel):
    """One named model of a sweep's ``[models]`` axis: its number of experts, its gating
    kind and the parameters it sets (any other key: ``rank_base = 20``)."""

    model_config = ConfigDict(extra="allow")
    n_experts: Annotated[int, Field(ge=1, le=64)]
    gating: str = "rank"

    @field_validator("gating")
    @classmethod
    def _known_gating(cls, value):
        check_gating_name(value)
        return value

    @model_validator(mode="after")
    def _known_settings(self):
        for name, value in self.settings.items():
            if isinstance(value, bool) or not isinstance(value, int | float | str):
                raise ValueError(f"{name} = {value!r}: a number or an option's name")
            _check_setting(name, value)
        return self

    @property
    def settings(self) -> dict[str, Setting]:
        return dict(self.model_extra or {})


class TrajectorySpec(BaseModel):
    """Which replicates keep their noise-free hand trajectories (Fig. 5)."""

    model_config = ConfigDict(extra="forbid")
    seeds: list[Annotated[int, Field(ge=0)]] = [0]


Number = StrictFloat | StrictInt
Setting = Number | StrictStr
"""A parameter's value in a sweep file: a number, or an option's name (``Choice``)."""
ExperimentEntry = str | list[str]


class SweepSpec(BaseModel):
    """The contents of a sweep file."""

    model_config = ConfigDict(extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    train_seconds: Annotated[float, Field(gt=0, le=1e6)] = 8000.0
    window_steps: Annotated[int, Field(ge=1, le=1_000_000)] = 1000
    seeds: (
        Annotated[StrictInt, Field(ge=1, le=100_000)] | list[Annotated[StrictInt, Field(ge=0)]]
    ) = 1
    experiments: Annotated[list[ExperimentEntry], Field(min_length=1)] | None = None
    """Default ``["one"]``, or none at all when the sweep has ``sequences``."""
    sequences: dict[
        Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.+-]+$")],
        SequenceSpec,
    ] = {}
    """Sequential training, an entry of the experiment axis each: ``[sequences.NAME]`` with
    ``phases = [{conditions = ["left"], seconds = 4000}, ...]``. A sequence's cells train
    for the sum of its phases (``train_seconds`` is for the experiments)."""
    knockouts: bool = False
    """After the final test, test again with each condition's top actor expert, top critic
    expert, or both knocked out of the mixtures (no retraining): ``knockouts.parquet``."""
    n_experts: Annotated[list[Annotated[int, Field(ge=1, le=64)]], Field(min_length=1)] = [4]
    gating: Annotated[
        list[Annotated[str, AfterValidator(lambda v: check_gating_name(v))]], Field(min_length=1)
    ] = ["rank"]
    """Gating kinds (docs/model.md sections 3, 3a): the built-in ones or a plugin's."""
    plugins: list[str] = []
    """Python files that register gates of their own (docs/model.md section 3a), relative to
    the sweep file; ``--plugin`` adds more."""
    overrides: dict[str, Setting | list[Setting]] = {}
    variants: dict[
        Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.+-]+$")],
        dict[str, Setting | dict[str, Annotated[float, Field(ge=-360.0, le=360.0)]]],
    ] = {}
    """Named sets of parameter values, one axis: ``[variants.literal-75]`` then ``noise_reading
    = "literal"`` and ``noise_max = 75`` run every other cell of the sweep once under each
    set (for settings that a product of ``overrides`` axes would waste cells on). A variant
    may also move the sweep's own conditions: ``angles = { first = 60, second = 225 }``
    (degrees around the cup), so that a search over worlds (geometry and handle angles) is
    one axis whose worlds, all of one shape, share one compiled batch (issue 29)."""
    models: dict[
        Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.+-]+$")],
        ModelSpec,
    ] = {}
    """Named models, one axis in place of ``n_experts`` x ``gating`` x ``variants`` (for
    studies whose models are not a product): ``[models.4E-rank-b20]`` then ``n_experts =
    4``, ``gating = "rank"``, ``rank_base = 20``. A cell's ``variant`` is its model's name,
    and so is its model label in the report."""
    world: WorldSpec = WorldSpec()
    named_world: str | None = None
    """The named world the file asked for (``world = "paper_like"``,
    :data:`mjx_reach.world.geometry.NAMED_WORLDS`), whose geometry and conditions
    :func:`parse_spec` put into ``overrides`` and ``conditions``; None for the default."""
    conditions: dict[
        Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[A-Za-z][A-Za-z0-9_]*$")],
        ConditionSpec,
    ] = {}
    """Handle conditions beyond left / centre / right, by angle: ``[conditions] far_left =
    { angle = 150 }``; usable in experiments, sequences and tests."""
    generalisation: GeneralisationSpec | None = None
    """``[generalisation] every_degrees = 15``: after training, the grid test at those
    handle angles too (``generalisation.parquet``)."""
    trajectories: TrajectorySpec = TrajectorySpec()
    checkpoint_every: Annotated[int, Field(ge=1)] = 10
    """Windows between two checkpoints of a batch."""
    eval_every: Annotated[int, Field(ge=0)] = 0
    """Windows between two intermediate evaluations (0: only after training)."""
    max_batch: Annotated[int, Field(ge=1, le=65536)] = 256
    """Largest number of cells in one compiled batch (bounds memory)."""
    save_agents: bool = True
    """Keep every finished replicate's agent in ``DIR/agents/``
    (:mod:`mjx_reach.sweep.agent_files`)."""
    save_every: Annotated[int, Field(ge=0)] = 0
    """Windows between two snapshots of every agent (0: none), ``DIR/agents/snapshots/``."""
    init_from: str | None = None
    """Start every cell from the saved agent of another results directory with the same
    seed, number of experts and gating (and variant, where both have it)."""
    init_window: Annotated[int, Field(ge=1)] | None = None
    """With ``init_from``: start from the snapshot after this window (default: the final
    agents)."""
    init_experiment: str | None = None
    """With ``init_from``: take the agents of this experiment of the other directory (needed
    when it has several)."""
    init_schedules: Literal["continue", "restart"] = "continue"
    """With ``init_from``: ``continue`` goes on with the saved run (its step counter, so the
    ability and noise schedules, its trial in progress, traces, noise buffer and key) to
    this cell's ``train_seconds``; ``restart`` keeps the learned weights and starts the
    schedules, the trial, the traces and the noise anew from this cell's seed."""

    _source: str = PrivateAttr("<spec>")

    @property
    def source(self) -> str:
        """The sweep file it was read from (``parse_spec``'s ``source``), for messages."""
        return self._source

    # ---------------------------------------------------------------- checks
    # A field's own checks run inside pydantic, so that their errors carry its path, and
    # so do two across fields (their errors name the top level); the other checks across
    # fields run after it, in check_spec. All are module-level functions, by theme, below
    # parse_spec.
    @field_validator("seeds", "experiments", "n_experts", "gating", "overrides", "variants")
    @classmethod
    def _field_checks(cls, value, info):
        _FIELD_CHECKS[info.field_name](value)
        return value

    @model_validator(mode="after")
    def _checks_across_fields(self):
        check_init_options(self)
        check_variants_apart(self)
        return self

    @property
    def condition_names(self) -> list[str]:
        """Every condition of the sweep's world: the paper's three, then its own."""
        return [*CONDITIONS, *self.conditions]

    @property
    def extra_conditions(self) -> list[list]:
        return [[name, float(c.angle)] for name, c in self.conditions.items()]

    # ---------------------------------------------------------------- resolution
    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

    def experiment_list(self) -> list[Experiment]:
        """Every entry of the experiment axis: the experiments, then the sequences;
        conditions in canonical order."""
        experiments = self.experiments
        if experiments is None:
            experiments = [] if self.sequences else ["one"]
        out = []
        for entry in experiments:
            if isinstance(entry, str):
                out.append(Experiment(entry, NAMED_EXPERIMENTS[entry], self.train_seconds))
            else:
                conditions = self._canonical_conditions(entry)
                out.append(Experiment("+".join(conditions), conditions, self.train_seconds))
        for name, sequence in self.sequences.items():
            phases = tuple(
                (self._canonical_conditions(p.conditions), p.seconds) for p in sequence.phases
            )
            union = self._canonical_conditions([c for conditions, _ in phases for c in conditions])
            out.append(Experiment(name, union, sequence.seconds, phases, sequence.ability))
        return out

    def _canonical_conditions(self, conditions) -> tuple[str, ...]:
        return tuple(c for c in self.condition_names if c in conditions)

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

    def model_list(self) -> list[tuple[int, str, str, dict[str, Setting]]]:
        """(n_experts, gating, name, settings) of every model: the ``[models]`` in their
        order, else the product of ``n_experts``, ``gating`` and the variants."""
        if self.models:
            return [
                (m.n_experts, m.gating, name, {k: _canonical(v) for k, v in m.settings.items()})
                for name, m in self.models.items()
            ]
        return [
            (n, gating, name, settings)
            for n, gating, (name, settings) in itertools.product(
                self.n_experts, self.gating, self.variant_list()
            )
        ]

    def variant_list(self) -> list[tuple[str, dict[str, Setting]]]:
        """(name, settings) of each variant, without its ``angles``; one unnamed empty
        variant if there are none."""
        if not self.variants:
            return [("", {})]
        return [
            (n, {k: _canonical(v) for k, v in s.items() if k != ANGLES_KEY})
            for n, s in self.variants.items()
        ]

    def world_of(self, variant: str) -> dict[str, Any]:
        """The static world settings of a variant's cells: ``[world]`` and the sweep's own
        conditions, at the angles the variant gives them (``angles``) or the file's."""
        world = self.world.model_dump()
        if self.conditions:
            moved = self.variants.get(variant, {}).get(ANGLES_KEY, {})
            world["extra_conditions"] = [
                [name, float(moved.get(name, c.angle))] for name, c in self.conditions.items()
            ]
        return world

    def cells(self) -> list[Cell]:
        """Every cell of the sweep, in a fixed order.

        With one expert every gate is exactly 1 whatever the gating network does, so cells
        that differ only in how the gates are computed (``gating``, and the ``overrides``
        axes of ``GATE_ONLY``) would train bitwise the same replicate several times:
        one-expert cells run once, with the first value of each such axis."""
        gate_only_first = {
            name: values[0]
            for name, values in self.overrides.items()
            if name in GATE_ONLY and isinstance(values, list)
        }
        cells = []
        for experiment, model, overrides, seed in itertools.product(
            self.experiment_list(), self.model_list(), self.override_grid(), self.seed_list
        ):
            n_experts, gating, name, settings = model
            if n_experts == 1 and (
                (not self.models and gating != self.gating[0])
                or any(overrides[n] != _canonical(v) for n, v in gate_only_first.items())
            ):
                continue
            world = self.world_of(name if not self.models else "")
            cells.append(
                Cell(
                    experiment=experiment.label,
                    conditions=experiment.conditions,
                    phases=experiment.phases,
                    ability=experiment.ability,
                    n_experts=n_experts,
                    gating=gating,
                    variant=name,
                    named_model=bool(self.models),
                    overrides={**settings, **overrides},
                    seed=seed,
                    train_seconds=experiment.seconds,
                    window_steps=self.window_steps,
                    world=world,
                    init=self.init_settings(),
                )
            )
        ids = [c.cell_id for c in cells]
        if len(set(ids)) != len(ids):
            raise SpecError(f"{self.name}: two cells resolve to the same configuration")
        return cells

    def init_settings(self) -> dict[str, Any]:
        if self.init_from is None:
            return {}
        return {
            "from": self.init_from,
            "window": self.init_window,
            "schedules": self.init_schedules,
            "experiment": self.init_experiment,
        }

    def digest(self) -> str:
        """Hash of the resolved sweep (what --resume checks)."""
        return _hash(self.model_dump(mode="json"))


class Cell(BaseModel):
    """One replicate: static config, numeric parameters, experiment and seed."""

    model_config = ConfigDict(frozen=True)
    experiment: str
    conditions: tuple[str, ...]
    phases: tuple[tuple[tuple[str, ...], float], ...] = ()
    """Sequential training: (conditions, seconds) of each phase; () for an experiment."""
    ability: str = "run"
    n_experts: int
    gating: str
    variant: str = ""
    named_model: bool = False
    """A cell of a ``[models]`` axis: its ``variant`` is the model's name and its label.
    Not part of the identity (:meth:`resolved`): the settings make the cell."""
    overrides: dict[str, Setting]
    seed: int
    train_seconds: float
    window_steps: int
    world: dict[str, Any]
    init: dict[str, Any] = {}
    """Training from saved agents: ``{"from", "window", "schedules", "experiment"}`` of the
    sweep's ``init_from`` options; {} for a fresh start."""

    @property
    def static_key(self) -> tuple:
        """Cells with equal static keys share one compiled batch. The conditions' angles
        are not in it: each cell's handles are laid out on the host into its traced
        ``Layout`` (:func:`mjx_reach.sweep.plan.stack_params`), so worlds of one shape
        (the same condition names) compile once."""
        world = dict(self.world)
        world["extra_conditions"] = [n for n, _ in world.get("extra_conditions", [])]
        return (
            self.n_experts,
            self.train_seconds,
            self.window_steps,
            json.dumps(world, sort_keys=True),
        )

    @property
    def geometry(self) -> GeometryParams:
        """The cell's geometry (its ``cup_x``, ``cup_y``, ``handle_distance``)."""
        params = self.resolved()["params"]
        return GeometryParams(*(float(params[f]) for f in GEOMETRY_FIELDS))

    @property
    def condition_angles(self) -> dict[str, float]:
        """``{name: angle}`` of every condition of the cell's world."""
        return {
            **CANONICAL_ANGLES,
            **{n: float(a) for n, a in self.world.get("extra_conditions", [])},
        }

    def resolved(self) -> dict[str, Any]:
        """Every parameter value of the cell, defaults filled in (options by name)."""
        params = {
            name: self.overrides.get(name, value) for name, value in default_settings().items()
        }
        params = {k: (v if isinstance(v, str) else float(v)) for k, v in params.items()}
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
        if self.phases:
            out["phases"] = [{"conditions": list(c), "seconds": s} for c, s in self.phases]
            out["ability"] = self.ability
        if self.init:
            out["init"] = dict(self.init)
        return out

    @property
    def phase_label(self) -> str:
        """``"left:4000|right:4000"``; empty for an experiment."""
        return "|".join(f"{'+'.join(c)}:{s:g}" for c, s in self.phases)

    def identity(self) -> dict[str, Any]:
        """What names the cell: :meth:`resolved` without the parameters and world settings
        that are at their defaults, so that adding a parameter (with a default) leaves
        every existing cell's id as it was. A changed default is a change of code, which
        the manifest's code record catches (``--resume`` refuses it)."""
        out = self.resolved()
        defaults = default_settings()
        out["params"] = {k: v for k, v in out["params"].items() if v != defaults[k]}
        out["world"] = {k: v for k, v in out["world"].items() if v != WORLD_DEFAULTS.get(k)}
        return out

    @property
    def cell_id(self) -> str:
        return _hash(self.identity())[:16]

    @property
    def gating_kind(self) -> int:
        if self.gating not in GATING_KINDS:
            raise SpecError(
                f"gating kind {self.gating!r} is not registered in this process: load the "
                "plugin that defines it (a sweep file's plugins, --plugin, or "
                "mjx_reach.agent.plugins.load_plugin)"
            )
        return GATING_KINDS[self.gating]


class Experiment(NamedTuple):
    """One entry of a sweep's experiment axis (an experiment or a sequence)."""

    label: str
    conditions: tuple[str, ...]
    seconds: float
    phases: tuple[tuple[tuple[str, ...], float], ...] = ()
    ability: str = "run"


WORLD_DEFAULTS: dict[str, Any] = WorldSpec().model_dump()


def default_settings() -> dict[str, Any]:
    """Every settable parameter's default as a sweep file writes it (options by name,
    numbers as floats)."""
    out: dict[str, Any] = {}
    for cls in PARAMETER_TYPES.values():
        for name, default in cls._field_defaults.items():
            declared = DECLARATIONS[name]
            if isinstance(declared, Choice):
                if declared.settable:
                    out[name] = declared.name(default)
            else:
                out[name] = float(default)
    return out


def _canonical(value: Setting) -> Setting:
    """Numbers as floats (so 75 and 75.0 are one cell), option names as they are."""
    return value if isinstance(value, str) else float(value)


def _hash(obj) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


_UNION_TAGS = {"float", "int", "str", "bool", "list", "dict"}


def _field_path(loc: Sequence) -> str:
    """The field's dotted path, without the tags pydantic adds for the branches of a union
    (``seeds.constrained-int``, ``overrides.gamma.float``)."""
    parts = [
        str(p)
        for p in loc
        if not (
            isinstance(p, str) and (p in _UNION_TAGS or p.startswith("constrained-") or "[" in p)
        )
    ]
    return ".".join(parts) or "(top level)"


def read_spec_text(path: str | Path) -> str:
    """The text of a sweep file; :class:`SpecError` in one line naming it when it is
    missing, not a file, unreadable or not UTF-8 text."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SpecError(f"{path}: no such sweep file") from None
    except IsADirectoryError:
        raise SpecError(f"{path}: is a directory, not a sweep file") from None
    except OSError as err:
        raise SpecError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise SpecError(
            f"{path}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
            "a sweep file is TOML"
        ) from None


def load_spec(path: str | Path, plugins: Sequence[str | Path] = ()) -> SweepSpec:
    """Read and validate a sweep file; raises :class:`SpecError` with one clear line.
    ``plugins``: gate plugin files to add to the file's own (``--plugin``; absolute, or
    relative to the working directory)."""
    text = read_spec_text(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SpecError(f"{path}: not valid TOML: {err}") from None
    if plugins:
        own = raw.get("plugins", [])
        extra = [str(Path(p).resolve()) for p in plugins]
        raw = {**raw, "plugins": [*own, *extra] if isinstance(own, list) else own}
    return parse_spec(raw, source=str(path))


def expand_named_world(raw: dict, source: str) -> dict:
    """``world = "NAME"``: the named world's conditions (first, in its order) and geometry
    (into ``overrides``) as if the file had set them; ``[world]`` keeps its defaults. One
    line naming the field when the name is unknown or the file sets what the world sets."""
    name = raw.get("world")
    if not isinstance(name, str):
        return raw
    if name not in NAMED_WORLDS:
        raise SpecError(
            f"{source}: field 'world': unknown world {name!r}; named worlds: "
            f"{sorted(NAMED_WORLDS)} (or a [world] table of settings)"
        )
    named = NAMED_WORLDS[name]
    own = dict(raw.get("conditions", {}))
    overrides = dict(raw.get("overrides", {}))
    for table, mine, theirs in (
        ("conditions", own, named.conditions),
        ("overrides", overrides, named.geometry),
    ):
        both = sorted(set(mine) & set(theirs))
        if both:
            raise SpecError(
                f"{source}: field '{table}.{both[0]}': world {name!r} sets it; name your "
                "own otherwise, or leave the world out"
            )
    out = dict(raw)
    out["world"] = {}
    out["named_world"] = name
    out["conditions"] = {**{c: {"angle": a} for c, a in named.conditions.items()}, **own}
    out["overrides"] = {**named.geometry, **overrides}
    return out


def parse_spec(raw: dict, source: str = "<spec>") -> SweepSpec:
    load_plugins(raw.get("plugins", []), source)
    raw = expand_named_world(raw, source)
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as err:
        # a misspelt field shows as an unknown one and as a missing one: name the typo
        first = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")[0]
        field = _field_path(first["loc"])
        message = first["msg"]
        if first["type"] == "extra_forbidden":
            message = "unknown field"
        elif first["type"] == "missing":
            message = "required field is missing"
        extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
        raise SpecError(f"{source}: field '{field}': {message}{extra}") from None
    spec._source = source
    check_spec(spec, source)
    return spec


# ==================================================================== checks, by theme
# Every check raises SpecError naming the file and the field, or (a field's own check,
# run by pydantic) ValueError, which parse_spec words the same way.


def check_spec(spec: SweepSpec, source: str) -> None:
    """The checks across fields, in this order (the first error found is the one told)."""
    check_sequences(spec, source)
    check_conditions(spec, source)
    check_experiments(spec, source)
    check_models(spec, source)
    try:
        cells = spec.cells()
    except SpecError as err:
        raise SpecError(f"{source}: {err}") from None
    check_geometry(spec, cells, source)
    check_trial_timeouts(spec, cells, source)
    check_gates(spec, cells, source)


# ------------------------------------------------------------------ gates
TOP_K_KINDS = ("top_k", "noisy_top_k")


def check_gating_name(value: str) -> str:
    """A gating kind is built in or registered by a plugin loaded before."""
    if value not in GATING_KINDS:
        raise ValueError(
            f"unknown gating kind {value!r}; use one of {', '.join(GATING_KINDS)} or a "
            "gate registered by a file listed under plugins"
        )
    return value


def plugin_path(entry: str, source: str) -> Path:
    """A ``plugins`` entry: absolute, or relative to the sweep file's directory."""
    path = Path(entry)
    if path.is_absolute() or source.startswith("<"):
        return path
    return Path(source).parent / path


def load_plugins(entries, source: str) -> None:
    """Run the sweep's plugin files (before its gating names are checked); a file that is
    missing, fails, registers nothing or registers a gate that is not a distribution is
    a :class:`SpecError` naming the sweep file, the field and the plugin."""
    from mjx_reach.agent.plugins import PluginError, load_plugin

    if not isinstance(entries, list):
        return  # pydantic words the type error
    for i, entry in enumerate(entries):
        if not isinstance(entry, str):
            continue
        try:
            load_plugin(plugin_path(entry, source))
        except PluginError as err:
            raise SpecError(f"{source}: field 'plugins.{i}': {err}") from None


def check_gates(spec: SweepSpec, cells: list[Cell], source: str) -> None:
    """The top-k kinds' k is a whole number no larger than the cell's number of experts."""
    for cell in cells:
        if cell.gating not in TOP_K_KINDS:
            continue
        k = cell.resolved()["params"]["top_k"]
        if k != int(k) or k > cell.n_experts:
            field = _setting_field(spec, cell, "top_k")
            problem = "not a whole number" if k != int(k) else f"more than {cell.n_experts} experts"
            raise SpecError(
                f"{source}: field '{field}': top_k = {k:g} for {cell.gating} gating with "
                f"{cell.n_experts} experts: {problem}"
            )


# ------------------------------------------------------------------ seeds
def check_seeds(value: int | list[int]) -> None:
    """A list of seeds is not empty and has no repeats."""
    if isinstance(value, list):
        if not value:
            raise ValueError("the list of seeds is empty")
        if len(set(value)) != len(value):
            raise ValueError("seeds are repeated")


# ------------------------------------------------------------------ conditions
def check_experiment_entries(value: list[ExperimentEntry] | None) -> None:
    """Each experiment is a named one or a non-empty list of conditions without repeats."""
    for entry in value or []:
        if isinstance(entry, str):
            if entry not in NAMED_EXPERIMENTS:
                raise ValueError(
                    f"unknown experiment {entry!r}; use one of {sorted(NAMED_EXPERIMENTS)}"
                    " or a list of conditions"
                )
        else:
            if not entry:
                raise ValueError("an experiment's list of conditions is empty")
            if len(set(entry)) != len(entry):
                raise ValueError(f"condition repeated in {entry}")


def check_conditions(spec: SweepSpec, source: str) -> None:
    """The sweep's own conditions (not the paper's names, at distinct angles) and every
    condition an experiment or a phase names."""
    names = spec.condition_names
    for name in spec.conditions:
        if name in CONDITIONS:
            raise SpecError(
                f"{source}: field 'conditions.{name}': {name!r} is one of the paper's "
                f"conditions {list(CONDITIONS)}; name yours otherwise"
            )
    named = NAMED_WORLDS[spec.named_world].conditions if spec.named_world else {}
    try:
        # a named world may put its handles where the paper's are: they are distinct among
        # themselves, the file's own from every other
        check_angles({n: c.angle for n, c in spec.conditions.items() if n in named})
        check_angles(
            {
                **CANONICAL_ANGLES,
                **{n: c.angle for n, c in spec.conditions.items() if n not in named},
            }
        )
    except GeometryError as err:
        raise SpecError(f"{source}: field '{err.field}': {err}") from None
    for variant, settings in spec.variants.items():
        unknown = sorted(set(settings.get(ANGLES_KEY, {})) - set(spec.conditions))
        if unknown:
            raise SpecError(
                f"{source}: field 'variants.{variant}.{ANGLES_KEY}.{unknown[0]}': a variant "
                f"moves only the sweep's own conditions {sorted(spec.conditions)}"
            )
    for i, entry in enumerate(spec.experiments or []):
        bad = [c for c in entry if c not in names] if isinstance(entry, list) else []
        if bad:
            raise SpecError(
                f"{source}: field 'experiments.{i}': Value error, unknown condition(s) {bad}; "
                f"use {names}"
            )
    for sequence_name, sequence in spec.sequences.items():
        for i, phase in enumerate(sequence.phases):
            bad = [c for c in phase.conditions if c not in names]
            if bad:
                raise SpecError(
                    f"{source}: field 'sequences.{sequence_name}.phases.{i}.conditions': "
                    f"Value error, unknown condition(s) {bad}; use {names}"
                )


# ------------------------------------------------------------------ sequences
def check_sequences(spec: SweepSpec, source: str) -> None:
    """Every phase lasts a whole number of windows."""
    window_seconds = spec.window_steps * spec.world.control_period
    for name, sequence in spec.sequences.items():
        for i, phase in enumerate(sequence.phases):
            windows = phase.seconds / window_seconds
            if abs(windows - round(windows)) > 1e-6:
                raise SpecError(
                    f"{source}: field 'sequences.{name}.phases.{i}.seconds': {phase.seconds:g} s "
                    f"is not a whole number of windows ({spec.window_steps} steps x "
                    f"{spec.world.control_period:g} s = {window_seconds:g} s): the tests at a "
                    "phase's end run between windows"
                )


# ------------------------------------------------------------------ the experiment axis
def check_experiments(spec: SweepSpec, source: str) -> None:
    """The axis' entries have distinct names (no sequence named like an experiment), and
    experiments last at least one control period."""
    labels = [e.label for e in spec.experiment_list()]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        raise SpecError(
            f"{source}: field 'sequences.{repeated[0]}': the name of an experiment too; "
            "give the sequence another name"
        )
    if spec.train_seconds < spec.world.control_period and (spec.experiments or not spec.sequences):
        raise SpecError(
            f"{source}: field 'train_seconds': {spec.train_seconds:g} s is shorter than one "
            f"control period ({spec.world.control_period:g} s)"
        )


# ------------------------------------------------------------------ models
def check_axis_values(value: list) -> None:
    """An ``n_experts`` or ``gating`` axis has no repeats."""
    if len(set(value)) != len(value):
        raise ValueError("values are repeated")


def check_models(spec: SweepSpec, source: str) -> None:
    """A ``[models]`` axis replaces ``n_experts``, ``gating`` and ``variants``; its models
    differ, and none sets what ``overrides`` sweeps."""
    if not spec.models:
        return
    for name in ("n_experts", "gating", "variants"):
        if name in spec.model_fields_set:
            raise SpecError(
                f"{source}: field 'models': set either models or {name}, not both (a model "
                "names its own number of experts and gating kind)"
            )
    seen: dict[tuple, str] = {}
    for model, entry in spec.models.items():
        both = sorted(set(entry.settings) & set(spec.overrides))
        if both:
            raise SpecError(
                f"{source}: field 'models.{model}.{both[0]}': also set by overrides; set it "
                "in one place"
            )
        key = (
            entry.n_experts,
            entry.gating,
            tuple(sorted((k, _canonical(v)) for k, v in entry.settings.items())),
        )
        if key in seen:
            raise SpecError(
                f"{source}: field 'models.{model}': models {seen[key]!r} and {model!r} are the "
                "same model"
            )
        seen[key] = model


# ------------------------------------------------------------------ parameters
MAX_TRIAL_SECONDS = 10.0
"""Longest trial time-out a sweep may set (it sizes the noise-free test's scan)."""


def _check_setting(name: str, value) -> None:
    """ValueError naming ``name`` unless ``value`` is admissible for that parameter."""
    if name not in SETTABLE:
        hint = " (set it with the `gating` axis)" if name in DECLARATIONS else ""
        raise ValueError(f"unknown parameter {name!r}{hint}")
    declared = DECLARATIONS[name]
    if not declared.admits(value):
        where = "not" if isinstance(declared, Choice) else "outside"
        raise ValueError(f"{name} = {value!r} is {where} {declared.describe()}")


def check_overrides(value: dict[str, Setting | list[Setting]]) -> None:
    """Each override is an admissible value, or a non-empty list of them without repeats."""
    for name, setting in value.items():
        values = setting if isinstance(setting, list) else [setting]
        if not values:
            raise ValueError(f"{name}: empty list")
        if len(set(values)) != len(values):
            raise ValueError(f"{name}: values are repeated")
        for v in values:
            _check_setting(name, v)


def check_variants(value: dict[str, dict[str, Setting | dict[str, float]]]) -> None:
    """Each variant sets admissible values, and no two set the same ones (``angles``, the
    conditions a variant moves, are checked against the sweep's conditions in
    :func:`check_conditions`)."""
    seen: dict[tuple, str] = {}
    for variant, settings in value.items():
        for name, v in settings.items():
            if name == ANGLES_KEY and isinstance(v, dict):
                continue
            if isinstance(v, dict):
                raise ValueError(
                    f"variant {variant!r}: {name} is a table; only {ANGLES_KEY!r} may be one"
                )
            try:
                _check_setting(name, v)
            except ValueError as err:
                raise ValueError(f"variant {variant!r}: {err}") from None
        key = tuple(
            sorted(
                (k, json.dumps(v, sort_keys=True) if isinstance(v, dict) else v)
                for k, v in settings.items()
            )
        )
        if key in seen:
            raise ValueError(f"variants {seen[key]!r} and {variant!r} set the same values")
        seen[key] = variant


def check_variants_apart(spec: SweepSpec) -> None:
    """No variant sets what ``overrides`` sets."""
    for variant, settings in spec.variants.items():
        both = sorted((set(settings) - {ANGLES_KEY}) & set(spec.overrides))
        if both:
            raise ValueError(f"variant {variant!r} sets {both[0]!r}, which overrides also sets")


def check_trial_timeouts(spec: SweepSpec, cells: list[Cell], source: str) -> None:
    """No cell's trial time-out exceeds :data:`MAX_TRIAL_SECONDS`."""
    for cell in cells:
        timeout = cell.resolved()["params"]["trial_timeout"]
        if timeout > MAX_TRIAL_SECONDS:
            raise SpecError(
                f"{source}: field '{_setting_field(spec, cell, 'trial_timeout')}': {timeout} s "
                f"exceeds the supported maximum of {MAX_TRIAL_SECONDS} s"
            )


def _setting_field(spec: SweepSpec, cell: Cell, name: str) -> str:
    """Where a cell's value of parameter ``name`` came from: its variant, its model or
    overrides. ``"cup"`` is cup_x or cup_y, ``"geometry"`` any of the three geometry
    parameters: the first of them the sweep file sets."""
    names = {"cup": ("cup_x", "cup_y"), "geometry": GEOMETRY_FIELDS}.get(name, (name,))
    # a cell has a variant or a model (never both), named by its ``variant``
    if cell.variant in spec.variants:
        own, table = spec.variants[cell.variant], "variants"
    elif cell.variant in spec.models:
        own, table = spec.models[cell.variant].settings, "models"
    else:
        own, table = {}, ""
    for candidate in names:
        if candidate in own:
            return f"{table}.{cell.variant}.{candidate}"
    for candidate in names:
        if candidate in spec.overrides:
            return f"overrides.{candidate}"
    return f"overrides.{names[0]}"


# ------------------------------------------------------------------ geometry
def check_geometry(spec: SweepSpec, cells: list[Cell], source: str) -> None:
    """Every distinct geometry of the sweep checked against the arm
    (:func:`mjx_reach.world.geometry.check_geometry`), the error naming the field that set
    it; contact_mode ``"mjx"`` keeps the MJCF's cup."""
    arm = None
    seen = set()
    for cell in cells:
        key = (cell.geometry, json.dumps(cell.world.get("extra_conditions", [])))
        if key in seen:
            continue
        seen.add(key)
        arm = arm or Arm.from_mjcf()
        angles = cell.condition_angles
        if spec.world.contact_mode == "mjx" and (cell.geometry.cup_x, cell.geometry.cup_y) != (
            GeometryParams().cup_x,
            GeometryParams().cup_y,
        ):
            raise SpecError(
                f"{source}: field '{_setting_field(spec, cell, 'cup')}': contact_mode 'mjx' "
                "reads the MJCF's cup, so it keeps the cup where the MJCF puts it"
            )
        try:
            moves = ANGLES_KEY in spec.variants.get(cell.variant, {}) or spec.named_world
            check_arm_geometry(
                arm,
                cell.geometry,
                angles,
                trained=cell.conditions,
                distinct=list(spec.conditions) if moves else None,
            )
        except GeometryError as err:
            field = err.field if "." in err.field else _setting_field(spec, cell, err.field)
            moved = spec.variants.get(cell.variant, {}).get(ANGLES_KEY, {})
            if field.startswith("conditions.") and field.split(".")[1] in moved:
                field = f"variants.{cell.variant}.{ANGLES_KEY}.{field.split('.')[1]}"
            world = f" in world {cell.variant!r}" if cell.variant in spec.variants else ""
            raise SpecError(f"{source}: field '{field}'{world}: {err}") from None


# ------------------------------------------------------------------ init_from
def check_init_options(spec: SweepSpec) -> None:
    """``init_window`` and ``init_experiment`` only with ``init_from`` (whose directory
    :mod:`mjx_reach.sweep.init` checks when the sweep runs)."""
    if spec.init_from is None:
        for name in ("init_window", "init_experiment"):
            if getattr(spec, name) is not None:
                raise ValueError(f"{name}: set only with init_from")


_FIELD_CHECKS = {
    "seeds": check_seeds,
    "experiments": check_experiment_entries,
    "n_experts": check_axis_values,
    "gating": check_axis_values,
    "overrides": check_overrides,
    "variants": check_variants,
}
"""The checks of one field, which ``SweepSpec`` runs by the field's name."""
