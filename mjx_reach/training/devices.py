"""Local devices: on a CPU-only machine, one JAX device per core so that a batch of
replicates can be sharded over all cores (GPUs, where present, are used as they are)."""

from __future__ import annotations

import os

import jax


def configure_cpu_devices(n: int | None = None) -> int:
    """Ask for ``n`` CPU devices (default: the number of cores, or ``$MJX_REACH_CPU_DEVICES``).

    Must run before JAX creates its backends (the first array). Returns the number asked
    for; a later call, after the backends exist, leaves them unchanged."""
    if n is None:
        n = int(os.environ.get("MJX_REACH_CPU_DEVICES", os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:  # backends already initialised
        pass
    return n
