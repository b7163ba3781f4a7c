"""Saved agents' files: one replicate's whole training carry written to, and read back from,
its results directory, checked against the tree this code builds (issue 20). The runner
writes them; :mod:`mjx_reach.trained.agents` selects and loads them by a sweep's tables.

One ``.npz`` per replicate, keyed by tree paths, readable with NumPy alone::

    DIR/agents/<cell_id>.npz                   the final agent
    DIR/agents/snapshots/<cell_id>.w0040.npz   a snapshot after window 40 (``save_every``)

Each holds the whole training carry of the replicate (``carry.agent.actor_weights``
[E, 2, 2205], ``carry.agent.critic_weights``, both gates' weights, the eligibility
traces, the noise buffer, the world's state, the random key as ``carry.key`` raw key
data, the step counter) and ``meta``, a JSON string: the cell's configuration (the sweep
file's resolved cell), the window, the code that wrote it. NumPy's ``.npz`` rather than
Orbax: the arrays are a few hundred kB per replicate, a user of any tool reads them with
``np.load`` (no tensorstore), and the package's checkpoints already use the same layout,
so one reader checks both against the tree this code expects.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mjx_reach.core.atomic import atomic_write_bytes
from mjx_reach.sweep.store import ResultsError

AGENTS = "agents"
SNAPSHOTS = "snapshots"
FORMAT = 1


class AgentError(ResultsError):
    """A results directory's agents that cannot be used as asked (one line)."""


class SavedAgent(NamedTuple):
    """One saved replicate. ``carry`` is a :class:`mjx_reach.training.train.Carry` of JAX arrays
    (one replicate, no leading axis); ``cell`` the sweep's
    :class:`mjx_reach.sweep.spec.Cell`; ``params`` its resolved parameter values."""

    cell_id: str
    window: int
    carry: Any
    cell: Any
    params: dict
    meta: dict
    path: Path


def agent_path(directory: Path, cell_id: str, window: int | None = None) -> Path:
    """Where a cell's final agent (``window=None``) or snapshot lives."""
    base = Path(directory) / AGENTS
    if window is None:
        return base / f"{cell_id}.npz"
    return base / SNAPSHOTS / f"{cell_id}.w{window:04d}.npz"


def save_agent(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> int:
    """Write one replicate's ``{tree path: array}`` and ``meta`` atomically; returns the
    bytes written."""
    payload = dict(arrays)
    payload["meta"] = np.asarray(json.dumps({**meta, "format": FORMAT}, sort_keys=True))
    buffer = io.BytesIO()
    np.savez(buffer, **payload)
    data = buffer.getvalue()
    atomic_write_bytes(path, data)
    return len(data)


def save_batch(directory: Path, cells, carry, window: int, code: dict, snapshot: bool) -> int:
    """Save every cell's agent of a batch's carry ([B', ...], padding dropped): the final
    agents, or the snapshots after ``window``. Returns the bytes written."""
    from mjx_reach.sweep.checkpoint import carry_arrays

    arrays = carry_arrays(carry)  # one device-to-host copy for the batch
    total = 0
    for i, cell in enumerate(cells):
        meta = {
            "cell_id": cell.cell_id,
            "cell": cell.model_dump(mode="json"),
            "window": int(window),
            "code": code,
        }
        path = agent_path(directory, cell.cell_id, window if snapshot else None)
        total += save_agent(path, {k: v[i] for k, v in arrays.items()}, meta)
    return total


def read_agent_file(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """``({tree path: array}, meta)`` of an agent file; :class:`AgentError` in one line
    when it is missing or damaged."""
    try:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
    except FileNotFoundError:
        raise AgentError(f"{path}: no such agent file") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise AgentError(f"{path}: damaged agent file ({reason})") from None
    if meta.get("format") != FORMAT:
        raise AgentError(f"{path}: agent file format {meta.get('format')!r}, expected {FORMAT}")
    return arrays, meta


def cell_of(meta: dict):
    from mjx_reach.sweep.spec import Cell

    return Cell.model_validate(meta["cell"])


def template_carry(cell):
    """The carry this code builds for ``cell`` (shapes and dtypes only; no compile)."""
    import jax

    from mjx_reach.sweep.plan import Batch, cell_phases
    from mjx_reach.training.train import Params

    config = Batch("template", (cell,)).train_config(cell.resolved()["params"]["trial_timeout"])
    trainer = _trainer(config)
    return jax.eval_shape(trainer.init, jax.random.key(0), Params(), cell_phases(cell)), trainer


_TRAINERS: dict = {}


def _trainer(config):
    from mjx_reach.training.train import Trainer

    if config not in _TRAINERS:
        _TRAINERS[config] = Trainer(config)
    return _TRAINERS[config]


def carry_from_arrays(arrays: dict[str, np.ndarray], cell, path: Path):
    """The :class:`~mjx_reach.training.train.Carry` of an agent file, checked against the tree this
    code builds for its cell (names, shapes, dtypes): a mismatch is one line naming the
    first differing leaf."""
    from mjx_reach.sweep.checkpoint import CheckpointMismatchError, unflatten_checked

    template, _ = template_carry(cell)
    try:
        return unflatten_checked(arrays, template, path)
    except CheckpointMismatchError as err:
        raise AgentError(str(err)) from None


def load_agent_file(path: Path) -> SavedAgent:
    arrays, meta = read_agent_file(path)
    cell = cell_of(meta)
    carry = carry_from_arrays(arrays, cell, path)
    return SavedAgent(
        cell_id=meta["cell_id"],
        window=int(meta["window"]),
        carry=carry,
        cell=cell,
        params=cell.resolved()["params"],
        meta=meta,
        path=path,
    )
