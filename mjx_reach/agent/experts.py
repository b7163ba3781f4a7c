"""Actor and critic experts and their mixture (paper eqs. 2-3; docs/model.md section 3).

Every expert is a single layer over the arm-posture code ``x`` [N]: actor experts output
two sigmoid units (shoulder, elbow) in (0, 1), critic experts one linear value.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def actor_outputs(actor_weights: jax.Array, arm_code: jax.Array) -> jax.Array:
    """[E, 2] expert actions ``a_ej = sigmoid(sum_i w_eji x_i)`` of weights [E, 2, N]."""
    return jax.nn.sigmoid(actor_weights @ arm_code)


def critic_values(critic_weights: jax.Array, arm_code: jax.Array) -> jax.Array:
    """[E] expert values ``v_e = sum_i w_ei x_i`` of weights [E, N]."""
    return critic_weights @ arm_code


def global_action(actor_gates: jax.Array, expert_actions: jax.Array) -> jax.Array:
    """[2] eq. 2: ``a_j = sum_e g^A_e a_ej`` of gates [E] and expert actions [E, 2]."""
    return actor_gates @ expert_actions


def global_value(critic_gates: jax.Array, expert_values: jax.Array) -> jax.Array:
    """[] eq. 3: ``v = sum_e g^C_e v_e``."""
    return jnp.dot(critic_gates, expert_values)
