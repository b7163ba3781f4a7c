"""Re-tests of saved agents (issue 20): the noise-free grid test (docs/model.md section 7)
of agents from a results directory on any condition, trained or not, with any expert
knocked out, as ``mjx-reach test`` runs it.

A condition is a name of the cell's world (``left``, ``centre``, ``right`` or one named
by the sweep file) or an angle around the cup (``a150``: degrees, like the
generalisation test's handles). A knock-out is ``none``, ``NETWORK:top`` (the expert on
top for that condition in the intact test) or ``NETWORK:E[,E...]`` (expert indices),
NETWORK one of ``actor``, ``critic``, ``both``. The agents of a static shape are tested
in one batch by the sweep runner's own compiled tests (``compiled_for(...).evaluate``),
the handles to test in place of the trained ones, so the test of a sweep's condition is
the sweep's own test (tested to reproduce its success exactly).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjx_reach.sweep.plan import Batch, batch_inputs
from mjx_reach.sweep.runner import compiled_for
from mjx_reach.trained.agents import AgentError, SavedAgent, load_agents
from mjx_reach.training.evaluate import Knockout
from mjx_reach.training.parallel import shard_replicates
from mjx_reach.world.geometry import angle_name

NETWORKS = ("actor", "critic", "both")


def parse_condition(name: str, cell) -> tuple[str, float]:
    """``(label, angle)`` of a condition argument for ``cell``'s world."""
    angles = cell.condition_angles
    if name in angles:
        return name, float(angles[name])
    text = name[1:] if name.startswith("a") else name
    try:
        angle = float(text)
    except ValueError:
        raise AgentError(
            f"--conditions: unknown condition {name!r}; use one of {list(angles)} or an "
            "angle such as a150"
        ) from None
    return angle_name(angle % 360.0), angle % 360.0


def parse_knockout(text: str, n_experts: int) -> tuple[str, str | list[int]]:
    """``(network, "top" | [experts])`` of a knock-out argument (``none``: ``("none",
    [])``)."""
    if text == "none":
        return "none", []
    network, _, which = text.partition(":")
    if network not in NETWORKS or not which:
        raise AgentError(
            f"--knockout: {text!r} is not none, NETWORK:top or NETWORK:E (NETWORK one of "
            f"{', '.join(NETWORKS)})"
        )
    if which == "top":
        if n_experts < 2:
            raise AgentError(f"--knockout: {text!r} removes every expert (the agent has one)")
        return network, "top"
    try:
        experts = [int(e) for e in which.split(",")]
    except ValueError:
        raise AgentError(f"--knockout: {text!r}: experts are integers") from None
    bad = [e for e in experts if not 0 <= e < n_experts]
    if bad:
        raise AgentError(f"--knockout: {text!r}: no expert {bad[0]} among {n_experts}")
    if len(set(experts)) >= n_experts:
        raise AgentError(f"--knockout: {text!r} removes every expert")
    return network, experts


def retest(
    results_dir: str | Path,
    conditions: list[str] | None = None,
    knockouts: list[str] | None = None,
    window: int | None = None,
    devices=None,
    **selection,
) -> pd.DataFrame:
    """The grid tests of the selected saved agents (see :func:`mjx_reach.load_agents`) on
    ``conditions`` (default: each cell's trained ones) with each of ``knockouts``
    (default: ``["none"]``). One row per (cell, condition, knock-out)."""
    saved = load_agents(results_dir, window=window, **selection)
    knockouts = knockouts or ["none"]
    devices = tuple(devices or jax.local_devices())
    groups: dict[tuple, list[SavedAgent]] = {}
    for agent in saved:
        groups.setdefault(agent.cell.static_key, []).append(agent)
    for group in groups.values():  # every knock-out checked before any test runs
        for text in knockouts:
            parse_knockout(text, group[0].cell.n_experts)
    parts = [_retest_group(group, conditions, knockouts, devices) for group in groups.values()]
    return pd.concat(parts, ignore_index=True)


def _retest_group(group: list[SavedAgent], conditions, knockouts, devices) -> pd.DataFrame:
    cells = tuple(a.cell for a in group)
    timeout = max(c.resolved()["params"]["trial_timeout"] for c in cells)
    batch = Batch("retest", cells)
    # The sweep's own compiled tests (and knock-out tests), with the handles to test in
    # place of the trained ones: a re-test of the trained conditions is the sweep's test
    # itself, and where the group has the shape and time-out of one of the sweep's
    # batches (and the sweep ran knock-outs, for those), a warm compilation cache holds
    # the programs.
    fns = compiled_for(batch.train_config(timeout), devices)
    world = fns.trainer.world
    wanted = [conditions or list(c.conditions) for c in cells]
    resolved = [
        [parse_condition(name, c) for name in names] for names, c in zip(wanted, cells, strict=True)
    ]
    # The program tests as many handles as the world has conditions (C): the handles go in
    # C at a time, each cell's padded with its first, the copies dropped from the table.
    per_call = world.n_conditions
    n_tests = -(-max(len(r) for r in resolved) // per_call) * per_call
    padded = [r + [r[0]] * (n_tests - len(r)) for r in resolved]
    _, params, phases = batch_inputs(batch, len(devices), world)
    n = params.agent.gating_kind.shape[0]
    pad = list(range(len(cells))) + [len(cells) - 1] * (n - len(cells))
    stack = lambda xs: jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *xs)  # noqa: E731
    agent_state = shard_replicates(stack([group[i].carry.agent for i in pad]), devices)
    phases = shard_replicates(phases, devices)
    parts = []
    for first in range(0, n_tests, per_call):
        layout = stack(
            [
                world.layout(cells[i].geometry, [a for _, a in padded[i][first : first + per_call]])
                for i in pad
            ]
        )
        tested = shard_replicates(params._replace(layout=layout), devices)
        parts.append(_knockout_results(fns, agent_state, tested, phases, knockouts))
    rows = []
    for text in knockouts:
        calls = [part[text] for part in parts]
        success, actor_gates, critic_gates, removed_actor, removed_critic = (
            np.concatenate(arrays, axis=1) for arrays in zip(*calls, strict=True)
        )
        for i, (agent, cell) in enumerate(zip(group, cells, strict=True)):
            for k, (label, angle) in enumerate(resolved[i]):
                rows.append(
                    {
                        "cell_id": cell.cell_id,
                        "experiment": cell.experiment,
                        "n_experts": cell.n_experts,
                        "gating": cell.gating,
                        "variant": cell.variant,
                        "seed": cell.seed,
                        "agent_window": agent.window,
                        "condition": label,
                        "angle": angle,
                        "trained": label in cell.conditions,
                        "knockout": text,
                        "removed_actor_expert": int(removed_actor[i, k]),
                        "removed_critic_expert": int(removed_critic[i, k]),
                        "success": float(success[i, k].mean()),
                        "n_success": int(success[i, k].sum()),
                        "n_starts": int(success[i, k].size),
                        "actor_expert": int(np.argmax(actor_gates[i, k])),
                        "critic_expert": int(np.argmax(critic_gates[i, k])),
                    }
                )
    return pd.DataFrame(rows)


def _knockout_results(fns, agent_state, params, phases, knockouts):
    """``{knockout: (success [n, K, 64], actor gates [n, K, E], critic gates [n, K, E],
    removed actor expert [n, K], removed critic expert [n, K])}`` of the K handles of
    ``params.layout``; a removed expert is -1 where none was, -2 where several were."""
    intact = jax.device_get(fns.evaluate(agent_state, params, phases))
    n, n_tests, n_experts = intact.actor_gates.shape
    none = np.full((n, n_tests), -1)
    out = {}
    for text in knockouts:
        network, which = parse_knockout(text, n_experts)
        if network == "none":
            result, removed_actor, removed_critic = intact, none, none
        else:
            keep_actor = np.ones((n, n_tests, n_experts), bool)
            keep_critic = np.ones((n, n_tests, n_experts), bool)
            removed_actor, removed_critic = none.copy(), none.copy()
            for net, keep, gates, removed in (
                ("actor", keep_actor, intact.actor_gates, removed_actor),
                ("critic", keep_critic, intact.critic_gates, removed_critic),
            ):
                if network not in (net, "both"):
                    continue
                if which == "top":  # the expert on top in the intact test, per handle
                    top = np.argmax(gates, -1)  # [n, K]
                    keep[np.arange(n)[:, None], np.arange(n_tests)[None, :], top] = False
                    removed[:] = top
                else:
                    keep[:, :, which] = False
                    removed[:] = which[0] if len(which) == 1 else -2
            knockout = shard_replicates(
                Knockout(jnp.asarray(keep_actor), jnp.asarray(keep_critic)), fns.devices
            )
            result = jax.device_get(fns.evaluate(agent_state, params, phases, knockout))
        out[text] = (
            np.asarray(result.success),
            np.asarray(result.actor_gates),
            np.asarray(result.critic_gates),
            removed_actor,
            removed_critic,
        )
    return out
