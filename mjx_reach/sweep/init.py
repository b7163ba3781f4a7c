"""Training that starts from saved agents (issue 20): a sweep's ``init_from`` names another
results directory; every cell starts from the agent there with its seed, number of
experts and gating (and, where that leaves several, its own variant and experiment, or
the sweep's ``init_experiment``).

``init_schedules = "continue"`` goes on with the saved run: its whole carry (step counter,
so the ability and noise schedules; the trial in progress; traces; noise buffer; random
key), to this cell's ``train_seconds``, counted from the saved run's start. A run started
from the snapshot at window w of a run of length T, continued to T in a batch of the same
cells, ends with the very agent of the uninterrupted run (tested); in a batch of other
cells it agrees to float32 rounding (XLA compiles another batch size differently), as a
resumed sweep would. ``"restart"`` keeps only the learned weights
(actor and critic experts, both gates) and starts everything else, schedules included,
anew from this cell's own seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_reach.sweep.agent_files import AgentError, agent_path, carry_from_arrays, read_agent_file
from mjx_reach.sweep.spec import Cell, SpecError, SweepSpec
from mjx_reach.sweep.store import ResultsError, read_manifest, read_table

WEIGHTS = ("actor_weights", "critic_weights", "actor_gate_weights", "critic_gate_weights")
"""What ``restart`` takes of a saved agent."""


def source_directory(spec: SweepSpec) -> Path:
    """The results directory named by ``init_from``; :class:`SpecError` naming the sweep
    file and the field when it is missing or not a results directory."""
    directory = Path(spec.init_from)
    try:
        read_manifest(directory)
    except ResultsError as err:
        raise SpecError(f"{spec.source}: field 'init_from': {err}") from None
    return directory


def source_paths(spec: SweepSpec, cells: list[Cell] | None = None) -> dict[str, Path]:
    """``{cell_id: agent file}`` of every cell of a sweep with ``init_from``; AgentError in
    one line naming the cell when no saved agent matches, several do, or the file is
    missing."""
    directory = source_directory(spec)
    if not (directory / "agents").is_dir():
        raise AgentError(f"init_from: {directory}: no saved agents")
    saved = read_table(directory, "cells")
    saved = saved[saved["status"] == "done"]
    if spec.init_experiment is not None:
        saved = saved[saved["experiment"] == spec.init_experiment]
    out = {}
    for cell in cells if cells is not None else spec.cells():
        match = saved[(saved["seed"] == cell.seed) & (saved["n_experts"] == cell.n_experts)]
        if cell.n_experts > 1:
            match = match[match["gating"] == cell.gating]
        for column, value in (("variant", cell.variant), ("experiment", cell.experiment)):
            if len(match) > 1 and (match[column] == value).any():
                match = match[match[column] == value]
        label = (
            f"cell {cell.cell_id} ({cell.experiment}, {cell.n_experts}E {cell.gating}, "
            f"seed {cell.seed})"
        )
        if match.empty:
            raise AgentError(f"init_from: {directory} has no agent for {label}")
        if len(match) > 1:
            raise AgentError(
                f"init_from: {directory} has {len(match)} agents for {label} "
                f"(experiments {sorted(set(match['experiment']))}); choose one with init_experiment"
            )
        path = agent_path(directory, match["cell_id"].iloc[0], spec.init_window)
        if not path.exists():
            raise AgentError(f"init_from: {path}: missing, needed by {label}")
        out[cell.cell_id] = path
    return out


def check_sources(spec: SweepSpec) -> None:
    """Every cell's source agent read and checked against the tree this code builds for
    the cell, before anything is written (a different shape is one line naming the
    cell)."""
    for cell in spec.cells():
        path = source_paths(spec, [cell])[cell.cell_id]
        arrays, _ = read_agent_file(path)
        try:
            carry_from_arrays(arrays, cell, path)
        except AgentError as err:
            raise AgentError(f"init_from: cell {cell.cell_id}: {err}") from None
        if spec.init_schedules == "continue":
            steps = int(arrays["carry.step"])
            window_steps = cell.window_steps
            total = int(round(cell.train_seconds / cell.world["control_period"]))
            if steps % window_steps or steps >= total:
                raise AgentError(
                    f"init_from: cell {cell.cell_id}: the saved run is at step {steps}, which "
                    f"is not a window boundary before this cell's end ({total} steps of "
                    f"{window_steps}); continue needs one"
                )


def initial_carry(spec: SweepSpec, cells, fresh, total_steps: int, window_steps: int):
    """The batch's starting carry ([B', ...] host arrays) and first window. ``fresh`` is
    the carry ``Trainer.init`` builds (its ``restart`` fields); ``cells`` the padded
    batch."""
    import jax
    import jax.numpy as jnp

    paths = source_paths(spec, list({c.cell_id: c for c in cells}.values()))
    loaded = []
    for cell in cells:
        arrays, _ = read_agent_file(paths[cell.cell_id])
        loaded.append(carry_from_arrays(arrays, cell, paths[cell.cell_id]))
    saved = jax.tree.map(lambda *x: jnp.stack(x), *loaded)
    if spec.init_schedules == "restart":
        agent = fresh.agent._replace(**{f: getattr(saved.agent, f) for f in WEIGHTS})
        return fresh._replace(agent=agent), 0
    carry = saved._replace(total_steps=jnp.full_like(saved.total_steps, total_steps))
    steps = np.asarray(saved.step)
    if len(set(steps.tolist())) != 1:
        raise AgentError("init_from: the batch's saved runs are at different steps")
    return carry, int(steps[0]) // window_steps
