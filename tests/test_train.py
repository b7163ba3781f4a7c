"""Training one replicate: invariants, determinism, and a small seeded learning test."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reach import agent as agent_lib
from mjx_reach.train import Params, TrainConfig, Trainer, experiment_mask


@pytest.fixture(scope="module")
def trainer(world):
    config = TrainConfig(agent=agent_lib.AgentConfig(n_experts=4), train_seconds=300.0)
    return Trainer(config, world)


@pytest.fixture(scope="module")
def compiled(trainer):
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    window = jax.jit(jax.vmap(trainer.run_window, in_axes=(0, None, None)))
    evaluate = jax.jit(jax.vmap(trainer.evaluate, in_axes=(0, None, None)))
    return init, window, evaluate


def _run(compiled, trainer, keys, experiment, params=None):
    params = params or Params()
    init, window, _ = compiled
    carry = init(keys, params, experiment)
    metrics = []
    for _ in range(trainer.config.n_windows):
        carry, m = window(carry, params, experiment)
        metrics.append(jax.tree.map(np.asarray, m))
    return carry, jax.tree.map(lambda *xs: np.stack(xs, 1), *metrics)


@pytest.fixture(scope="module")
def right_handle_run(trainer, compiled):
    keys = jax.random.split(jax.random.key(42), 2)
    return _run(compiled, trainer, keys, experiment_mask(["right"]))


def test_the_agent_learns_to_touch_a_single_handle(trainer, compiled, right_handle_run):
    """300 s of simulated training on the right handle, 2 seeds, 4 experts: noise-free test
    success on that handle rises by at least 25 percentage points above the untrained
    agent's (measured: 6% -> about 70%), and handle touches per window at least double."""
    init, _, evaluate = compiled
    experiment = experiment_mask(["right"])
    keys = jax.random.split(jax.random.key(42), 2)
    untrained = evaluate(init(keys, Params(), experiment).agent, Params(), experiment)
    carry, metrics = right_handle_run
    trained = evaluate(carry.agent, Params(), experiment)
    before = np.asarray(untrained.success)[:, 2].mean(-1)
    after = np.asarray(trained.success)[:, 2].mean(-1)
    assert np.all(after >= before + 0.25), (before, after)
    touches = metrics.handle_touches
    assert np.all(touches[:, -1] >= 2 * touches[:, 0]), touches


def test_window_metrics_are_consistent(trainer, right_handle_run):
    carry, m = right_handle_run
    steps = trainer.config.total_steps
    assert int(carry.step[0]) == steps
    assert np.all(m.steps.sum(1) == steps)
    assert np.all(m.handle_touches + m.cup_touches + m.timeouts == m.trials_ended)
    assert np.allclose(m.reward_sum, m.handle_touches - 0.2 * m.cup_touches, atol=1e-3)
    # one handle: every step is a right-handle step; gates sum to one per step
    assert np.all(m.condition_steps[..., 2] == m.steps) and np.all(m.condition_steps[..., :2] == 0)
    assert np.allclose(m.actor_gate_sum[..., 2, :].sum(-1), m.steps, rtol=1e-4)
    assert np.all(m.weights_finite)


def test_training_is_bitwise_deterministic_and_seeds_differ(trainer, compiled, right_handle_run):
    keys = jax.random.split(jax.random.key(42), 2)
    init, window, _ = compiled
    params, experiment = Params(), experiment_mask(["right"])
    carry = init(keys, params, experiment)
    for _ in range(3):
        carry, _ = window(carry, params, experiment)
    again = init(keys, params, experiment)
    for _ in range(3):
        again, _ = window(again, params, experiment)
    for a, b in zip(jax.tree.leaves(carry.agent), jax.tree.leaves(again.agent), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    w = np.asarray(carry.agent.actor_weights)
    assert not np.array_equal(w[0], w[1])


def test_two_handle_experiment_draws_both_conditions(trainer, compiled):
    keys = jax.random.split(jax.random.key(0), 2)
    init, window, evaluate = compiled
    experiment = experiment_mask(["left", "right"])
    carry = init(keys, Params(), experiment)
    carry, m = window(carry, Params(), experiment)
    steps = np.asarray(m.condition_steps)
    assert np.all(steps[:, 1] == 0) and np.all(steps[:, 0] > 100) and np.all(steps[:, 2] > 100)
    ev = evaluate(carry.agent, Params(), experiment)
    assert ev.success.shape == (2, 3, 64) and ev.hand_path.shape == (2, 3, 64, 80, 2)
    assert np.asarray(ev.in_experiment).tolist() == [[True, False, True]] * 2
    assert np.allclose(np.asarray(ev.actor_gates).sum(-1), 1.0, atol=1e-5)
    ts = np.asarray(ev.touch_step)
    assert np.all((ts == -1) == ~np.asarray(ev.success))


def test_experiment_mask_rejects_unknown_conditions():
    assert experiment_mask(["left", 2]).tolist() == [True, False, True]
    with pytest.raises(ValueError, match="unknown condition"):
        experiment_mask(["up"])


def test_params_vmap_over_a_numeric_hyperparameter(trainer):
    """A sweep can vmap over any numeric parameter: here two gating kinds in one batch."""
    params = Params(agent=agent_lib.AgentParams(gating_kind=jnp.array([0, 1])))
    in_axes = Params(
        world=None,
        perception=None,
        agent=agent_lib.AgentParams(
            *[0 if f == "gating_kind" else None for f in agent_lib.AgentParams._fields]
        ),
    )
    keys = jax.random.split(jax.random.key(0), 2)
    init = jax.vmap(trainer.init, in_axes=(0, in_axes, None))
    carry = jax.jit(init)(keys, params, experiment_mask(["right"]))
    assert carry.agent.actor_weights.shape[0] == 2


@pytest.mark.slow
@pytest.mark.parametrize("conditions,floor", [(["right"], 0.9), (["left"], 0.85)])
def test_full_length_single_handle_is_learned(world, conditions, floor):
    """The paper's full 8000 s on one lateral handle, 1 expert, 2 seeds: test success at
    least ``floor`` (measured: right 93.8-96.9 % over 32 seeds; left alone 92-94 % after
    2000 s)."""
    config = TrainConfig(agent=agent_lib.AgentConfig(n_experts=1), train_seconds=8000.0)
    trainer = Trainer(config, world)
    experiment = experiment_mask(conditions)
    keys = jax.random.split(jax.random.key(0), 2)
    carry, _ = jax.jit(jax.vmap(trainer.train, in_axes=(0, None, None)))(keys, Params(), experiment)
    tests = jax.vmap(trainer.evaluate, in_axes=(0, None, None))(carry.agent, Params(), experiment)
    index = ["left", "centre", "right"].index(conditions[0])
    success = np.asarray(tests.success)[:, index].mean(-1)
    assert np.all(success >= floor), success
