"""The results directory: standard files that pandas reads, written atomically.

Layout::

    DIR/manifest.json          spec, resolved configs, versions, devices, times, cell ids
    DIR/cells.parquet          one row per cell: config columns, status, diverged_step
    DIR/curves.parquet         tidy: cell_id, window, step, metric, value
    DIR/eval.parquet           cell_id, window, condition, success, time, gates, ...
    DIR/trajectories.parquet   cell_id, condition, start, step, x, y (chosen replicates)
    DIR/generalisation.parquet grid tests at untrained handle angles (sweeps with
                               [generalisation]): cell_id, condition, angle, success, ...
    DIR/knockouts.parquet      knock-out tests (sweeps with knockouts = true): cell_id,
                               condition, network, removed expert(s), success, intact_success
    DIR/progress.json          replicate-steps done / total, rate, ETA (for `status`)
    DIR/shards/<batch>/        what one batch wrote (a worker's output), DONE when complete
    DIR/checkpoints/<batch>.npz  the last checkpoint of an unfinished batch
    DIR/.lock                  held (flock) by the sweep writing here
    DIR/.stop                  while a signal stops a Dask sweep: its workers' cue to
                               checkpoint and stop (removed when they have)

Every file is written to a temporary name in the same directory and moved into place with
``os.replace`` (:mod:`mjx_reach.core.atomic`), so a reader (or a killed writer) never sees half a
file.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path

import pandas as pd

from mjx_reach.core.atomic import atomic_write_bytes, atomic_write_parquet

MANIFEST = "manifest.json"
TABLES = ("cells", "curves", "eval", "trajectories", "knockouts", "generalisation")
FORMAT_VERSION = 1
CODE_COLUMNS = ("code_commit", "code_dirty", "code_digest", "checkpoint_code")
"""Columns of cells.parquet naming the code each finished cell ran with; ``checkpoint_code``
is the description of other code a resumed checkpoint was written by ('' if none)."""


class ResultsError(RuntimeError):
    """A results directory that cannot be used as asked (one line for the user)."""


@contextlib.contextmanager
def exclusive_lock(directory: Path) -> Iterator[None]:
    """Hold ``DIR/.lock`` for the life of a sweep. The kernel drops an ``flock`` when its
    process dies, so a killed sweep never leaves a stale lock behind."""
    directory.mkdir(parents=True, exist_ok=True)
    lock_path = directory / ".lock"
    handle = open(lock_path, "a+")  # noqa: SIM115 - held for the whole context
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            owner = handle.read().strip() or "another process"
            raise ResultsError(
                f"{directory}: in use by another sweep ({owner}); wait for it or choose --out"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {os.uname().nodename}")
        handle.flush()
        yield
    finally:
        handle.close()


def is_locked(directory: Path) -> bool:
    lock_path = directory / ".lock"
    if not lock_path.exists():
        return False
    with open(lock_path) as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
    return False


STOP = ".stop"


def request_stop(directory: Path, signum: int) -> None:
    """Ask the sweep's workers (other processes, maybe other hosts, that share the
    directory) to checkpoint and stop at their next safe point."""
    atomic_write_bytes(Path(directory) / STOP, f"{int(signum)}\n".encode())


def stop_requested(directory: Path) -> int | None:
    """The signal a :func:`request_stop` passed on, or ``None``."""
    try:
        return int((Path(directory) / STOP).read_text())
    except (FileNotFoundError, ValueError):
        return None


def clear_stop(directory: Path) -> None:
    (Path(directory) / STOP).unlink(missing_ok=True)


def shard_dir(directory: Path, batch_id: str) -> Path:
    return directory / "shards" / batch_id


def checkpoint_path(directory: Path, batch_id: str) -> Path:
    return directory / "checkpoints" / f"{batch_id}.npz"


def shard_done(directory: Path, batch_id: str) -> bool:
    return (shard_dir(directory, batch_id) / "DONE").exists()


def write_shard(
    directory: Path, batch_id: str, tables: dict[str, pd.DataFrame], code: dict | None = None
) -> None:
    """A batch's tables and the code it ran with (``code.json``: the code of this run and,
    where it resumed a checkpoint written by other code, that code too), then its DONE
    marker (the marker is the commit point)."""
    target = shard_dir(directory, batch_id)
    for name, frame in tables.items():
        atomic_write_parquet(target / f"{name}.parquet", frame)
    if code is not None:
        atomic_write_bytes(target / "code.json", json.dumps(code, sort_keys=True).encode())
    atomic_write_bytes(target / "DONE", b"done\n")


def batch_codes(directory: Path, batch_ids: list[str]) -> dict[str, dict | None]:
    """``{batch: code.json}`` of the finished batches (``None`` for a shard written before
    batches recorded their code)."""
    out: dict[str, dict | None] = {}
    for batch_id in batch_ids:
        if not shard_done(directory, batch_id):
            continue
        path = shard_dir(directory, batch_id) / "code.json"
        out[batch_id] = json.loads(path.read_text()) if path.exists() else None
    return out


def read_manifest(directory: Path) -> dict:
    """The manifest of a results directory; ResultsError when missing or foreign."""
    directory = Path(directory)
    if not directory.exists():
        raise ResultsError(f"{directory}: no such results directory")
    if not directory.is_dir():
        raise ResultsError(f"{directory}: not a directory")
    path = directory / MANIFEST
    if not path.exists():
        raise ResultsError(f"{directory}: not an mjx-reach results directory (no {MANIFEST})")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ResultsError(f"{path}: unreadable manifest ({err})") from None
    if manifest.get("format") != "mjx-reach-results":
        raise ResultsError(f"{directory}: {MANIFEST} is not an mjx-reach manifest")
    return manifest


def read_table(directory: Path, name: str) -> pd.DataFrame:
    """One of the top-level tables (empty frame if the sweep has not written it yet)."""
    path = Path(directory) / f"{name}.parquet"
    if not path.exists():
        return pd.DataFrame()
    return pd.read_parquet(path)


def assemble(directory: Path, cells: pd.DataFrame, batch_ids: list[str]) -> dict[str, int]:
    """Merge finished shards into the top-level tables; ``cells`` lists every cell with
    its planned status, overwritten by the shards' statuses. Returns rows per table."""
    parts: dict[str, list[pd.DataFrame]] = {name: [] for name in TABLES}
    for batch_id in batch_ids:
        if not shard_done(directory, batch_id):
            continue
        for name in TABLES:
            path = shard_dir(directory, batch_id) / f"{name}.parquet"
            if path.exists():
                parts[name].append(pd.read_parquet(path))
    cells = cells.copy()
    if parts["cells"]:
        finished = pd.concat(parts["cells"], ignore_index=True).set_index("cell_id")
        index = cells.set_index("cell_id").index
        done = index.isin(finished.index)
        for column in ("status", "diverged_step", *CODE_COLUMNS):
            if column in finished:
                values = finished[column].reindex(index[done]).to_numpy()
                cells.loc[done, column] = values
    atomic_write_parquet(directory / "cells.parquet", cells)
    counts = {"cells": len(cells)}
    for name in TABLES[1:]:
        frame = pd.concat(parts[name], ignore_index=True) if parts[name] else empty_table(name)
        atomic_write_parquet(directory / f"{name}.parquet", frame)
        counts[name] = len(frame)
    return counts


_SCHEMAS = {
    "curves": {
        "cell_id": "str",
        "window": "int32",
        "step": "int64",
        "metric": "str",
        "value": "float64",
    },
    "eval": {
        "cell_id": "str",
        "window": "int32",
        "condition": "str",
        "in_experiment": "bool",
        "success": "float64",
        "n_success": "int32",
        "n_starts": "int32",
        "mean_time_to_touch": "float64",
        "cup_touches": "int32",
        "actor_expert": "int32",
        "critic_expert": "int32",
    },
    "knockouts": {
        "cell_id": "str",
        "condition": "str",
        "in_experiment": "bool",
        "network": "str",
        "removed_actor_expert": "int32",
        "removed_critic_expert": "int32",
        "intact_success": "float64",
        "success": "float64",
        "n_success": "int32",
        "n_starts": "int32",
        "actor_expert": "int32",
        "critic_expert": "int32",
    },
    "generalisation": {
        "cell_id": "str",
        "condition": "str",
        "angle": "float64",
        "reachable": "bool",
        "from_trained": "float64",
        "success": "float64",
        "n_success": "int32",
        "n_starts": "int32",
        "actor_expert": "int32",
        "critic_expert": "int32",
    },
    "trajectories": {
        "cell_id": "str",
        "condition": "str",
        "start": "int32",
        "step": "int32",
        "x": "float32",
        "y": "float32",
        "success": "bool",
    },
}


def empty_table(name: str) -> pd.DataFrame:
    """A table with no rows and the columns and dtypes of a finished one."""
    frame = pd.DataFrame({c: pd.Series(dtype=t) for c, t in _SCHEMAS[name].items()})
    if name in ("eval", "generalisation"):
        frame["actor_gates"] = pd.Series(dtype=object)
        frame["critic_gates"] = pd.Series(dtype=object)
    return frame


EXPORTED_MANIFEST_DROPS = ("resolved",)
"""Manifest entries an export leaves out: every cell's resolved config is recomputed from
``spec_text`` (and the cells table's parameter columns hold each cell's values)."""


def export_results(
    directory: Path, out: Path, curve_metrics: tuple[str, ...] = (), cells: set | None = None
) -> dict[str, int]:
    """Copy the per-seed data of a results directory into ``out``, a results directory
    that ``load_results`` and the reports read (issue 30): the manifest (less
    :data:`EXPORTED_MANIFEST_DROPS`, marked ``exported_from``), cells, every test (eval,
    knock-outs, generalisation, trajectories) and only the curves whose metric starts with
    one of ``curve_metrics`` (none by default: no curves beyond what some number needs).
    ``cells``: keep only these cell ids. No agents, checkpoints or shards. Returns rows per
    table written."""
    directory, out = Path(directory), Path(out)
    manifest = read_manifest(directory)
    if out.resolve() == directory.resolve():
        raise ResultsError(f"{out}: the export would overwrite the results it copies")
    if is_locked(directory):
        raise ResultsError(f"{directory}: a sweep is writing here; export when it has finished")
    out.mkdir(parents=True, exist_ok=True)
    manifest = {k: v for k, v in manifest.items() if k not in EXPORTED_MANIFEST_DROPS}
    manifest["exported_from"] = {"directory": str(directory), "curve_metrics": list(curve_metrics)}
    rows = {}
    for name in TABLES:
        frame = read_table(directory, name)
        if frame.empty:
            continue
        if cells is not None:
            frame = frame[frame["cell_id"].isin(cells)]
        if name == "curves":
            keep = frame["metric"].str.startswith(tuple(curve_metrics)) if curve_metrics else False
            frame = frame[keep] if curve_metrics else frame.iloc[:0]
            if frame.empty:
                continue
        # zstd: the committed copies are what a repository keeps (a third smaller than
        # snappy on the curves); the values and dtypes are the same
        atomic_write_parquet(
            out / f"{name}.parquet", frame.reset_index(drop=True), compression="zstd"
        )
        rows[name] = len(frame)
    if cells is not None:
        manifest["cell_ids"] = [c for c in manifest.get("cell_ids", []) if c in cells]
    atomic_write_bytes(
        out / MANIFEST, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    )
    return rows
