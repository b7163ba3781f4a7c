"""Saved agents by a sweep's tables: :func:`load_agents` selects a results directory's
cells by any column of ``cells.parquet`` and loads their agents (issue 20). The files
themselves are written and read below the runner, in :mod:`mjx_reach.sweep.agent_files`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mjx_reach.sweep.agent_files import AGENTS, AgentError, SavedAgent, agent_path, load_agent_file
from mjx_reach.sweep.store import read_manifest, read_table

__all__ = ["AgentError", "SavedAgent", "load_agents", "select_cells"]


def load_agents(
    results_dir: str | Path, window: int | None = None, **selection
) -> list[SavedAgent]:
    """The saved agents of a results directory, final (``window=None``) or the snapshots
    after ``window``, of the cells matching ``selection`` (columns of ``cells.parquet``:
    ``cell_id``, ``experiment``, ``n_experts``, ``gating``, ``seed``, ``variant``, any
    parameter; a value or a list of values). Each agent is checked against the tree this
    code expects for its cell. ``AgentError`` (one line) when the directory has no agents,
    a selection column is unknown, nothing matches, or a file is damaged or foreign.

    Example::

        agents = mjx_reach.load_agents("results/paper", experiment="two", n_experts=4)
        agents[0].carry.agent.actor_weights.shape      # (4, 2, 2205)
    """
    directory = Path(results_dir)
    read_manifest(directory)
    if not (directory / AGENTS).is_dir():
        raise AgentError(f"{directory}: no saved agents (the sweep ran with save_agents = false?)")
    cells = read_table(directory, "cells")
    chosen = select_cells(cells, directory, **selection)
    out = []
    for cell_id in chosen["cell_id"]:
        path = agent_path(directory, cell_id, window)
        if not path.exists():
            what = "final agent" if window is None else f"snapshot after window {window}"
            raise AgentError(f"{path}: cell {cell_id} has no {what}")
        out.append(load_agent_file(path))
    return out


def select_cells(cells, directory: Path, **selection):
    """The rows of ``cells`` matching ``selection`` (see :func:`load_agents`)."""
    chosen = cells
    for column, wanted in selection.items():
        if column == "cell_ids":
            column = "cell_id"
        if column not in cells.columns:
            raise AgentError(f"{directory}: no column {column!r} to select agents by")
        values = (
            list(wanted)
            if isinstance(wanted, Sequence) and not isinstance(wanted, str)
            else [wanted]
        )
        missing = [v for v in values if column == "cell_id" and v not in set(cells["cell_id"])]
        if missing:
            raise AgentError(f"{directory}: no cell {missing[0]!r}")
        chosen = chosen[chosen[column].isin(values)]
    if chosen.empty:
        raise AgentError(f"{directory}: no cell matches {selection}")
    return chosen
