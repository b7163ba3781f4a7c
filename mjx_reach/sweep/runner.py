"""Running one batch of a sweep: a host loop over ``lax.scan`` windows of the batch's
compiled program, sharded over the local devices, with tests, checkpoints and resume.

The parts live beside it: :mod:`~mjx_reach.sweep.plan` (cells -> batches and their
inputs), :mod:`~mjx_reach.sweep.checkpoint` (save / restore, checked against the carry),
:mod:`~mjx_reach.sweep.tables` (history -> results rows), :mod:`mjx_reach.training.parallel` (the
device mesh).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from mjx_reach.core import interrupt
from mjx_reach.core.provenance import code_version, describe, same_code
from mjx_reach.sweep import agent_files, checkpoint, store
from mjx_reach.sweep.plan import Batch, batch_inputs, max_trial_seconds, phase_end_windows
from mjx_reach.sweep.spec import SweepSpec
from mjx_reach.sweep.tables import batch_tables
from mjx_reach.training.evaluate import generalisation_tests
from mjx_reach.training.parallel import default_chunk, replicate_map, shard_replicates
from mjx_reach.training.train import (
    Carry,
    Evaluation,
    Knockout,
    Params,
    TrainConfig,
    Trainer,
    WindowMetrics,
)
from mjx_reach.world.phases import Phases

ProgressCallback = Callable[[int], None]
"""Called with the number of replicate-steps just completed."""

HISTORY_NAMES = [
    *WindowMetrics._fields,
    *(f"eval_{f}" for f in Evaluation._fields),
    "eval_window",
]
"""What a batch accumulates window by window (and checkpoints)."""


class _Compiled:
    """The jitted, vmapped functions of one static config and device set (built once per
    process).

    No program depends on the run length: it is traced in the carry, and the one field of
    the carry a length sets (``total_steps``) is written after the length-free ``init``
    program (:meth:`init`), so every run length of a static config shares one set of
    programs. The training
    window runs each device's replicates ``chunk`` at a time
    (:data:`mjx_reach.training.parallel.CPU_CHUNK`: their weights and traces stay in
    cache), which changes none of its results; the tests run every replicate at once,
    since their float32 rollouts' hand paths round by the batch size."""

    def __init__(
        self,
        config: TrainConfig,
        devices: tuple,
        shared: _Compiled | None = None,
        chunk: int | None = None,
    ):
        self.trainer = Trainer(config, world=shared.trainer.world if shared else None)
        self.devices = devices
        if shared is None:
            self.init_any_length = replicate_map(self.trainer.init, devices)
            self.window = replicate_map(self.trainer.run_window, devices, donate=True, chunk=chunk)
            self.evaluate = replicate_map(self.trainer.evaluate, devices)
            self.generalise = replicate_map(
                functools.partial(generalisation_tests, self.trainer), devices
            )
        else:
            self.init_any_length = shared.init_any_length
            self.window, self.evaluate = shared.window, shared.evaluate
            self.generalise = shared.generalise

    def init(self, keys: jax.Array, params: Params, phases: Phases) -> Carry:
        """``Trainer.init`` of every replicate ([B] keys, params and phases), for this
        config's run length: the length-free program's carry with ``total_steps`` set,
        placed as the program placed it (so the window program sees the same input types),
        bit for bit the carry a program of this length would give (a test checks it)."""
        carry = self.init_any_length(keys, params, phases)
        steps = np.full(carry.total_steps.shape, self.trainer.config.total_steps, np.int32)
        return carry._replace(total_steps=jax.device_put(steps, carry.total_steps.sharding))


_COMPILED: dict[tuple, _Compiled] = {}


def compiled_for(config: TrainConfig, devices: Sequence) -> _Compiled:
    devices = tuple(devices)
    chunk = default_chunk(devices)
    if (config, devices, chunk) not in _COMPILED:
        length_free = (dataclasses.replace(config, train_seconds=0.0), devices, chunk)
        if length_free not in _COMPILED:
            _COMPILED[length_free] = _Compiled(length_free[0], devices, chunk=chunk)
        _COMPILED[config, devices, chunk] = _Compiled(
            config, devices, shared=_COMPILED[length_free]
        )
    return _COMPILED[config, devices, chunk]


def run_batch(
    batch: Batch,
    spec: SweepSpec,
    directory: Path,
    progress: ProgressCallback | None = None,
    devices: list | None = None,
    stop_after_windows: int | None = None,
    stop: Callable[[], int | None] = interrupt.requested,
) -> None:
    """Train, test and write one batch, resuming from its checkpoint if there is one.

    ``stop_after_windows``: checkpoint and return after that many windows (tests of
    resume). ``stop``: asked after every window (but the last) for the signal that
    stops the run, if one did (in this process, :func:`mjx_reach.core.interrupt.requested`;
    on a Dask worker, the sweep's stop file); then the window is checkpointed and
    :class:`~mjx_reach.core.interrupt.Interrupted` raised."""
    directory = Path(directory)
    if store.shard_done(directory, batch.batch_id):
        return
    devices = devices or jax.local_devices()
    config = batch.train_config(max_trial_seconds(spec))
    fns = compiled_for(config, devices)
    keys, params, phases = shard_replicates(
        batch_inputs(batch, len(devices), fns.trainer.world), devices
    )
    ckpt = store.checkpoint_path(directory, batch.batch_id)
    test_windows = _test_windows(batch, spec, config)

    carry = fns.init(keys, params, phases)
    history: dict[str, list] = {name: [] for name in HISTORY_NAMES}
    start_window = 0
    if spec.init_from is not None:  # training that starts from saved agents
        from mjx_reach.sweep.init import initial_carry
        from mjx_reach.training.parallel import MIN_REPLICATES_PER_DEVICE, padded_size

        n = padded_size(batch.size, len(devices), MIN_REPLICATES_PER_DEVICE)
        cells = list(batch.cells) + [batch.cells[-1]] * (n - batch.size)
        host, start_window = initial_carry(
            spec, cells, jax.device_get(carry), config.total_steps, config.window_steps
        )
        carry = _like(host, carry)
    first_window = start_window
    code = code_version()
    checkpoint_code = ""
    saved_bytes, saving_seconds = 0, 0.0  # agents saved by this invocation (issue 20's cost)
    restored = checkpoint.restore(
        ckpt, carry, HISTORY_NAMES, warn=lambda line: print(line, file=sys.stderr)
    )
    if restored is not None:
        carry = _like(restored.carry, carry)
        start_window, history = restored.next_window, restored.history
        if not same_code(restored.code, code):  # allowed only by --allow-mixed-code
            checkpoint_code = describe(restored.code)
        if progress and hasattr(progress, "restored"):  # done before, not this session
            steps = sum(_steps_in_window(config, w) for w in range(start_window))
            progress.restored(steps * batch.size)

    def record_tests(window: int, final: bool) -> None:
        tests = jax.device_get(fns.evaluate(carry.agent, params, phases))
        for f in Evaluation._fields:
            # Hand paths ([B, 3, 64, T, 2], 123 KB per replicate) only of the final tests,
            # the only ones written out: kept for every test, they would grow the history
            # and every checkpoint by that much per evaluation.
            if f != "hand_path" or final:
                history[f"eval_{f}"].append(np.asarray(getattr(tests, f)))
        history["eval_window"].append(np.asarray(window))

    if restored is None and start_window in test_windows:
        # before training, or where training from saved agents takes over (a phase's
        # start: the first point of the transfer metrics' curves)
        record_tests(start_window, final=False)
    for window in range(start_window, config.n_windows):
        carry, metrics = fns.window(carry, params, phases)
        for f, value in zip(WindowMetrics._fields, jax.device_get(metrics), strict=True):
            history[f].append(np.asarray(value))
        if progress:
            progress(_steps_in_window(config, window) * batch.size)
        done = window + 1
        if done == config.n_windows:
            break
        if done in test_windows:
            record_tests(done, final=False)
        if spec.save_every and done % spec.save_every == 0:
            t0 = time.perf_counter()
            saved_bytes += agent_files.save_batch(directory, batch.cells, carry, done, code, True)
            saving_seconds += time.perf_counter() - t0
        stopping = stop_after_windows is not None and done - start_window >= stop_after_windows
        # A safe point: SIGINT / SIGTERM (core.interrupt) stop here, with a checkpoint of
        # this window so that no finished window is lost. During the last window they
        # let the batch finish instead (its tests and shard; the executor stops after).
        signalled = stop()
        if done % spec.checkpoint_every == 0 or stopping or signalled is not None:
            checkpoint.save(ckpt, carry, done, history, code)
        if signalled is not None:
            raise interrupt.Interrupted(signalled)
        if stopping:
            return
    record_tests(config.n_windows, final=True)
    if spec.save_agents:
        t0 = time.perf_counter()
        saved_bytes += agent_files.save_batch(
            directory, batch.cells, carry, config.n_windows, code, False
        )
        saving_seconds += time.perf_counter() - t0
    knockouts = None
    if spec.knockouts and config.agent.n_experts > 1:
        knockouts = _knockout_tests(fns, carry.agent, params, phases, history)
    generalisation = None
    if spec.generalisation is not None:
        generalisation = _generalisation_tests(fns, batch, spec, carry.agent, params)
    tables = batch_tables(batch, spec, config, history, knockouts, generalisation, first_window)
    tables["cells"] = tables["cells"].assign(
        code_commit=code["commit"] or "",
        code_dirty=pd.array([code["dirty"]] * batch.size, "boolean"),
        code_digest=code["source_digest"],
        checkpoint_code=checkpoint_code,
    )
    store.write_shard(
        directory,
        batch.batch_id,
        tables,
        {
            "code": code,
            "checkpoint_code": checkpoint_code,
            "agents_bytes": saved_bytes,
            "agents_seconds": round(saving_seconds, 3),
        },
    )
    checkpoint.remove(ckpt)


def _like(host, carry):
    """``host`` (a carry read from disk) placed exactly as the fresh ``carry`` is: the same
    shardings give the same input types, so the compiled window program is reused rather
    than compiled again for a resumed or continued batch."""
    return jax.device_put(host, jax.tree.map(lambda a: a.sharding, carry))


def _test_windows(batch: Batch, spec: SweepSpec, config: TrainConfig) -> set[int]:
    """Windows (counted from 1; 0 = before training) after which the batch is tested,
    besides the final test: every ``eval_every``-th, and for sequential training the end
    of every phase and the untrained start (the forgetting and transfer metrics need
    both)."""
    windows = (
        set(range(spec.eval_every, config.n_windows, spec.eval_every)) if spec.eval_every else set()
    )
    for cell in batch.cells:
        if cell.phases:
            windows |= {0, *phase_end_windows(cell)}
    return {w for w in windows if w < config.n_windows}


def _knockout_tests(fns, agent, params, phases, history) -> dict[str, dict]:
    """The final tests again with each condition's top actor expert, top critic expert,
    or both, knocked out (their gates 0, the others renormalised; no retraining). The top
    experts are those of the intact final test. ``{network: {removed_actor, removed_critic,
    success, actor_gates, critic_gates}}``, arrays [B', 3, ...]."""
    top_actor = np.argmax(history["eval_actor_gates"][-1], axis=-1)  # [B', 3]
    top_critic = np.argmax(history["eval_critic_gates"][-1], axis=-1)
    n_experts = history["eval_actor_gates"][-1].shape[-1]
    keep_all = np.ones(top_actor.shape + (n_experts,), bool)
    drop_actor = np.arange(n_experts) != top_actor[..., None]
    drop_critic = np.arange(n_experts) != top_critic[..., None]
    none = np.full(top_actor.shape, -1)
    out = {}
    for network, actor_keep, critic_keep, removed_actor, removed_critic in (
        ("actor", drop_actor, keep_all, top_actor, none),
        ("critic", keep_all, drop_critic, none, top_critic),
        ("both", drop_actor, drop_critic, top_actor, top_critic),
    ):
        knockout = shard_replicates(
            Knockout(jax.numpy.asarray(actor_keep), jax.numpy.asarray(critic_keep)),
            fns.devices,
        )
        tests = jax.device_get(fns.evaluate(agent, params, phases, knockout))
        out[network] = {
            "removed_actor": removed_actor,
            "removed_critic": removed_critic,
            "success": np.asarray(tests.success),
            "actor_gates": np.asarray(tests.actor_gates),
            "critic_gates": np.asarray(tests.critic_gates),
        }
    return out


def _generalisation_tests(fns, batch: Batch, spec: SweepSpec, agent, params):
    """The noise-free grid tests of the final agents at the sweep's generalisation
    angles, each replicate in its own geometry: ``(angles, reachable [B][K], tests)``."""
    from mjx_reach.world.geometry import Arm, handle_positions

    world = fns.trainer.world
    angles = spec.generalisation.angle_list()
    n = params.agent.gating_kind.shape[0]
    cells = list(batch.cells) + [batch.cells[-1]] * (n - batch.size)
    layouts = [world.layout(c.geometry, angles) for c in cells]
    layout = jax.tree.map(lambda *x: jax.numpy.stack([jax.numpy.asarray(v) for v in x]), *layouts)
    layout = shard_replicates(layout, fns.devices)
    tests = jax.device_get(fns.generalise(agent, params, layout))
    arm = Arm.from_mjcf(world.config.model_path)
    reachable = [
        [
            arm.reachable(h, (c.geometry.cup_x, c.geometry.cup_y))
            for h in handle_positions(c.geometry, angles)
        ]
        for c in batch.cells
    ]
    return angles, reachable, tests


def _steps_in_window(config: TrainConfig, window: int) -> int:
    """Control steps of ``window`` that count (the last window may end early)."""
    start = window * config.window_steps
    return max(min(start + config.window_steps, config.total_steps) - start, 0)
