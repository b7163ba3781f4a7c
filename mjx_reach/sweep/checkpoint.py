"""Checkpoints of an unfinished batch: the training carry, the next window and every
metric so far, in one ``.npz`` replaced atomically.

The carry's arrays are stored under their tree paths (``carry.agent.actor_weights``), and a
resume checks the file against the tree it expects (names, shapes, dtypes), so a
checkpoint written by a program whose carry differs is refused by name instead of loaded
into the wrong fields (brax restores against a target tree the same way). The previous
checkpoint is kept as ``<batch>.prev.npz``: a damaged latest file (a truncated copy, a
full disk) falls back to it, then to a fresh start, with one line saying so.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from mjx_reach.core.atomic import atomic_write_bytes
from mjx_reach.sweep.store import ResultsError
from mjx_reach.training.train import Carry

CARRY_PREFIX = "carry"
HISTORY_PREFIX = "history."
FORMAT = 2
"""Version of the file layout (1: leaves stored by position, which this module refuses)."""


class CheckpointMismatchError(ResultsError):
    """A readable checkpoint whose carry is not the one this program builds (a results
    directory that cannot be resumed: one line for the user)."""


class Restored(NamedTuple):
    carry: Carry
    next_window: int
    history: dict[str, list]
    source: Path
    code: dict | None = None
    """The code that wrote the checkpoint (``None`` for a file from before it was kept)."""


def previous_path(path: Path) -> Path:
    return path.with_name(path.name.removesuffix(".npz") + ".prev.npz")


def carry_arrays(carry: Carry) -> dict[str, np.ndarray]:
    """``{tree path: array}`` of a carry (the PRNG key as its raw key data)."""
    tree = carry._replace(key=jax.random.key_data(carry.key))
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {CARRY_PREFIX + jax.tree_util.keystr(p): np.asarray(leaf) for p, leaf in flat}


def save(
    path: Path, carry: Carry, next_window: int, history: dict[str, list], code: dict | None = None
) -> None:
    """Write the checkpoint (with ``code``, the :func:`mjx_reach.core.provenance.code_version`
    of the writer); the one it replaces becomes ``previous_path(path)``."""
    arrays = carry_arrays(carry)
    arrays["format"] = np.asarray(FORMAT)
    if code is not None:
        arrays["code"] = np.asarray(json.dumps(code, sort_keys=True))
    arrays["next_window"] = np.asarray(next_window)
    for name, values in history.items():
        if values:
            arrays[HISTORY_PREFIX + name] = np.stack(values)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    if path.exists():
        os.replace(path, previous_path(path))
    atomic_write_bytes(path, buffer.getvalue())


def unflatten_checked(stored: dict[str, np.ndarray], template: Carry, path: Path) -> Carry:
    """The carry of ``{tree path: array}`` (``carry.*`` keys), checked against the tree of
    ``template`` (names, shapes, dtypes): :class:`CheckpointMismatchError` naming the
    first leaf that differs. The key comes back as a typed PRNG key."""
    # Shapes and dtypes of the template, concrete or abstract (``jax.eval_shape``).
    raw = jax.eval_shape(lambda t: t._replace(key=jax.random.key_data(t.key)), template)
    flat, treedef = jax.tree_util.tree_flatten_with_path(raw)
    expected = {CARRY_PREFIX + jax.tree_util.keystr(p): leaf for p, leaf in flat}
    stored = {k: v for k, v in stored.items() if k.startswith(CARRY_PREFIX)}
    missing = sorted(set(expected) - set(stored))
    extra = sorted(set(stored) - set(expected))
    if missing or extra:
        what = f"has no {missing[0]}" if missing else f"has an unexpected {extra[0]}"
        raise CheckpointMismatchError(f"{path}: its carry {what}; it was written by other code")
    for name, want in expected.items():
        got = stored[name]
        if tuple(got.shape) != tuple(want.shape) or got.dtype != want.dtype:
            raise CheckpointMismatchError(
                f"{path}: {name} is {got.dtype}{list(got.shape)}, this program expects "
                f"{want.dtype}{list(want.shape)}"
            )
    leaves = [jax.numpy.asarray(stored[name]) for name in expected]  # in tree order
    carry = jax.tree.unflatten(treedef, leaves)
    return carry._replace(key=jax.random.wrap_key_data(carry.key))


def _load_one(path: Path, template: Carry, history_names) -> Restored:
    with np.load(path) as data:
        if "format" not in data.files or int(data["format"]) != FORMAT:
            raise CheckpointMismatchError(
                f"{path}: written by an older mjx-reach (carry stored by position)"
            )
        stored = {k: data[k] for k in data.files if k.startswith(CARRY_PREFIX)}
        carry = unflatten_checked(stored, template, path)
        history = {
            name: list(data[HISTORY_PREFIX + name]) if HISTORY_PREFIX + name in data.files else []
            for name in history_names
        }
        next_window = int(data["next_window"])
        code = json.loads(str(data["code"])) if "code" in data.files else None
    return Restored(carry, next_window, history, path, code)


def restore(path: Path, template: Carry, history_names, warn=print) -> Restored | None:
    """The newest readable checkpoint of a batch checked against ``template``: the latest
    file, else the previous one; ``None`` (start from scratch) when neither can be read.
    A damaged file is reported through ``warn`` in one line; a readable file of another
    carry raises :class:`CheckpointMismatchError`."""
    for candidate in (path, previous_path(path)):
        if not candidate.exists():
            continue
        try:
            return _load_one(candidate, template, history_names)
        except CheckpointMismatchError:
            raise
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            kept = candidate.with_name(candidate.name + ".damaged")
            os.replace(candidate, kept)  # kept for inspection, out of the next save's way
            warn(f"mjx-reach: checkpoint {candidate} is damaged ({reason}); moved to {kept.name}")
    return None


def remove(path: Path) -> None:
    for candidate in (path, previous_path(path)):
        if candidate.exists():
            candidate.unlink()
