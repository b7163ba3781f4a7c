"""Sweeps: spec (TOML + pydantic) -> plan (batches) -> runner (one batch: windows, tests,
checkpoints) -> tables -> store (results directory) -> executors (local, Dask)."""

from mjx_reach.sweep.executors import SweepRun, status
from mjx_reach.sweep.plan import Batch, plan_batches
from mjx_reach.sweep.runner import run_batch
from mjx_reach.sweep.spec import SpecError, SweepSpec, load_spec, parse_spec, read_spec_text
from mjx_reach.sweep.store import ResultsError

__all__ = [
    "Batch",
    "ResultsError",
    "SpecError",
    "SweepRun",
    "SweepSpec",
    "load_spec",
    "parse_spec",
    "read_spec_text",
    "plan_batches",
    "run_batch",
    "status",
]
