"""What decides a seed's allocation of experts to handles: the initial gate weights, or
what happens in training? (docs/model.md section 9; issue 12.)

The gate weights start uniform in ``[-init_gate_scale, init_gate_scale]`` from the seed, so
before any learning each handle already has a top actor expert (the largest initial
potential ``w^AG_e . x^G``). :func:`initial_allocation` recomputes it from the seed exactly
as training initialises the agent; :func:`separation_table` sets it beside the final
test's allocation."""

from __future__ import annotations

import jax
import numpy as np
import pandas as pd
from scipy import stats as sp_stats

from mjx_reach import agent as agent_lib
from mjx_reach.analysis.results import Results
from mjx_reach.world import CONDITIONS


def initial_allocation(cells: pd.DataFrame, world=None, net: str = "actor") -> pd.DataFrame:
    """Per cell (index cell_id): the top expert of each of its conditions under the
    initial gate weights that its seed gives (``Trainer.init``'s key split), columns =
    conditions. Default parameters of the cell's ``init_gate_scale``."""
    from mjx_reach.perception import PerceptionConfig, PerceptionParams, observe
    from mjx_reach.world import World, WorldConfig, WorldParams

    world = world or World(WorldConfig())
    perception = PerceptionConfig.for_world(world)
    gaze = []
    for c in range(len(CONDITIONS)):
        state = world.reset_to(WorldParams(), world.test_grid(c)[0], c)
        obs = observe(
            perception, PerceptionParams(), state.qpos, state.hand_pos, state.handle_pos, state.gaze
        )
        gaze.append(np.asarray(obs.gaze))
    gaze = np.stack(gaze)  # [3, G]
    rows = {}
    for _, cell in cells.iterrows():
        config = agent_lib.AgentConfig(n_experts=int(cell["n_experts"]))
        params = agent_lib.AgentParams(init_gate_scale=float(cell.get("init_gate_scale", 0.01)))
        # the same split as Trainer.init: key -> (carry key, agent key, condition, reset)
        _, k_agent, _, _ = jax.random.split(jax.random.key(int(cell["seed"])), 4)
        state = agent_lib.init(config, params, k_agent)
        weights = np.asarray(getattr(state, f"{net}_gate_weights"))  # [E, G]
        top = (weights @ gaze.T).argmax(axis=0)  # [3]
        rows[cell["cell_id"]] = {
            c: int(top[CONDITIONS.index(c)]) for c in cell["conditions"].split("+")
        }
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
            from mjx_reach.world import World, WorldConfig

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
    cells = results.done[
        (results.done["experiment"] == experiment) & (results.done["n_experts"] > 1)
    ]
    final = results.final_eval()
    rows = []
    for _, cell in cells.iterrows():
        conditions = cell["conditions"].split("+")
        tops = []
        for condition in conditions:
            gates = np.stack(
                [
                    results.curve(f"actor_gate/{condition}/{k}")[cell["cell_id"]].to_numpy()
                    for k in range(int(cell["n_experts"]))
                ]
            )  # [E, W]
            tops.append(np.nanargmax(np.nan_to_num(gates, nan=-1.0), axis=0))
        tops = np.stack(tops)  # [C, W]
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
