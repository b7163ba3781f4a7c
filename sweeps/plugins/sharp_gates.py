"""An example gating plugin (docs/model.md section 3a): two gates of one's own, registered by
name, that a sweep file names under ``gating`` once it lists this file under ``plugins``.

Run it: ``mjx-reach sweep sweeps/plugin_example.toml --out results/plugin_example``.
"""

import jax
import jax.numpy as jnp

from mjx_reach.agent.gating import register_gate


@register_gate("sharp_softmax")
def sharp_softmax(potentials: jax.Array, ranks: jax.Array) -> jax.Array:
    """A softmax ten times colder than the ablation's (tau = 0.1)."""
    return jax.nn.softmax(potentials / 0.1)


@register_gate("top_two_equal")
def top_two_equal(potentials: jax.Array, ranks: jax.Array) -> jax.Array:
    """Half to each of the two largest potentials, nothing to the others (one expert alone
    gets everything)."""
    chosen = (ranks < 2).astype(potentials.dtype)
    return chosen / jnp.sum(chosen)
