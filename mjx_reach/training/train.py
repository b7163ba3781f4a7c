"""Training one replicate: world + perception + agent as one pure JAX function
(docs/model.md sections 1, 5, 7), in the style of purejaxrl.

``make_train(config)`` returns a :class:`Trainer` whose ``train(key, params, experiment)``
runs a whole replicate; ``jit(vmap(train))`` runs many. For progress bars and
checkpoints the same run is available in pieces: ``init(key, params, experiment)`` gives
the carry, ``run_window(carry, params, experiment)`` advances one log window (a
``lax.scan`` of ``window_steps`` control steps) and returns its :class:`WindowMetrics`.

An experiment is a boolean mask [3] over the handle conditions (left, centre, right);
every trial draws its condition uniformly from the mask. Sequential training (issue 13)
passes :class:`Phases` instead: up to ``MAX_PHASES`` masks, each in force until its end
step, traced, so every schedule of phases shares the one compiled program. A plain mask is
the schedule of one phase (:func:`as_phases`), drawn by the same code.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_reach import agent as agent_lib
from mjx_reach.agent import gating, noise
from mjx_reach.training.evaluate import Evaluation, Knockout, grid_tests
from mjx_reach.world.env import HANDLE_REWARD, Layout, World, WorldConfig, WorldParams, WorldState
from mjx_reach.world.perception import PerceptionConfig, PerceptionParams, observe
from mjx_reach.world.phases import (
    MAX_PHASES,
    N_CONDITIONS,
    NEVER,
    Phases,
    as_phases,
    experiment_mask,
    phases_of,
    single_phase,
)

__all__ = [  # the training API, and what it re-exports from its parts
    "MAX_PHASES",
    "NEVER",
    "Carry",
    "Evaluation",
    "Knockout",
    "Params",
    "Phases",
    "StepDraws",
    "TrainConfig",
    "Trainer",
    "Transition",
    "WindowMetrics",
    "as_phases",
    "experiment_mask",
    "make_train",
    "phases_of",
    "single_phase",
]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static configuration of a training run (everything that sets shapes or programs)."""

    world: WorldConfig = WorldConfig()
    agent: agent_lib.AgentConfig = agent_lib.AgentConfig()
    train_seconds: float = 8000.0
    window_steps: int = 1000
    """Control steps per log window (= one ``lax.scan`` chunk)."""
    max_trial_seconds: float = 4.0
    """Length of the noise-free test trials' paths; ``trial_timeout`` may not exceed it."""
    eval_slots: int = 32
    """Test trials run at once per replicate (``Trainer.evaluate`` streams the 192 trials
    through this many slots); sets only the speed, not the results."""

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
    """All numeric parameters of a replicate (a pytree: sweeps vmap over it).

    ``layout`` is the world's geometry as the program sees it (handle and cup positions,
    the eye map's window, the test grid: :class:`mjx_reach.world.geometry.Layout`), built on
    the host by ``World.layout(GeometryParams(...))``; ``None`` is the MJCF's geometry."""

    world: WorldParams = WorldParams()
    perception: PerceptionParams = PerceptionParams()
    agent: agent_lib.AgentParams = agent_lib.AgentParams()
    layout: Layout | None = None


class Carry(NamedTuple):
    """The whole state of a training run between two control steps."""

    world: WorldState
    agent: agent_lib.AgentState
    key: jax.Array
    reward: jax.Array  # [] reward of the last transition
    ended: jax.Array  # [] bool: the last transition ended the trial
    step: jax.Array  # [] int32 control steps done
    total_steps: jax.Array  # [] int32 length of the run (traced: one compile for any length)


SCOPE_PERCEPTION, SCOPE_AGENT, SCOPE_WORLD, SCOPE_DRAWS = "perception", "agent", "world", "draws"
"""Names of the control step's parts in the compiled program's metadata (``jax.named_scope``)."""

GATE_NOISE_STREAM = 0x6A7E
"""What the window's key is folded with for the gates' noise."""


class StepDraws(NamedTuple):
    """The random draws of one control step (``Trainer.draw_steps`` makes a window's).

    ``fresh``: the start of a new trial (condition and posture), used only if the last
    trial ended; ``noise`` [2]: ``N^rand`` in [-1, 1]^2 of eq. 14; ``gate_noise`` [2, E]:
    standard-uniform draws of the stochastic gates (actor, critic; docs/model.md section 3a),
    which the other kinds ignore."""

    fresh: WorldState
    noise: jax.Array
    gate_noise: jax.Array | None


class Transition(NamedTuple):
    """What one control step emits (``Trainer.control_step``), for metrics and traces.

    ``reward`` [], ``terminated`` [] (a touch), ``truncated`` [] (the time-out),
    ``condition`` [] of the trial the step acted in, ``info`` the agent's
    :class:`~mjx_reach.agent.StepInfo`, ``active`` [] (False past the end of the run)."""

    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    condition: jax.Array
    info: agent_lib.StepInfo
    active: jax.Array


class WindowMetrics(NamedTuple):
    """Sums over one log window. Shapes for one replicate.

    ``*_gate_sum`` [C, E] add the gates of every step by the condition of its trial;
    ``condition_steps`` [C] counts those steps, so mean = sum / steps (C conditions)."""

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

    @classmethod
    def zeros(cls, n_experts: int, n_conditions: int = N_CONDITIONS) -> WindowMetrics:
        zero = jnp.zeros((), jnp.float32)
        gates = jnp.zeros((n_conditions, n_experts), jnp.float32)
        return cls(
            reward_sum=zero,
            handle_touches=zero,
            cup_touches=zero,
            trials_ended=zero,
            timeouts=zero,
            steps=zero,
            condition_steps=jnp.zeros(n_conditions, jnp.float32),
            actor_gate_sum=gates,
            critic_gate_sum=gates,
            weights_finite=jnp.ones((), bool),
            first_nonfinite_step=-jnp.ones((), jnp.int32),
        )

    def add(self, t: Transition, step: jax.Array) -> WindowMetrics:
        """The sums with one more control step ``t`` (taken at ``step``) added; a step
        past the end of the run (``t.active`` False) adds nothing."""
        on = t.active.astype(jnp.float32)
        n_conditions = self.condition_steps.shape[-1]
        onehot = jax.nn.one_hot(t.condition, n_conditions, dtype=jnp.float32) * on
        return WindowMetrics(
            reward_sum=self.reward_sum + on * t.reward,
            handle_touches=self.handle_touches + on * (t.terminated & (t.reward == HANDLE_REWARD)),
            cup_touches=self.cup_touches + on * (t.terminated & (t.reward < 0)),
            trials_ended=self.trials_ended + on * (t.terminated | t.truncated),
            timeouts=self.timeouts + on * t.truncated,
            steps=self.steps + on,
            condition_steps=self.condition_steps + onehot,
            actor_gate_sum=self.actor_gate_sum + onehot[:, None] * t.info.actor_gates,
            critic_gate_sum=self.critic_gate_sum + onehot[:, None] * t.info.critic_gates,
            weights_finite=self.weights_finite,
            first_nonfinite_step=jnp.where(
                (self.first_nonfinite_step < 0) & t.active & _nonfinite(t.info),
                step,
                self.first_nonfinite_step,
            ),
        )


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
        window = () if params.layout is None else (params.layout.gaze_low, params.layout.gaze_scale)
        return observe(
            self.perception,
            params.perception,
            state.qpos,
            state.hand_pos,
            state.handle_pos,
            state.gaze,
            *window,
        )

    @property
    def n_conditions(self) -> int:
        return self.world.n_conditions

    def normalised_posture(self, qpos: jax.Array) -> jax.Array:
        return (qpos - self._low) / self._span

    def equilibrium_point(self, action: jax.Array) -> jax.Array:
        """Joint angles (rad) [2] of an action in [0, 1]^2."""
        return self._low + action * self._span

    @staticmethod
    def draw_condition(key: jax.Array, experiment: jax.Array, shape: tuple = ()) -> jax.Array:
        """Conditions [*shape], uniform over the experiment's mask [C] (or one mask per
        draw, [*shape, C])."""
        logits = jnp.where(experiment, 0.0, -jnp.inf)
        return jax.random.categorical(key, logits, shape=shape).astype(jnp.int32)

    # ---------------------------------------------------------------- training
    def init(self, key: jax.Array, params: Params, experiment: jax.Array) -> Carry:
        key, k_agent, k_cond, k_reset = jax.random.split(key, 4)
        condition = self.draw_condition(k_cond, as_phases(experiment).masks[0])
        return Carry(
            world=self.world.reset(params.world, k_reset, condition, params.layout),
            agent=agent_lib.init(self.config.agent, params.agent, k_agent),
            key=key,
            reward=jnp.zeros((), jnp.float32),
            ended=jnp.zeros((), bool),
            step=jnp.zeros((), jnp.int32),
            total_steps=jnp.int32(self.config.total_steps),
        )

    def draw_steps(
        self,
        key: jax.Array,
        params: Params,
        experiment: jax.Array | Phases,
        steps: int,
        first_step: jax.Array | int = 0,
    ) -> StepDraws:
        """Everything control steps ``first_step`` ... ``first_step + steps - 1`` draw at
        random, in one vectorised call per kind: a candidate trial start for every step
        (condition uniform over the conditions of the phase in force at that step, start
        posture uniform and not touching) and the uniform noise draw of
        eq. 14. A step uses its candidate only if the last trial ended there; since the
        candidates are independent of whether they are used, every trial's condition and
        start are still independent uniform draws (docs/model.md sections 1 and 6). Drawing a
        window's worth at once, rather than a reset and a noise draw per step, replaces
        about five small threefry and rejection-sampling kernels per step by three large
        ones per window (docs/bench/README.md). Shapes: [steps, ...]."""
        k_cond, k_start, k_noise = jax.random.split(key, 3)
        masks = as_phases(experiment).mask_at(first_step + jnp.arange(steps, dtype=jnp.int32))
        conditions = self.draw_condition(k_cond, masks, (steps,))
        postures = jax.vmap(self.world.random_posture, in_axes=(0, 0, None))(
            jax.random.split(k_start, steps), conditions, params.layout
        )
        fresh = jax.vmap(self.world.reset_to, in_axes=(None, 0, 0, None))(
            params.world, postures, conditions, params.layout
        )
        noise_draws = jax.random.uniform(k_noise, (steps, 2), jnp.float32, -1.0, 1.0)
        gate_noise = None
        if set(gating.STOCHASTIC) & set(self.config.agent.gating_kinds):
            # folded from the window's key rather than split with the others, so that
            # every other draw stays the one it was
            gate_noise = jax.random.uniform(
                jax.random.fold_in(key, GATE_NOISE_STREAM),
                (steps, 2, self.config.agent.n_experts),
                jnp.float32,
                minval=jnp.finfo(jnp.float32).tiny,
                maxval=1.0,
            )
        return StepDraws(fresh=fresh, noise=noise_draws, gate_noise=gate_noise)

    def world_seen(self, carry: Carry, draws: StepDraws) -> WorldState:
        """The world the agent acts in at this step: the step's fresh trial (new condition
        and start posture) if the last one ended, else the carried world."""
        return jax.tree.map(lambda a, b: jnp.where(carry.ended, a, b), draws.fresh, carry.world)

    def control_step(
        self,
        carry: Carry,
        params: Params,
        draws: StepDraws,
        phases: Phases | None = None,
    ) -> tuple[Carry, Transition]:
        """One control period: reset if the last trial ended, agent step, physics.
        ``draws`` is this step's entry of :meth:`draw_steps`.

        Past the end of the run (``carry.step >= carry.total_steps``, the tail of the last
        window) the step is a no-op: learning rates are zeroed, so the weights stay bitwise
        unchanged without a select over the whole (large) agent state, and the world and
        step counter keep their values."""
        active = carry.step < carry.total_steps
        on = active.astype(jnp.float32)
        agent_params = params.agent._replace(
            eta_actor_expert=on * params.agent.eta_actor_expert,
            eta_critic_expert=on * params.agent.eta_critic_expert,
            eta_actor_gate=on * params.agent.eta_actor_gate,
            eta_critic_gate=on * params.agent.eta_critic_gate,
        )
        world = self.world_seen(carry, draws)

        progress = noise.training_progress(carry.step, carry.total_steps)
        if phases is not None:
            progress = jnp.where(
                phases.ability_per_phase, phases.phase_progress(carry.step), progress
            )
        ability = noise.ability_schedule(params.agent.ability_start, params.agent.ability_end)(
            progress
        )
        # the named scopes only label the compiled ops (``mjx-reach bench --profile``
        # attributes the step's time by them); they change no computation
        with jax.named_scope(SCOPE_PERCEPTION):
            observation = self.observe(params, world)
        with jax.named_scope(SCOPE_AGENT):
            agent_state, executed, info = agent_lib.step(
                agent_params,
                carry.agent,
                observation,
                carry.reward,
                carry.ended,
                self.normalised_posture(world.qpos),
                draws.noise,
                ability,
                progress,
                draws.gate_noise,
                self.config.agent.gating_kinds,
            )
        condition = world.condition
        with jax.named_scope(SCOPE_WORLD):
            world, reward, terminated, truncated = self.world.step(
                params.world, world, self.equilibrium_point(executed)
            )

        def keep(new, old):
            return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)

        new_carry = Carry(
            world=keep(world, carry.world),
            agent=agent_state,
            key=carry.key,
            reward=keep(reward, carry.reward),
            ended=keep(terminated | truncated, carry.ended),
            step=carry.step + active.astype(jnp.int32),
            total_steps=carry.total_steps,
        )
        return new_carry, Transition(reward, terminated, truncated, condition, info, active)

    def next_draws(
        self, carry: Carry, params: Params, experiment: jax.Array | Phases, steps: int
    ) -> tuple[Carry, StepDraws]:
        """Split the carry's key once: the draws of the next ``steps`` control steps and
        the carry with the key that follows."""
        with jax.named_scope(SCOPE_DRAWS):
            key, k_window = jax.random.split(carry.key)
            draws = self.draw_steps(k_window, params, experiment, steps, carry.step)
        return carry._replace(key=key), draws

    def run_window(
        self,
        carry: Carry,
        params: Params,
        experiment: jax.Array | Phases,
        emit: Callable | None = None,
    ) -> tuple[Carry, WindowMetrics]:
        """Advance one log window (``window_steps`` control steps, fewer at the end of
        training: steps past ``total_steps`` are frozen no-ops) and sum its metrics.

        ``emit(carry, draws, new_carry, transition)``, if given, is called at every step
        and its outputs come back stacked as a third result [window_steps, ...]: the
        diagnosis traces the training loop itself this way (``mjx_reach.tools.diagnose``)."""

        def body(state, draws):
            carry, metrics = state
            new_carry, transition = self.control_step(carry, params, draws, phases)
            out = None if emit is None else emit(carry, draws, new_carry, transition)
            return (new_carry, metrics.add(transition, carry.step)), out

        phases = as_phases(experiment)

        metrics = WindowMetrics.zeros(self.config.agent.n_experts, self.n_conditions)
        carry, draws = self.next_draws(carry, params, experiment, self.config.window_steps)
        (carry, metrics), outputs = jax.lax.scan(body, (carry, metrics), draws)
        metrics = metrics._replace(weights_finite=all_finite(carry.agent))
        return (carry, metrics) if emit is None else (carry, metrics, outputs)

    def train(
        self, key: jax.Array, params: Params, experiment: jax.Array | Phases
    ) -> tuple[Carry, WindowMetrics]:
        """A whole run in one function. Metrics have a leading [n_windows] axis."""
        carry = self.init(key, params, experiment)

        def window(carry, _):
            return self.run_window(carry, params, experiment)

        return jax.lax.scan(window, carry, None, length=self.config.n_windows)

    # ---------------------------------------------------------------- testing
    def evaluate(
        self,
        agent_state: agent_lib.AgentState,
        params: Params,
        experiment: jax.Array | Phases,
        knockout: Knockout | None = None,
    ) -> Evaluation:
        """The noise-free grid tests of every condition, optionally with experts knocked
        out (:func:`mjx_reach.training.evaluate.grid_tests`)."""
        return grid_tests(self, agent_state, params, experiment, knockout)


def make_train(config: TrainConfig | None = None) -> Trainer:
    """The trainer for a static config: ``make_train(cfg).train(key, params, experiment)``."""
    return Trainer(config)
