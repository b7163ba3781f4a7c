"""MuJoCo MJX, imported without the notice about its optional backend.

``mujoco.mjx`` tries to import NVIDIA Warp (a CUDA-only backend this package never uses)
and prints ``Failed to import warp: ...`` to standard output when it is absent, which is
every CPU machine. This module imports MJX once with that one notice dropped; any other
line the import prints still reaches standard output.
"""

from __future__ import annotations

import contextlib
import io

from mjx_reach.core._cache import enable_compilation_cache

_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_mjx():
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx
    for line in printed.getvalue().splitlines():
        if not line.startswith(_NOTICES):
            print(line)
    return mjx


mjx = _import_mjx()

# The package's JAX compilation cache, switched on with the simulation (importing
# mjx_reach alone, as the analysis does, imports no JAX).
enable_compilation_cache()
