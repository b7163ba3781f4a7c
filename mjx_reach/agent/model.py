"""The hierarchical mixture-of-experts actor-critic (docs/model.md sections 3-6), as pure
``init`` / ``step`` functions over NamedTuple state, in the style of optax.

One call of :func:`step` is one control step of docs/model.md section 5. Because a trial's last
learning step needs no observation of the state it ended in (``s = r - v(t-1)``), the
training loop resets the world first and hands :func:`step` the *next* trial's first
observation together with the ended trial's last reward; :func:`step` then learns from the
end of the old trial and starts the new one. So every step spends exactly one control
period of physics.

Shapes: E experts (static), N = 2205 arm-posture units, G = 441 gaze units.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, NamedTuple

import jax
import jax.numpy as jnp

from mjx_reach.agent import experts, gating, learning, noise
from mjx_reach.core import names
from mjx_reach.core.fusion import materialised
from mjx_reach.core.parameters import Choice, Range
from mjx_reach.world.perception import ARM_UNITS, GAZE_UNITS, Observation


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Static agent configuration (sets array shapes)."""

    n_experts: int = 4
    arm_units: int = ARM_UNITS
    gaze_units: int = GAZE_UNITS
    gating_kinds: tuple[str, ...] = names.RANK_AND_SOFTMAX
    """The gating kinds the program can run (``gating.log_gates``' ``kinds``): rank and
    softmax, and whatever else the batch's cells use (the sweep's plan sets it)."""

    def __post_init__(self) -> None:
        if self.n_experts < 1:
            raise ValueError(f"n_experts must be >= 1, got {self.n_experts}")


class AgentParams(NamedTuple):
    """Numeric hyperparameters (a pytree, vmappable). Defaults are the paper's; each
    field declares what it admits (:mod:`mjx_reach.core.parameters`)."""

    eta_actor_expert: Annotated[jax.Array | float, Range(0.0)] = 0.9
    eta_critic_expert: Annotated[jax.Array | float, Range(0.0)] = 0.06
    eta_actor_gate: Annotated[jax.Array | float, Range(0.0)] = 3.0
    eta_critic_gate: Annotated[jax.Array | float, Range(0.0)] = 0.5
    gamma: Annotated[jax.Array | float, Range(0.0, 1.0)] = 0.99
    lam: Annotated[jax.Array | float, Range(0.0, 1.0)] = 0.94
    gating_kind: Annotated[jax.Array | int, Choice(gating.GATING_KINDS, settable=False)] = (
        gating.RANK
    )
    """Set by a sweep file's ``gating`` axis, not by ``overrides``."""
    rank_base: Annotated[jax.Array | float, Range(1.0, low_open=True)] = 6.0
    softmax_temperature: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 1.0
    """``tau`` of the softmax-like kinds: softmax, top-k, noisy top-k, Gumbel-softmax."""
    top_k: Annotated[jax.Array | float, Range(1.0)] = 2.0
    """k of the top-k kinds (``top_k``, ``noisy_top_k``): the experts a step mixes; 1 routes
    each step to one expert (switch-style). A whole number at most E (the sweep checks)."""
    gate_noise_scale: Annotated[jax.Array | float, Range(0.0)] = 1.0
    """Standard deviation of the Gaussian noise ``noisy_top_k`` adds to the potentials."""
    anneal_temperature_start: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 1.0
    anneal_temperature_end: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 0.1
    """``annealed_softmax``: ``tau`` falls geometrically from start to end over the run (the
    training progress of the ability's schedule); the tests after training use the end."""
    actor_distance_scale: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 1.0
    """``k`` in ``c^A_e = exp(-0.5 (k D_e)^2)`` (eq. 6): 1 measures ``D_e`` in actor output
    units, 20 in neural units (docs/model.md section 4)."""
    noise_sigma: Annotated[jax.Array | float, Range(0.0, 1.0, low_open=True)] = 0.05
    noise_max: Annotated[jax.Array | float, Range(0.0)] = 10.0
    noise_reading: Annotated[jax.Array | int, Choice(noise.NOISE_READINGS)] = noise.CALIBRATED
    """How eq. 14 normalises the filtered noise (``noise.NOISE_READINGS``; docs/model.md
    section 6)."""
    ability_start: Annotated[jax.Array | float, Range(0.0, 1.0)] = 0.1
    ability_end: Annotated[jax.Array | float, Range(0.0, 1.0)] = 0.9
    init_gate_scale: Annotated[jax.Array | float, Range(0.0)] = 0.01
    """Gate weights start uniform in [-s, s]: distinct potentials break the rank ties."""
    init_expert_scale: Annotated[jax.Array | float, Range(0.0)] = 0.0
    """Expert weights start uniform in [-s, s]; 0 = every actor expert outputs the middle
    of the joint ranges and every critic predicts 0."""
    actor_gate_critic_mix: Annotated[jax.Array | float, Range(0.0, 1.0)] = 0.0
    """NOT in the paper (0 = the paper's eq. 10): the actor gate learns toward ``(1 - m)
    h^A + m h^C``, mixing in the critic's posterior, which is driven by reward prediction
    errors and so tells the conditions apart even while the executed actions (mostly
    posture + noise, eq. 14 at small A) do not."""


class AgentState(NamedTuple):
    """Weights, traces and the step-to-step memory of one replicate.

    Attributes:
      actor_weights: [E, 2, N]; critic_weights: [E, N].
      actor_gate_weights, critic_gate_weights: [E, G].
      actor_traces: [E, 2, N]; critic_traces: [E, N] (non-negative).
      noise_buffer: [2] ``N^b`` of eq. 14.
      previous_gaze: [G] ``x^G(t-1)``.
      previous_actor_gates, previous_actor_responsibility: [E] ``g^A(t-1)``, ``h^A(t-1)``.
      previous_log_critic_gates: [E] ``log g^C(t-1)``.
      previous_value: [] ``v(t-1)``; previous_expert_values: [E] ``v_e(t-1)``.
      has_previous: [] bool, False until the first action (nothing to learn from yet).
    """

    actor_weights: jax.Array
    critic_weights: jax.Array
    actor_gate_weights: jax.Array
    critic_gate_weights: jax.Array
    actor_traces: jax.Array
    critic_traces: jax.Array
    noise_buffer: jax.Array
    previous_gaze: jax.Array
    previous_actor_gates: jax.Array
    previous_actor_responsibility: jax.Array
    previous_log_critic_gates: jax.Array
    previous_value: jax.Array
    previous_expert_values: jax.Array
    has_previous: jax.Array


class StepInfo(NamedTuple):
    """What one step computed, for logging and tests. Shapes [E] or [] or [2]."""

    td: jax.Array
    expert_td: jax.Array
    learned: jax.Array
    actor_gates: jax.Array
    critic_gates: jax.Array
    actor_responsibility: jax.Array
    critic_responsibility: jax.Array
    action: jax.Array
    executed_action: jax.Array
    value: jax.Array


class Policy(NamedTuple):
    """The noise-free forward pass of the whole model for one observation."""

    action: jax.Array  # [2] in (0, 1)
    actor_gates: jax.Array  # [E]
    critic_gates: jax.Array  # [E]
    value: jax.Array  # []


def init(config: AgentConfig, params: AgentParams, key: jax.Array) -> AgentState:
    """Fresh agent: gate weights uniform in +-init_gate_scale, expert weights uniform in
    +-init_expert_scale, zero traces."""
    e, n, g = config.n_experts, config.arm_units, config.gaze_units
    k_ag, k_cg, k_ae, k_ce = jax.random.split(key, 4)

    def uniform(k, shape, scale):
        return scale * jax.random.uniform(k, shape, jnp.float32, -1.0, 1.0)

    zeros_e = jnp.zeros(e, jnp.float32)
    return AgentState(
        actor_weights=uniform(k_ae, (e, 2, n), params.init_expert_scale),
        critic_weights=uniform(k_ce, (e, n), params.init_expert_scale),
        actor_gate_weights=uniform(k_ag, (e, g), params.init_gate_scale),
        critic_gate_weights=uniform(k_cg, (e, g), params.init_gate_scale),
        actor_traces=jnp.zeros((e, 2, n), jnp.float32),
        critic_traces=jnp.zeros((e, n), jnp.float32),
        noise_buffer=jnp.zeros(2, jnp.float32),
        previous_gaze=jnp.zeros(g, jnp.float32),
        previous_actor_gates=zeros_e,
        previous_actor_responsibility=zeros_e,
        previous_log_critic_gates=zeros_e,
        previous_value=jnp.zeros((), jnp.float32),
        previous_expert_values=zeros_e,
        has_previous=jnp.zeros((), bool),
    )


def gate_settings(
    params: AgentParams, progress: jax.Array | float = 1.0, noise: jax.Array | None = None
) -> gating.GateSettings:
    """The numbers the gates read: ``progress`` [] of the run (the annealed temperature's
    clock; 1 after training), ``noise`` [E] this step's standard-uniform draw for the
    stochastic kinds (``None``: noise-free, as in the tests)."""
    return gating.GateSettings(
        rank_base=params.rank_base,
        temperature=params.softmax_temperature,
        top_k=params.top_k,
        noise_scale=params.gate_noise_scale,
        anneal_start=params.anneal_temperature_start,
        anneal_end=params.anneal_temperature_end,
        progress=progress,
        noise=noise,
    )


def _log_gates(
    params: AgentParams,
    weights: jax.Array,
    gaze: jax.Array,
    settings: gating.GateSettings | None = None,
    keep: jax.Array | None = None,
    kinds: tuple[str, ...] | None = None,
) -> jax.Array:
    return gating.log_gates(
        gating.potentials(weights, gaze),
        params.gating_kind,
        gate_settings(params) if settings is None else settings,
        keep,
        kinds,
    )


def policy(
    params: AgentParams,
    state: AgentState,
    observation: Observation,
    actor_keep: jax.Array | None = None,
    critic_keep: jax.Array | None = None,
    gate_kinds: tuple[str, ...] | None = None,
) -> Policy:
    """Noise-free action, gates and value (eqs. 1-3), for tests after training.

    ``actor_keep`` / ``critic_keep`` [E] bool knock experts out: a removed expert's gate is
    forced to 0 and the others are renormalised to sum to 1 (``None``: every expert).
    ``gate_kinds``: the gating kinds the program can run (``AgentConfig.gating_kinds``;
    ``None``: every registered kind)."""
    # noise-free gates at the end of the schedule (docs/model.md section 3a); a sparse
    # kind's knock-out selects among the survivors
    log_actor_gates = _log_gates(
        params, state.actor_gate_weights, observation.gaze, keep=actor_keep, kinds=gate_kinds
    )
    log_critic_gates = _log_gates(
        params, state.critic_gate_weights, observation.gaze, keep=critic_keep, kinds=gate_kinds
    )
    actor_gates, critic_gates = jnp.exp(log_actor_gates), jnp.exp(log_critic_gates)
    # only programs with other kinds than rank and softmax need the all-zero fallback (and
    # the default program stays the one it was)
    sparse = gate_kinds is None or bool(set(gate_kinds) - set(names.RANK_AND_SOFTMAX))
    if actor_keep is not None:
        actor_gates = gating.knocked_out(log_actor_gates, actor_keep, sparse)
    if critic_keep is not None:
        critic_gates = gating.knocked_out(log_critic_gates, critic_keep, sparse)
    action = experts.global_action(
        actor_gates, experts.actor_outputs(state.actor_weights, observation.arm)
    )
    value = experts.global_value(
        critic_gates, experts.critic_values(state.critic_weights, observation.arm)
    )
    return Policy(action, actor_gates, critic_gates, value)


def step(
    params: AgentParams,
    state: AgentState,
    observation: Observation,
    reward: jax.Array,
    trial_ended: jax.Array,
    posture: jax.Array,
    uniform_draw: jax.Array,
    ability: jax.Array,
    progress: jax.Array | float = 1.0,
    gate_noise: jax.Array | None = None,
    gate_kinds: tuple[str, ...] | None = None,
) -> tuple[AgentState, jax.Array, StepInfo]:
    """One control step (docs/model.md section 5). Returns the new state, the executed action
    ``a^n`` [2] in [0, 1] and a :class:`StepInfo`.

    Args:
      observation: codes of the current posture; after a trial ended, of the next trial's
        first posture.
      reward: [] reward of the transition into this step.
      trial_ended: [] bool, the transition into this step ended the trial (touch or
        time-out); this step then learns with the end-of-trial TD error and starts a trial.
      posture: [2] current joint angles normalised to [0, 1] over the joint ranges.
      uniform_draw: [2] ``N^rand_t`` in [-1, 1]^2 (eq. 14).
      ability: [] ``A`` at this step.
      progress: [] training progress in [0, 1] (the annealed temperature's clock).
      gate_noise: [2, E] standard-uniform draws of the stochastic gates (actor, critic);
        ``None``: noise-free gates.
      gate_kinds: (static) the gating kinds the program can run
        (``AgentConfig.gating_kinds``); ``None``: every registered kind.
    """
    actor_gate_settings = gate_settings(
        params, progress, None if gate_noise is None else gate_noise[0]
    )
    critic_gate_settings = gate_settings(
        params, progress, None if gate_noise is None else gate_noise[1]
    )
    decay = params.gamma * params.lam
    learn = state.has_previous
    start = trial_ended | ~state.has_previous

    # 2. Critic forward on x_t with the weights as they stood; TD errors (eqs. 3-5).
    log_critic_gates = _log_gates(
        params, state.critic_gate_weights, observation.gaze, critic_gate_settings, kinds=gate_kinds
    )
    expert_values = experts.critic_values(state.critic_weights, observation.arm)
    value = experts.global_value(jnp.exp(log_critic_gates), expert_values)
    td = learning.td_error(reward, value, state.previous_value, params.gamma, trial_ended)
    expert_td = learning.td_error(
        reward, expert_values, state.previous_expert_values, params.gamma, trial_ended
    )
    td = jnp.where(learn, td, 0.0)
    expert_td = jnp.where(learn, expert_td, 0.0)

    # 3. Experts learn from the traces of t-1 (eqs. 11, 13).
    actor_weights = learning.actor_expert_update(
        state.actor_weights, params.eta_actor_expert, td, state.actor_traces
    )
    critic_weights = learning.critic_expert_update(
        state.critic_weights, params.eta_critic_expert, expert_td, state.critic_traces
    )

    # 4. Gates learn from the previous input (eqs. 10, 12); h^C(t) judges g^C(t-1).
    critic_resp_learned = learning.critic_responsibility(state.previous_log_critic_gates, expert_td)
    previous_critic_gates = jnp.exp(state.previous_log_critic_gates)
    gate_rate = jnp.where(learn, 1.0, 0.0)
    mix = params.actor_gate_critic_mix
    actor_gate_weights = learning.gate_update(
        state.actor_gate_weights,
        gate_rate * params.eta_actor_gate,
        (1.0 - mix) * state.previous_actor_responsibility + mix * critic_resp_learned,
        state.previous_actor_gates,
        state.previous_gaze,
    )
    critic_gate_weights = learning.gate_update(
        state.critic_gate_weights,
        gate_rate * params.eta_critic_gate,
        # ordered after the gate forward that read the old weights, so that the update
        # may overwrite them in place (else XLA copies the [E, G] weights every step)
        materialised(critic_resp_learned, after=log_critic_gates),
        previous_critic_gates,
        state.previous_gaze,
    )

    # A new trial: its first step has no TD error, so h^C is the prior g^C, and its value
    # is computed with the weights updated by the ended trial's last step.
    new_log_critic_gates = _log_gates(
        params, critic_gate_weights, observation.gaze, critic_gate_settings, kinds=gate_kinds
    )
    new_expert_values = experts.critic_values(critic_weights, observation.arm)
    new_value = experts.global_value(jnp.exp(new_log_critic_gates), new_expert_values)
    log_critic_gates = jnp.where(start, new_log_critic_gates, log_critic_gates)
    expert_values = jnp.where(start, new_expert_values, expert_values)
    value = jnp.where(start, new_value, value)
    critic_gates = jnp.exp(log_critic_gates)
    critic_resp = jnp.where(start, critic_gates, critic_resp_learned)
    actor_traces = jnp.where(start, 0.0, state.actor_traces)
    critic_traces = jnp.where(start, 0.0, state.critic_traces)
    noise_buffer = jnp.where(start, 0.0, state.noise_buffer)

    # 5. Actor forward on x_t, exploration noise (eq. 14), h^A(t) (eqs. 6-7).
    log_actor_gates = _log_gates(
        params, actor_gate_weights, observation.gaze, actor_gate_settings, kinds=gate_kinds
    )
    actor_gates = jnp.exp(log_actor_gates)
    expert_actions = experts.actor_outputs(actor_weights, observation.arm)
    action = experts.global_action(actor_gates, expert_actions)
    noise_buffer = noise.filter_noise(noise_buffer, uniform_draw, params.noise_sigma)
    executed = noise.noisy_action(
        action,
        posture,
        noise.bounded_noise(
            noise_buffer, params.noise_max, params.noise_reading, params.noise_sigma
        ),
        ability,
    )
    actor_resp = learning.actor_responsibility(
        log_actor_gates, executed, expert_actions, params.actor_distance_scale
    )

    # 6. Replacing eligibility traces.
    actor_traces = learning.actor_traces_update(
        actor_traces, decay, actor_resp, executed, expert_actions, observation.arm
    )
    critic_traces = learning.critic_traces_update(
        critic_traces,
        decay,
        # ordered after the critic weight update read the old traces (through the values
        # of the updated weights), so that the new traces may overwrite them in place
        # (else XLA copies the [E, N] traces every step)
        materialised(critic_resp, after=new_expert_values),
        observation.arm,
    )

    new_state = AgentState(
        actor_weights=actor_weights,
        critic_weights=critic_weights,
        actor_gate_weights=actor_gate_weights,
        critic_gate_weights=critic_gate_weights,
        actor_traces=actor_traces,
        critic_traces=critic_traces,
        noise_buffer=noise_buffer,
        previous_gaze=observation.gaze,
        previous_actor_gates=actor_gates,
        previous_actor_responsibility=actor_resp,
        previous_log_critic_gates=log_critic_gates,
        previous_value=value,
        previous_expert_values=expert_values,
        has_previous=jnp.ones((), bool),
    )
    info = StepInfo(
        td=td,
        expert_td=expert_td,
        learned=learn,
        actor_gates=actor_gates,
        critic_gates=critic_gates,
        actor_responsibility=actor_resp,
        critic_responsibility=critic_resp,
        action=action,
        executed_action=executed,
        value=value,
    )
    return new_state, executed, info
