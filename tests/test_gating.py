"""The gating kinds of docs/model.md section 3a against hand-worked numbers, what eq. 10 does
with gates that are exactly zero, and a user's gate registered from a plugin file."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reach import agent as agent_lib
from mjx_reach.agent import gating
from mjx_reach.world.perception import Observation

P = jnp.array([1.0, 0.0, 2.0, -1.0])


def gates(kind: int, potential=P, keep=None, **settings) -> np.ndarray:
    log = gating.log_gates(potential, kind, gating.GateSettings(**settings), keep)
    return np.exp(np.asarray(log))


def test_top_k_is_a_softmax_over_the_k_largest():
    # top 2 of [1, 0, 2, -1]: experts 2 and 0; softmax([2, 1]) = 0.7311, 0.2689
    g = gates(gating.TOP_K, top_k=2.0, temperature=1.0)
    assert np.allclose(g, [0.268941, 0.0, 0.731059, 0.0], atol=1e-6)
    assert g[1] == 0.0 and g[3] == 0.0  # exactly zero, not small
    # k = E is plain softmax; k = 1 routes to the winner (switch-style)
    assert np.allclose(gates(gating.TOP_K, top_k=4.0), gates(gating.SOFTMAX), atol=1e-7)
    assert gates(gating.TOP_K, top_k=1.0).tolist() == [0.0, 0.0, 1.0, 0.0]


def test_winner_take_all_equals_top_1_and_breaks_ties_by_index():
    assert gates(gating.WINNER_TAKE_ALL).tolist() == [0.0, 0.0, 1.0, 0.0]
    assert gates(gating.WINNER_TAKE_ALL, potential=jnp.zeros(4)).tolist() == [1, 0, 0, 0]
    np.testing.assert_array_equal(gates(gating.WINNER_TAKE_ALL), gates(gating.TOP_K, top_k=1.0))


def test_noisy_top_k_selects_on_the_noisy_potentials():
    # standard-normal draws 0, 0, 0, 2.5 (uniforms 0.5 and Phi(2.5)) at scale 1: noisy
    # potentials [1, 0, 2, 1.5]; top 2 = experts 2 and 3; softmax([2, 1.5]) = 0.6225, 0.3775
    u = jnp.array([0.5, 0.5, 0.5, 0.5 * (1 + math.erf(2.5 / math.sqrt(2)))])
    g = gates(gating.NOISY_TOP_K, top_k=2.0, noise_scale=1.0, noise=u)
    assert np.allclose(g, [0.0, 0.0, 0.622459, 0.377541], atol=1e-5)
    # no noise draw (the tests after training): plain top-k
    np.testing.assert_array_equal(gates(gating.NOISY_TOP_K), gates(gating.TOP_K))
    # noise at scale 0 is plain top-k too
    np.testing.assert_array_equal(
        gates(gating.NOISY_TOP_K, noise_scale=0.0, noise=u), gates(gating.TOP_K)
    )


def test_annealed_softmax_temperature_falls_geometrically():
    assert np.isclose(gating.annealed_temperature(1.0, 0.1, 0.0), 1.0)
    assert np.isclose(gating.annealed_temperature(1.0, 0.1, 0.5), math.sqrt(0.1), rtol=1e-6)
    assert np.isclose(gating.annealed_temperature(1.0, 0.1, 1.0), 0.1, rtol=1e-6)
    # halfway, tau = 0.3162: softmax([1, 0] / tau) = 1 / (1 + e^-3.1623) = 0.95939
    g = gates(gating.ANNEALED_SOFTMAX, potential=jnp.array([1.0, 0.0]), progress=0.5)
    assert np.allclose(g, [0.959390, 0.040610], atol=1e-5)
    # at the start it is the softmax at tau = 1
    np.testing.assert_allclose(
        gates(gating.ANNEALED_SOFTMAX, progress=0.0), gates(gating.SOFTMAX), rtol=1e-6
    )


def test_gumbel_softmax_samples_with_the_draws_given():
    # uniforms exp(-exp(-1)) and exp(-1) are Gumbel draws 1 and 0: softmax([1, 0]) = 0.7311
    u = jnp.array([math.exp(-math.exp(-1.0)), math.exp(-1.0)])
    g = gates(gating.GUMBEL_SOFTMAX, potential=jnp.zeros(2), noise=u, temperature=1.0)
    assert np.allclose(g, [0.731059, 0.268941], atol=1e-5)
    # noise-free: the softmax at its temperature
    np.testing.assert_allclose(gates(gating.GUMBEL_SOFTMAX), gates(gating.SOFTMAX), rtol=1e-6)


@pytest.mark.parametrize("kind", sorted(gating.GATING_KINDS.values()))
def test_every_kind_is_a_distribution_under_jit_and_vmap(kind):
    potentials = jax.random.normal(jax.random.key(kind), (64, 4)) * 3.0
    noise = jax.random.uniform(jax.random.key(100 + kind), (64, 4), minval=1e-7, maxval=1.0)
    settings = gating.GateSettings(progress=0.3)

    def one(p, u):
        return jnp.exp(gating.log_gates(p, kind, settings._replace(noise=u)))

    g = np.asarray(jax.jit(jax.vmap(one))(potentials, noise))
    assert np.isfinite(g).all() and (g >= 0).all()
    assert np.allclose(g.sum(axis=1), 1.0, atol=1e-6)


def test_a_sparse_knockout_selects_among_the_survivors_rank_keeps_its_shares():
    keep = jnp.array([True, True, False, True])  # the winner (expert 2) removed
    log = gating.log_gates(P, gating.WINNER_TAKE_ALL, gating.GateSettings(), keep)
    assert np.asarray(gating.knocked_out(log, keep)).tolist() == [1.0, 0.0, 0.0, 0.0]
    log = gating.log_gates(P, gating.TOP_K, gating.GateSettings(top_k=2.0), keep)
    # top 2 of the survivors [1, 0, -, -1]: experts 0 and 1, softmax([1, 0])
    assert np.allclose(gating.knocked_out(log, keep), [0.731059, 0.268941, 0, 0], atol=1e-6)
    # rank: the survivors keep their shares (1/6, 1/36, 1/216 renormalised), as before
    log = gating.log_gates(P, gating.RANK, gating.GateSettings(rank_base=6.0), keep)
    g = np.asarray(gating.knocked_out(log, keep))
    # ranks of [1, 0, 2, -1]: 1, 2, 0, 3 -> gates 1/6, 1/36, (removed), 1/216
    shares = np.array([1 / 6, 1 / 36, 0.0, 1 / 216])
    assert np.allclose(g, shares / shares.sum(), rtol=1e-5)


def test_knocking_out_every_nonzero_gate_shares_equally_rather_than_nan():
    log = jnp.log(jnp.array([0.0, 0.0, 1.0, 0.0]))
    keep = jnp.array([True, True, False, False])
    out = np.asarray(gating.knocked_out(log, keep, sparse=True))
    assert out.tolist() == [0.5, 0.5, 0.0, 0.0]
    # the default program (rank and softmax only) keeps the plain renormalisation
    assert np.isnan(np.asarray(gating.knocked_out(log, keep))).all()


def _one_step(kind: int, steps: int = 2):
    """Two agent steps of a 4-expert agent on a fixed observation; the gate weights and the
    actor responsibilities after them."""
    params = agent_lib.AgentParams(gating_kind=kind, init_gate_scale=0.5, init_expert_scale=0.5)
    state = agent_lib.init(agent_lib.AgentConfig(n_experts=4), params, jax.random.key(3))
    obs = Observation(
        arm=jax.random.uniform(jax.random.key(1), (2205,)),
        gaze=jax.random.uniform(jax.random.key(2), (441,)),
    )
    start = state.actor_gate_weights
    info = None
    for t in range(steps):
        state, _, info = agent_lib.step(
            params,
            state,
            obs,
            jnp.float32(0.0),
            jnp.bool_(False),
            jnp.array([0.5, 0.5]),
            jnp.array([0.9, -0.7]) * (t + 1),
            jnp.float32(0.5),
            gate_noise=jnp.full((2, 4), 0.5),
        )
    return start, state, info


def test_eq_10_cannot_move_a_hard_gate_and_zero_gates_learn_nothing():
    """Under eq. 10 the posterior of a one-hot prior is the prior (h = g), so the gate's
    update (h - g) x is exactly zero; an expert whose gate is 0 gets h = 0, so its traces
    stay zero and eq. 11 leaves its weights as they were. Rank gates do learn."""
    start, state, info = _one_step(gating.WINNER_TAKE_ALL)
    np.testing.assert_array_equal(state.actor_gate_weights, start)
    h = np.asarray(info.actor_responsibility)
    assert sorted(h.tolist()) == [0.0, 0.0, 0.0, 1.0]
    losers = np.flatnonzero(h == 0.0)
    assert not np.asarray(state.actor_traces)[losers].any()
    start, state, _ = _one_step(gating.RANK)
    assert not np.array_equal(np.asarray(state.actor_gate_weights), np.asarray(start))
    # top-2: the two selected experts' gate rows learn, the other two do not
    start, state, info = _one_step(gating.TOP_K)
    moved = np.abs(np.asarray(state.actor_gate_weights - start)).sum(axis=1) > 0
    assert moved.sum() == 2
    assert (np.asarray(info.actor_gates) > 0).tolist() == moved.tolist()
