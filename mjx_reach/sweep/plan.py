"""From a sweep's cells to compiled batches and their stacked inputs.

A batch is a list of cells with the same static shape (number of experts, run length,
window, world settings); its numeric parameters, experiments and seeds are stacked along a
leading [replicate] axis so that one ``jit(vmap(...))`` program runs them together, padded
to a multiple of the device count.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools

import jax
import jax.numpy as jnp

from mjx_reach import agent as agent_lib
from mjx_reach.core.names import RANK_AND_SOFTMAX
from mjx_reach.core.parameters import Choice
from mjx_reach.sweep.spec import DECLARATIONS, PARAMETER_TYPES, Cell, SweepSpec
from mjx_reach.training.parallel import MIN_REPLICATES_PER_DEVICE, padded_size
from mjx_reach.training.train import (
    Params,
    Phases,
    TrainConfig,
    experiment_mask,
    phases_of,
    single_phase,
)
from mjx_reach.world.env import WorldConfig
from mjx_reach.world.geometry import GeometryParams


@dataclasses.dataclass(frozen=True)
class Batch:
    """Cells that run as one compiled, vmapped program."""

    batch_id: str
    cells: tuple[Cell, ...]

    @property
    def size(self) -> int:
        return len(self.cells)

    def train_config(self, max_trial_seconds: float) -> TrainConfig:
        first = self.cells[0]
        return TrainConfig(
            world=world_config(first),
            agent=agent_lib.AgentConfig(
                n_experts=first.n_experts, gating_kinds=gating_kinds(self.cells)
            ),
            train_seconds=first.train_seconds,
            window_steps=first.window_steps,
            max_trial_seconds=max_trial_seconds,
        )

    @property
    def replicate_steps(self) -> int:
        c = self.cells[0]
        return self.size * int(round(c.train_seconds / c.world["control_period"]))


def gating_kinds(cells) -> tuple[str, ...]:
    """The gating kinds a batch's program must run: rank and softmax (the default program,
    bitwise the one before the other kinds existed) and every other kind of its cells, in
    the order of their codes."""
    used = {c.gating for c in cells} | set(RANK_AND_SOFTMAX)
    return tuple(name for name in agent_lib.GATING_KINDS if name in used)


def world_config(cell: Cell) -> WorldConfig:
    """The static world of a cell (its ``[world]`` settings and named conditions)."""
    settings = dict(cell.world)
    extra = tuple((str(n), float(a)) for n, a in settings.pop("extra_conditions", []))
    return WorldConfig(**settings, extra_conditions=extra)


def plan_batches(spec: SweepSpec) -> list[Batch]:
    """Group the cells by static shape (in order of first appearance) and split each
    group into sub-batches of at most ``spec.max_batch`` cells."""
    groups: dict[tuple, list[Cell]] = {}
    for cell in spec.cells():
        groups.setdefault(cell.static_key, []).append(cell)
    batches = []
    for cells in groups.values():
        for start in range(0, len(cells), spec.max_batch):
            chunk = tuple(cells[start : start + spec.max_batch])
            digest = hashlib.sha256("".join(c.cell_id for c in chunk).encode()).hexdigest()
            batches.append(Batch(batch_id=f"b{digest[:12]}", cells=chunk))
    return batches


def max_trial_seconds(spec: SweepSpec) -> float:
    """The longest trial time-out of the sweep (it sizes the tests' hand paths)."""
    return max(c.resolved()["params"]["trial_timeout"] for c in spec.cells())


def stack_params(cells: tuple[Cell, ...], world=None) -> Params:
    """A :class:`Params` whose every leaf is a [B] array, one entry per cell (options as
    their traced integer codes), with each cell's geometry resolved by ``world``
    (:meth:`mjx_reach.world.env.World.layout`, its handles at the cell's own angles) into
    ``layout`` [B, ...]. Without a world the
    layout stays ``None`` (the MJCF's geometry), which only cells at the default geometry
    may use."""
    resolved = [c.resolved()["params"] for c in cells]

    def column(name: str):
        declared = DECLARATIONS[name]
        if not isinstance(declared, Choice):
            return jnp.asarray([r[name] for r in resolved], jnp.float32)
        if name == "gating_kind":
            return jnp.asarray([c.gating_kind for c in cells], jnp.int32)
        return jnp.asarray([declared.code(r[name]) for r in resolved], jnp.int32)

    groups = {
        group: cls(**{f: column(f) for f in cls._fields})
        for group, cls in PARAMETER_TYPES.items()
        if group != "geometry"
    }
    layout = None
    if world is not None:
        layouts = [world.layout(c.geometry, c.condition_angles.values()) for c in cells]
        layout = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *layouts)
    elif any(
        c.geometry != GeometryParams() or c.condition_angles != cells[0].condition_angles
        for c in cells
    ):
        raise ValueError(
            "cells away from the default geometry, or whose conditions' angles differ, need "
            "the world to lay them out"
        )
    return Params(**groups, layout=layout)


def cell_phases(cell: Cell) -> Phases:
    """The cell's schedule of conditions: its sequence's phases, or one phase."""
    names = tuple(cell.condition_angles)
    if not cell.phases:
        return single_phase(experiment_mask(cell.conditions, names))
    period = cell.world["control_period"]
    return phases_of(
        [(list(c), int(round(s / period))) for c, s in cell.phases],
        ability_per_phase=cell.ability == "phase",
        all_conditions=names,
    )


def phase_end_windows(cell: Cell) -> list[int]:
    """Windows (counted from 1) at whose end a phase of the cell ends, the last excluded."""
    steps = cell.window_steps * cell.world["control_period"]
    ends = itertools.accumulate(s for _, s in cell.phases)
    return [int(round(end / steps)) for end in ends][:-1]


def batch_inputs(batch: Batch, n_devices: int, world=None):
    """(keys [B'], params [B'], phases [B', ...]) padded to a multiple of the device count,
    and to two replicates per device, by repeating the last cell (its copies are dropped
    from the results)."""
    cells = list(batch.cells)
    size = padded_size(len(cells), n_devices, MIN_REPLICATES_PER_DEVICE)
    padded = cells + [cells[-1]] * (size - len(cells))
    keys = jnp.stack([jax.random.key(c.seed) for c in padded])
    phases = jax.tree.map(lambda *x: jnp.stack(x), *[cell_phases(c) for c in padded])
    return keys, stack_params(tuple(padded), world), phases
