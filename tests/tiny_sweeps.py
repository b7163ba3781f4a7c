"""The tiny sweeps that several test files read: one run per worker (tests/conftest.py's
session fixtures ``smoke_results`` and ``study_results``; the files that use them run on
one worker)."""

from pathlib import Path

from mjx_reach.sweep import SweepRun, load_spec

SMOKE = """
name = "smoke"
description = "one and two handles, 1 and 4 experts, 2 seeds, 20 s"
train_seconds = 20.0
window_steps = 100
seeds = 2
experiments = ["one", "two"]
n_experts = [1, 4]
gating = ["rank"]
eval_every = 2
max_batch = 4
[trajectories]
seeds = [0]
"""

STUDY = """
name = "study"
description = "every kind of study at once, tiny: variants, knock-outs, sequences"
train_seconds = 10.0
window_steps = 100
seeds = 2
experiments = ["one", "two"]
n_experts = [1, 4]
gating = ["rank", "softmax"]
knockouts = true
eval_every = 1
max_batch = 4
[variants.calibrated]
noise_reading = "calibrated"
[variants.literal-75]
noise_reading = "literal"
noise_max = 75
[sequences.left-then-right]
phases = [{ conditions = ["left"], seconds = 5.0 }, { conditions = ["right"], seconds = 5.0 }]
[sequences.right-alone]  # as long as the others: one batch per number of experts
phases = [{ conditions = ["right"], seconds = 10.0 }]
[trajectories]
seeds = [0]
"""
# Every test sweep of make test has this shape: windows of 100 steps (5 s), 1 or 4
# experts and batches of 4 cells (2 a device) in the paper's world, so that the sweeps
# of every file share one set of compiled programs per number of experts (init, window,
# tests, knock-out tests, a clip's trial), in this process and through JAX's persistent
# cache (issue 27: compiling is most of a cold make test).


def run_sweep_text(tmp_path_factory, name: str, text: str) -> Path:
    directory = tmp_path_factory.mktemp(name)
    spec = directory / f"{name}.toml"
    spec.write_text(text)
    out = directory / "results"
    SweepRun(load_spec(spec), text, out).run(progress=False)
    return out
