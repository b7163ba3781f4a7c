"""JAX's persistent compilation cache, on by default where the simulation is imported
(:mod:`mjx_reach.world._mjx` calls :func:`enable_compilation_cache`).

Compiling a training chunk (MJX substeps, perception, agent) takes seconds; the cache makes
every later process start warm. The directory is ``$MJX_REACH_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/mjx_reach/jax`` (``~/.cache/mjx_reach/jax``); ``MJX_REACH_CACHE_DIR=off``
disables it.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_directory() -> Path | None:
    """The cache directory in force, or None when disabled."""
    setting = os.environ.get("MJX_REACH_CACHE_DIR")
    if setting is not None:
        return None if setting.lower() in ("", "off", "0", "none") else Path(setting)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mjx_reach" / "jax"


def cache_state() -> str:
    """``off``, ``empty`` (no compiled program in it yet: a fresh machine's first run) or
    ``warm``: what a timing should say it started from."""
    directory = cache_directory()
    if directory is None:
        return "off"
    try:
        return "warm" if any(directory.iterdir()) else "empty"
    except OSError:  # absent (or unreadable: the run will be uncached)
        return "empty"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent cache at :func:`cache_directory` (small compiles included)."""
    import jax  # here, so that reading this module (and the package) stays JAX-free

    directory = cache_directory()
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home: run uncached rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return directory
