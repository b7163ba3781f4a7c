"""Running a sweep: cells grouped into compiled batches, each batch a host loop over
``lax.scan`` windows, sharded over the local devices, checkpointed, resumable.

A batch is a list of cells with the same static shape (number of experts, step counts,
world settings); its numeric parameters, experiment masks and seeds are stacked along a
leading [replicate] axis and ``jit(vmap(...))`` runs them together. The replicate axis is
padded to a multiple of the device count and sharded across ``jax.local_devices()``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_reach import agent as agent_lib
from mjx_reach.parameters import Choice
from mjx_reach.sweep import store
from mjx_reach.sweep.spec import DECLARATIONS, PARAMETER_TYPES, Cell, SweepSpec
from mjx_reach.train import (
    Carry,
    Evaluation,
    Params,
    TrainConfig,
    Trainer,
    WindowMetrics,
    experiment_mask,
)
from mjx_reach.world import CONDITIONS, WorldConfig

ProgressCallback = Callable[[int], None]
"""Called with the number of replicate-steps just completed."""


@dataclasses.dataclass(frozen=True)
class Batch:
    """Cells that run as one compiled, vmapped program."""

    batch_id: str
    cells: tuple[Cell, ...]

    @property
    def size(self) -> int:
        return len(self.cells)

    def train_config(self, max_trial_seconds: float) -> TrainConfig:
        first = self.cells[0]
        return TrainConfig(
            world=WorldConfig(**first.world),
            agent=agent_lib.AgentConfig(n_experts=first.n_experts),
            train_seconds=first.train_seconds,
            window_steps=first.window_steps,
            max_trial_seconds=max_trial_seconds,
        )

    @property
    def replicate_steps(self) -> int:
        c = self.cells[0]
        return self.size * int(round(c.train_seconds / c.world["control_period"]))


def plan_batches(spec: SweepSpec) -> list[Batch]:
    """Group the cells by static shape (in order of first appearance) and split each
    group into sub-batches of at most ``spec.max_batch`` cells."""
    groups: dict[tuple, list[Cell]] = {}
    for cell in spec.cells():
        groups.setdefault(cell.static_key, []).append(cell)
    batches = []
    for cells in groups.values():
        for start in range(0, len(cells), spec.max_batch):
            chunk = tuple(cells[start : start + spec.max_batch])
            digest = hashlib.sha256("".join(c.cell_id for c in chunk).encode()).hexdigest()
            batches.append(Batch(batch_id=f"b{digest[:12]}", cells=chunk))
    return batches


def max_trial_seconds(spec: SweepSpec) -> float:
    return max(c.resolved()["params"]["trial_timeout"] for c in spec.cells())


def stack_params(cells: tuple[Cell, ...]) -> Params:
    """A :class:`Params` whose every leaf is a [B] array, one entry per cell (options as
    their traced integer codes)."""
    resolved = [c.resolved()["params"] for c in cells]

    def column(name: str):
        declared = DECLARATIONS[name]
        if not isinstance(declared, Choice):
            return jnp.asarray([r[name] for r in resolved], jnp.float32)
        if name == "gating_kind":
            return jnp.asarray([c.gating_kind for c in cells], jnp.int32)
        return jnp.asarray([declared.code(r[name]) for r in resolved], jnp.int32)

    groups = {
        group: cls(**{f: column(f) for f in cls._fields}) for group, cls in PARAMETER_TYPES.items()
    }
    return Params(**groups)


def batch_inputs(batch: Batch, n_devices: int):
    """(keys [B'], params [B'], experiments [B', 3]) padded to a multiple of the device
    count by repeating the last cell (its copies are dropped from the results)."""
    cells = list(batch.cells)
    padded = cells + [cells[-1]] * (-len(cells) % n_devices)
    keys = jnp.stack([jax.random.key(c.seed) for c in padded])
    experiments = jnp.stack([experiment_mask(c.conditions) for c in padded])
    return keys, stack_params(tuple(padded)), experiments


def replicate_map(fn: Callable, devices: Sequence, donate: bool = False) -> Callable:
    """``jit(shard_map(vmap(fn)))`` over a leading [replicate] axis of every argument,
    split evenly over ``devices``.

    ``shard_map`` rather than a plain ``jit`` over sharded inputs: with the latter, GSPMD
    partitions the program globally, and the batched ``while_loop`` of the rejection-sampled
    resets (whose predicate is "any replicate still rejecting") becomes a cross-device
    all-reduce at every control step, which kept the two CPU devices waiting on each other
    (all devices ran at 0.75x one device). Under ``shard_map`` each device runs its own
    replicates with no communication at all."""
    mesh = Mesh(np.array(devices), ("replicate",))
    spec = PartitionSpec("replicate")
    mapped = jax.shard_map(jax.vmap(fn), mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    return jax.jit(mapped, donate_argnums=0 if donate else ())


class _Compiled:
    """The jitted, vmapped functions of one static config and device set (built once per
    process).

    ``window`` and ``evaluate`` do not depend on the run length (it is traced in the
    carry), so they are shared by every run length; ``init`` is per length."""

    def __init__(self, config: TrainConfig, devices: tuple, shared: _Compiled | None = None):
        self.trainer = Trainer(config, world=shared.trainer.world if shared else None)
        self.init = replicate_map(self.trainer.init, devices)
        if shared is None:
            self.window = replicate_map(self.trainer.run_window, devices, donate=True)
            self.evaluate = replicate_map(self.trainer.evaluate, devices)
        else:
            self.window, self.evaluate = shared.window, shared.evaluate


_COMPILED: dict[tuple, _Compiled] = {}


def compiled_for(config: TrainConfig, devices: Sequence) -> _Compiled:
    devices = tuple(devices)
    if (config, devices) not in _COMPILED:
        length_free = (dataclasses.replace(config, train_seconds=0.0), devices)
        if length_free not in _COMPILED:
            _COMPILED[length_free] = _Compiled(length_free[0], devices)
        _COMPILED[config, devices] = _Compiled(config, devices, shared=_COMPILED[length_free])
    return _COMPILED[config, devices]


# ------------------------------------------------------------------ checkpoints
def _carry_to_arrays(carry: Carry) -> dict[str, np.ndarray]:
    leaves = jax.tree.leaves(carry._replace(key=jax.random.key_data(carry.key)))
    return {f"carry_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)}


def _arrays_to_carry(arrays, template: Carry) -> Carry:
    shaped = template._replace(key=jax.random.key_data(template.key))
    treedef = jax.tree.structure(shaped)
    n = treedef.num_leaves
    carry = jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"carry_{i}"]) for i in range(n)])
    return carry._replace(key=jax.random.wrap_key_data(carry.key))


def save_checkpoint(path: Path, carry: Carry, next_window: int, history: dict) -> None:
    """Carry, window index and every metric so far, in one atomically replaced file."""
    arrays = _carry_to_arrays(carry)
    arrays["next_window"] = np.asarray(next_window)
    for name, values in history.items():
        if values:
            arrays[f"history_{name}"] = np.stack(values)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    store.atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path, template: Carry, history_names) -> tuple[Carry, int, dict]:
    with np.load(path) as data:
        carry = _arrays_to_carry(data, template)
        next_window = int(data["next_window"])
        history = {
            name: list(data[f"history_{name}"]) if f"history_{name}" in data else []
            for name in history_names
        }
    return carry, next_window, history


# ------------------------------------------------------------------ one batch
def _shard(tree, sharding):
    return jax.tree.map(lambda x: jax.device_put(x, sharding), tree)


def run_batch(
    batch: Batch,
    spec: SweepSpec,
    directory: Path,
    progress: ProgressCallback | None = None,
    devices: list | None = None,
    stop_after_windows: int | None = None,
) -> None:
    """Train, test and write one batch (resuming from its checkpoint if there is one)."""
    directory = Path(directory)
    if store.shard_done(directory, batch.batch_id):
        return
    devices = devices or jax.local_devices()
    config = batch.train_config(max_trial_seconds(spec))
    fns = compiled_for(config, devices)
    keys, params, experiments = batch_inputs(batch, len(devices))
    sharding = NamedSharding(Mesh(np.array(devices), ("replicate",)), PartitionSpec("replicate"))
    params, experiments = _shard(params, sharding), _shard(experiments, sharding)

    history_names = list(WindowMetrics._fields) + [f"eval_{f}" for f in Evaluation._fields]
    history_names += ["eval_window"]
    ckpt = store.checkpoint_path(directory, batch.batch_id)
    carry = fns.init(_shard(keys, sharding), params, experiments)
    history: dict[str, list] = {name: [] for name in history_names}
    start_window = 0
    if ckpt.exists():
        carry, start_window, history = load_checkpoint(ckpt, carry, history_names)
        carry = _shard(carry, sharding)
    steps_per_window = config.window_steps * batch.size
    total = config.total_steps

    def record_eval(window: int, final: bool = False):
        ev = jax.device_get(fns.evaluate(carry.agent, params, experiments))
        for f in Evaluation._fields:
            # Hand paths ([B, 3, 64, T, 2], 123 KB per replicate) only of the final tests,
            # the only ones written out: kept for every test, they would grow the history
            # and every checkpoint by that much per evaluation.
            if f != "hand_path" or final:
                history[f"eval_{f}"].append(np.asarray(getattr(ev, f)))
        history["eval_window"].append(np.asarray(window))

    windows_run = 0
    for window in range(start_window, config.n_windows):
        carry, metrics = fns.window(carry, params, experiments)
        metrics = jax.device_get(metrics)
        for f in WindowMetrics._fields:
            history[f].append(np.asarray(getattr(metrics, f)))
        done_steps = min((window + 1) * config.window_steps, total) - window * config.window_steps
        if progress:
            progress(done_steps * batch.size if done_steps > 0 else steps_per_window)
        is_last = window + 1 == config.n_windows
        if spec.eval_every and (window + 1) % spec.eval_every == 0 and not is_last:
            record_eval(window + 1)
        windows_run += 1
        if (window + 1) % spec.checkpoint_every == 0 and not is_last:
            save_checkpoint(ckpt, carry, window + 1, history)
        if stop_after_windows is not None and windows_run >= stop_after_windows and not is_last:
            save_checkpoint(ckpt, carry, window + 1, history)
            return
    record_eval(config.n_windows, final=True)
    tables = batch_tables(batch, spec, config, history)
    store.write_shard(directory, batch.batch_id, tables)
    if ckpt.exists():
        ckpt.unlink()


# ------------------------------------------------------------------ tables
def batch_tables(batch: Batch, spec: SweepSpec, config: TrainConfig, history: dict):
    """The batch's rows of cells / curves / eval / trajectories (padding dropped)."""
    n = batch.size
    h = {k: np.stack(v) for k, v in history.items() if v}
    h = {k: (v[:, :n] if k != "eval_window" else v) for k, v in h.items()}
    n_windows = h["steps"].shape[0]
    window_ends = np.minimum((np.arange(n_windows) + 1) * config.window_steps, config.total_steps)

    # divergence: first step with a non-finite signal, else the end of the first window
    # whose weights were non-finite
    diverged_step = np.full(n, -1, np.int64)
    for i in range(n):
        steps = h["first_nonfinite_step"][:, i]
        hit = np.flatnonzero(steps >= 0)
        bad_weights = np.flatnonzero(~h["weights_finite"][:, i])
        candidates = []
        if hit.size:
            candidates.append(int(steps[hit[0]]))
        if bad_weights.size:
            candidates.append(int(window_ends[bad_weights[0]]))
        if candidates:
            diverged_step[i] = min(candidates)

    cell_rows = []
    for i, cell in enumerate(batch.cells):
        cell_rows.append(
            {
                "cell_id": cell.cell_id,
                "status": "diverged" if diverged_step[i] >= 0 else "done",
                "diverged_step": diverged_step[i] if diverged_step[i] >= 0 else pd.NA,
            }
        )
    cells = pd.DataFrame(cell_rows).astype({"diverged_step": "Int64"})

    curve_parts = []
    e = config.agent.n_experts
    scalar_metrics = (
        "reward_sum",
        "handle_touches",
        "cup_touches",
        "trials_ended",
        "timeouts",
        "steps",
    )
    for i, cell in enumerate(batch.cells):
        columns: dict[str, np.ndarray] = {m: h[m][:, i].astype(np.float64) for m in scalar_metrics}
        counts = h["condition_steps"][:, i].astype(np.float64)  # [W, 3]
        for c, condition in enumerate(CONDITIONS):
            if condition not in cell.conditions:
                continue
            columns[f"condition_steps/{condition}"] = counts[:, c]
            with np.errstate(invalid="ignore", divide="ignore"):
                for net in ("actor", "critic"):
                    sums = h[f"{net}_gate_sum"][:, i, c, :].astype(np.float64)  # [W, E]
                    for k in range(e):
                        columns[f"{net}_gate/{condition}/{k}"] = np.where(
                            counts[:, c] > 0, sums[:, k] / counts[:, c], np.nan
                        )
        wide = pd.DataFrame(columns)
        wide["window"] = np.arange(n_windows, dtype=np.int32)
        wide["step"] = window_ends.astype(np.int64)
        tidy = wide.melt(id_vars=["window", "step"], var_name="metric", value_name="value")
        tidy.insert(0, "cell_id", cell.cell_id)
        curve_parts.append(tidy)
    curves = pd.concat(curve_parts, ignore_index=True)
    curves = curves.astype({"window": "int32", "step": "int64", "value": "float64"})

    eval_rows, trajectory_parts = [], []
    control_period = config.world.control_period
    n_evals = h["eval_window"].shape[0]
    for j in range(n_evals):
        window = int(h["eval_window"][j])
        for i, cell in enumerate(batch.cells):
            for c, condition in enumerate(CONDITIONS):
                success = h["eval_success"][j, i, c]
                touch = h["eval_touch_step"][j, i, c]
                eval_rows.append(
                    {
                        "cell_id": cell.cell_id,
                        "window": window,
                        "condition": condition,
                        "in_experiment": condition in cell.conditions,
                        "success": float(success.mean()),
                        "n_success": int(success.sum()),
                        "n_starts": int(success.size),
                        "mean_time_to_touch": float(touch[success].mean() * control_period)
                        if success.any()
                        else float("nan"),
                        "cup_touches": int(h["eval_cup_touch"][j, i, c].sum()),
                        "actor_gates": h["eval_actor_gates"][j, i, c].astype(np.float64).tolist(),
                        "critic_gates": h["eval_critic_gates"][j, i, c].astype(np.float64).tolist(),
                        "actor_expert": int(np.argmax(h["eval_actor_gates"][j, i, c])),
                        "critic_expert": int(np.argmax(h["eval_critic_gates"][j, i, c])),
                    }
                )
                is_final = j == n_evals - 1
                if (
                    is_final
                    and cell.seed in spec.trajectories.seeds
                    and condition in cell.conditions
                ):
                    paths = h["eval_hand_path"][-1, i, c]  # [64, T, 2], final tests only
                    ends = h["eval_end_step"][j, i, c]  # [64]
                    for s in range(paths.shape[0]):
                        length = int(ends[s])
                        trajectory_parts.append(
                            pd.DataFrame(
                                {
                                    "cell_id": cell.cell_id,
                                    "condition": condition,
                                    "start": np.int32(s),
                                    "step": np.arange(1, length + 1, dtype=np.int32),
                                    "x": paths[s, :length, 0].astype(np.float32),
                                    "y": paths[s, :length, 1].astype(np.float32),
                                    "success": bool(success[s]),
                                }
                            )
                        )
    evals = pd.DataFrame(eval_rows).astype(
        {
            "window": "int32",
            "n_success": "int32",
            "n_starts": "int32",
            "cup_touches": "int32",
            "actor_expert": "int32",
            "critic_expert": "int32",
        }
    )
    trajectories = (
        pd.concat(trajectory_parts, ignore_index=True)
        if trajectory_parts
        else store._empty("trajectories")
    )
    return {"cells": cells, "curves": curves, "eval": evals, "trajectories": trajectories}


def cells_frame(spec: SweepSpec, batches: list[Batch]) -> pd.DataFrame:
    """The planned cells table: config columns, batch, status 'pending'."""
    batch_of = {c.cell_id: b.batch_id for b in batches for c in b.cells}
    rows = []
    for cell in spec.cells():
        resolved = cell.resolved()
        row = {
            "cell_id": cell.cell_id,
            "batch_id": batch_of[cell.cell_id],
            "experiment": cell.experiment,
            "conditions": "+".join(cell.conditions),
            "n_conditions": len(cell.conditions),
            "n_experts": cell.n_experts,
            "gating": cell.gating,
            "variant": cell.variant,
            "seed": cell.seed,
            "train_seconds": cell.train_seconds,
            "window_steps": cell.window_steps,
        }
        row.update({f"world.{k}": v for k, v in resolved["world"].items()})
        row.update(resolved["params"])
        row["status"] = "pending"
        row["diverged_step"] = pd.NA
        rows.append(row)
    return pd.DataFrame(rows).astype({"diverged_step": "Int64"})


def now() -> float:
    return time.time()
