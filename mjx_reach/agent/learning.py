"""Learning signals and updates (paper eqs. 4-13; docs/model.md sections 4-5).

Pure functions of arrays, one per equation. Shapes: E experts, N arm-posture units, G
gaze units.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_reach.agent.gating import posterior
from mjx_reach.core.fusion import materialised


def td_error(
    reward: jax.Array,
    value: jax.Array,
    previous_value: jax.Array,
    gamma: jax.Array | float,
    trial_ended: jax.Array,
) -> jax.Array:
    """Eqs. 4 and 5: ``r - v(t-1)`` at the end of a trial, ``r + gamma v(t) - v(t-1)``
    during one. Works for the global value (scalars) and the expert values ([E]). The
    first step of a trial has no TD error: callers skip learning there."""
    bootstrap = jnp.where(trial_ended, 0.0, gamma * value)
    return reward + bootstrap - previous_value


def actor_log_likelihood(
    executed_action: jax.Array, expert_actions: jax.Array, distance_scale: jax.Array | float
) -> jax.Array:
    """[E] eq. 6 in log space: ``log c^A_e = -0.5 (k D_e)^2``, ``D_e = |a^n - a_e|`` in
    actor output units, ``k = actor_distance_scale`` (docs/model.md section 4)."""
    distance_sq = jnp.sum((executed_action[None, :] - expert_actions) ** 2, axis=-1)
    return -0.5 * distance_scale**2 * distance_sq


def critic_log_likelihood(expert_td: jax.Array) -> jax.Array:
    """[E] eq. 8 in log space: ``log c^C_e = -0.5 s_e^2``."""
    return -0.5 * expert_td**2


def actor_responsibility(
    log_actor_gates: jax.Array,
    executed_action: jax.Array,
    expert_actions: jax.Array,
    distance_scale: jax.Array | float,
) -> jax.Array:
    """[E] eq. 7: ``h^A`` of the executed action among the experts' actions."""
    return posterior(
        log_actor_gates, actor_log_likelihood(executed_action, expert_actions, distance_scale)
    )


def critic_responsibility(log_previous_critic_gates: jax.Array, expert_td: jax.Array) -> jax.Array:
    """[E] eq. 9: ``h^C(t)`` from the expert TD errors ``s_e(t)``, which judge the
    predictions made at t-1 with the gates ``g^C(t-1)``."""
    return posterior(log_previous_critic_gates, critic_log_likelihood(expert_td))


def gate_update(
    gate_weights: jax.Array,
    learning_rate: jax.Array | float,
    responsibility: jax.Array,
    gates: jax.Array,
    gaze_code: jax.Array,
) -> jax.Array:
    """[E, G] eqs. 10 and 12: ``w_ei += eta (h_e - g_e) x^G_i``."""
    return gate_weights + learning_rate * jnp.outer(responsibility - gates, gaze_code)


def actor_expert_update(
    actor_weights: jax.Array,
    learning_rate: jax.Array | float,
    td: jax.Array,
    actor_traces: jax.Array,
) -> jax.Array:
    """[E, 2, N] eq. 11: ``w^AE_eji += eta_AE s_t e^AE_eji(t-1)`` with the global TD error."""
    return actor_weights + materialised(learning_rate * td) * actor_traces


def critic_expert_update(
    critic_weights: jax.Array,
    learning_rate: jax.Array | float,
    expert_td: jax.Array,
    critic_traces: jax.Array,
) -> jax.Array:
    """[E, N] eq. 13: ``w^CE_ei += eta_CE s_e,t e^CE_ei(t-1)`` with each expert's TD error."""
    return critic_weights + materialised(learning_rate * expert_td)[:, None] * critic_traces


def actor_traces_update(
    actor_traces: jax.Array,
    decay: jax.Array | float,
    responsibility: jax.Array,
    executed_action: jax.Array,
    expert_actions: jax.Array,
    arm_code: jax.Array,
) -> jax.Array:
    """[E, 2, N] replacing eligibility traces of the actor experts (docs/model.md section 5.6).

    ``e_new = h^A_e (a^n_j - a_ej) a_ej (1 - a_ej) x_i`` and ``e_old = gamma lambda e``;
    the trace keeps whichever is larger in magnitude (``decay`` = gamma lambda)."""
    slope = responsibility[:, None] * (executed_action[None, :] - expert_actions)
    slope = materialised(slope * expert_actions * (1.0 - expert_actions))  # [E, 2]
    fresh = slope[:, :, None] * arm_code[None, None, :]
    decayed = decay * actor_traces
    return jnp.where(jnp.abs(decayed) < jnp.abs(fresh), fresh, decayed)


def critic_traces_update(
    critic_traces: jax.Array,
    decay: jax.Array | float,
    responsibility: jax.Array,
    arm_code: jax.Array,
) -> jax.Array:
    """[E, N] replacing critic traces ``max(gamma lambda e, h^C_e x_i)`` (both >= 0)."""
    fresh = materialised(responsibility)[:, None] * arm_code[None, :]
    return jnp.maximum(decay * critic_traces, fresh)
