"""``fusion.materialised`` changes no value, special values included, under jit and vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reach.core.fusion import materialised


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


def test_materialised_after_a_witness_is_bitwise_the_identity():
    # Denormals left out: XLA:CPU flushes them to zero in every multiply and divide (a
    # division by a runtime 1 flushes them as the model's next multiply would anyway).
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.2e-38, -3.4e38, 0.1], np.float32)
    witnesses = [np.array([1.0, 2.0], np.float32), np.array([np.nan, 1.0], np.float32)]
    for witness in witnesses:
        out = np.asarray(jax.jit(materialised)(jnp.asarray(special), after=jnp.asarray(witness)))
        assert np.array_equal(out.view(np.uint32), special.view(np.uint32))


@pytest.mark.integration  # a training program of its own (3 experts), 35-40 s cold
def test_the_training_loop_updates_the_large_buffers_in_place():
    """No step of the compiled training window copies a weight or trace array: the
    critic traces and critic gate weights used to be copied whole every step, because
    nothing ordered their in-place update after the other reader of the old values
    (``materialised(..., after=...)`` in ``agent.model.step`` orders it)."""
    import re

    from mjx_reach import agent as agent_lib
    from mjx_reach.training.train import Params, TrainConfig, Trainer, experiment_mask
    from mjx_reach.world.perception import ARM_UNITS, GAZE_UNITS

    trainer = Trainer(
        TrainConfig(agent=agent_lib.AgentConfig(n_experts=3), train_seconds=1.0, window_steps=2)
    )
    keys = jax.random.split(jax.random.key(0), 2)
    experiment = experiment_mask(["left", "right"])
    carry = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))(keys, Params(), experiment)
    window = jax.jit(jax.vmap(trainer.run_window, in_axes=(0, None, None)), donate_argnums=0)
    text = window.lower(carry, Params(), experiment).compile().as_text()
    big = (f"2,3,{ARM_UNITS}", f"2,3,2,{ARM_UNITS}", f"2,3,{GAZE_UNITS}")
    copies = re.findall(r"= f32\[([\d,]+)\]\{[\d,]*\} copy\(", text)
    assert text.count(f"f32[2,3,{ARM_UNITS}]") > 0  # the shapes are spelled as expected
    assert not [shape for shape in copies if shape in big], copies
