"""The noise-free grid tests after training (docs/model.md section 7), and knock-outs.

Learning off, noise off (the executed EP is the actor's EP): for each handle condition, 64
trials from the 8 x 8 grid starts, streamed through a fixed number of slots
(:func:`grid_tests`). A :class:`Knockout` removes chosen experts from the mixtures of a
test (issue 13), per condition, with no retraining.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach import agent as agent_lib
from mjx_reach.core.names import CONDITIONS
from mjx_reach.world.env import HANDLE_REWARD, Layout, WorldState
from mjx_reach.world.phases import Phases, as_phases

Params = Any
"""A :class:`mjx_reach.training.train.Params` (not imported: ``train`` builds on this module)."""


class Trainer(Protocol):
    """What the tests need of a :class:`mjx_reach.training.train.Trainer` (structural, so that this
    module does not import ``train``, which imports it)."""

    world: Any
    config: Any

    def observe(self, params, state: WorldState): ...

    def equilibrium_point(self, action: jax.Array) -> jax.Array: ...


class Evaluation(NamedTuple):
    """Noise-free tests from the 8 x 8 grid starts, learning off (docs/model.md section 7).

    Shapes: [C, 64] per condition and start (conditions outside the experiment are run
    too, and flagged by ``in_experiment`` [C]); gates [C, E]; ``hand_path`` [C, 64, T, 2].
    """

    success: jax.Array
    touch_step: jax.Array  # control steps to the handle touch, -1 if none
    cup_touch: jax.Array
    actor_gates: jax.Array
    critic_gates: jax.Array
    in_experiment: jax.Array
    hand_path: jax.Array
    end_step: jax.Array  # [3, 64] control steps the trial lasted (path entries that count)


class _TestSlots(NamedTuple):
    """The state of ``Trainer.evaluate``'s stream of test trials: P slots, K trials, T
    steps of path per trial."""

    trial: jax.Array  # [P] trial index, >= K when the slot is idle
    world: WorldState  # [P, ...]
    steps: jax.Array  # [P] control steps the slot's trial has run
    queued: jax.Array  # [] next trial of the queue
    success: jax.Array  # [K] bool
    cup: jax.Array  # [K] bool
    end_step: jax.Array  # [K] int32
    path: jax.Array  # [K, T, 2]


class Knockout(NamedTuple):
    """Experts removed from the mixtures in a test (issue 13): per condition, which actor
    and critic experts stay. Shapes [C, E] bool. Build with :meth:`removing`."""

    actor_keep: jax.Array
    critic_keep: jax.Array

    @classmethod
    def removing(cls, n_experts: int, actor=None, critic=None, conditions=CONDITIONS) -> Knockout:
        """Remove ``actor`` / ``critic`` experts: per condition, an expert index, a list
        of them, or ``None`` for none; a condition whose every expert would be removed is
        a ValueError naming it. ``actor`` may also be one entry for all conditions."""
        conditions = tuple(conditions)
        n_conditions = len(conditions)
        keeps = []
        for network, removed in (("actor", actor), ("critic", critic)):
            if removed is None or isinstance(removed, int | np.integer):
                removed = [removed] * n_conditions
            if len(removed) != n_conditions:
                raise ValueError(f"{network}: one entry per condition {conditions}")
            keep = np.ones((n_conditions, n_experts), bool)
            for c, experts in enumerate(removed):
                experts = [] if experts is None else np.atleast_1d(experts).tolist()
                bad = [e for e in experts if not 0 <= int(e) < n_experts]
                if bad:
                    raise ValueError(f"{network}: no expert {bad[0]} among {n_experts}")
                keep[c, experts] = False
                if not keep[c].any():
                    raise ValueError(
                        f"knock-out removes every {network} expert of condition "
                        f"{conditions[c]!r}: at least one must stay"
                    )
            keeps.append(jnp.asarray(keep))
        return cls(*keeps)


def grid_tests(
    trainer: Trainer,
    agent_state: agent_lib.AgentState,
    params: Params,
    experiment: jax.Array | Phases,
    knockout: Knockout | None = None,
) -> Evaluation:
    """The noise-free grid tests of every condition of ``params.layout`` (learning off,
    executed EP = the actor's EP), optionally with experts knocked out of the mixtures
    (``knockout``: removed per condition, their gates 0 and the rest renormalised).

    The 3 x 64 test trials are streamed through ``config.eval_slots`` slots: every
    iteration of a ``while_loop`` steps all slots once, and a slot whose trial ended
    (a touch, or the time-out) takes the next trial of the queue. So the work is the
    sum of the trials' lengths rather than 192 trials x the longest trial (about 40 %
    of that in the paper sweep's tests, estimated: docs/bench/README.md). Every
    trial's outcome, length and touch step are those of the trial run alone; its hand
    path to rounding (1e-7 m: the forward pass is batched differently;
    ``tests/test_train.py`` compares both)."""
    layout = trainer.world.default_layout if params.layout is None else params.layout
    grid = jnp.asarray(layout.test_grid, jnp.float32)  # [C, 64, 2]
    done = _stream_test_trials(trainer, agent_state, params, grid, knockout)
    n_conditions, n_starts = grid.shape[:2]

    def per_condition(x):
        return x.reshape(n_conditions, n_starts, *x.shape[1:])

    actor_gates, critic_gates = jax.vmap(
        lambda c: _test_policy(trainer, agent_state, params, knockout)(
            trainer.world.reset_to(params.world, grid[c, 0], c, params.layout)
        )[1:]
    )(jnp.arange(n_conditions, dtype=jnp.int32))
    return Evaluation(
        success=per_condition(done.success),
        touch_step=per_condition(jnp.where(done.success, done.end_step, -1)),
        cup_touch=per_condition(done.cup),
        actor_gates=actor_gates,
        critic_gates=critic_gates,
        in_experiment=as_phases(experiment).union,
        hand_path=per_condition(_held_after_end(done.path, done.end_step)),
        end_step=per_condition(done.end_step),
    )


def _test_policy(trainer: Trainer, agent_state, params: Params, knockout: Knockout | None):
    """``world -> (action, actor gates, critic gates)`` of the noise-free policy, with
    the knock-out of the world's condition applied."""

    def act(world: WorldState):
        keep = (None, None)
        if knockout is not None:
            keep = (knockout.actor_keep[world.condition], knockout.critic_keep[world.condition])
        out = agent_lib.policy(
            params.agent,
            agent_state,
            trainer.observe(params, world),
            *keep,
            gate_kinds=trainer.config.agent.gating_kinds,
        )
        return out.action, out.actor_gates, out.critic_gates

    return act


def _stream_test_trials(
    trainer: Trainer, agent_state, params: Params, grid: jax.Array, knockout: Knockout | None
) -> _TestSlots:
    """Run the C x 64 test trials through the slots; the final :class:`_TestSlots`
    (trial-indexed results: trial k is condition k // 64, start k % 64)."""
    n_conditions, n_starts = grid.shape[:2]
    n_trials = n_conditions * n_starts
    starts = grid.reshape(n_trials, 2)
    trial_condition = jnp.repeat(jnp.arange(n_conditions, dtype=jnp.int32), n_starts)
    slots = min(trainer.config.eval_slots, n_trials)
    horizon = trainer.config.max_trial_steps
    timeout_steps = jnp.round(params.world.trial_timeout / trainer.config.world.control_period)
    limit = jnp.minimum(timeout_steps.astype(jnp.int32), horizon)
    act = _test_policy(trainer, agent_state, params, knockout)

    def start(trial):  # the world of ``trial`` (an index past the queue: an idle slot)
        k = jnp.minimum(trial, n_trials - 1)
        return trainer.world.reset_to(params.world, starts[k], trial_condition[k], params.layout)

    def step_one(world):
        return trainer.world.step(params.world, world, trainer.equilibrium_point(act(world)[0]))

    def body(s: _TestSlots) -> _TestSlots:
        live = s.trial < n_trials
        world, reward, terminated, _ = jax.vmap(step_one)(s.world)
        steps = s.steps + 1
        ended = live & (terminated | (steps >= limit))
        recorded = jnp.where(live, s.trial, n_trials)  # out of range: dropped
        path = s.path.at[recorded, s.steps].set(world.hand_pos, mode="drop")
        finished = jnp.where(ended, s.trial, n_trials)
        success = s.success.at[finished].set(terminated & (reward == HANDLE_REWARD), mode="drop")
        cup = s.cup.at[finished].set(terminated & (reward < 0), mode="drop")
        end_step = s.end_step.at[finished].set(steps, mode="drop")
        trial = jnp.where(ended, s.queued + jnp.cumsum(ended) - 1, s.trial)
        fresh = jax.vmap(start)(trial)
        world = jax.tree.map(
            lambda a, b: jnp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
            fresh,
            world,
        )
        return _TestSlots(
            trial=trial,
            world=world,
            steps=jnp.where(ended, 0, steps),
            queued=s.queued + jnp.sum(ended).astype(jnp.int32),
            success=success,
            cup=cup,
            end_step=end_step,
            path=path,
        )

    first = jnp.arange(slots, dtype=jnp.int32)
    init = _TestSlots(
        trial=first,
        world=jax.vmap(start)(first),
        steps=jnp.zeros(slots, jnp.int32),
        queued=jnp.int32(slots),
        success=jnp.zeros(n_trials, bool),
        cup=jnp.zeros(n_trials, bool),
        end_step=jnp.zeros(n_trials, jnp.int32),
        path=jnp.zeros((n_trials, horizon, 2), jnp.float32),
    )
    return jax.lax.while_loop(lambda s: jnp.any(s.trial < n_trials), body, init)


def _held_after_end(path: jax.Array, end_step: jax.Array) -> jax.Array:
    """[K, T, 2] hand paths that hold their last position after the trial's end (the
    world stood still): entries past ``end_step`` [K] take the last recorded one."""
    t = jnp.arange(path.shape[1])
    last = jnp.take_along_axis(path, jnp.maximum(end_step - 1, 0)[:, None, None], axis=1)
    return jnp.where((t[None, :] < end_step[:, None])[..., None], path, last)


def generalisation_tests(
    trainer: Trainer,
    agent_state: agent_lib.AgentState,
    params: Params,
    layout: Layout,
    knockout: Knockout | None = None,
) -> Evaluation:
    """The noise-free grid tests with the handles of ``layout`` (for example every 15
    degrees around the cup: ``World.layout(geometry, angles)``) in place of the trained
    conditions: the same trials, policy and outcome rule as :func:`grid_tests`, on
    handles the replicate may never have trained on (issue 19). The eye map keeps the
    trained geometry's window (``layout``'s, which depends only on the cup and handle
    distance), so the gating network sees the new handles through the code it learned.
    ``in_experiment`` is all False: no condition of this layout is a training one."""
    n = layout.handle_pos.shape[0]
    tested = params._replace(layout=layout)
    return grid_tests(trainer, agent_state, tested, jnp.zeros(n, bool), knockout)
