"""The JAX agent against its NumPy twin, and MJX against native MuJoCo."""

import jax
import jax.numpy as jnp
import numpy as np
from parity import CASES, relative_error

from mjx_reach import agent as agent_lib
from mjx_reach.baselines.twin import (
    NativeWorld,
    NumpyAgent,
    arm_code,
    gaussian_map,
    train_reference,
)
from mjx_reach.world.env import WorldParams
from mjx_reach.world.perception import Observation, PerceptionConfig, PerceptionParams


@CASES
def test_jax_agent_matches_numpy_twin(world, n_experts, gating_kind, critic_mix, reading):
    """2000 steps fed the same observations, rewards and noise draws, across many trial
    boundaries: weights, traces, gates and TD errors agree to 1e-4 (relative to each
    array's largest magnitude).

    JAX runs in float64 here. In float32 the two agree until two losing experts' gate
    potentials come within float32 rounding of each other (1e-5 apart at step 310 of this
    very stream) and their ranks swap: a legitimate difference of precision, not of logic.
    The last case checks the option ``actor_gate_critic_mix`` (not the paper's model); the
    three cases cover the three readings of eq. 14's noise.
    """
    with jax.enable_x64(True):
        _compare_with_twin(world, n_experts, gating_kind, critic_mix, reading)


def f64(value):
    return jnp.asarray(value, jnp.float64)


def _compare_with_twin(world, n_experts, gating_kind, critic_mix, reading):
    params = agent_lib.AgentParams(
        gating_kind=gating_kind, actor_gate_critic_mix=critic_mix, noise_reading=reading
    )
    config = agent_lib.AgentConfig(n_experts=n_experts)
    jax_state = jax.tree.map(
        lambda a: a.astype(jnp.float64) if a.dtype == jnp.float32 else a,
        agent_lib.init(config, params, jax.random.key(3)),
    )
    twin = NumpyAgent(n_experts, params)
    twin.actor_gate_w = np.array(jax_state.actor_gate_weights, np.float64)
    twin.critic_gate_w = np.array(jax_state.critic_gate_weights, np.float64)
    jax_step = jax.jit(agent_lib.step)

    native = NativeWorld(geometry=world)
    perception = PerceptionConfig.for_world(world)
    pp = PerceptionParams()
    rng = np.random.default_rng(0)
    reward, ended = 0.0, True
    span = native.high - native.low
    boundaries, worst = 0, {}
    for t in range(2000):
        if ended:
            native.random_reset(rng, rng.integers(3))
            boundaries += 1
        x = arm_code(
            native.data.qpos,
            native.hand_xy(),
            native.handle_xy(),
            perception.joint_range,
            pp.displacement_scale,
            pp.displacement_width,
        )
        xg = gaussian_map(world.handle_gaze[native.condition], perception.gaze_range)
        posture = (native.data.qpos - native.low) / span
        draw = rng.uniform(-1, 1, 2)
        ability = 0.1 + 0.8 * t / 1999
        executed, info = twin.step(x, xg, reward, ended, posture, draw, ability)
        jax_state, jax_exec, jinfo = jax_step(
            params,
            jax_state,
            Observation(f64(x), f64(xg)),
            f64(reward),
            jnp.asarray(ended),
            f64(posture),
            f64(draw),
            f64(ability),
        )
        for name, a, b in (
            ("td", jinfo.td, info["td"]),
            ("expert_td", jinfo.expert_td, info["expert_td"]),
            ("actor_gates", jinfo.actor_gates, info["actor_gates"]),
            ("critic_gates", jinfo.critic_gates, info["critic_gates"]),
            ("executed", jax_exec, executed),
        ):
            err = float(np.max(np.abs(np.asarray(a, np.float64) - b)))
            worst[name] = max(worst.get(name, 0.0), err)
        reward, terminated, truncated = native.step(native.low + executed * span)
        ended = terminated or truncated
    assert boundaries >= 25
    assert worst["td"] < 1e-4 and worst["expert_td"] < 1e-4, worst
    assert worst["actor_gates"] < 1e-4 and worst["critic_gates"] < 1e-4, worst
    assert worst["executed"] < 1e-4, worst
    for name, a, b in (
        ("actor_weights", jax_state.actor_weights, twin.actor_w),
        ("critic_weights", jax_state.critic_weights, twin.critic_w),
        ("actor_gate_weights", jax_state.actor_gate_weights, twin.actor_gate_w),
        ("critic_gate_weights", jax_state.critic_gate_weights, twin.critic_gate_w),
        ("actor_traces", jax_state.actor_traces, twin.actor_trace),
        ("critic_traces", jax_state.critic_traces, twin.critic_trace),
    ):
        assert relative_error(a, b) < 1e-4, (name, relative_error(a, b))
    # the run really learned something
    assert np.max(np.abs(twin.critic_w)) > 1e-3 and np.max(np.abs(twin.actor_w)) > 1e-3


def test_mjx_matches_native_mujoco(world):
    """Same equilibrium-point sequence, 200 control periods (1000 substeps): MJX (float32)
    and native MuJoCo (float64) joint angles agree within 1e-4 rad."""
    native = NativeWorld(geometry=world)
    rng = np.random.default_rng(1)
    start = np.array([0.2, 1.0])
    native.reset_to(start, 2)
    state = world.reset_to(WorldParams(), jnp.asarray(start, jnp.float32), 2)
    step = world.jitted.step
    worst = 0.0
    for _ in range(200):
        ep = (
            rng.uniform(native.low + 0.1, native.high - 0.1)
            if rng.random() < 0.2
            else native.data.ctrl.copy()
        )
        native.step(ep, trial_timeout=1e9)
        state, *_ = step(WorldParams(trial_timeout=1e9), state, jnp.asarray(ep, jnp.float32))
        worst = max(worst, float(np.max(np.abs(np.asarray(state.qpos) - native.data.qpos))))
    assert worst < 1e-4, worst


def test_reference_training_loop_runs():
    agent, stats = train_reference(n_experts=2, train_seconds=20.0, seed=0)
    assert stats["steps"] == 400 and stats["trials"] >= 5
    assert stats["steps_per_second"] > 0
    assert np.all(np.isfinite(agent.actor_w)) and np.max(np.abs(agent.critic_w)) > 0
