"""Population codes (docs/model.md section 2)."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach.world.env import WorldParams
from mjx_reach.world.perception import (
    ARM_UNITS,
    GAZE_UNITS,
    MAP_SIDE,
    PerceptionConfig,
    PerceptionParams,
    displacement_gains,
    gaussian_map,
    observe,
)

RANGES = ((-1.0, 1.0), (0.0, 4.0))  # 0.1 and 0.2 per grid spacing


def test_peak_one_at_the_encoded_value_and_exp_minus_half_one_unit_away():
    # value exactly on unit (row 5, column 12)
    value = jnp.array([-1.0 + 5 * 0.1, 12 * 0.2])
    code = np.asarray(gaussian_map(value, RANGES)).reshape(MAP_SIDE, MAP_SIDE)
    assert code.shape == (21, 21)
    assert np.unravel_index(code.argmax(), code.shape) == (5, 12)
    assert code[5, 12] == 1.0
    for r, c in ((4, 12), (6, 12), (5, 11), (5, 13)):
        assert np.isclose(code[r, c], np.exp(-0.5), rtol=1e-6)
    assert np.isclose(code[6, 13], np.exp(-1.0), rtol=1e-6)  # diagonal: d^2 = 2
    assert np.isclose(code[5, 15], np.exp(-4.5), rtol=1e-5)  # three units: d^2 = 9


def test_outer_product_equals_the_441_exponentials():
    value = jnp.array([0.137, 2.91])
    code = np.asarray(gaussian_map(value, RANGES))
    rows, cols = np.meshgrid(np.arange(21), np.arange(21), indexing="ij")
    u = (0.137 + 1.0) / 2.0 * 20
    v = 2.91 / 4.0 * 20
    direct = np.exp(-0.5 * ((rows - u) ** 2 + (cols - v) ** 2)).ravel()
    assert np.allclose(code, direct, atol=1e-6)


def test_displacement_gains_peak_at_their_preferred_vectors():
    params = PerceptionParams(displacement_scale=0.4, displacement_width=0.2)
    east = np.asarray(displacement_gains(jnp.array([0.4, 0.0]), params))
    assert east.argmax() == 0 and east[0] == 1.0
    # one sigma_d away from the zero vector: exp(-1/2)
    zero = np.asarray(displacement_gains(jnp.array([0.0, 0.2]), params))
    assert np.isclose(zero[4], np.exp(-0.5)) and np.isclose(zero[1], np.exp(-0.5))
    south = np.asarray(displacement_gains(jnp.array([0.0, -0.4]), params))
    assert south.argmax() == 3


def test_observation_shapes_and_no_nan(world):
    config = PerceptionConfig.for_world(world)
    keys = jax.random.split(jax.random.key(0), 256)
    conditions = jnp.arange(256, dtype=jnp.int32) % 3
    states = jax.jit(jax.vmap(world.reset, in_axes=(None, 0, 0)))(WorldParams(), keys, conditions)
    obs = jax.vmap(observe, in_axes=(None, None, 0, 0, 0, 0))(
        config, PerceptionParams(), states.qpos, states.hand_pos, states.handle_pos, states.gaze
    )
    assert obs.arm.shape == (256, ARM_UNITS) == (256, 2205)
    assert obs.gaze.shape == (256, GAZE_UNITS) == (256, 441)
    assert np.all(np.isfinite(np.asarray(obs.arm))) and np.all(np.isfinite(np.asarray(obs.gaze)))
    assert np.all(np.asarray(obs.arm) >= 0) and np.asarray(obs.arm).max() <= 1.0
    # the posture code of the 5 copies is the same map, scaled
    copies = np.asarray(obs.arm[0]).reshape(5, 441)
    visible = copies[4] > 1e-3
    ratios = copies[:, visible] / copies[4, visible]
    assert visible.sum() >= 4
    assert np.allclose(ratios, ratios[:, :1], rtol=1e-4)


def test_three_handles_lie_several_grid_units_apart_on_the_eye_map(world):
    config = PerceptionConfig.for_world(world)
    peaks = []
    for pan, tilt in world.handle_gaze:
        (lo0, hi0), (lo1, hi1) = config.gaze_range
        peaks.append(np.array([(pan - lo0) / (hi0 - lo0) * 20, (tilt - lo1) / (hi1 - lo1) * 20]))
        code = np.asarray(gaussian_map(jnp.array([pan, tilt]), config.gaze_range))
        assert 0.6 < code.max() <= 1.0  # the peak is inside the map
    peaks = np.array(peaks)
    assert np.all((peaks > 1) & (peaks < 19))
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.linalg.norm(peaks[i] - peaks[j]) >= 3.0, (i, j, peaks)
