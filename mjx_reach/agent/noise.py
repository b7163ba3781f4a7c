"""Exploration noise and the actor's ability (paper eq. 14; docs/model.md section 6).

Actions live in "neural units": a joint's range maps onto the 21-unit grid, so one unit is
1/20 of the range and an actor output ``a`` in (0, 1) spans 20 units. The noise is a
low-pass filtered uniform draw, normalised to the unit disc by one of three readings of
eq. 14 (``NOISE_READINGS``; docs/model.md section 6) and scaled by ``N^max`` units; the
executed equilibrium point blends the actor's displacement from the current posture with
the noise, weighted by the ability ``A``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from mjx_reach.core import names

UNITS_PER_RANGE = 20.0
"""A joint range spans 20 grid spacings of the 21-unit posture map."""


def filter_noise(
    noise_buffer: jax.Array, uniform_draw: jax.Array, noise_sigma: jax.Array | float
) -> jax.Array:
    """[2] ``N^b_t = (1 - sigma) N^b_{t-1} + sigma N^rand_t``, ``N^rand`` in [-1, 1]^2."""
    return (1.0 - noise_sigma) * noise_buffer + noise_sigma * uniform_draw


NOISE_READINGS = {name: code for code, name in enumerate(names.NOISE_READINGS)}
"""The readings of eq. 14's normalisation, by name (a traced integer in ``AgentParams``), in
the order of :data:`mjx_reach.core.names.NOISE_READINGS`."""
LITERAL = NOISE_READINGS["literal"]
"""Noise reading: ``N^o`` = ``N^b`` clipped to the unit disc (the first reading; the clip
never fires, since ``|N^b|`` stays near its rms length 0.131)."""
CALIBRATED = NOISE_READINGS["calibrated"]
"""Noise reading: ``N^b / rho`` clipped to the unit disc, ``rho`` the buffer's stationary rms
length (docs/model.md section 6; the default)."""
UNIT = NOISE_READINGS["unit"]
"""Noise reading: ``N^o = N^b / |N^b|`` always (constant intensity ``N^max``)."""


def stationary_rms_length(noise_sigma: jax.Array | float) -> jax.Array:
    """``rho = sqrt(2 sigma / (3 (2 - sigma)))``: the rms length of ``N^b`` once the filter
    has forgotten its start (each component has variance ``sigma^2 (1/3) / (1 - (1 -
    sigma)^2)``; two components). 0.1307 for sigma = 0.05."""
    return jnp.sqrt(2.0 * noise_sigma / (3.0 * (2.0 - noise_sigma)))


def bounded_noise(
    noise_buffer: jax.Array,
    noise_max: jax.Array | float,
    reading: jax.Array | int = CALIBRATED,
    noise_sigma: jax.Array | float = 0.05,
) -> jax.Array:
    """[2] ``N_t = N^max N^o_t`` in units, eq. 14's normalisation read as ``reading``.

    The readings differ only in the scale ``s`` of the buffer before the clip to the unit
    disc, ``N^o = s N^b`` if ``|s N^b| <= 1`` else ``N^b / |N^b|``: LITERAL ``s = 1``,
    CALIBRATED ``s = 1 / rho`` (:func:`stationary_rms_length`), UNIT ``s`` infinite (always
    on the unit circle; 0 for a zero buffer). ``reading`` may be traced, so readings share
    one compiled batch."""
    norm = jnp.sqrt(jnp.sum(noise_buffer**2))
    scale = jnp.where(reading == CALIBRATED, 1.0 / stationary_rms_length(noise_sigma), 1.0)
    scaled, scaled_norm = scale * noise_buffer, scale * norm
    clipped = jnp.where(scaled_norm > 1.0, scaled / jnp.maximum(scaled_norm, 1.0), scaled)
    on_circle = jnp.where(norm > 0.0, noise_buffer / jnp.where(norm > 0.0, norm, 1.0), 0.0)
    return noise_max * jnp.where(reading == UNIT, on_circle, clipped)


def noisy_action(
    action: jax.Array, posture: jax.Array, noise: jax.Array, ability: jax.Array | float
) -> jax.Array:
    """[2] executed action ``a^n`` in [0, 1] of eq. 14.

    ``action`` [2] is the actor's output, ``posture`` [2] the current joint angles on the
    same normalised scale (0 = low end of the range, 1 = high end), ``noise`` [2] in units.
    ``EP' = EP - J``; ``EP'n = A EP' + (1 - A) N``; ``EPn = EP'n + J``, clipped to the range.
    """
    displacement = UNITS_PER_RANGE * (action - posture)
    blended = ability * displacement + (1.0 - ability) * noise
    executed = jnp.clip(blended + UNITS_PER_RANGE * posture, 0.0, UNITS_PER_RANGE)
    return executed / UNITS_PER_RANGE


def ability_schedule(
    ability_start: jax.Array | float, ability_end: jax.Array | float
) -> optax.Schedule:
    """``A`` as a linear optax schedule over the training progress in [0, 1]:
    ``ability_start`` at the first control step, ``ability_end`` at the last (docs/model.md
    section 6: 0.1 to 0.9). Indexing by progress rather than by step keeps the run length
    out of the compiled program, so runs of any length share one compilation."""
    return optax.linear_schedule(ability_start, ability_end, transition_steps=1)


def training_progress(step: jax.Array, total_steps: jax.Array) -> jax.Array:
    """``step / (total_steps - 1)``: 0 at the first control step, 1 at the last."""
    return step.astype(jnp.float32) / jnp.maximum(total_steps - 1, 1).astype(jnp.float32)
