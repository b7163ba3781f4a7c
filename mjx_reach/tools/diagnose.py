"""Diagnosing expert allocation: what the actor gate sees over the first steps of training.

An early probe of the model (before this package) saw the 4-expert actor gates hand every
handle to one expert within about 2000 control steps. This module traces one replicate
step by step and summarises, per block of steps and per condition:

- the top actor expert (largest mean gate) and its mean gate;
- the mean actor gate potentials ``w^A_e . x^G`` (eq. 1's input) of every expert, and the
  spread between the largest and the second largest (how firmly the ranks are held);
- each expert's mean distance (in normalised action units) from its output ``a_e`` to the
  executed action ``a~`` (the quantity that sets the posterior h^A, eqs. 6-7), and the
  executed action's distance to the current posture and to the actor's global action;
- the mean posterior responsibility ``h^A_e`` of every expert;
- handle touches.

Run it as ``mjx-reach diagnose --experiment two --experts 4 --steps 4000``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from mjx_reach.agent import experts, gating
from mjx_reach.core.names import CONDITIONS
from mjx_reach.training.train import Carry, Trainer
from mjx_reach.world.env import HANDLE_REWARD


class StepTrace(NamedTuple):
    """One control step of one replicate. Shapes: [] or [E] or [E, 2] or [2]."""

    condition: jax.Array
    potentials: jax.Array  # [E] actor gate potentials the step's forward pass used
    gates: jax.Array  # [E]
    responsibility: jax.Array  # [E] h^A of this step's update (of the previous action)
    expert_actions: jax.Array  # [E, 2] a_e the step's posterior h^A compared with a~
    action: jax.Array  # [2] global action a
    executed: jax.Array  # [2] a~ (eq. 14)
    posture: jax.Array  # [2] current posture, normalised to [0, 1]
    handle_touch: jax.Array  # []


def make_tracer(trainer: Trainer):
    """``trace(carry, params, experiment, steps)`` -> (carry, StepTrace [steps, ...]):
    the training loop itself (``Trainer.run_window``, phases included), window by window,
    with every step's trace emitted."""

    def trace(carry, params, experiment, steps: int):
        def emit(carry: Carry, draws, new_carry: Carry, step) -> StepTrace:
            world = trainer.world_seen(carry, draws)
            obs = trainer.observe(params, world)
            # The step's actor forward (eq. 14, eqs. 6-7) runs after this step's expert and
            # gate updates, so the weights it used are the updated ones.
            weights = new_carry.agent
            return StepTrace(
                condition=step.condition,
                potentials=gating.potentials(weights.actor_gate_weights, obs.gaze),
                gates=step.info.actor_gates,
                responsibility=step.info.actor_responsibility,
                expert_actions=experts.actor_outputs(weights.actor_weights, obs.arm),
                action=step.info.action,
                executed=step.info.executed_action,
                posture=trainer.normalised_posture(world.qpos),
                handle_touch=step.terminated & (step.reward == HANDLE_REWARD),
            )

        def window(carry, _):
            carry, _, traces = trainer.run_window(carry, params, experiment, emit)
            return carry, traces

        n_windows = -(-steps // trainer.config.window_steps)
        carry, traces = jax.lax.scan(window, carry, None, length=n_windows)
        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:])[:steps], traces)
        return carry, flat

    return jax.jit(trace, static_argnums=3)


def trace_cell(cell, steps: int = 4000) -> StepTrace:
    """The first ``steps`` control steps of a sweep cell's replicate, exactly as the sweep
    trains it (same key, parameters, run length and schedule of phases, hence the same
    ability schedule), as NumPy arrays [steps, ...]."""
    from mjx_reach.sweep.plan import Batch, cell_phases, stack_params

    batch = Batch(batch_id="diagnose", cells=(cell,))
    trainer = Trainer(
        batch.train_config(max_trial_seconds=cell.resolved()["params"]["trial_timeout"])
    )
    params = jax.tree.map(lambda leaf: leaf[0], stack_params((cell,), trainer.world))
    phases = cell_phases(cell)
    carry = trainer.init(jax.random.key(cell.seed), params, phases)
    _, trace = make_tracer(trainer)(carry, params, phases, steps)
    return jax.tree.map(np.asarray, trace)


def summarise(trace: StepTrace, block: int = 500, conditions=CONDITIONS) -> pd.DataFrame:
    """Per block of ``block`` steps and condition: the figures listed in the module doc."""
    n, e = trace.gates.shape
    rows = []
    for start in range(0, n, block):
        sl = slice(start, min(n, start + block))
        cond = trace.condition[sl]
        for c in np.unique(cond):
            m = cond == c
            gates = trace.gates[sl][m].mean(0)
            pot = trace.potentials[sl][m].mean(0)
            top2 = np.sort(pot)[-2:] if e > 1 else np.array([0.0, pot[0]])
            executed = trace.executed[sl][m]
            dist = np.linalg.norm(trace.expert_actions[sl][m] - executed[:, None, :], axis=-1)
            row = {
                "steps": f"{start}-{sl.stop}",
                "condition": conditions[int(c)],
                "n": int(m.sum()),
                "top_expert": int(np.argmax(gates)),
                "top_gate": float(gates.max()),
                "potential_margin": float(top2[1] - top2[0]),
                "executed_to_posture": float(
                    np.linalg.norm(executed - trace.posture[sl][m], axis=-1).mean()
                ),
                "executed_to_action": float(
                    np.linalg.norm(executed - trace.action[sl][m], axis=-1).mean()
                ),
                "handle_touches": int(trace.handle_touch[sl][m].sum()),
            }
            resp = trace.responsibility[sl][m].mean(0)
            for k in range(e):
                row[f"potential_{k}"] = float(pot[k])
                row[f"distance_{k}"] = float(dist[:, k].mean())
                row[f"h_{k}"] = float(resp[k])
            rows.append(row)
    return pd.DataFrame(rows)
