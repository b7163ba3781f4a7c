"""Files that are never seen half-written: every write goes to a temporary name in the
target's directory and is moved into place with ``os.replace`` (atomic on POSIX), so a
reader, or a writer killed midway, sees either the old file or the new one."""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK  # mkstemp makes 0600 files; results are meant to be shared


@contextlib.contextmanager
def _temporary_beside(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path in ``path``'s directory, moved onto ``path`` if the block ends
    normally and removed if it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_path(path: str | Path, suffix: str = ".tmp") -> contextlib.AbstractContextManager[Path]:
    """For a writer that wants a file name rather than bytes (a video encoder): a temporary
    path beside ``path``, ending in ``suffix`` (some writers choose their format by it), that
    gets the mode of every other file here and is moved onto ``path`` if the block ends
    normally, removed if it raises.

    Usage: ``with atomic_path(out, ".tmp.mp4") as tmp: encode(frames, tmp)``."""
    return _temporary_beside(Path(path), suffix)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (flushed to disk before the rename)."""
    with _temporary_beside(Path(path)) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_write_parquet(
    path: str | Path, frame: pd.DataFrame, compression: str = "snappy"
) -> None:
    """A table as Parquet, through :func:`atomic_write_bytes` (so flushed like the rest);
    ``compression``: pyarrow's codec (``"zstd"`` for the smaller committed copies)."""
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False, compression=compression)
    atomic_write_bytes(path, buffer.getvalue())
