"""Which handle conditions a run's trials draw from, phase by phase (sequential training,
issue 13; docs/model.md section 9).

An experiment is a boolean mask [3] over the conditions (left, centre, right); a schedule
of phases is up to ``MAX_PHASES`` masks, each in force until its end step. The schedule is
traced, so every schedule shares one compiled program, and a plain mask is the schedule of
one phase (:func:`as_phases`), drawn by the same code.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_reach.core.names import CONDITIONS

N_CONDITIONS = len(CONDITIONS)
"""The paper's three conditions; a world with named extra conditions has more
(``WorldConfig.conditions``), and every mask then has that many entries."""
MAX_PHASES = 8
"""Phases a sequential-training schedule may have (the static size of :class:`Phases`)."""
NEVER = jnp.iinfo(jnp.int32).max
"""The end step of a phase that lasts to the end of the run, however long."""


def experiment_mask(conditions, all_conditions=CONDITIONS) -> jax.Array:
    """[C] bool mask of a list of condition names or indices over ``all_conditions``
    (default: left, centre, right)."""
    all_conditions = tuple(all_conditions)
    names = [all_conditions[c] if isinstance(c, int) else c for c in conditions]
    unknown = sorted(set(names) - set(all_conditions))
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown}; expected some of {all_conditions}")
    return jnp.array([c in names for c in all_conditions])


class Phases(NamedTuple):
    """Which conditions trials draw from over a run: phase p is in force from control step
    ``ends[p - 1]`` (0 for the first) up to ``ends[p]``. Shapes for one replicate: ``masks``
    [MAX_PHASES, 3] bool, ``ends`` [MAX_PHASES] int32 (unused phases repeat the last one and
    end ``NEVER``), ``ability_per_phase`` [] bool: the ability ``A`` of eq. 14 rises from
    ``ability_start`` to ``ability_end`` over each phase anew, instead of once over the
    run (the default)."""

    masks: jax.Array
    ends: jax.Array
    ability_per_phase: jax.Array

    def index(self, step: jax.Array) -> jax.Array:
        """[...] the phase in force at control step(s) ``step`` [...] (past the last
        phase's end, the last phase)."""
        passed = jnp.sum(step[..., None] >= self.ends, axis=-1)
        last = jnp.maximum(jnp.sum(self.ends < NEVER) - 1, 0)  # the schedule's last phase
        return jnp.minimum(passed, last).astype(jnp.int32)

    def mask_at(self, step: jax.Array) -> jax.Array:
        """[..., 3] the conditions trials draw from at ``step`` [...]."""
        return self.masks[self.index(step)]

    def phase_progress(self, step: jax.Array) -> jax.Array:
        """[] ``(step - start) / (length - 1)`` of the phase in force at ``step``."""
        p = self.index(step)
        start = jnp.where(p > 0, self.ends[jnp.maximum(p - 1, 0)], 0)
        length = self.ends[p] - start
        return (step - start).astype(jnp.float32) / jnp.maximum(length - 1, 1).astype(jnp.float32)

    @property
    def union(self) -> jax.Array:
        """[3] every condition some phase trains."""
        return jnp.any(self.masks, axis=-2)


def single_phase(mask: jax.Array) -> Phases:
    """The schedule of ordinary training: ``mask`` [3] for the whole run."""
    mask = jnp.asarray(mask, bool)
    return Phases(
        masks=jnp.broadcast_to(mask, (MAX_PHASES, mask.shape[-1])),
        ends=jnp.full(MAX_PHASES, NEVER, jnp.int32),
        ability_per_phase=jnp.zeros((), bool),
    )


def phases_of(
    schedule: list[tuple[list, int]], ability_per_phase: bool = False, all_conditions=CONDITIONS
) -> Phases:
    """A schedule from ``[(conditions, control steps), ...]`` (names or indices); the last
    phase lasts as long as it says and then, past the run, stays in force."""
    if not 1 <= len(schedule) <= MAX_PHASES:
        raise ValueError(f"a schedule has 1 to {MAX_PHASES} phases, got {len(schedule)}")
    masks, ends, end = [], [], 0
    for conditions, steps in schedule:
        if steps <= 0:
            raise ValueError(f"a phase lasts at least one control step, got {steps}")
        end += int(steps)
        masks.append(experiment_mask(conditions, all_conditions))
        ends.append(end)
    masks += [masks[-1]] * (MAX_PHASES - len(schedule))
    ends += [NEVER] * (MAX_PHASES - len(schedule))
    return Phases(jnp.stack(masks), jnp.asarray(ends, jnp.int32), jnp.asarray(ability_per_phase))


def as_phases(experiment: jax.Array | Phases) -> Phases:
    """A :class:`Phases` for either form of the ``experiment`` argument."""
    return experiment if isinstance(experiment, Phases) else single_phase(experiment)
