"""Expert allocation: which expert each condition uses, and what decides it.

- Per seed: which expert each condition uses (argmax of the noise-free gates), how often
  conditions share an expert, a specialisation index (mutual information between the
  condition and the expert chosen by the gates, in bits) and the runner-up expert's mean
  gate activation ("latent duplication").
- Over training, from the per-window gates of ``curves.parquet`` (the gating networks see
  only the gaze on the handle, constant within a condition, so a window's mean gates of a
  condition are its gates over that window): the top expert of each condition window by
  window (:func:`top_experts_by_window`), how stable it is (:func:`allocation_stability`)
  and the gates ranked per seed (:func:`ranked_gate_curves`, Fig. 6 across seeds).
- What decides a seed's allocation: the gate weights start uniform in
  ``[-init_gate_scale, init_gate_scale]`` from the seed, so before any learning each
  handle already has a top actor expert (the largest initial potential ``w^AG_e . x^G``).
  :func:`initial_allocation` recomputes it from the seed exactly as training initialises
  the agent (the one function here that needs JAX, imported when called);
  :func:`separation_table` sets it beside the final test's allocation.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats as sp_stats

from mjx_reach.analysis.results import Results, cell_geometry, condition_angles
from mjx_reach.core.names import CONDITIONS, NETWORKS

PAPER_THREE_HANDLE_PATTERN = "left=centre!=right"
"""The paper's three-handle allocation (Fig. 6): left and centre share one expert, right
uses another."""


def paper_pattern(allocation: pd.DataFrame) -> pd.Series:
    """Per row of a [seeds x conditions] allocation: the paper's three-handle pattern."""
    left, centre, right = CONDITIONS
    a = allocation
    return (a[left] == a[centre]) & (a[right] != a[left])


def allocation_by_seed(evals: pd.DataFrame) -> pd.DataFrame:
    """One row per (cell, network): the expert each condition of the experiment uses.

    ``evals`` holds the final eval rows of some cells (with columns cell_id, condition,
    in_experiment, actor_expert, critic_expert)."""
    rows = []
    for cell_id, group in evals[evals["in_experiment"]].groupby("cell_id", sort=False):
        for net in NETWORKS:
            experts = dict(zip(group["condition"], group[f"{net}_expert"], strict=True))
            rows.append({"cell_id": cell_id, "network": net, **experts})
    return pd.DataFrame(rows)


def sharing_summary(allocation: pd.DataFrame, conditions: Sequence[str]) -> dict:
    """Fractions of seeds whose conditions all share one expert, all separate, and (for
    three handles) left and centre share one expert while right uses another."""
    sub = allocation[list(conditions)]
    n = len(sub)
    distinct = sub.nunique(axis=1)
    out = {
        "seeds": n,
        "all_share": float((distinct == 1).mean()) if n else float("nan"),
        "all_separate": float((distinct == len(conditions)).mean()) if n else float("nan"),
    }
    for a, b in itertools.combinations(conditions, 2):
        out[f"{a}={b}"] = float((sub[a] == sub[b]).mean()) if n else float("nan")
    if set(conditions) == set(CONDITIONS):
        out[PAPER_THREE_HANDLE_PATTERN] = float(paper_pattern(sub).mean()) if n else float("nan")
    return out


def specialisation_index(gates: np.ndarray) -> float:
    """Mutual information (bits) between the condition (uniform over the rows of
    ``gates`` [C, E]) and the expert, reading each row of gates as p(expert | condition):
    ``H(mean_c g_c) - mean_c H(g_c)``. 0 when every condition uses the same mixture,
    log2(C) at most when the conditions use disjoint experts."""
    g = np.clip(np.asarray(gates, np.float64), 1e-12, None)
    g = g / g.sum(axis=1, keepdims=True)

    def entropy(p):
        return float(-(p * np.log2(p)).sum())

    # MI is never negative; identical rows can give -1e-16 by rounding, shown as "-0.00"
    return max(0.0, entropy(g.mean(axis=0)) - float(np.mean([entropy(row) for row in g])))


def runner_up_gate(gates: np.ndarray) -> float:
    """Mean over conditions of the second-largest gate (0 for a single expert)."""
    g = np.sort(np.asarray(gates, np.float64), axis=1)
    return float(g[:, -2].mean()) if g.shape[1] > 1 else 0.0


def allocation_metrics(evals: pd.DataFrame) -> pd.DataFrame:
    """Per cell and network: specialisation index and runner-up gate over the experiment's
    conditions."""
    rows = []
    for cell_id, group in evals[evals["in_experiment"]].groupby("cell_id", sort=False):
        for net in NETWORKS:
            gates = np.stack(group[f"{net}_gates"].map(np.asarray).to_list())
            rows.append(
                {
                    "cell_id": cell_id,
                    "network": net,
                    "specialisation_bits": specialisation_index(gates),
                    "runner_up_gate": runner_up_gate(gates),
                }
            )
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ over training
STABLE_FRACTION = 0.5
"""The part of training whose windows :func:`allocation_stability` reads: the last half."""


def gate_matrix(results: Results, cell_id: str, condition: str, net: str = "actor"):
    """[E, W] mean gates of one condition over each of the cell's own log windows (its
    ``steps`` curve; NaN in a window without a step of that condition)."""
    n_experts = int(results.done.set_index("cell_id").loc[cell_id, "n_experts"])
    columns = [results.curve(f"{net}_gate/{condition}/{k}")[cell_id] for k in range(n_experts)]
    wide = pd.concat(columns, axis=1)
    steps = results.curve("steps")
    if cell_id in steps:
        wide = wide.reindex(steps[cell_id].dropna().index)
    else:  # tables without the steps curve: the windows where some gate was logged
        wide = wide.dropna(how="all")
    return wide.to_numpy().T


NO_WINDOW = -1
"""The top expert of a window without a step of the condition."""


def top_experts_by_window(results: Results, cell_id: str, condition: str, net="actor"):
    """[W] the top expert of one condition in each log window (argmax of its mean gates;
    ``NO_WINDOW`` where the window has no step of the condition)."""
    gates = gate_matrix(results, cell_id, condition, net)
    seen = np.isfinite(gates).any(axis=0)
    top = np.nanargmax(np.where(np.isfinite(gates), gates, -1.0), axis=0)
    return np.where(seen, top, NO_WINDOW)


def allocation_stability(
    results: Results,
    cell_ids: Sequence[str],
    conditions: Sequence[str],
    net: str = "actor",
    fraction: float = STABLE_FRACTION,
) -> pd.DataFrame:
    """Per cell and condition, over the last ``fraction`` of its log windows: ``stable``
    = the share of windows whose top expert is the one on top in the last window, and
    ``top_gate`` = the mean over those windows of the largest mean gate. Under rank gating
    a window's largest gate is 0.834 (b = 6, E = 4) only if one expert led the whole
    window; it falls below that where the lead changed hands inside the window."""
    columns = ["cell_id", "condition", "network", "windows", "stable", "top_gate"]
    pre = results.precomputed("stability")
    if pre is not None and fraction == STABLE_FRACTION:
        keyed = pre[pre["network"] == net].set_index(["cell_id", "condition"])
        keys = [(c, k) for c in cell_ids for k in conditions if (c, k) in keyed.index]
        return keyed.loc[keys].reset_index()[columns] if keys else pd.DataFrame(columns=columns)
    if not results.has_curves(f"{net}_gate/"):
        return pd.DataFrame(columns=columns)
    rows = []
    for cell_id in cell_ids:
        for condition in conditions:
            gates = gate_matrix(results, cell_id, condition, net)
            gates = gates[:, np.isfinite(gates).any(axis=0)]  # windows with the condition
            if gates.size == 0:
                continue
            tops = np.nanargmax(np.where(np.isfinite(gates), gates, -1.0), axis=0)
            n = max(1, int(round(tops.size * fraction)))
            rows.append(
                {
                    "cell_id": cell_id,
                    "condition": condition,
                    "network": net,
                    "windows": n,
                    "stable": float(np.mean(tops[-n:] == tops[-1])),
                    "top_gate": float(np.nanmean(np.nanmax(gates[:, -n:], axis=0))),
                }
            )
    return pd.DataFrame(rows, columns=columns)


def ranked_gate_curves(
    results: Results, cell_ids: Sequence[str], condition: str, net: str = "actor"
) -> np.ndarray:
    """[seeds, E, W] gates of one condition with each seed's experts sorted by their
    gates in its last window (row 0: the expert on top at the end, 1: the runner-up...):
    expert labels are arbitrary per seed, ranks are not."""
    out = []
    for cell_id in cell_ids:
        gates = gate_matrix(results, cell_id, condition, net)  # [E, W]
        seen = np.flatnonzero(np.isfinite(gates).any(axis=0))
        last = gates[:, seen[-1]] if seen.size else np.zeros(gates.shape[0])
        order = np.argsort(-np.nan_to_num(last, nan=-1.0), kind="stable")
        out.append(gates[order])
    width = max((g.shape[1] for g in out), default=0)
    return np.stack(
        [np.pad(g, ((0, 0), (0, width - g.shape[1])), constant_values=np.nan) for g in out]
    )


def shared_top_by_window(
    results: Results, cell_ids: Sequence[str], conditions: Sequence[str], net: str = "actor"
) -> np.ndarray:
    """[seeds, W] whether every condition has the same top expert in each window."""
    rows = []
    for cell_id in cell_ids:
        tops = np.stack([top_experts_by_window(results, cell_id, c, net) for c in conditions])
        shared = np.all(tops == tops[:1], axis=0).astype(float)
        rows.append(np.where(np.any(tops == NO_WINDOW, axis=0), np.nan, shared))
    width = max((r.size for r in rows), default=0)
    return np.stack([np.pad(r, (0, width - r.size), constant_values=np.nan) for r in rows])


def initial_allocation(cells: pd.DataFrame, world=None, net: str = "actor") -> pd.DataFrame:
    """Per cell (index cell_id): the top expert of each of its conditions under the
    initial gate weights that its seed gives (``Trainer.init``'s key split), columns =
    conditions. The eye map of each condition's handle in the cell's own world (its
    geometry and its conditions' angles, :meth:`World.layout`); default parameters of the
    cell's ``init_gate_scale``."""
    import jax
    import jax.numpy as jnp

    from mjx_reach import agent as agent_lib
    from mjx_reach.world.env import World, WorldConfig, gaze_angles
    from mjx_reach.world.perception import gaze_map

    world = world or World(WorldConfig())
    eye_maps: dict[tuple, np.ndarray] = {}

    def eye_map(geometry, angles: tuple[float, ...]) -> np.ndarray:
        """[C, G] the eye map of every condition's handle."""
        key = (geometry, angles)
        if key not in eye_maps:
            layout = world.layout(geometry, angles)
            eye = jnp.asarray(world.eye_pos, jnp.float32)
            height = jnp.full(1, world.handle_height, jnp.float32)
            # the gaze as World.reset_to computes it (float32), the map as training does
            eye_maps[key] = np.stack(
                [
                    np.asarray(
                        gaze_map(
                            gaze_angles(eye, jnp.concatenate([jnp.asarray(handle), height])),
                            jnp.asarray(layout.gaze_low),
                            jnp.asarray(layout.gaze_scale),
                        )
                    )
                    for handle in layout.handle_pos
                ]
            )
        return eye_maps[key]

    rows = {}
    for _, cell in cells.iterrows():
        config = agent_lib.AgentConfig(n_experts=int(cell["n_experts"]))
        params = agent_lib.AgentParams(init_gate_scale=float(cell.get("init_gate_scale", 0.01)))
        # the same split as Trainer.init: key -> (carry key, agent key, condition, reset)
        _, k_agent, _, _ = jax.random.split(jax.random.key(int(cell["seed"])), 4)
        state = agent_lib.init(config, params, k_agent)
        weights = np.asarray(getattr(state, f"{net}_gate_weights"))  # [E, G]
        angles = condition_angles(cell)
        gaze = eye_map(cell_geometry(cell), tuple(angles.values()))
        top = (weights @ gaze.T).argmax(axis=0)  # [C]
        names = list(angles)
        rows[cell["cell_id"]] = {c: int(top[names.index(c)]) for c in cell["conditions"].split("+")}
    return pd.DataFrame.from_dict(rows, orient="index")


def separation_table(results: Results) -> pd.DataFrame:
    """Per multi-handle, multi-expert model (experiments, not sequences): how many seeds
    start with distinct top actor experts for their handles (the initial gate weights),
    and how many of those, and of the others, end with distinct top experts."""
    ev = results.final_eval()
    ev = ev[(ev["n_experts"] > 1) & (ev["n_conditions"] > 1) & (ev["phases"] == "")]
    rows = []
    world = None
    for (experiment, model), group in ev.groupby(["experiment", "model"], sort=False):
        conditions = group["conditions"].iloc[0].split("+")
        cells = results.done[results.done["cell_id"].isin(set(group["cell_id"]))]
        if world is None:
            from mjx_reach.world.env import World, WorldConfig

            world = World(WorldConfig(**results.manifest["spec"]["world"]))
        start = initial_allocation(cells, world)[conditions]
        end = group.pivot(index="cell_id", columns="condition", values="actor_expert")
        end = end[conditions].reindex(start.index)
        apart_start = start.nunique(axis=1) == len(conditions)
        apart_end = end.nunique(axis=1) == len(conditions)
        same = (start == end).all(axis=1)
        table = [
            [int((apart_start & apart_end).sum()), int((apart_start & ~apart_end).sum())],
            [int((~apart_start & apart_end).sum()), int((~apart_start & ~apart_end).sum())],
        ]
        fisher = sp_stats.fisher_exact(table).pvalue
        rows.append(
            {
                "experiment": experiment,
                "model": model,
                "seeds": len(start),
                "apart at step 0": int(apart_start.sum()),
                "of those, apart at the end": f"{int((apart_start & apart_end).sum())}/"
                f"{int(apart_start.sum())}",
                "merged at step 0, apart at the end": f"{int((~apart_start & apart_end).sum())}/"
                f"{int((~apart_start).sum())}",
                "final top experts = step 0's": f"{int(same.sum())}/{len(same)}",
                "Fisher's exact p (start vs end)": f"{fisher:.3f}",
            }
        )
    return pd.DataFrame(rows)


def allocation_timeline(results: Results, experiment: str = "two") -> pd.DataFrame:
    """Per multi-expert cell of ``experiment``: the top actor expert of each handle window
    by window (mean gates over the window's steps of that handle), how many windows the
    handles share a top expert, the first window where they do, the last window where the
    allocation changed, and whether the final test keeps them apart."""
    pre = results.precomputed("timeline")
    if pre is not None:
        return (
            pre[pre["experiment"] == experiment].drop(columns="experiment").reset_index(drop=True)
        )
    if not results.has_curves("actor_gate/"):  # rows without the curves or their numbers
        return pd.DataFrame()
    cells = results.done[
        (results.done["experiment"] == experiment) & (results.done["n_experts"] > 1)
    ]
    final = results.final_eval()
    rows = []
    for _, cell in cells.iterrows():
        conditions = cell["conditions"].split("+")
        tops = np.stack(
            [top_experts_by_window(results, cell["cell_id"], c) for c in conditions]
        )  # [C, W]
        shared = np.all(tops == tops[:1], axis=0)
        changes = np.flatnonzero(np.any(tops[:, 1:] != tops[:, :-1], axis=0))
        end = final[final["cell_id"] == cell["cell_id"]]
        rows.append(
            {
                "cell_id": cell["cell_id"],
                "model": cell["model"],
                "seed": cell["seed"],
                "windows_shared": float(shared.mean()),
                "first_shared_window": int(np.argmax(shared)) if shared.any() else -1,
                "last_change_window": int(changes[-1] + 1) if changes.size else 0,
                "apart_at_end": end["actor_expert"].nunique() == len(conditions),
            }
        )
    return pd.DataFrame(rows)


def timeline_table(results: Results, experiment: str = "two") -> pd.DataFrame:
    """Per model: when the actor allocation of ``experiment``'s handles settles (the last
    window whose top experts changed, in simulated seconds, median over seeds) and how
    long the handles shared a top expert, for the seeds that end apart and those that
    end merged."""
    t = allocation_timeline(results, experiment)
    if t.empty:
        return t
    seconds = results.window_seconds

    def share(group: pd.DataFrame) -> str:
        return f"{100 * group['windows_shared'].median():.0f}%" if len(group) else "-"

    rows = []
    for model, g in t.groupby("model", sort=False):
        apart, merged = g[g["apart_at_end"]], g[~g["apart_at_end"]]
        settled = g["last_change_window"].median() * seconds
        rows.append(
            {
                "experiment": experiment,
                "model": model,
                "seeds apart / merged at the end": f"{len(apart)} / {len(merged)}",
                "last change of the allocation (s, median)": f"{settled:.0f}",
                "time sharing a top expert, apart seeds": share(apart),
                "time sharing a top expert, merged seeds": share(merged),
            }
        )
    return pd.DataFrame(rows)
