"""Re-tests of saved agents (issue 20): the noise-free grid test (docs/model.md section 7)
of agents from a results directory on any condition, trained or not, with any expert
knocked out, as ``mjx-reach test`` runs it.

A condition is a name of the cell's world (``left``, ``centre``, ``right`` or one named
by the sweep file) or an angle around the cup (``a150``: degrees, like the
generalisation test's handles). A knock-out is ``none``, ``NETWORK:top`` (the expert on
top for that condition in the intact test) or ``NETWORK:E[,E...]`` (expert indices),
NETWORK one of ``actor``, ``critic``, ``both``. The agents of a static shape are tested
in one batch, sharded over the local devices like the sweep's own tests, so the test of
a sweep's condition reproduces the sweep's success exactly (tested).
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjx_reach.sweep.plan import Batch, stack_params
from mjx_reach.trained.agents import AgentError, SavedAgent, load_agents
from mjx_reach.training.evaluate import Knockout, generalisation_tests
from mjx_reach.training.parallel import (
    MIN_REPLICATES_PER_DEVICE,
    padded_size,
    replicate_map,
    shard_replicates,
)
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


@functools.cache
def _tester(config, devices: tuple):
    from mjx_reach.training.train import Trainer

    trainer = Trainer(config)
    return trainer, replicate_map(functools.partial(generalisation_tests, trainer), devices)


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
    parts = [_retest_group(group, conditions, knockouts, devices) for group in groups.values()]
    return pd.concat(parts, ignore_index=True)


def _retest_group(group: list[SavedAgent], conditions, knockouts, devices) -> pd.DataFrame:
    cells = tuple(a.cell for a in group)
    timeout = max(c.resolved()["params"]["trial_timeout"] for c in cells)
    config = Batch("retest", cells).train_config(timeout)
    trainer, test = _tester(config, devices)
    world = trainer.world
    wanted = [conditions or list(c.conditions) for c in cells]
    resolved = [
        [parse_condition(name, c) for name in names] for names, c in zip(wanted, cells, strict=True)
    ]
    n_tests = max(len(r) for r in resolved)
    # every cell gets the same number of test handles (the program's shape): pad with the
    # cell's first, and drop the copies from the table
    padded = [r + [r[0]] * (n_tests - len(r)) for r in resolved]
    layouts = [
        world.layout(c.geometry, [angle for _, angle in r])
        for c, r in zip(cells, padded, strict=True)
    ]
    n = padded_size(len(cells), len(devices), MIN_REPLICATES_PER_DEVICE)
    pad = list(range(len(cells))) + [len(cells) - 1] * (n - len(cells))
    stack = lambda xs: jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *xs)  # noqa: E731
    agent_state = shard_replicates(stack([group[i].carry.agent for i in pad]), devices)
    params = shard_replicates(
        jax.tree.map(lambda x: x[np.asarray(pad)], stack_params(cells, world)), devices
    )
    layout = shard_replicates(stack([layouts[i] for i in pad]), devices)
    n_experts = config.agent.n_experts

    intact = jax.device_get(test(agent_state, params, layout))
    rows = []
    for text in knockouts:
        network, which = parse_knockout(text, n_experts)
        if network == "none":
            result, removed_actor, removed_critic = intact, None, None
        else:
            keep_actor = np.ones((n, n_tests, n_experts), bool)
            keep_critic = np.ones((n, n_tests, n_experts), bool)
            top_actor = np.argmax(intact.actor_gates, -1)  # [n, K]
            top_critic = np.argmax(intact.critic_gates, -1)
            removed_actor = np.full((n, n_tests), -1)
            removed_critic = np.full((n, n_tests), -1)
            for net, keep, top, removed in (
                ("actor", keep_actor, top_actor, removed_actor),
                ("critic", keep_critic, top_critic, removed_critic),
            ):
                if network not in (net, "both"):
                    continue
                if which == "top":
                    keep[np.arange(n)[:, None], np.arange(n_tests)[None, :], top] = False
                    removed[:] = top
                else:
                    keep[:, :, which] = False
                    removed[:] = which[0] if len(which) == 1 else -2
            knockout = shard_replicates(
                Knockout(jnp.asarray(keep_actor), jnp.asarray(keep_critic)), devices
            )
            result = jax.device_get(test(agent_state, params, layout, knockout))
        for i, (agent, cell) in enumerate(zip(group, cells, strict=True)):
            for k, (label, angle) in enumerate(resolved[i]):
                success = np.asarray(result.success[i, k])
                removed = [
                    -1 if r is None else int(r[i, k]) for r in (removed_actor, removed_critic)
                ]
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
                        "removed_actor_expert": -1
                        if removed_actor is None
                        else int(removed_actor[i, k]),
                        "removed_critic_expert": -1
                        if removed_critic is None
                        else int(removed_critic[i, k]),
                        "success": float(success.mean()),
                        "n_success": int(success.sum()),
                        "n_starts": int(success.size),
                        "actor_expert": int(np.argmax(result.actor_gates[i, k])),
                        "critic_expert": int(np.argmax(result.critic_gates[i, k])),
                    }
                )
    return pd.DataFrame(rows)
