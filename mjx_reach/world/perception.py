"""Population-coded inputs (docs/model.md section 2; paper section 3.1).

Every map is a 21 x 21 grid of units with Gaussian tuning ``exp(-d^2 / 2)``, ``d`` the
distance in grid spacings between a unit's preferred value and the encoded value. A 2-D
Gaussian over a grid is separable, so each 441-unit code is the outer product of two
21-unit codes (42 exponentials instead of 441).

- eye-posture map ``x^G`` [441]: pan and tilt of the eye fixating the handle; input of the
  two gating networks.
- arm-posture map ``x`` [5 * 441 = 2205]: shoulder and elbow angles over the joint ranges,
  copied five times, copy k scaled by ``m_k = exp(-|d - u_k|^2 / (2 sigma_d^2))`` with ``d``
  the hand-to-target vector and ``u_k`` = (D,0), (0,D), (-D,0), (0,-D), (0,0); input of
  every expert.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach.core.fusion import materialised
from mjx_reach.core.parameters import Range
from mjx_reach.world.geometry import gaze_window

MAP_SIDE = 21
MAP_UNITS = MAP_SIDE * MAP_SIDE
N_DISPLACEMENT = 5
ARM_UNITS = N_DISPLACEMENT * MAP_UNITS
GAZE_UNITS = MAP_UNITS


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Static map ranges: joint ranges [2, 2] and gaze (pan, tilt) ranges [2, 2] as
    ``((low_0, high_0), (low_1, high_1))``."""

    joint_range: tuple[tuple[float, float], tuple[float, float]]
    gaze_range: tuple[tuple[float, float], tuple[float, float]]

    @classmethod
    def for_world(cls, world, gaze_margin: float = 0.25) -> PerceptionConfig:
        """Map ranges for a :class:`mjx_reach.world.env.World`: the joint ranges, and a square
        gaze window around the three handle directions, padded by ``gaze_margin`` of its
        span on each side so that the handles are well inside the map and several grid
        units apart."""
        low, high = gaze_window(np.asarray(world.handle_gaze)[:3], gaze_margin)
        gaze_range = tuple((float(lo), float(hi)) for lo, hi in zip(low, high, strict=True))
        joint_range = tuple(
            (float(lo), float(hi)) for lo, hi in zip(world.joint_low, world.joint_high, strict=True)
        )
        return cls(joint_range=joint_range, gaze_range=gaze_range)


class PerceptionParams(NamedTuple):
    """Numeric parameters of the displacement code (traced; docs/model.md section 2)."""

    displacement_scale: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 0.5
    """D (m): the preferred displacements u_k are D east, north, west, south and zero.
    Default: the largest hand-to-handle distance of the packaged world (0.487 m), rounded."""
    displacement_width: Annotated[jax.Array | float, Range(0.0, low_open=True)] = 0.25
    """sigma_d (m), default D / 2."""


class Observation(NamedTuple):
    """Inputs of the model for one replicate.

    Attributes:
      arm: [2205] arm-posture map ``x`` (5 displacement-scaled copies of 441 units).
      gaze: [441] eye-posture map ``x^G``.
    """

    arm: jax.Array
    gaze: jax.Array


def grid_coordinate(value: jax.Array, low: float, high: float) -> jax.Array:
    """Position of ``value`` on a 21-unit axis spanning [low, high], in grid spacings."""
    return (value - low) / (high - low) * (MAP_SIDE - 1)


def gaussian_code_1d(coordinate: jax.Array) -> jax.Array:
    """[..., 21] activations ``exp(-(i - coordinate)^2 / 2)`` of a 21-unit axis."""
    units = jnp.arange(MAP_SIDE, dtype=jnp.float32)
    return jnp.exp(-0.5 * (units - coordinate[..., None]) ** 2)


def gaussian_map(values: jax.Array, ranges) -> jax.Array:
    """[441] 21 x 21 code of the 2-vector ``values`` over ``ranges`` (row = first value)."""
    (lo0, hi0), (lo1, hi1) = ranges
    row = gaussian_code_1d(grid_coordinate(values[0], lo0, hi0))
    col = gaussian_code_1d(grid_coordinate(values[1], lo1, hi1))
    return jnp.outer(row, col).reshape(MAP_UNITS)


def displacement_preferences(displacement_scale: jax.Array | float) -> jax.Array:
    """[5, 2] preferred hand-to-target vectors u_k: east, north, west, south, zero."""
    unit = jnp.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 0.0]], jnp.float32)
    return unit * displacement_scale


def displacement_gains(displacement: jax.Array, params: PerceptionParams) -> jax.Array:
    """[5] gains ``m_k = exp(-|d - u_k|^2 / (2 sigma_d^2))`` of the hand-to-target vector
    ``displacement`` [2]."""
    u = displacement_preferences(params.displacement_scale)
    sq = jnp.sum((displacement[None, :] - u) ** 2, axis=-1)
    return jnp.exp(-sq / (2.0 * params.displacement_width**2))


def gaze_map(gaze: jax.Array, low: jax.Array, scale: jax.Array) -> jax.Array:
    """[441] eye-posture code of ``gaze`` [2] over a traced window: ``low`` [2] and
    ``scale`` [2] = 20 / span, grid spacings per radian (``geometry.Layout``). Written as
    a product with the scale so that it equals :func:`gaussian_map` of the static window
    bit for bit (XLA folds the static form's division into this product)."""
    row = gaussian_code_1d((gaze[0] - low[0]) * scale[0])
    col = gaussian_code_1d((gaze[1] - low[1]) * scale[1])
    return jnp.outer(row, col).reshape(MAP_UNITS)


def observe(
    config: PerceptionConfig,
    params: PerceptionParams,
    qpos: jax.Array,
    hand_pos: jax.Array,
    target_pos: jax.Array,
    gaze: jax.Array,
    gaze_low: jax.Array | None = None,
    gaze_scale: jax.Array | None = None,
) -> Observation:
    """Population codes of one replicate: posture ``qpos`` [2], hand and target positions
    [2] on the plane, gaze angles [2]; the eye map over ``config.gaze_range``, or over the
    traced window ``gaze_low``, ``gaze_scale`` [2] of a geometry's layout."""
    posture = gaussian_map(qpos, config.joint_range)
    gains = displacement_gains(target_pos - hand_pos, params)
    # One buffer per replicate: every expert pass would otherwise recompute the code.
    arm = materialised((gains[:, None] * posture[None, :]).reshape(ARM_UNITS))
    if gaze_low is None:
        eye = gaussian_map(gaze, config.gaze_range)
    else:
        eye = gaze_map(gaze, gaze_low, gaze_scale)
    return Observation(arm=arm, gaze=eye)
