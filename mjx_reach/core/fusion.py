"""Keeping XLA:CPU from recomputing small per-replicate values inside large loops.

XLA fuses cheap elementwise producers into their consumers, duplicating them. When the
consumer is an elementwise loop over an agent's [E, 2, N] weights or traces and the
producer is a per-replicate [E, 2] factor (the TD error, the noisy action of eq. 14 with
its clipping and selects, ~40 ops) or the [N] population code (an outer product indexed
through reshapes), the producer chain is recomputed for every one of the E x 2 x 2205
elements. ``jax.lax.optimization_barrier`` does not stop this on CPU (the barrier is
expanded before fusion), but XLA never duplicates an *expensive* op (a division) into a
consumer that reuses its elements: dividing by a 1 the compiler cannot see is such an
op, and changes no value. Measured effect: ``docs/bench/README.md``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def materialised(small: jax.Array, after: jax.Array | None = None) -> jax.Array:
    """``small``, bitwise unchanged, computed once into a buffer of its own.

    ``small / one`` with ``one = 1 + (0 or -0)`` is exactly ``small`` for every value
    (NaN and infinities included; denormals are flushed to zero, as XLA:CPU flushes them
    in every multiply and divide of the model); ``x == x`` keeps the compiler from
    folding ``one`` to the constant 1 (it is false only for NaN, and then ``one`` is 1).

    ``after`` (a small array) makes ``one``, and so the result, depend on it: whatever
    consumes the result is then ordered after ``after`` was computed. XLA updates a
    loop-carried buffer in place only when every other reader of its old value is
    ordered before the writer; without such an order it copies the whole buffer first
    (see ``agent.model.step``: the critic traces and critic gate weights)."""
    witness = small if after is None else jnp.sum(after)
    one = 1.0 + jnp.where(witness == witness, 0.0, -0.0)
    return small / one
