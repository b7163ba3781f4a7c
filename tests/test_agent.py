"""The agent, equation by equation, against hand-worked numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reach import agent as agent_lib
from mjx_reach.agent import gating, learning, noise
from mjx_reach.world.perception import Observation

EXPECTED_RANK_GATES = np.array([0.834, 0.139, 0.023, 0.004])


def test_rank_gates_b6_four_experts():
    g = np.exp(np.asarray(gating.rank_log_gates(jnp.array([0.3, -1.0, 2.0, 0.5]), 6.0)))
    # ranks: expert 2 first, 3 second, 0 third, 1 last
    assert np.allclose(g[[2, 3, 0, 1]], EXPECTED_RANK_GATES, atol=5e-4)
    assert np.isclose(g.sum(), 1.0)
    # the exact values: 1, 1/6, 1/36, 1/216 over their sum
    exact = np.array([1, 1 / 6, 1 / 36, 1 / 216]) / (1 + 1 / 6 + 1 / 36 + 1 / 216)
    assert np.allclose(g[[2, 3, 0, 1]], exact, rtol=1e-6)


def test_rank_ties_break_by_index():
    g = np.exp(np.asarray(gating.rank_log_gates(jnp.zeros(4), 6.0)))
    assert np.allclose(g, EXPECTED_RANK_GATES, atol=5e-4)
    r = np.asarray(gating.ranks(jnp.array([1.0, 2.0, 1.0, 2.0])))
    assert r.tolist() == [2, 0, 3, 1]


def test_softmax_gates_sum_to_one_and_follow_the_temperature():
    p = jnp.array([0.2, -0.4, 1.3])
    g1 = np.exp(np.asarray(gating.softmax_log_gates(p, 1.0)))
    g2 = np.exp(np.asarray(gating.softmax_log_gates(p, 0.1)))
    assert np.isclose(g1.sum(), 1.0) and np.isclose(g2.sum(), 1.0)
    assert np.allclose(g1, np.exp(p) / np.exp(p).sum(), rtol=1e-6)
    assert g2.max() > g1.max()  # colder = sharper


def test_gating_kind_is_a_traced_switch():
    p = jnp.array([0.2, -0.4, 1.3, 0.0])
    settings = gating.GateSettings(rank_base=6.0, temperature=1.0)
    both = jax.jit(jax.vmap(gating.log_gates, in_axes=(None, 0, None)))(
        p, jnp.array([gating.RANK, gating.SOFTMAX]), settings
    )
    assert np.allclose(both[0], gating.rank_log_gates(p, 6.0))
    assert np.allclose(both[1], gating.softmax_log_gates(p, 1.0))


def test_actor_posterior_favours_the_expert_whose_action_was_closer():
    log_g = jnp.log(jnp.array([0.25, 0.25, 0.25, 0.25]))
    executed = jnp.array([0.6, 0.4])
    experts = jnp.array([[0.6, 0.4], [0.9, 0.1], [0.5, 0.5], [0.1, 0.9]])
    h = np.asarray(learning.actor_responsibility(log_g, executed, experts, 1.0))
    assert np.isclose(h.sum(), 1.0)
    assert h.argmax() == 0 and h[2] > h[1] > h[3]
    # hand-worked: c_e = exp(-0.5 D_e^2), D^2 = 0, 0.18, 0.02, 0.5
    c = np.exp(-0.5 * np.array([0.0, 0.18, 0.02, 0.5]))
    assert np.allclose(h, c / c.sum(), rtol=1e-5)
    # a larger distance scale sharpens the posterior
    h20 = np.asarray(learning.actor_responsibility(log_g, executed, experts, 20.0))
    assert h20[0] > h[0]


def test_critic_posterior_favours_the_smaller_td_error_and_survives_underflow():
    log_g = jnp.log(jnp.array([0.5, 0.3, 0.2]))
    h = np.asarray(learning.critic_responsibility(log_g, jnp.array([0.1, 1.0, 2.0])))
    assert np.isclose(h.sum(), 1.0) and h.argmax() == 0 and h[1] > h[2]
    c = np.exp(-0.5 * np.array([0.01, 1.0, 4.0])) * np.array([0.5, 0.3, 0.2])
    assert np.allclose(h, c / c.sum(), rtol=1e-5)
    huge = np.asarray(learning.critic_responsibility(log_g, jnp.array([60.0, 70.0, 80.0])))
    assert np.all(np.isfinite(huge)) and np.isclose(huge.sum(), 1.0) and huge.argmax() == 0


def test_replacing_actor_traces_keep_the_larger_magnitude():
    traces = jnp.array([[[1.0, -1.0, 0.1, 0.0]]] * 2).reshape(1, 2, 4)  # E=1
    x = jnp.array([1.0, 1.0, 1.0, 0.0])
    expert_actions = jnp.array([[0.5, 0.5]])
    executed = jnp.array([0.9, 0.1])
    new = np.asarray(
        learning.actor_traces_update(traces, 0.5, jnp.array([1.0]), executed, expert_actions, x)
    )
    # e_new = 1 * (+-0.4) * 0.25 * x = +-0.1 ; e_old = 0.5 * traces
    assert np.allclose(new[0, 0], [0.5, -0.5, 0.1, 0.0])
    assert np.allclose(new[0, 1], [0.5, -0.5, -0.1, 0.0])


def test_critic_traces_stay_non_negative_and_replace():
    traces = jnp.array([[0.8, 0.1, 0.0]])
    new = np.asarray(
        learning.critic_traces_update(traces, 0.5, jnp.array([0.6]), jnp.array([1.0, 1.0, 0.0]))
    )
    assert np.allclose(new, [[0.6, 0.6, 0.0]])
    assert np.all(new >= 0)


def test_td_error_cases():
    assert float(learning.td_error(1.0, 5.0, 0.4, 0.99, jnp.array(True))) == pytest.approx(0.6)
    assert float(learning.td_error(0.0, 0.5, 0.4, 0.99, jnp.array(False))) == pytest.approx(
        0.99 * 0.5 - 0.4
    )


def _obs(key, n=2205, g=441):
    k1, k2 = jax.random.split(key)
    return Observation(jax.random.uniform(k1, (n,)), jax.random.uniform(k2, (g,)))


def test_first_step_of_a_trial_learns_nothing_and_end_uses_r_minus_previous_value():
    config = agent_lib.AgentConfig(n_experts=4)
    params = agent_lib.AgentParams(init_expert_scale=0.01)
    state = agent_lib.init(config, params, jax.random.key(0))
    step = jax.jit(agent_lib.step)
    args = (jnp.array([0.5, 0.5]), jnp.array([0.3, -0.2]), jnp.float32(0.1))
    s1, _, info = step(
        params, state, _obs(jax.random.key(1)), jnp.float32(1.0), jnp.array(True), *args
    )
    assert float(info.td) == 0.0 and not bool(info.learned)
    for name in ("actor_weights", "critic_weights", "actor_gate_weights", "critic_gate_weights"):
        assert np.array_equal(getattr(s1, name), getattr(state, name)), name
    assert np.allclose(info.critic_responsibility, info.critic_gates)
    s2, _, info2 = step(
        params, s1, _obs(jax.random.key(2)), jnp.float32(0.0), jnp.array(False), *args
    )
    s3, _, info3 = step(
        params, s2, _obs(jax.random.key(3)), jnp.float32(1.0), jnp.array(True), *args
    )
    assert float(info3.td) == pytest.approx(1.0 - float(s2.previous_value), abs=1e-6)
    assert np.allclose(info3.expert_td, 1.0 - np.asarray(s2.previous_expert_values), atol=1e-6)
    # the ended step starts a new trial: fresh traces and noise buffer, prior h^C
    assert np.allclose(info3.critic_responsibility, info3.critic_gates)
    assert np.allclose(s3.noise_buffer, 0.05 * np.array([0.3, -0.2]))


@pytest.mark.parametrize("reading", ["literal", "calibrated"])
def test_noise_is_bounded_and_changes_direction_gradually(reading):
    """|N| <= N^max, and one step moves N by at most N^max s |dN^b| <= N^max s 2 sqrt(2)
    sigma, with s the reading's scale (1 literal, 1 / rho calibrated)."""
    code = noise.NOISE_READINGS[reading]
    scale = 1.0 if reading == "literal" else 1.0 / float(noise.stationary_rms_length(0.05))
    rng = np.random.default_rng(0)
    buf = jnp.zeros(2)
    noises = []
    filt = jax.jit(noise.filter_noise)
    for _ in range(3000):
        buf = filt(buf, jnp.asarray(rng.uniform(-1, 1, 2), jnp.float32), 0.05)
        noises.append(np.asarray(noise.bounded_noise(buf, 10.0, code, 0.05)))
    n = np.array(noises)
    assert np.all(np.linalg.norm(n, axis=1) <= 10.0 + 1e-5)
    steps = np.linalg.norm(np.diff(n, axis=0), axis=1)
    assert steps.max() <= 10.0 * scale * 0.05 * 2 * np.sqrt(2) + 1e-5
    lag1 = np.corrcoef(n[:-1, 0], n[1:, 0])[0, 1]
    assert lag1 > 0.9
    big = noise.bounded_noise(jnp.array([3.0, 4.0]), 10.0, code, 0.05)
    assert np.allclose(big, [6.0, 8.0])


def test_noise_readings_hand_worked():
    """rho = sqrt(2 sigma / (3 (2 - sigma))) = sqrt(0.1 / 5.85) = 0.130744 for sigma 0.05.
    Buffer (0.03, 0.04), |N^b| = 0.05: literal 10 N^b = (0.3, 0.4); calibrated 10 N^b / rho
    = (2.2946, 3.0594) (|N^b| / rho = 0.382, no clip); unit 10 N^b / |N^b| = (6, 8).
    Buffer (0.09, 0.12), |N^b| = 0.15: literal (0.9, 1.2); calibrated clips (0.15 / rho =
    1.147 > 1) to (6, 8); unit (6, 8). A zero buffer gives zero noise under every reading."""
    assert float(noise.stationary_rms_length(0.05)) == pytest.approx(0.130744, abs=1e-6)
    expected = {
        (0.03, 0.04): {"literal": (0.3, 0.4), "calibrated": (2.2946, 3.0594), "unit": (6, 8)},
        (0.09, 0.12): {"literal": (0.9, 1.2), "calibrated": (6.0, 8.0), "unit": (6, 8)},
        (0.0, 0.0): {"literal": (0, 0), "calibrated": (0, 0), "unit": (0, 0)},
    }
    bounded = jax.jit(noise.bounded_noise)
    for buffer, by_reading in expected.items():
        for name, want in by_reading.items():
            got = bounded(jnp.array(buffer), 10.0, noise.NOISE_READINGS[name], 0.05)
            assert np.allclose(got, want, atol=1e-4), (buffer, name, got)
    # the reading is traced: one compiled function serves all three, batched
    readings = jnp.array([noise.LITERAL, noise.CALIBRATED, noise.UNIT])
    batched = jax.jit(jax.vmap(noise.bounded_noise, in_axes=(None, None, 0, None)))
    got = batched(jnp.array([0.03, 0.04]), 10.0, readings, 0.05)
    assert np.allclose(got, [(0.3, 0.4), (2.2946, 3.0594), (6, 8)], atol=1e-4)


@pytest.mark.parametrize("reading", ["literal", "calibrated", "unit"])
def test_noise_reading_sizes_over_a_long_stream(reading):
    """The measured sizes behind docs/model.md section 6, 20k steps of the filter: the
    literal noise has mean length about 1.2 units and never reaches the clip; the
    calibrated one is clipped about a third of the time and averages 7-8 units; the unit
    reading always has length N^max."""
    rng = np.random.default_rng(1)
    draws = jnp.asarray(rng.uniform(-1, 1, (20000, 2)), jnp.float32)

    def body(buf, draw):
        buf = noise.filter_noise(buf, draw, 0.05)
        return buf, noise.bounded_noise(buf, 10.0, noise.NOISE_READINGS[reading], 0.05)

    _, n = jax.jit(lambda d: jax.lax.scan(body, jnp.zeros(2), d))(draws)
    size = np.linalg.norm(np.asarray(n)[200:], axis=1)
    at_bound = np.mean(size > 10.0 - 1e-4)
    if reading == "literal":
        assert 1.0 < size.mean() < 1.4 and size.max() < 5.0 and at_bound == 0
    elif reading == "calibrated":
        assert 7.0 < size.mean() < 8.0 and 0.25 < at_bound < 0.5
    else:
        assert np.allclose(size, 10.0, atol=1e-4)


def test_noisy_action_blends_displacement_and_noise_and_clips():
    posture = jnp.array([0.5, 0.5])
    a = jnp.array([0.7, 0.2])
    assert np.allclose(noise.noisy_action(a, posture, jnp.zeros(2), 1.0), a)
    # A = 0: posture + noise units / 20
    assert np.allclose(noise.noisy_action(a, posture, jnp.array([4.0, -2.0]), 0.0), [0.7, 0.4])
    assert np.allclose(
        noise.noisy_action(a, jnp.array([0.95, 0.0]), jnp.array([10.0, -10.0]), 0.0), [1.0, 0.0]
    )


def test_ability_schedule_first_and_last_step():
    schedule = noise.ability_schedule(0.1, 0.9)
    total = jnp.int32(160000)

    def at(step):
        return float(schedule(noise.training_progress(jnp.int32(step), total)))

    assert at(0) == pytest.approx(0.1)
    assert at(159999) == pytest.approx(0.9)
    assert at(80000) == pytest.approx(0.5, abs=1e-4)
    assert at(1) > at(0) and at(159999) > at(159998)


@pytest.mark.parametrize("kind", [agent_lib.RANK, agent_lib.SOFTMAX])
def test_one_expert_is_a_plain_linear_actor_critic(kind):
    config = agent_lib.AgentConfig(n_experts=1)
    params = agent_lib.AgentParams(gating_kind=kind, init_expert_scale=0.01, init_gate_scale=1.0)
    state = agent_lib.init(config, params, jax.random.key(0))
    step = jax.jit(agent_lib.step)
    obs0, obs1 = _obs(jax.random.key(5)), _obs(jax.random.key(6))
    post, draw, ability = jnp.array([0.4, 0.6]), jnp.array([0.5, -0.5]), jnp.float32(0.3)
    s1, a1, i1 = step(params, state, obs0, jnp.float32(0.0), jnp.array(True), post, draw, ability)
    s2, a2, i2 = step(params, s1, obs1, jnp.float32(0.0), jnp.array(False), post, draw, ability)
    for info in (i1, i2):
        assert float(info.actor_gates[0]) == 1.0 and float(info.critic_gates[0]) == 1.0
        assert float(info.actor_responsibility[0]) == 1.0
        assert float(info.critic_responsibility[0]) == 1.0
    # gates never move for one expert: h - g = 0
    assert np.array_equal(s2.actor_gate_weights, state.actor_gate_weights)
    # the plain TD(lambda) actor-critic by hand
    x0, x1 = np.asarray(obs0.arm, np.float64), np.asarray(obs1.arm, np.float64)
    wc, wa = (
        np.asarray(state.critic_weights[0], np.float64),
        np.asarray(state.actor_weights[0], np.float64),
    )
    v0, v1 = wc @ x0, wc @ x1
    td = 0.99 * v1 - v0
    assert float(i2.td) == pytest.approx(td, rel=1e-4)
    critic_trace = x0  # max(0, 1 * x0) after the trial start
    assert np.allclose(s2.critic_weights[0], wc + 0.06 * td * critic_trace, atol=1e-6)
    act0 = 1 / (1 + np.exp(-(wa @ x0)))
    actor_trace = ((np.asarray(a1) - act0) * act0 * (1 - act0))[:, None] * x0[None, :]
    assert np.allclose(s2.actor_weights[0], wa + 0.9 * td * actor_trace, atol=1e-6)


def test_init_breaks_gate_symmetry_and_any_expert_count_runs():
    # jitted: op by op, the four sizes compiled some 250 small programs
    init = jax.jit(agent_lib.init, static_argnums=0)
    step = jax.jit(agent_lib.step)
    for e in (1, 2, 4, 7):
        config = agent_lib.AgentConfig(n_experts=e)
        params = agent_lib.AgentParams()
        state = init(config, params, jax.random.key(e))
        assert state.actor_weights.shape == (e, 2, 2205) and state.critic_gate_weights.shape == (
            e,
            441,
        )
        p = np.asarray(state.actor_gate_weights @ jnp.ones(441))
        assert len(np.unique(p)) == e  # distinct potentials: no rank ties
        s, a, info = step(
            params,
            state,
            _obs(jax.random.key(0)),
            jnp.float32(0),
            jnp.array(True),
            jnp.array([0.5, 0.5]),
            jnp.zeros(2),
            jnp.float32(0.1),
        )
        assert info.actor_gates.shape == (e,) and np.isclose(float(info.actor_gates.sum()), 1.0)
    with pytest.raises(ValueError, match="n_experts"):
        agent_lib.AgentConfig(n_experts=0)
