"""``fusion.materialised`` changes no value, special values included, under jit and vmap."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach.fusion import materialised


def test_materialised_is_bitwise_the_identity():
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-45, -3.4e38, 0.1], np.float32)
    rng = np.random.default_rng(0)
    values = np.concatenate([special, rng.standard_normal(1000).astype(np.float32) * 1e3])
    out = np.asarray(jax.jit(materialised)(jnp.asarray(values)))
    assert out.dtype == np.float32
    assert np.array_equal(out.view(np.uint32), values.view(np.uint32))
    batched = np.asarray(jax.jit(jax.vmap(materialised))(jnp.asarray(values.reshape(-1, 8))))
    assert np.array_equal(batched.reshape(-1).view(np.uint32), values.view(np.uint32))


def test_materialised_keeps_a_division_in_the_compiled_program():
    # The point of the function: the compiler must not fold it away.
    def scaled(small, big):
        return materialised(small * 2.0 + 1.0)[:, None] * big

    text = jax.jit(scaled).lower(jnp.ones(4), jnp.ones((4, 100))).compile().as_text()
    assert "divide(" in text
