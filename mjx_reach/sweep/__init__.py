"""Sweeps: spec (TOML + pydantic) -> plan (batches) -> runner (one batch: windows, tests,
checkpoints) -> tables -> store (results directory) -> executors (local, Dask).

The names below load on first use, so that ``mjx_reach.sweep.store`` (the results
directory, pandas only) imports without JAX; the analysis reads results through it."""

from __future__ import annotations

import importlib

_WHERE = {
    "SweepRun": "executors",
    "status": "executors",
    "Batch": "plan",
    "plan_batches": "plan",
    "run_batch": "runner",
    "SpecError": "spec",
    "SweepSpec": "spec",
    "load_spec": "spec",
    "parse_spec": "spec",
    "read_spec_text": "spec",
    "ResultsError": "store",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"mjx_reach.sweep.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'mjx_reach.sweep' has no attribute {name!r}")
