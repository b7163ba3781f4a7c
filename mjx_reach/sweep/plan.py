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
from mjx_reach.parallel import padded_size
from mjx_reach.parameters import Choice
from mjx_reach.sweep.spec import DECLARATIONS, PARAMETER_TYPES, Cell, SweepSpec
from mjx_reach.train import (
    Params,
    Phases,
    TrainConfig,
    experiment_mask,
    phases_of,
    single_phase,
)
from mjx_reach.world import WorldConfig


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
            world=WorldConfig(**first.world),
            agent=agent_lib.AgentConfig(n_experts=first.n_experts),
            train_seconds=first.train_seconds,
            window_steps=first.window_steps,
            max_trial_seconds=max_trial_seconds,
        )

    @property
    def replicate_steps(self) -> int:
        c = self.cells[0]
        return self.size * int(round(c.train_seconds / c.world["control_period"]))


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


def stack_params(cells: tuple[Cell, ...]) -> Params:
    """A :class:`Params` whose every leaf is a [B] array, one entry per cell (options as
    their traced integer codes)."""
    resolved = [c.resolved()["params"] for c in cells]

    def column(name: str):
        declared = DECLARATIONS[name]
        if not isinstance(declared, Choice):
            return jnp.asarray([r[name] for r in resolved], jnp.float32)
        if name == "gating_kind":
            return jnp.asarray([c.gating_kind for c in cells], jnp.int32)
        return jnp.asarray([declared.code(r[name]) for r in resolved], jnp.int32)

    groups = {
        group: cls(**{f: column(f) for f in cls._fields}) for group, cls in PARAMETER_TYPES.items()
    }
    return Params(**groups)


def cell_phases(cell: Cell) -> Phases:
    """The cell's schedule of conditions: its sequence's phases, or one phase."""
    if not cell.phases:
        return single_phase(experiment_mask(cell.conditions))
    period = cell.world["control_period"]
    return phases_of(
        [(list(c), int(round(s / period))) for c, s in cell.phases],
        ability_per_phase=cell.ability == "phase",
    )


def phase_end_windows(cell: Cell) -> list[int]:
    """Windows (counted from 1) at whose end a phase of the cell ends, the last excluded."""
    steps = cell.window_steps * cell.world["control_period"]
    ends = itertools.accumulate(s for _, s in cell.phases)
    return [int(round(end / steps)) for end in ends][:-1]


def batch_inputs(batch: Batch, n_devices: int):
    """(keys [B'], params [B'], phases [B', ...]) padded to a multiple of the device count
    by repeating the last cell (its copies are dropped from the results)."""
    cells = list(batch.cells)
    padded = cells + [cells[-1]] * (padded_size(len(cells), n_devices) - len(cells))
    keys = jnp.stack([jax.random.key(c.seed) for c in padded])
    phases = jax.tree.map(lambda *x: jnp.stack(x), *[cell_phases(c) for c in padded])
    return keys, stack_params(tuple(padded)), phases
