"""Closed-form small Cholesky (mjx_reach.world.linalg): the same numbers as jax.scipy's LAPACK
path, swapped in only while MJX is traced, and the same arm physics."""

import re

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import mujoco
import numpy as np
import pytest

from mjx_reach.baselines.twin import NativeWorld
from mjx_reach.world import linalg
from mjx_reach.world.env import World, WorldConfig, WorldParams


def _spd(rng, shape, n):
    a = rng.normal(size=(*shape, n, n))
    return (a @ np.swapaxes(a, -1, -2) + n * np.eye(n)).astype(np.float32)


def test_hand_worked_two_by_two():
    # [[4, 2], [2, 5]] = L L^T with L = [[2, 0], [1, 2]]; b = (8, 12) = A (1, 2)
    a = jnp.array([[4.0, 2.0], [2.0, 5.0]])
    np.testing.assert_array_equal(linalg.cholesky_lower(a), [[2.0, 0.0], [1.0, 2.0]])
    upper, lower = linalg.cho_factor(a)
    assert not lower
    np.testing.assert_array_equal(upper, [[2.0, 1.0], [0.0, 2.0]])
    np.testing.assert_allclose(linalg.cho_solve((upper, False), jnp.array([8.0, 12.0])), [1.0, 2.0])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("lower", [False, True])
def test_closed_forms_equal_jax_scipy(n, lower):
    rng = np.random.default_rng(n)
    a = jnp.asarray(_spd(rng, (7,), n))
    vector_rhs = jnp.asarray(rng.normal(size=(7, n)), jnp.float32)
    matrix_rhs = jnp.asarray(rng.normal(size=(7, n, 3)), jnp.float32)
    ours = linalg.cho_factor(a, lower=lower)
    theirs = jsl.cho_factor(a, lower=lower)
    tri = jnp.tril if lower else jnp.triu  # jax.scipy leaves the other half unspecified
    np.testing.assert_allclose(ours[0], tri(theirs[0]), rtol=2e-6, atol=1e-6)
    assert ours[1] == lower
    assert not np.any(np.asarray(tri(ours[0]) != ours[0]))  # zeros in the other half
    for rhs in (vector_rhs[..., None], matrix_rhs):
        got = jax.vmap(linalg.cho_solve, in_axes=((0, None), 0))(ours, rhs)
        want = jax.vmap(jsl.cho_solve, in_axes=((0, None), 0))(theirs, rhs)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    got = jax.vmap(linalg.cho_solve, in_axes=((0, None), 0))(ours, vector_rhs)
    np.testing.assert_allclose(jnp.einsum("bij,bj->bi", a, got), vector_rhs, rtol=1e-4, atol=1e-4)


def test_not_positive_definite_gives_nan_and_large_systems_pass_through():
    assert np.isnan(linalg.cholesky_lower(jnp.array([[1.0, 2.0], [2.0, 1.0]]))).any()
    a = jnp.asarray(_spd(np.random.default_rng(0), (), 6))
    np.testing.assert_array_equal(linalg.cho_factor(a)[0], jsl.cho_factor(a)[0])


def test_swap_lasts_only_for_the_block_even_on_error():
    original = (jsl.cho_factor, jsl.cho_solve)
    with linalg.closed_form_cholesky():
        assert jsl.cho_factor is linalg.cho_factor and jsl.cho_solve is linalg.cho_solve
    assert (jsl.cho_factor, jsl.cho_solve) == original
    with pytest.raises(RuntimeError), linalg.closed_form_cholesky():
        raise RuntimeError("boom")
    assert (jsl.cho_factor, jsl.cho_solve) == original
    with linalg.closed_form_cholesky():
        with linalg.closed_form_cholesky():  # nested: no deadlock, the outer swap survives
            pass
        assert jsl.cho_factor is linalg.cho_factor
    assert (jsl.cho_factor, jsl.cho_solve) == original


def _limit_heavy_rollouts(world: World, steps: int = 120, batch: int = 24):
    """Equilibrium points held for 10 periods each, often clipped to the range edges, so
    the joint-limit constraints and the solver's Newton iterations really run."""
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(-0.3, 1.3, (steps // 10, batch, 2)), 10, axis=0)
    eps = world.joint_low + np.clip(u, 0, 1) * (world.joint_high - world.joint_low)
    keys = jax.random.split(jax.random.key(0), batch)
    start = jax.vmap(world.reset, in_axes=(None, 0, 0))(WorldParams(), keys, jnp.arange(batch) % 3)

    def body(state, ep):
        # a time-out only flags the step (the trainer resets, not the world): never a reset here
        state, *_ = jax.vmap(world.step, in_axes=(None, 0, 0))(WorldParams(), state, ep)
        return state, (state.qpos, state.qvel)

    qpos, qvel = jax.jit(lambda s, e: jax.lax.scan(body, s, e)[1])(
        start, jnp.asarray(eps, jnp.float32)
    )
    return np.asarray(start.qpos, np.float64), eps, np.asarray(qpos), np.asarray(qvel)


@pytest.mark.integration  # two worlds compiled and native MuJoCo converged: 45-55 s cold
def test_world_is_the_same_physics_as_with_lapack_and_as_converged_mujoco(world):
    q0, eps, q_closed, v_closed = _limit_heavy_rollouts(world)
    _, _, q_lapack, v_lapack = _limit_heavy_rollouts(World(WorldConfig(closed_form_linalg=False)))
    assert np.abs(q_closed - q_lapack).max() < 2e-6  # float32 rounding, over 120 periods
    assert np.abs(v_closed - v_lapack).max() < 2e-5
    # float64 MuJoCo with the solver run to convergence: both MJX paths are as close to it
    native = NativeWorld(geometry=world)
    native.model.opt.iterations, native.model.opt.tolerance = 100, 1e-12
    exact = np.zeros_like(q_closed, np.float64)
    limited = 0
    for b in range(q0.shape[0]):
        native.reset_to(q0[b], b % 3)
        for t in range(eps.shape[0]):
            native.data.ctrl[:] = eps[t, b]
            for _ in range(world.config.substeps):  # substep by substep, to count the limits
                mujoco.mj_step(native.model, native.data)
                limited += native.data.nefc > 0
            exact[t, b] = native.data.qpos
    assert limited > 100  # the limits were hit
    error_closed, error_lapack = np.abs(q_closed - exact).max(), np.abs(q_lapack - exact).max()
    assert error_closed < 5e-4 and error_closed < 1.5 * error_lapack + 1e-5


def test_compiled_world_step_has_no_lapack_calls(world):
    state = world.reset_to(WorldParams(), jnp.array([0.5, 1.0]), 0)
    ep = jnp.array([1.0, 0.5])

    def lapack_calls(w) -> list[str]:
        hlo = jax.jit(w.step).lower(WorldParams(), state, ep).compile().as_text()
        return re.findall(r'custom_call_target="(lapack_\w+)"', hlo)

    with_lapack = lapack_calls(World(WorldConfig(closed_form_linalg=False)))
    assert any("potrf" in c for c in with_lapack) and any("trsm" in c for c in with_lapack)
    assert lapack_calls(world) == []
