"""Training: invariants, determinism, and a small seeded learning test, on the sweep
runner's compiled programs (a batch of four replicates)."""

import dataclasses
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_reach import agent as agent_lib
from mjx_reach.sweep import parse_spec, plan_batches
from mjx_reach.sweep.plan import batch_inputs, max_trial_seconds
from mjx_reach.sweep.runner import compiled_for
from mjx_reach.training.parallel import shard_replicates
from mjx_reach.training.train import Knockout, Params, TrainConfig, Trainer, experiment_mask

# Four replicates (seeds 42 and 43 on the right handle, then on the left and right), 4
# experts, windows of 100 steps, 2 a device: the smoke sweep's batch of 4 experts
# (tests/tiny_sweeps.py), so this module runs on the sweep runner's own compiled programs
# (init, window, tests, knock-outs) and a cold suite compiles them once for both.
SPEC = """
name = "train"
train_seconds = 300.0
window_steps = 100
seeds = [42, 43]
experiments = ["one", "two"]
n_experts = [4]
gating = ["rank"]
max_batch = 4
"""
RIGHT_ONLY = np.array([True, True, False, False])
"""Which of the four replicates train on the right handle alone (the rest on two)."""
TENTH = 6
"""Windows in a tenth of the 60-window run (1000 control steps)."""


class Batch:
    """The module's batch: its programs (``fns``: the runner's, for this static config)
    and inputs ([4] keys, params, phases, placed over the devices)."""

    def __init__(self):
        spec = parse_spec(tomllib.loads(SPEC))
        (batch,) = plan_batches(spec)
        assert [c.experiment == "one" for c in batch.cells] == RIGHT_ONLY.tolist()
        self.devices = jax.local_devices()
        self.fns = compiled_for(batch.train_config(max_trial_seconds(spec)), self.devices)
        self.trainer = self.fns.trainer
        assert self.trainer.config.n_windows == 10 * TENTH
        self.keys, self.params, self.phases = self.place(
            batch_inputs(batch, len(self.devices), self.trainer.world)
        )

    def place(self, tree):
        return shard_replicates(tree, self.devices)

    def run(self, windows=None, phases=None, params=None):
        """(final carry, metrics [4, windows, ...]) of ``windows`` windows (all of them by
        default) from a fresh start."""
        phases = self.phases if phases is None else phases
        params = self.params if params is None else params
        carry = self.fns.init(self.keys, params, phases)
        metrics = []
        for _ in range(self.trainer.config.n_windows if windows is None else windows):
            carry, m = self.fns.window(carry, params, phases)  # donates the carry
            metrics.append(jax.tree.map(np.asarray, m))
        return carry, jax.tree.map(lambda *xs: np.stack(xs, 1), *metrics)

    def evaluate(self, agent, params=None, knockout=None):
        params = self.params if params is None else params
        extra = () if knockout is None else (knockout,)
        return self.fns.evaluate(agent, params, self.phases, *extra)


@pytest.fixture(scope="module")
def batch():
    return Batch()


@pytest.fixture(scope="module")
def trainer(batch):
    return batch.trainer


@pytest.fixture(scope="module")
def compiled(trainer):
    """One device's plain ``jit(vmap(...))`` programs of the trainer, at the MJCF's
    geometry (``Params()``): only CI's integration tier's tests here use them."""
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    window = jax.jit(jax.vmap(trainer.run_window, in_axes=(0, None, None)))
    evaluate = jax.jit(jax.vmap(trainer.evaluate, in_axes=(0, None, None)))
    return init, window, evaluate


@pytest.fixture(scope="module")
def trained(batch):
    """The whole 300 s run of the four replicates."""
    return batch.run()


def test_the_agent_learns_to_touch_a_single_handle(batch, trained):
    """300 s of simulated training on the right handle, 2 seeds, 4 experts: noise-free test
    success on that handle rises by at least 25 percentage points above the untrained
    agent's, and handle touches in the run's last tenth are at least twice its first's."""
    untrained = batch.evaluate(batch.fns.init(batch.keys, batch.params, batch.phases).agent)
    carry, metrics = trained
    tests = batch.evaluate(carry.agent)
    before = np.asarray(untrained.success)[RIGHT_ONLY, 2].mean(-1)
    after = np.asarray(tests.success)[RIGHT_ONLY, 2].mean(-1)
    assert np.all(after >= before + 0.25), (before, after)
    touches = metrics.handle_touches[RIGHT_ONLY]
    first, last = touches[:, :TENTH].sum(1), touches[:, -TENTH:].sum(1)
    assert np.all(last >= 2 * first), touches


def test_window_metrics_are_consistent(trainer, trained):
    carry, m = trained
    steps = trainer.config.total_steps
    assert np.all(np.asarray(carry.step) == steps)
    assert np.all(m.steps.sum(1) == steps)
    assert np.all(m.handle_touches + m.cup_touches + m.timeouts == m.trials_ended)
    assert np.allclose(m.reward_sum, m.handle_touches - 0.2 * m.cup_touches, atol=1e-3)
    # one handle: every step is a right-handle step; gates sum to one per step
    right = m.condition_steps[RIGHT_ONLY]
    assert np.all(right[..., 2] == m.steps[RIGHT_ONLY]) and np.all(right[..., :2] == 0)
    gate_sum = m.actor_gate_sum[RIGHT_ONLY][..., 2, :].sum(-1)
    assert np.allclose(gate_sum, m.steps[RIGHT_ONLY], rtol=1e-4)
    assert np.all(m.weights_finite)


def test_training_is_bitwise_deterministic_and_seeds_differ(batch):
    carry, _ = batch.run(windows=3)
    again, _ = batch.run(windows=3)
    for a, b in zip(jax.tree.leaves(carry.agent), jax.tree.leaves(again.agent), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    w = np.asarray(carry.agent.actor_weights)
    assert not np.array_equal(w[0], w[1])  # seeds 42 and 43, the same handle


def test_two_handle_experiment_draws_both_conditions(batch, trained):
    carry, m = trained
    steps = m.condition_steps[~RIGHT_ONLY][:, :TENTH].sum(1)  # the first 1000 steps
    assert np.all(steps[:, 1] == 0) and np.all(steps[:, 0] > 100) and np.all(steps[:, 2] > 100)
    ev = batch.evaluate(carry.agent)
    assert ev.success.shape == (4, 3, 64) and ev.hand_path.shape == (4, 3, 64, 80, 2)
    one, two = [False, False, True], [True, False, True]
    assert np.asarray(ev.in_experiment).tolist() == [one, one, two, two]
    assert np.allclose(np.asarray(ev.actor_gates).sum(-1), 1.0, atol=1e-5)
    ts = np.asarray(ev.touch_step)
    assert np.all((ts == -1) == ~np.asarray(ev.success))


def _plain_evaluation(trainer, agent_state, params):
    """The test trials the simple way, as an oracle for the streamed ``evaluate``: every
    one of the 3 x 64 trials in a scan over the longest trial, frozen once it ended."""
    grid = jnp.asarray(trainer.world.test_grid(), jnp.float32)
    timeout = jnp.round(params.world.trial_timeout / trainer.config.world.control_period)

    def trial(qpos, condition):
        def body(state, t):
            world, done, reward = state
            obs = trainer.observe(params, world)
            act = agent_lib.policy(params.agent, agent_state, obs)
            ep = trainer.equilibrium_point(act.action)
            new_world, r, terminated, _ = trainer.world.step(params.world, world, ep)
            live = ~done & (t < timeout)
            world = jax.tree.map(lambda a, b: jnp.where(live, a, b), new_world, world)
            reward = jnp.where(live & terminated, r, reward)
            return (world, done | (live & terminated), reward), (world.hand_pos, live)

        start = trainer.world.reset_to(params.world, qpos, condition)
        init = (start, jnp.zeros((), bool), jnp.zeros((), jnp.float32))
        (_, _, reward), (path, live) = jax.lax.scan(
            body, init, jnp.arange(trainer.config.max_trial_steps)
        )
        return reward, path, jnp.sum(live)

    per_start = jax.vmap(trial, in_axes=(0, None))
    return jax.vmap(per_start)(grid, jnp.arange(3, dtype=jnp.int32))


# The oracle is a program of its own (a plain scan over the 192 trials, 26 s of a cold
# suite's tracing and compiling): CI's integration tier runs it; every sweep of make test
# runs the streamed evaluation itself.
@pytest.mark.parametrize(
    "slots",
    [pytest.param(7, marks=pytest.mark.slow), pytest.param(32, marks=pytest.mark.integration)],
)
def test_streamed_evaluation_equals_running_every_trial_alone(trainer, compiled, trained, slots):
    """``evaluate`` streams the 192 test trials through a few slots; every trial's outcome,
    length and touch step equal those of the plain scan, and its hand path to 1e-6 m (a
    differently batched forward pass rounds differently). 7 slots: the queue does not
    divide evenly. The agent is the first replicate of the module's run."""
    carry, _ = trained
    agent_state = jax.tree.map(lambda x: np.asarray(x)[0], carry.agent)
    experiment = experiment_mask(["right"])
    if slots == trainer.config.eval_slots:
        both = compiled[2](
            jax.tree.map(lambda x: np.asarray(x)[:2], carry.agent), Params(), experiment
        )
        streamed = jax.tree.map(lambda x: x[0], both)
    else:
        config = dataclasses.replace(trainer.config, eval_slots=slots)
        streamed = jax.jit(Trainer(config, trainer.world).evaluate)(
            agent_state, Params(), experiment
        )
    reward, path, end_step = jax.jit(lambda a: _plain_evaluation(trainer, a, Params()))(agent_state)
    reward, path, end_step = np.asarray(reward), np.asarray(path), np.asarray(end_step)
    assert np.array_equal(np.asarray(streamed.success), reward == 1.0)
    assert np.array_equal(np.asarray(streamed.cup_touch), reward < 0)
    assert np.array_equal(np.asarray(streamed.end_step), end_step)
    touch = np.asarray(streamed.touch_step)
    assert np.array_equal(touch, np.where(reward == 1.0, end_step, -1))
    np.testing.assert_allclose(np.asarray(streamed.hand_path), path, atol=1e-6)
    # the trained agent touches the right handle from some starts and not from others,
    # and the other conditions' trials end in every way: the comparison covers each case
    assert 0 < (reward[2] == 1.0).sum() < 64
    assert (reward < 0).any() and (end_step == 80).any()


def test_experiment_mask_rejects_unknown_conditions():
    assert experiment_mask(["left", 2]).tolist() == [True, False, True]
    with pytest.raises(ValueError, match="unknown condition"):
        experiment_mask(["up"])


def test_params_vmap_over_a_numeric_hyperparameter(trainer, world):
    """A sweep can vmap over any numeric parameter: here two gating kinds in one batch,
    from the same key. What the gating kind does not touch agrees between the two
    replicates (every initial weight, and the action: the experts' weights start at 0);
    what it does differs: replicate 0's gates of each handle are eq. 1's rank values
    (b = 6: 0.834, 0.139, 0.023, 0.004 in the order of the potentials), replicate 1's the
    softmax of the same potentials (near uniform under the small initial gate weights)."""
    params = Params(agent=agent_lib.AgentParams(gating_kind=jnp.array([0, 1])))
    in_axes = Params(
        world=None,
        perception=None,
        agent=agent_lib.AgentParams(
            *[0 if f == "gating_kind" else None for f in agent_lib.AgentParams._fields]
        ),
    )
    keys = jnp.stack([jax.random.key(0)] * 2)
    init = jax.vmap(trainer.init, in_axes=(0, in_axes, None))
    carry = jax.jit(init)(keys, params, experiment_mask(["right"]))
    agent = carry.agent
    assert agent.actor_weights.shape[0] == 2
    for leaf in jax.tree.leaves(agent):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            np.testing.assert_array_equal(np.asarray(leaf[0]), np.asarray(leaf[1]))
    policy = jax.vmap(agent_lib.policy, in_axes=(in_axes.agent, 0, None))
    rank = 6.0 ** -np.arange(4.0) / (6.0 ** -np.arange(4.0)).sum()
    for c in range(3):
        state = world.reset_to(Params().world, world.test_grid(c)[0], c)
        observation = trainer.observe(Params(), state)
        out = policy(params.agent, agent, observation)
        for net in ("actor", "critic"):
            gates = np.asarray(getattr(out, f"{net}_gates"))  # [2, E]
            weights = np.asarray(getattr(agent, f"{net}_gate_weights")[0])
            potential = weights @ np.asarray(observation.gaze)
            order = np.argsort(-potential)
            np.testing.assert_allclose(gates[0][order], rank, rtol=1e-5)
            softmax = np.exp(potential - potential.max())
            np.testing.assert_allclose(gates[1], softmax / softmax.sum(), rtol=1e-5)
            assert np.abs(gates[0] - gates[1]).max() > 0.5  # 0.834 against about 0.25
        np.testing.assert_array_equal(np.asarray(out.action[0]), np.asarray(out.action[1]))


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


def test_step_draws_are_fresh_clear_starts_in_the_experiment(trainer):
    """A window's draws: every candidate start is in the experiment's conditions, at
    rest, clear of the cup and the handle; noise in [-1, 1]; the next window's draws
    differ (the carry's key advances)."""
    experiment = experiment_mask(["left", "right"])
    carry = trainer.init(jax.random.key(5), Params(), experiment)
    next_draws = jax.jit(trainer.next_draws, static_argnums=3)
    carry2, draws = next_draws(carry, Params(), experiment, 500)
    _, draws2 = next_draws(carry2, Params(), experiment, 500)
    condition = np.asarray(draws.fresh.condition)
    assert set(np.unique(condition)) == {0, 2}
    assert 150 < (condition == 0).sum() < 350
    gap_handle, gap_cup = jax.vmap(trainer.world.planar_touch_gaps)(
        draws.fresh.qpos, draws.fresh.condition
    )
    assert np.all(np.asarray(gap_handle) >= 0) and np.all(np.asarray(gap_cup) >= 0)
    assert np.all(np.asarray(draws.fresh.qvel) == 0)
    assert np.all(np.asarray(draws.fresh.trial_time) == 0)
    noise = np.asarray(draws.noise)
    assert noise.min() >= -1 and noise.max() <= 1 and noise.std() > 0.5
    assert len(np.unique(np.asarray(draws.fresh.qpos)[:, 0])) == 500
    assert not np.array_equal(np.asarray(draws.fresh.qpos), np.asarray(draws2.fresh.qpos))


# ------------------------------------------------------------------ sequential training
def test_phases_index_and_progress_by_hand():
    """Phases of 100 and 60 steps: steps 0-99 are phase 0, 100-159 phase 1, and past the
    run the last phase stays in force; progress within phase 1 at step 130 is 30 / 59."""
    from mjx_reach.training.train import MAX_PHASES, phases_of

    phases = phases_of([(["left"], 100), (["right", "centre"], 60)], ability_per_phase=True)
    assert phases.masks.shape == (MAX_PHASES, 3) and phases.ends.shape == (MAX_PHASES,)
    steps = jnp.array([0, 99, 100, 159, 160, 10**6])
    assert np.asarray(phases.index(steps)).tolist() == [0, 0, 1, 1, 1, 1]
    masks = np.asarray(phases.mask_at(steps))
    assert masks[0].tolist() == [True, False, False]
    assert masks[3].tolist() == [False, True, True] and masks[5].tolist() == [False, True, True]
    assert float(phases.phase_progress(jnp.int32(130))) == pytest.approx(30 / 59)
    assert float(phases.phase_progress(jnp.int32(99))) == pytest.approx(1.0)
    assert np.asarray(phases.union).tolist() == [True, True, True]
    with pytest.raises(ValueError, match="at least one control step"):
        phases_of([(["left"], 0)])
    with pytest.raises(ValueError, match="unknown condition"):
        phases_of([(["up"], 10)])


@pytest.mark.integration  # a program of its own; tests/test_sweep.py checks it in a sweep
def test_one_phase_equals_ordinary_training_bitwise(trainer, compiled):
    """A schedule of one phase (the run's conditions, for the whole run) is ordinary
    training: the carry after three windows is bitwise the same."""
    from mjx_reach.training.train import phases_of

    init, window, _ = compiled
    keys = jax.random.split(jax.random.key(5), 2)
    params, mask = Params(), experiment_mask(["left", "right"])
    one_phase = phases_of([(["left", "right"], trainer.config.total_steps)])
    runs = []
    for experiment in (mask, one_phase):
        carry = init(keys, params, experiment)
        for _ in range(3):
            carry, _ = window(carry, params, experiment)
        runs.append(carry)
    for a, b in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[1]), strict=True):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_phases_switch_the_conditions_and_the_ability_restarts_per_phase(batch):
    """Two phases (left for the first window, then right): the first window's trials are
    all left, the second's all right; with the ability per phase, A at the start of the
    second phase is back at ability_start. The module's compiled programs run it (a
    schedule's values are arguments), so it compiles none of its own."""
    from mjx_reach.agent import noise
    from mjx_reach.training.train import phases_of

    trainer = batch.trainer
    steps, total = trainer.config.window_steps, trainer.config.total_steps
    phases = phases_of([(["left"], steps), (["right"], total - steps)], ability_per_phase=True)
    _, metrics = batch.run(
        windows=2, phases=batch.place(jax.tree.map(lambda x: np.stack([x] * 4), phases))
    )
    first, second = metrics.condition_steps[:, 0], metrics.condition_steps[:, 1]
    assert np.all(first[:, 0] == steps) and np.all(first[:, 2] == 0)
    # the second window may finish the last left trial (at most one trial's timeout)
    # before the first right one starts
    longest_trial = trainer.config.max_trial_steps
    assert np.all(second[:, 2] >= steps - longest_trial) and np.all(second[:, 1] == 0)
    schedule = noise.ability_schedule(0.1, 0.9)
    assert float(schedule(phases.phase_progress(jnp.int32(steps)))) == pytest.approx(0.1)
    assert float(schedule(phases.phase_progress(jnp.int32(total - 1)))) == pytest.approx(0.9)


# ------------------------------------------------------------------ knock-outs
def test_knocking_out_an_expert_whose_gate_is_zero_changes_nothing(batch, trained):
    """Softmax gates with one expert's gate weights far below the others' give that expert
    a gate of exactly 0: knocking it out leaves every test outcome as it was; knocking out
    the expert that leads changes the gates and hands the lead to another. Every replicate
    at once, on the sweep runner's programs: the intact tests (softmax is a value) and the
    knock-outs'."""
    carry, _ = trained
    weights = np.asarray(carry.agent.actor_gate_weights).copy()
    weights[:, 3] = -1e4
    agent = batch.place(carry.agent._replace(actor_gate_weights=weights))
    softmax = np.full(4, agent_lib.SOFTMAX, np.int32)
    params = batch.place(
        batch.params._replace(agent=batch.params.agent._replace(gating_kind=softmax))
    )
    intact = batch.evaluate(agent, params)
    assert np.all(np.asarray(intact.actor_gates)[:, 2, 3] == 0.0)

    def knockouts(each):
        return batch.place(jax.tree.map(lambda *k: np.stack(k), *each))

    same = batch.evaluate(agent, params, knockouts([Knockout.removing(4, actor=3)] * 4))
    for field in ("success", "touch_step", "cup_touch", "end_step"):
        assert np.array_equal(np.asarray(getattr(same, field)), np.asarray(getattr(intact, field)))
    tops = np.argmax(np.asarray(intact.actor_gates)[:, 2], axis=-1)
    leaders = [Knockout.removing(4, actor=int(top)) for top in tops]
    removed = batch.evaluate(agent, params, knockouts(leaders))
    gates = np.asarray(removed.actor_gates)[:, 2]
    for seed, top in enumerate(tops):
        assert gates[seed, top] == 0.0 and gates[seed].sum() == pytest.approx(1.0, abs=1e-6)
        assert int(np.argmax(gates[seed])) != top


def test_rank_gates_renormalise_over_the_survivors_by_hand():
    """b = 6, E = 4: gates 0.834, 0.139, 0.023, 0.004; without the top expert the others
    keep their ratios: 0.139 / 0.166 = 0.837, 0.023 / 0.166 = 0.140, 0.004 / 0.166 = 0.023."""
    from mjx_reach.agent import gating

    log_gates = gating.rank_log_gates(jnp.array([3.0, 2.0, 1.0, 0.0]), 6.0)
    assert np.allclose(jnp.exp(log_gates), [0.834, 0.139, 0.023, 0.004], atol=1e-3)
    out = gating.knocked_out(log_gates, jnp.array([False, True, True, True]))
    assert np.allclose(out, [0.0, 0.837, 0.140, 0.023], atol=1e-3)
    # saturated softmax gates: the survivors' gates are 0.0 in float32, their ratios not
    log_soft = gating.softmax_log_gates(jnp.array([0.0, -200.0, -300.0, -400.0]), 1.0)
    assert float(jnp.exp(log_soft)[1]) == 0.0
    out = gating.knocked_out(log_soft, jnp.array([False, True, True, True]))
    assert np.all(np.isfinite(out)) and np.allclose(out, [0.0, 1.0, 0.0, 0.0])


def test_removing_every_expert_is_refused():
    from mjx_reach.training.train import Knockout

    with pytest.raises(ValueError, match="removes every actor expert of condition 'centre'"):
        Knockout.removing(2, actor=[None, [0, 1], 0])
    with pytest.raises(ValueError, match="removes every critic expert of condition 'left'"):
        Knockout.removing(1, critic=0)
    with pytest.raises(ValueError, match="no expert 5 among 4"):
        Knockout.removing(4, actor=5)
    keep = Knockout.removing(3, actor=[0, None, [1, 2]])
    assert np.asarray(keep.actor_keep).tolist() == [
        [False, True, True],
        [True, True, True],
        [True, False, False],
    ]
    assert np.asarray(keep.critic_keep).all()
