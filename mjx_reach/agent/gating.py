"""Gating networks of the actor and the critic (paper eq. 1; docs/model.md section 3).

A gating network maps the eye-posture code ``x^G`` [G] to one gate per expert [E]:
potentials ``p_e = sum_i w_ei x^G_i``, then either the paper's rank-based competition or,
as an ablation, a softmax (Jacobs et al. 1991). The kind is a traced integer so that one
compiled batch can hold replicates of both kinds. Gates are computed in log space, which
the posterior responsibilities (eqs. 7, 9) need anyway.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_reach.core import names

GATING_KINDS = {name: code for code, name in enumerate(names.GATING_KINDS)}
"""Gating kinds by name and traced code, in the order of
:data:`mjx_reach.core.names.GATING_KINDS`."""
RANK = GATING_KINDS[names.RANK]
"""Gating kind: rank-based competition, eq. 1 (the paper's)."""
SOFTMAX = GATING_KINDS[names.SOFTMAX]
"""Gating kind: softmax of the potentials (ablation)."""


def potentials(gate_weights: jax.Array, gaze_code: jax.Array) -> jax.Array:
    """[E] gate potentials ``p = W x^G`` of weights [E, G] and input [G]."""
    return gate_weights @ gaze_code


def ranks(potential: jax.Array) -> jax.Array:
    """[E] rank of each potential in decreasing order (0 = largest); ties go to the lower
    expert index. An E x E comparison instead of a sort: exact and cheap for small E."""
    e = potential.shape[-1]
    index = jnp.arange(e)
    beats = (potential[None, :] > potential[:, None]) | (
        (potential[None, :] == potential[:, None]) & (index[None, :] < index[:, None])
    )
    return jnp.sum(beats, axis=-1)


def rank_log_gates(potential: jax.Array, rank_base: jax.Array | float) -> jax.Array:
    """[E] log of eq. 1: ``g_e = b^(-k_e) / sum_e' b^(-k_e')`` with ranks ``k``."""
    score = -ranks(potential).astype(potential.dtype) * jnp.log(rank_base)
    return score - jax.nn.logsumexp(score)


def softmax_log_gates(potential: jax.Array, temperature: jax.Array | float) -> jax.Array:
    """[E] log softmax of ``potential / tau``."""
    return jax.nn.log_softmax(potential / temperature)


def log_gates(
    potential: jax.Array,
    kind: jax.Array | int,
    rank_base: jax.Array | float,
    temperature: jax.Array | float,
) -> jax.Array:
    """[E] log gates of the selected ``kind`` (RANK or SOFTMAX, may be traced)."""
    return jnp.where(
        jnp.asarray(kind) == SOFTMAX,
        softmax_log_gates(potential, temperature),
        rank_log_gates(potential, rank_base),
    )


def knocked_out(log_gate: jax.Array, keep: jax.Array) -> jax.Array:
    """[E] gates, from log gates [E], with the experts where ``keep`` [E] is False
    removed: their gates set to 0 and the rest renormalised, ``g_e keep_e / sum_e' g_e'
    keep_e'`` (ranks are not recomputed: the survivors keep their shares). In log space,
    because saturated softmax gates of the survivors may all be 0.0 in float32 while their
    ratios are not. At least one expert must be kept (``mjx_reach.training.train.Knockout`` checks
    that on the host)."""
    kept = jnp.where(keep, log_gate, -jnp.inf)
    return jnp.exp(kept - jax.nn.logsumexp(kept))


def posterior(log_gate: jax.Array, log_likelihood: jax.Array) -> jax.Array:
    """[E] posterior responsibilities ``h_e = c_e g_e / sum_e' c_e' g_e'`` (eqs. 7, 9),
    as ``softmax(log g + log c)``: the plain ratio is 0/0 once every ``c`` underflows."""
    return jax.nn.softmax(log_gate + log_likelihood)
