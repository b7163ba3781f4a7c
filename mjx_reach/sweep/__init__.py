"""Sweeps: spec (TOML + pydantic) -> runner (batches, checkpoints) -> store (results
directory) -> executors (local, Dask)."""

from mjx_reach.sweep.executors import SweepRun, status
from mjx_reach.sweep.runner import Batch, plan_batches, run_batch
from mjx_reach.sweep.spec import SpecError, SweepSpec, load_spec, parse_spec
from mjx_reach.sweep.store import ResultsError

__all__ = [
    "Batch",
    "ResultsError",
    "SpecError",
    "SweepRun",
    "SweepSpec",
    "load_spec",
    "parse_spec",
    "plan_batches",
    "run_batch",
    "status",
]
