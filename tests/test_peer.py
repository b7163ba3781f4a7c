"""The CPU peer (``mjx_reach.baselines.peer``) against the float64 twin
(``mjx_reach.baselines.twin``)."""

import numpy as np
from parity import CASES, relative_error

from mjx_reach import agent as agent_lib
from mjx_reach.baselines.peer import (
    BaselineGeometry,
    BatchedAgent,
    BatchedWorld,
    BatchTrainer,
    denormals_flushed,
    measure_peer,
    train_batch,
)
from mjx_reach.baselines.twin import NativeWorld, NumpyAgent, arm_code, gaussian_map
from mjx_reach.world.perception import PerceptionConfig, PerceptionParams


@CASES
def test_batched_agent_matches_numpy_twin(world, n_experts, gating_kind, critic_mix, reading):
    """3 replicates, 300 steps, each fed the observations of its own native world driven by
    its twin's actions, so that trials end at different steps in different replicates: the
    float32 batch and three float64 twins agree on executed actions, TD errors and gates to
    1e-4 at every step and on every weight and trace to a relative 1e-3 at the end (seen:
    about 1e-7 and 1e-5; the gates learn from ``posterior_shift``, without which float32
    drifts the gate weights by 1e-3 and swaps two rank gates within 200 steps here)."""
    n_replicates, steps = 3, 300
    params = agent_lib.AgentParams(
        gating_kind=gating_kind, actor_gate_critic_mix=critic_mix, noise_reading=reading
    )
    rng = np.random.default_rng(0)
    batch = BatchedAgent(n_replicates, n_experts, params)
    batch.initialise(rng)  # different gate weights per replicate
    assert not np.allclose(batch.actor_gate_w[0], batch.actor_gate_w[1])
    twins = []
    for i in range(n_replicates):
        twin = NumpyAgent(n_experts, params)
        twin.actor_gate_w = batch.actor_gate_w[i].astype(np.float64)
        twin.critic_gate_w = batch.critic_gate_w[i].astype(np.float64)
        twins.append(twin)
    natives = [NativeWorld(geometry=world) for _ in range(n_replicates)]
    perception, pp = PerceptionConfig.for_world(world), PerceptionParams()
    span = natives[0].high - natives[0].low
    reward, ended = np.zeros(n_replicates), np.ones(n_replicates, bool)
    trials, mixed_steps, worst = np.zeros(n_replicates, int), 0, {}
    for t in range(steps):
        mixed_steps += int(ended.any() and not ended.all())
        x, xg, posture = [], [], []
        for i, native in enumerate(natives):
            if ended[i]:
                native.random_reset(rng, rng.integers(3))
                trials[i] += 1
            x.append(
                arm_code(
                    native.data.qpos,
                    native.hand_xy(),
                    native.handle_xy(),
                    perception.joint_range,
                    pp.displacement_scale,
                    pp.displacement_width,
                )
            )
            xg.append(gaussian_map(world.handle_gaze[native.condition], perception.gaze_range))
            posture.append((native.data.qpos - native.low) / span)
        draw = rng.uniform(-1, 1, (n_replicates, 2))
        ability = 0.1 + 0.8 * t / (steps - 1)
        executed, info = batch.step(
            np.array(x), np.array(xg), reward, ended, np.array(posture), draw, ability
        )
        assert executed.dtype == np.float32 and executed.shape == (n_replicates, 2)
        for i, (twin, native) in enumerate(zip(twins, natives, strict=True)):
            twin_executed, twin_info = twin.step(
                x[i], xg[i], reward[i], ended[i], posture[i], draw[i], ability
            )
            for name, a, b in (
                ("td", info["td"][i], twin_info["td"]),
                ("expert_td", info["expert_td"][i], twin_info["expert_td"]),
                ("actor_gates", info["actor_gates"][i], twin_info["actor_gates"]),
                ("critic_gates", info["critic_gates"][i], twin_info["critic_gates"]),
                ("executed", executed[i], twin_executed),
            ):
                err = float(np.max(np.abs(np.asarray(a, np.float64) - b)))
                worst[name] = max(worst.get(name, 0.0), err)
            reward[i], terminated, truncated = native.step(native.low + twin_executed * span)
            ended[i] = terminated or truncated
    assert np.all(trials >= 4) and mixed_steps >= 10, (trials, mixed_steps)
    assert all(err < 1e-4 for err in worst.values()), worst
    for name in ("actor_w", "critic_w", "actor_gate_w", "critic_gate_w"):
        assert getattr(batch, name).dtype == np.float32
    for i, twin in enumerate(twins):
        for name in (
            "actor_w",
            "critic_w",
            "actor_gate_w",
            "critic_gate_w",
            "actor_trace",
            "critic_trace",
        ):
            err = relative_error(getattr(batch, name)[i], getattr(twin, name))
            assert err < 1e-3, (i, name, err)
        # the run really learned something
        assert np.max(np.abs(twin.critic_w)) > 1e-3 and np.max(np.abs(twin.actor_w)) > 1e-3


def test_peer_geometry_from_mjcf_equals_world(world):
    native, ours = BaselineGeometry.native(), BaselineGeometry.from_world(world)
    for field in (
        "joint_low",
        "joint_high",
        "link_lengths",
        "shoulder_xy",
        "handle_xy",
        "cup_xy",
        "handle_reach",
        "cup_reach",
        "handle_gaze",
        "joint_range",
        "gaze_range",
    ):
        np.testing.assert_allclose(getattr(native, field), getattr(ours, field), atol=1e-12)
    q = np.random.default_rng(0).uniform(world.joint_low, world.joint_high, (50, 2))
    expected = np.stack([np.asarray(world.planar_hand_position(p)) for p in q])
    np.testing.assert_allclose(ours.hand_xy(q), expected, atol=1e-6)


def test_batched_world_matches_native_mujoco(world):
    """3 replicates, 60 control periods with a 1 s time-out: one aims at its handle, one at
    the cup, one wanders; the same equilibrium points give joint angles within 1e-6 rad of
    ``twin.NativeWorld`` and the same touches and time-outs, across the resets."""
    timeout = 1.0
    rng = np.random.default_rng(2)
    conditions = (2, 0, 1)
    batch = BatchedWorld(3, world, trial_timeout=timeout)
    natives = [NativeWorld(geometry=world) for _ in conditions]
    aims = [world.posture_for_hand(world.handle_poses[2][:2]), None, None]
    try:
        aims[1] = world.posture_for_hand(world.cup_pos[:2])
    except ValueError:
        aims[1] = aims[0]

    def restart(i):
        natives[i].random_reset(rng, conditions[i])
        batch.reset_to(natives[i].data.qpos[None].copy(), [conditions[i]], [i])

    for i in range(3):
        restart(i)
    ep = np.array([native.data.qpos.copy() for native in natives])
    worst, events = 0.0, {"handle": 0, "cup": 0, "timeout": 0}
    for _ in range(60):
        ep[0], ep[1] = aims[0], aims[1]
        if rng.random() < 0.2:
            ep[2] = rng.uniform(world.joint_low, world.joint_high)
        reward, terminated, truncated = batch.step(ep)
        for i, native in enumerate(natives):
            r, term, trunc = native.step(ep[i], trial_timeout=timeout)
            worst = max(worst, float(np.max(np.abs(batch.qpos[i] - native.data.qpos))))
            assert (reward[i], terminated[i], truncated[i]) == (r, term, trunc)
            np.testing.assert_allclose(batch.hand_xy()[i], native.hand_xy(), atol=1e-9)
            if term:
                events["handle" if r > 0 else "cup"] += 1
            events["timeout"] += int(trunc)
            if term or trunc:
                restart(i)
    assert worst < 1e-6, worst
    assert events["handle"] >= 2 and events["cup"] >= 1 and events["timeout"] >= 1, events


def test_batched_world_resets():
    batch = BatchedWorld(4000)
    rng = np.random.default_rng(0)
    batch.reset(rng, (0, 2))
    q, g = batch.qpos, batch.geometry
    assert np.all(q >= g.joint_low) and np.all(q <= g.joint_high)
    assert set(np.unique(batch.condition)) == {0, 2}
    on_handle, on_cup = g.touches(g.hand_xy(q), batch.condition)
    assert not on_handle.any() and not on_cup.any()
    assert np.all(batch.qvel == 0) and np.all(batch.trial_steps == 0)
    index = np.array([3, 7])
    before = batch.qpos
    batch.reset(rng, (1,), index)
    after = batch.qpos
    assert np.all(batch.condition[index] == 1)
    untouched = np.setdiff1d(np.arange(4000), index)
    assert np.array_equal(after[untouched], before[untouched])


def test_denormals_flushed_restores_the_mode():
    tiny = np.array([1e-39], np.float32)
    with denormals_flushed() as flushed:
        inside = float((tiny * np.float32(0.5))[0])
    assert float((tiny * np.float32(0.5))[0]) > 0  # restored
    if flushed:
        assert inside == 0.0


def test_train_batch_runs():
    trainer = BatchTrainer(4, 4, 300, conditions=(0, 2), seed=1)
    stats = trainer.run()
    assert stats["steps"] == 300 and stats["replicate_steps"] == 1200
    assert stats["trials"] >= 4 * 3  # a trial lasts at most 80 steps
    assert stats["handle_touches"] + stats["cup_touches"] <= stats["trials"]
    assert stats["replicate_steps_per_second"] > 0
    agent = trainer.agent
    for name in ("actor_w", "critic_w", "actor_gate_w", "critic_gate_w"):
        assert np.all(np.isfinite(getattr(agent, name))), name
    assert np.max(np.abs(agent.critic_w)) > 0 and np.max(np.abs(agent.actor_w)) > 0
    small = train_batch(2, 1, 100, conditions=(2,), seed=3)
    assert small["steps"] == 100 and small["trials"] >= 2


def test_measure_peer_two_processes():
    rate = measure_peer(4, 2, 200, processes=2)
    assert rate > 0 and np.isfinite(rate)
