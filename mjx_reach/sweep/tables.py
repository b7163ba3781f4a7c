"""A finished batch's history (window metrics and tests, stacked over windows) turned into
the rows of the results tables: cells, curves, eval, trajectories (padding dropped).

``history`` maps each name of ``WindowMetrics`` to a [W, B', ...] array, ``eval_<field>``
of ``Evaluation`` to [V, B', ...] (``eval_hand_path``: the final test only) and
``eval_window`` to [V]."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from mjx_reach.sweep import store
from mjx_reach.sweep.plan import Batch
from mjx_reach.sweep.spec import Cell, SweepSpec
from mjx_reach.training.train import TrainConfig

SCALAR_METRICS = (
    "reward_sum",
    "handle_touches",
    "cup_touches",
    "trials_ended",
    "timeouts",
    "steps",
)


def batch_tables(
    batch: Batch,
    spec: SweepSpec,
    config: TrainConfig,
    history: dict,
    knockouts: dict | None = None,
    generalisation: tuple | None = None,
    first_window: int = 0,
) -> dict[str, pd.DataFrame]:
    """The batch's rows of every results table (``knockouts``: the knock-out tests of
    ``runner._knockout_tests``, if the sweep ran them; ``generalisation``: ``(angles,
    reachable [B, K], Evaluation [B, K, ...])`` of the untrained handles; ``first_window``:
    the window the history starts at, >0 for a run continued from a saved agent)."""
    n = batch.size
    h = {k: np.stack(v) for k, v in history.items() if v}
    h = {k: (v[:, :n] if k != "eval_window" else v) for k, v in h.items()}
    windows = first_window + np.arange(h["steps"].shape[0])
    window_ends = np.minimum((windows + 1) * config.window_steps, config.total_steps)
    diverged = divergence_steps(h, window_ends)
    cells = pd.DataFrame(
        [
            {
                "cell_id": cell.cell_id,
                "status": "diverged" if diverged[i] >= 0 else "done",
                "diverged_step": diverged[i] if diverged[i] >= 0 else pd.NA,
            }
            for i, cell in enumerate(batch.cells)
        ]
    ).astype({"diverged_step": "Int64"})
    curves = pd.concat(
        [curve_rows(cell, i, h, window_ends, config) for i, cell in enumerate(batch.cells)],
        ignore_index=True,
    ).astype({"window": "int32", "step": "int64", "value": "float64"})
    tables = {
        "cells": cells,
        "curves": curves,
        "eval": eval_rows(batch.cells, h, config.world.control_period),
        "trajectories": trajectory_rows(batch.cells, h, spec.trajectories.seeds),
    }
    if knockouts is not None:
        tables["knockouts"] = knockout_rows(batch.cells, h, knockouts)
    if generalisation is not None:
        tables["generalisation"] = generalisation_rows(batch.cells, *generalisation)
    return tables


def divergence_steps(h: dict, window_ends: np.ndarray) -> np.ndarray:
    """[B] first step with a non-finite TD error, value or action, else the end of the
    first window whose weights were non-finite; -1 for a replicate that never diverged."""
    n = h["first_nonfinite_step"].shape[1]
    out = np.full(n, -1, np.int64)
    for i in range(n):
        steps = h["first_nonfinite_step"][:, i]
        hit = np.flatnonzero(steps >= 0)
        bad_weights = np.flatnonzero(~h["weights_finite"][:, i])
        candidates = [int(steps[hit[0]])] if hit.size else []
        if bad_weights.size:
            candidates.append(int(window_ends[bad_weights[0]]))
        if candidates:
            out[i] = min(candidates)
    return out


def curve_rows(
    cell: Cell, i: int, h: dict, window_ends: np.ndarray, config: TrainConfig
) -> pd.DataFrame:
    """Tidy (cell_id, window, step, metric, value) rows of replicate ``i``: the window
    sums, and per condition of its experiment the steps and the mean gates."""
    columns: dict[str, np.ndarray] = {m: h[m][:, i].astype(np.float64) for m in SCALAR_METRICS}
    counts = h["condition_steps"][:, i].astype(np.float64)  # [W, 3]
    for c, condition in enumerate(cell.condition_angles):
        if condition not in cell.conditions:
            continue
        columns[f"condition_steps/{condition}"] = counts[:, c]
        with np.errstate(invalid="ignore", divide="ignore"):
            for net in ("actor", "critic"):
                sums = h[f"{net}_gate_sum"][:, i, c, :].astype(np.float64)  # [W, E]
                for k in range(config.agent.n_experts):
                    columns[f"{net}_gate/{condition}/{k}"] = np.where(
                        counts[:, c] > 0, sums[:, k] / counts[:, c], np.nan
                    )
    wide = pd.DataFrame(columns)
    wide["window"] = (window_ends - 1) // config.window_steps
    wide["step"] = window_ends.astype(np.int64)
    tidy = wide.melt(id_vars=["window", "step"], var_name="metric", value_name="value")
    tidy.insert(0, "cell_id", cell.cell_id)
    return tidy


def eval_rows(cells: tuple[Cell, ...], h: dict, control_period: float) -> pd.DataFrame:
    """One row per (test, cell, condition): success, time to touch, gates, chosen expert."""
    rows = []
    for j, window in enumerate(h["eval_window"]):
        for i, cell in enumerate(cells):
            for c, condition in enumerate(cell.condition_angles):
                success = h["eval_success"][j, i, c]
                touch = h["eval_touch_step"][j, i, c]
                actor_gates = h["eval_actor_gates"][j, i, c].astype(np.float64)
                critic_gates = h["eval_critic_gates"][j, i, c].astype(np.float64)
                rows.append(
                    {
                        "cell_id": cell.cell_id,
                        "window": int(window),
                        "condition": condition,
                        "in_experiment": condition in cell.conditions,
                        "success": float(success.mean()),
                        "n_success": int(success.sum()),
                        "n_starts": int(success.size),
                        "mean_time_to_touch": float(touch[success].mean() * control_period)
                        if success.any()
                        else float("nan"),
                        "cup_touches": int(h["eval_cup_touch"][j, i, c].sum()),
                        "actor_gates": actor_gates.tolist(),
                        "critic_gates": critic_gates.tolist(),
                        "actor_expert": int(np.argmax(actor_gates)),
                        "critic_expert": int(np.argmax(critic_gates)),
                    }
                )
    return pd.DataFrame(rows).astype(
        {
            "window": "int32",
            "n_success": "int32",
            "n_starts": "int32",
            "cup_touches": "int32",
            "actor_expert": "int32",
            "critic_expert": "int32",
        }
    )


def knockout_rows(cells: tuple[Cell, ...], h: dict, knockouts: dict) -> pd.DataFrame:
    """One row per (cell, condition, knocked-out network): the expert(s) removed, the
    success without them beside the intact final success, and the expert that leads
    after the removal (the runner-up)."""
    rows = []
    intact = h["eval_success"][-1]  # [B, 3, 64]
    for network, test in knockouts.items():
        for i, cell in enumerate(cells):
            for c, condition in enumerate(cell.condition_angles):
                success = test["success"][i, c]
                rows.append(
                    {
                        "cell_id": cell.cell_id,
                        "condition": condition,
                        "in_experiment": condition in cell.conditions,
                        "network": network,
                        "removed_actor_expert": int(test["removed_actor"][i, c]),
                        "removed_critic_expert": int(test["removed_critic"][i, c]),
                        "intact_success": float(intact[i, c].mean()),
                        "success": float(success.mean()),
                        "n_success": int(success.sum()),
                        "n_starts": int(success.size),
                        "actor_expert": int(np.argmax(test["actor_gates"][i, c])),
                        "critic_expert": int(np.argmax(test["critic_gates"][i, c])),
                    }
                )
    return pd.DataFrame(rows).astype({k: "int32" for k in KNOCKOUT_INTS})


KNOCKOUT_INTS = (
    "removed_actor_expert",
    "removed_critic_expert",
    "n_success",
    "n_starts",
    "actor_expert",
    "critic_expert",
)


def trajectory_rows(cells: tuple[Cell, ...], h: dict, seeds) -> pd.DataFrame:
    """The final test's hand paths of the cells whose seed is in ``seeds`` (Fig. 5)."""
    parts = []
    last = len(h["eval_window"]) - 1
    for i, cell in enumerate(cells):
        if cell.seed not in seeds:
            continue
        for c, condition in enumerate(cell.condition_angles):
            if condition not in cell.conditions:
                continue
            paths = h["eval_hand_path"][-1, i, c]  # [64, T, 2], final tests only
            ends = h["eval_end_step"][last, i, c]  # [64]
            success = h["eval_success"][last, i, c]
            for s in range(paths.shape[0]):
                length = int(ends[s])
                parts.append(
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
    return pd.concat(parts, ignore_index=True) if parts else store.empty_table("trajectories")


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
            "named_model": cell.named_model,
            "phases": cell.phase_label,
            "ability": cell.ability,
            "seed": cell.seed,
            "train_seconds": cell.train_seconds,
            "window_steps": cell.window_steps,
        }
        row.update(
            {
                f"world.{k}": json.dumps(v) if isinstance(v, list) else v
                for k, v in resolved["world"].items()
            }
        )
        row.update(resolved["params"])
        row["status"] = "pending"
        row["diverged_step"] = pd.NA
        row.update(code_commit="", code_dirty=pd.NA, code_digest="", checkpoint_code="")
        rows.append(row)
    return pd.DataFrame(rows).astype({"diverged_step": "Int64", "code_dirty": "boolean"})


def angular_distance(a: float, b: float) -> float:
    """Smallest difference between two angles (degrees, in [0, 180])."""
    d = abs(float(a) - float(b)) % 360.0
    return min(d, 360.0 - d)


def generalisation_rows(cells, angles, reachable, tests) -> pd.DataFrame:
    """One row per (cell, generalisation handle): its angle, whether the arm can reach it,
    the angle to the nearest trained handle, success and the experts on top."""
    from mjx_reach.world.geometry import angle_name

    rows = []
    for i, cell in enumerate(cells):
        trained = [cell.condition_angles[c] for c in cell.conditions]
        for k, angle in enumerate(angles):
            success = np.asarray(tests.success[i, k])
            actor = np.asarray(tests.actor_gates[i, k], np.float64)
            critic = np.asarray(tests.critic_gates[i, k], np.float64)
            rows.append(
                {
                    "cell_id": cell.cell_id,
                    "condition": angle_name(angle),
                    "angle": float(angle),
                    "reachable": bool(reachable[i][k]),
                    "from_trained": min(angular_distance(angle, t) for t in trained),
                    "success": float(success.mean()),
                    "n_success": int(success.sum()),
                    "n_starts": int(success.size),
                    "actor_expert": int(np.argmax(actor)),
                    "critic_expert": int(np.argmax(critic)),
                    "actor_gates": actor.tolist(),
                    "critic_gates": critic.tolist(),
                }
            )
    return pd.DataFrame(rows).astype(
        {
            "n_success": "int32",
            "n_starts": "int32",
            "actor_expert": "int32",
            "critic_expert": "int32",
        }
    )
