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
            }
        )
    return pd.DataFrame(rows)
