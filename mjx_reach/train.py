"""Training one replicate: world + perception + agent as one pure JAX function
(MODEL.md sections 1, 5, 7), in the style of purejaxrl.

``make_train(config)`` returns a :class:`Trainer` whose ``train(key, params, experiment)``
runs a whole replicate; ``jit(vmap(train))`` runs many. For progress bars and
checkpoints the same run is available in pieces: ``init(key, params, experiment)`` gives
the carry, ``run_window(carry, params, experiment)`` advances one log window (a
``lax.scan`` of ``window_steps`` control steps) and returns its :class:`WindowMetrics`.

An experiment is a boolean mask [3] over the handle conditions (left, centre, right);
every trial draws its condition uniformly from the mask.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_reach import agent as agent_lib
from mjx_reach.agent import noise
from mjx_reach.perception import PerceptionConfig, PerceptionParams, observe
from mjx_reach.world import CONDITIONS, HANDLE_REWARD, World, WorldConfig, WorldParams, WorldState

N_CONDITIONS = len(CONDITIONS)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static configuration of a training run (everything that sets shapes or programs)."""

    world: WorldConfig = WorldConfig()
    agent: agent_lib.AgentConfig = agent_lib.AgentConfig()
    train_seconds: float = 8000.0
    window_steps: int = 1000
    """Control steps per log window (= one ``lax.scan`` chunk)."""
    max_trial_seconds: float = 4.0
    """Length of the noise-free test trials' scan; ``trial_timeout`` may not exceed it."""

    @property
    def total_steps(self) -> int:
        return int(round(self.train_seconds / self.world.control_period))

    @property
    def n_windows(self) -> int:
        return math.ceil(self.total_steps / self.window_steps)

    @property
    def max_trial_steps(self) -> int:
        return int(round(self.max_trial_seconds / self.world.control_period))


class Params(NamedTuple):
    """All numeric parameters of a replicate (a pytree: sweeps vmap over it)."""

    world: WorldParams = WorldParams()
    perception: PerceptionParams = PerceptionParams()
    agent: agent_lib.AgentParams = agent_lib.AgentParams()


class Carry(NamedTuple):
    """The whole state of a training run between two control steps."""

    world: WorldState
    agent: agent_lib.AgentState
    key: jax.Array
    reward: jax.Array  # [] reward of the last transition
    ended: jax.Array  # [] bool: the last transition ended the trial
    step: jax.Array  # [] int32 control steps done
    total_steps: jax.Array  # [] int32 length of the run (traced: one compile for any length)


class WindowMetrics(NamedTuple):
    """Sums over one log window. Shapes for one replicate.

    ``*_gate_sum`` [3, E] add the gates of every step by the condition of its trial;
    ``condition_steps`` [3] counts those steps, so mean = sum / steps."""

    reward_sum: jax.Array
    handle_touches: jax.Array
    cup_touches: jax.Array
    trials_ended: jax.Array
    timeouts: jax.Array
    steps: jax.Array
    condition_steps: jax.Array
    actor_gate_sum: jax.Array
    critic_gate_sum: jax.Array
    weights_finite: jax.Array  # [] bool at the end of the window
    first_nonfinite_step: jax.Array  # [] int32: first step with a non-finite TD error,
    # value or action in this window, -1 if none


class Evaluation(NamedTuple):
    """Noise-free tests from the 8 x 8 grid starts, learning off (MODEL.md section 7).

    Shapes: [3, 64] per condition and start (conditions outside the experiment are run
    too, and flagged by ``in_experiment`` [3]); gates [3, E]; ``hand_path`` [3, 64, T, 2].
    """

    success: jax.Array
    touch_step: jax.Array  # control steps to the handle touch, -1 if none
    cup_touch: jax.Array
    actor_gates: jax.Array
    critic_gates: jax.Array
    in_experiment: jax.Array
    hand_path: jax.Array
    end_step: jax.Array  # [3, 64] control steps the trial lasted (path entries that count)


def experiment_mask(conditions) -> jax.Array:
    """[3] bool mask of a list of condition names or indices."""
    names = [CONDITIONS[c] if isinstance(c, int) else c for c in conditions]
    unknown = sorted(set(names) - set(CONDITIONS))
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown}; expected some of {CONDITIONS}")
    return jnp.array([c in names for c in CONDITIONS])


def all_finite(state: agent_lib.AgentState) -> jax.Array:
    leaves = (
        state.actor_weights,
        state.critic_weights,
        state.actor_gate_weights,
        state.critic_gate_weights,
    )
    return jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _nonfinite(info: agent_lib.StepInfo) -> jax.Array:
    return ~(
        jnp.isfinite(info.td)
        & jnp.isfinite(info.value)
        & jnp.all(jnp.isfinite(info.executed_action))
    )


class Trainer:
    """Training and testing of one replicate for a static :class:`TrainConfig`."""

    def __init__(self, config: TrainConfig | None = None, world: World | None = None):
        self.config = config or TrainConfig()
        self.world = world or World(self.config.world)
        self.perception = PerceptionConfig.for_world(self.world)
        self._low = jnp.asarray(self.world.joint_low, jnp.float32)
        self._span = jnp.asarray(self.world.joint_high - self.world.joint_low, jnp.float32)

    # ---------------------------------------------------------------- helpers
    def observe(self, params: Params, state: WorldState):
        return observe(
            self.perception,
            params.perception,
            state.qpos,
            state.hand_pos,
            state.handle_pos,
            state.gaze,
        )

    def normalised_posture(self, qpos: jax.Array) -> jax.Array:
        return (qpos - self._low) / self._span

    def equilibrium_point(self, action: jax.Array) -> jax.Array:
        """Joint angles (rad) [2] of an action in [0, 1]^2."""
        return self._low + action * self._span

    @staticmethod
    def draw_condition(key: jax.Array, experiment: jax.Array) -> jax.Array:
        logits = jnp.where(experiment, 0.0, -jnp.inf)
        return jax.random.categorical(key, logits).astype(jnp.int32)

    # ---------------------------------------------------------------- training
    def init(self, key: jax.Array, params: Params, experiment: jax.Array) -> Carry:
        key, k_agent, k_cond, k_reset = jax.random.split(key, 4)
        condition = self.draw_condition(k_cond, experiment)
        return Carry(
            world=self.world.reset(params.world, k_reset, condition),
            agent=agent_lib.init(self.config.agent, params.agent, k_agent),
            key=key,
            reward=jnp.zeros((), jnp.float32),
            ended=jnp.zeros((), bool),
            step=jnp.zeros((), jnp.int32),
            total_steps=jnp.int32(self.config.total_steps),
        )

    def world_seen(self, carry: Carry, params: Params, experiment: jax.Array):
        """The world the agent acts in at this step: a fresh trial (new condition and start
        posture) if the last one ended, else the carried world. Returns (world, the next
        carry key, the key of this step's noise draw)."""
        key, k_cond, k_reset, k_noise = jax.random.split(carry.key, 4)
        fresh = self.world.reset(params.world, k_reset, self.draw_condition(k_cond, experiment))
        world = jax.tree.map(lambda a, b: jnp.where(carry.ended, a, b), fresh, carry.world)
        return world, key, k_noise

    def control_step(self, carry: Carry, params: Params, experiment: jax.Array):
        """One control period: reset if the last trial ended, agent step, physics.

        Past the end of the run (``carry.step >= carry.total_steps``, the tail of the last
        window) the step is a no-op: learning rates are zeroed, so the weights stay bitwise
        unchanged without a select over the whole (large) agent state, and the world, key
        and step counter keep their values."""
        active = carry.step < carry.total_steps
        on = active.astype(jnp.float32)
        agent_params = params.agent._replace(
            eta_actor_expert=on * params.agent.eta_actor_expert,
            eta_critic_expert=on * params.agent.eta_critic_expert,
            eta_actor_gate=on * params.agent.eta_actor_gate,
            eta_critic_gate=on * params.agent.eta_critic_gate,
        )
        world, key, k_noise = self.world_seen(carry, params, experiment)

        ability = noise.ability_schedule(params.agent.ability_start, params.agent.ability_end)(
            noise.training_progress(carry.step, carry.total_steps)
        )
        agent_state, executed, info = agent_lib.step(
            agent_params,
            carry.agent,
            self.observe(params, world),
            carry.reward,
            carry.ended,
            self.normalised_posture(world.qpos),
            jax.random.uniform(k_noise, (2,), jnp.float32, -1.0, 1.0),
            ability,
        )
        condition = world.condition
        world, reward, terminated, truncated = self.world.step(
            params.world, world, self.equilibrium_point(executed)
        )

        def keep(new, old):
            return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)

        new_carry = Carry(
            world=keep(world, carry.world),
            agent=agent_state,
            key=keep(key, carry.key),
            reward=keep(reward, carry.reward),
            ended=keep(terminated | truncated, carry.ended),
            step=carry.step + active.astype(jnp.int32),
            total_steps=carry.total_steps,
        )
        return new_carry, (reward, terminated, truncated, condition, info, active)

    def run_window(
        self, carry: Carry, params: Params, experiment: jax.Array
    ) -> tuple[Carry, WindowMetrics]:
        """Advance one log window (``window_steps`` control steps, fewer at the end of
        training: steps past ``total_steps`` are frozen no-ops) and sum its metrics."""
        e = self.config.agent.n_experts

        def body(state, _):
            carry, metrics = state
            new_carry, (reward, terminated, truncated, condition, info, active) = self.control_step(
                carry, params, experiment
            )
            on = active.astype(jnp.float32)
            onehot = jax.nn.one_hot(condition, N_CONDITIONS, dtype=jnp.float32) * on
            metrics = WindowMetrics(
                reward_sum=metrics.reward_sum + on * reward,
                handle_touches=metrics.handle_touches
                + on * (terminated & (reward == HANDLE_REWARD)),
                cup_touches=metrics.cup_touches + on * (terminated & (reward < 0)),
                trials_ended=metrics.trials_ended + on * (terminated | truncated),
                timeouts=metrics.timeouts + on * truncated,
                steps=metrics.steps + on,
                condition_steps=metrics.condition_steps + onehot,
                actor_gate_sum=metrics.actor_gate_sum + onehot[:, None] * info.actor_gates,
                critic_gate_sum=metrics.critic_gate_sum + onehot[:, None] * info.critic_gates,
                weights_finite=metrics.weights_finite,
                first_nonfinite_step=jnp.where(
                    (metrics.first_nonfinite_step < 0) & active & _nonfinite(info),
                    carry.step,
                    metrics.first_nonfinite_step,
                ),
            )
            return (new_carry, metrics), None

        zero = jnp.zeros((), jnp.float32)
        metrics = WindowMetrics(
            zero,
            zero,
            zero,
            zero,
            zero,
            zero,
            jnp.zeros(N_CONDITIONS, jnp.float32),
            jnp.zeros((N_CONDITIONS, e), jnp.float32),
            jnp.zeros((N_CONDITIONS, e), jnp.float32),
            jnp.ones((), bool),
            -jnp.ones((), jnp.int32),
        )
        (carry, metrics), _ = jax.lax.scan(
            body, (carry, metrics), None, length=self.config.window_steps
        )
        return carry, metrics._replace(weights_finite=all_finite(carry.agent))

    def train(
        self, key: jax.Array, params: Params, experiment: jax.Array
    ) -> tuple[Carry, WindowMetrics]:
        """A whole run in one function. Metrics have a leading [n_windows] axis."""
        carry = self.init(key, params, experiment)

        def window(carry, _):
            return self.run_window(carry, params, experiment)

        return jax.lax.scan(window, carry, None, length=self.config.n_windows)

    # ---------------------------------------------------------------- testing
    def evaluate(
        self, agent_state: agent_lib.AgentState, params: Params, experiment: jax.Array
    ) -> Evaluation:
        """The noise-free grid tests of every condition (learning off, executed EP = the
        actor's EP)."""
        grid = jnp.asarray(self.world.test_grid(), jnp.float32)  # [3, 64, 2]
        timeout_steps = jnp.round(params.world.trial_timeout / self.config.world.control_period)
        conditions = jnp.arange(N_CONDITIONS, dtype=jnp.int32)

        def trial(qpos, condition):
            start = self.world.reset_to(params.world, qpos, condition)

            def body(state, t):
                world, done, reward = state
                act = agent_lib.policy(params.agent, agent_state, self.observe(params, world))
                new_world, r, terminated, _ = self.world.step(
                    params.world, world, self.equilibrium_point(act.action)
                )
                live = ~done & (t < timeout_steps)
                world = jax.tree.map(lambda a, b: jnp.where(live, a, b), new_world, world)
                reward = jnp.where(live & terminated, r, reward)
                done = done | (live & terminated)
                touch_now = live & terminated & (r == HANDLE_REWARD)
                return (world, done, reward), (world.hand_pos, touch_now, live)

            init = (start, jnp.zeros((), bool), jnp.zeros((), jnp.float32))
            (_, _, reward), (path, touch_now, live) = jax.lax.scan(
                body, init, jnp.arange(self.config.max_trial_steps)
            )
            success = reward == HANDLE_REWARD
            touch_step = jnp.where(success, jnp.argmax(touch_now) + 1, -1)
            return success, touch_step, reward < 0, path, jnp.sum(live).astype(jnp.int32)

        per_start = jax.vmap(trial, in_axes=(0, None))
        success, touch_step, cup, path, end_step = jax.vmap(per_start)(grid, conditions)

        def gates(condition):
            world = self.world.reset_to(params.world, grid[condition, 0], condition)
            act = agent_lib.policy(params.agent, agent_state, self.observe(params, world))
            return act.actor_gates, act.critic_gates

        actor_gates, critic_gates = jax.vmap(gates)(conditions)
        return Evaluation(
            success=success,
            touch_step=touch_step,
            cup_touch=cup,
            actor_gates=actor_gates,
            critic_gates=critic_gates,
            in_experiment=experiment,
            hand_path=path,
            end_step=end_step,
        )


def make_train(config: TrainConfig | None = None) -> Trainer:
    """The trainer for a static config: ``make_train(cfg).train(key, params, experiment)``."""
    return Trainer(config)
