"""``mjx-reach bench``: throughput, the NumPy twin, the memory floor, compile times and
memory, measured in one run on one machine, written as JSON and printed as a table.

- full training loop (world substeps, perception, agent, learning; float32):
  replicate-steps/s per batch size, on one device and sharded over all local devices;
- the strong CPU peer (``mjx_reach.baselines.peer``): the same model batched over replicates in
  NumPy float32 with native MuJoCo physics for the whole batch, on one process and on one
  process per core, at every batch size: the comparison a user would make;
- the NumPy / native-MuJoCo twin (``mjx_reach.baselines.twin``), one replicate: steps/s;
- the world alone: MJX ``World.step`` (all substeps, touch checks) per batch size against
  native MuJoCo stepping the same MJCF from Python, in control steps/s;
- the floor kernel: a jitted read-modify-write of exactly the weights and traces of B
  replicates per step, the memory traffic no implementation of this dense model avoids;
- a breakdown at one batch size: world (stepping with the equilibrium points of a recorded
  training window), perception, agent, the window's random draws and the whole control
  step, each alone, in microseconds and XLA's estimate of the bytes moved per
  replicate-step, with the step over the sum of its parts and the agent over the floor;
- cold compile of the training chunk (fresh cache directory, fresh process) and the warm
  start with the persistent compilation cache;
- peak resident memory above the process's baseline, per batch size (fresh processes);
- with ``--sweep SPEC``: the end-to-end wall time of that sweep.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

FULL_BATCHES = (1, 16, 64, 256, 1024)
QUICK_BATCHES = (2,)
LAPACK_BATCHES = (64, 256)
"""Batches at which the full bench also times training with MJX's LAPACK calls."""


# ------------------------------------------------------------------ helpers
def _train_setup(n_experts: int, window_steps: int, world=None):
    """(trainer, default params, the two-handle experiment); ``world`` reuses a built
    ``World`` (building one reads the MJCF and lays out the test grid)."""
    from mjx_reach import agent as agent_lib
    from mjx_reach.training.train import Params, TrainConfig, Trainer, experiment_mask

    config = TrainConfig(
        agent=agent_lib.AgentConfig(n_experts=n_experts),
        train_seconds=1e6,
        window_steps=window_steps,
    )
    return Trainer(config, world), Params(), experiment_mask(["left", "right"])


def measure_training(
    batch: int,
    devices,
    n_experts: int,
    window_steps: int,
    repeats: int,
    world=None,
    chunk: int | None = None,
):
    """Replicate-steps/s of the training chunk at ``batch``, sharded over ``devices``
    (``world``: a ``World`` to train in instead of the default one; ``chunk``: each
    device's replicates that many at a time, as the sweep runner trains them)."""
    import jax
    import jax.numpy as jnp

    from mjx_reach.training.parallel import padded_size, replicate_map, shard_replicates

    trainer, params, experiment = _train_setup(n_experts, window_steps, world)
    padded = padded_size(batch, len(devices))

    def batched(tree):  # one copy per replicate, sharded like the sweep runner's inputs
        return shard_replicates(
            jax.tree.map(lambda x: jnp.broadcast_to(x, (padded, *jnp.shape(x))), tree), devices
        )

    keys = shard_replicates(jax.random.split(jax.random.key(0), padded), devices)
    params, experiment = batched(params), batched(experiment)
    init = replicate_map(trainer.init, devices)
    window = replicate_map(trainer.run_window, devices, donate=True, chunk=chunk)
    carry = init(keys, params, experiment)
    for _ in range(2):  # compile, then settle the carry's sharding (a second signature)
        carry, _ = window(carry, params, experiment)
    jax.block_until_ready(carry)
    cpu0, t0 = time.process_time(), time.perf_counter()
    for _ in range(repeats):
        carry, metrics = window(carry, params, experiment)
    jax.block_until_ready(carry)
    elapsed = time.perf_counter() - t0
    # cores busy on average: shows whether one device already uses every core (then
    # sharding over more CPU devices cannot add throughput)
    cores_busy = (time.process_time() - cpu0) / elapsed
    return padded * window_steps * repeats / elapsed, cores_busy


def measure_floor(batch: int, n_experts: int, steps: int) -> float:
    """Replicate-steps/s of the floor kernel: per step, read and write every weight and
    trace of ``batch`` replicates once (``w += eta * s * e``, ``e = gamma lambda e + x``)."""
    body, state = _floor_runner(batch, n_experts)
    return batch * steps / _timed_scan(body, state, steps)


def peer_steps(batch: int, quick: bool) -> int:
    """Control steps the peer runs at ``batch``: about 20k replicate-steps, 50-400 steps."""
    return 20 if quick else max(50, min(400, 20_000 // batch))


def measure_peer(batch: int, n_experts: int, processes: int, quick: bool) -> float:
    """Replicate-steps/s of the batched NumPy/MuJoCo peer: ``batch`` replicates split over
    ``processes`` worker processes (one core each)."""
    from mjx_reach.baselines import peer

    return peer.measure_peer(batch, n_experts, peer_steps(batch, quick), processes)


def measure_twin(seconds: float, n_experts: int) -> float:
    from mjx_reach.baselines.twin import train_reference

    _, stats = train_reference(n_experts=n_experts, conditions=(0, 2), train_seconds=seconds)
    return stats["steps_per_second"]


def measure_world_mjx(batch: int, steps: int, world=None) -> float:
    """Control steps/s of ``jit(vmap(World.step))`` in a ``lax.scan`` of ``steps`` periods,
    random equilibrium points held for the whole scan, one device (``world``: another
    ``World`` than the default one)."""
    import jax
    import jax.numpy as jnp

    from mjx_reach.world.env import World, WorldParams

    world, params = world or World(), WorldParams()
    low = jnp.asarray(world.joint_low, jnp.float32)
    high = jnp.asarray(world.joint_high, jnp.float32)

    def run(key):
        k_reset, k_ep = jax.random.split(key)
        state = world.reset(params, k_reset, jnp.int32(2))
        eps = jax.random.uniform(k_ep, (steps, 2), jnp.float32, low, high)

        def body(state, ep):
            state, reward, _, _ = world.step(params, state, ep)
            return state, reward

        return jax.lax.scan(body, state, eps)[1].sum()

    fn = jax.jit(jax.vmap(run))
    keys = jax.random.split(jax.random.key(0), batch)
    jax.block_until_ready(fn(keys))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    return batch * steps / (time.perf_counter() - t0)


def measure_world_native(steps: int) -> float:
    """Control steps/s of native MuJoCo (float64) on the same MJCF, substeps and touch
    checks, stepped from a Python loop (``twin.NativeWorld``)."""
    import numpy as np

    from mjx_reach.baselines.twin import NativeWorld

    world = NativeWorld()
    rng = np.random.default_rng(0)
    world.random_reset(rng, 2)
    eps = rng.uniform(world.low, world.high, (steps, 2))
    t0 = time.perf_counter()
    for ep in eps:
        world.step(ep, trial_timeout=1e9)
    return steps / (time.perf_counter() - t0)


def _bytes_per_call(fn, *args) -> float:
    """XLA's static estimate of the bytes one call of jitted ``fn`` reads and writes."""
    cost = fn.lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost.get("bytes accessed", float("nan")))


def _timed_call(run, carry) -> float:
    """Seconds of one warm call of ``run`` (jitted, ``carry -> carry``): the first call
    compiles, the second is timed on its output."""
    import jax

    carry = jax.block_until_ready(run(carry))
    t0 = time.perf_counter()
    jax.block_until_ready(run(carry))
    return time.perf_counter() - t0


def _timed_scan(step, carry, steps: int) -> float:
    """Seconds of one warm call of ``jit(scan(step))`` over ``steps`` iterations."""
    import jax
    import jax.numpy as jnp

    run = jax.jit(lambda c: jax.lax.scan(step, c, jnp.arange(steps))[0], donate_argnums=0)
    return _timed_call(run, carry)


def measure_breakdown(
    batch: int, n_experts: int, steps: int, window_steps: int = 200, rounds: int = 5
) -> dict:
    """Where a training step's time goes, at ``batch`` replicates on one device: the
    world (``World.step``), perception (``observe``), the agent (``agent.step``: forward,
    TD errors, updates, traces, noise) and the whole control step, each alone in a
    ``jit(scan(vmap(...)))``, against the floor kernel, timed in ``rounds`` interleaved
    rounds (medians). For each part: replicate-steps/s,
    microseconds per replicate-step, and XLA's static estimate of the bytes one step
    moves per replicate (``cost_analysis``; the world's substep loop is counted once)."""
    import jax
    import jax.numpy as jnp

    from mjx_reach import agent as agent_lib

    trainer, params, experiment = _train_setup(n_experts, 1)
    keys = jax.random.split(jax.random.key(0), batch)
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    carry = init(keys, params, experiment)
    world0, obs0 = carry.world, jax.vmap(trainer.observe, in_axes=(None, 0))(params, carry.world)
    posture0 = trainer.normalised_posture(world0.qpos)
    ability = jnp.float32(0.5)

    def agent_one(state, obs, t, key, posture):
        # a trial ends every 20 steps with a handle reward: every learning path is live
        ended = (t % 20) == 19
        reward = jnp.where(ended, 1.0, 0.0)
        draw = jax.random.uniform(jax.random.fold_in(key, t), (2,), jnp.float32, -1.0, 1.0)
        return agent_lib.step(params.agent, state, obs, reward, ended, posture, draw, ability)

    agent_vmapped = jax.vmap(agent_one, in_axes=(0, 0, None, 0, 0))

    def agent_step(state, t):
        # a code that changes every step, so that nothing of the agent's work on it can
        # be hoisted out of the loop
        wobble = 1.0 + 1e-3 * jnp.sin(t.astype(jnp.float32))
        obs = obs0._replace(arm=obs0.arm * wobble, gaze=obs0.gaze * wobble)
        new_state, executed, _ = agent_vmapped(state, obs, t, keys, posture0)
        return new_state, executed.sum()

    # The world steps with the equilibrium points a training window produced, replayed:
    # held at one posture instead, its arm stays still and the constraint solver, which
    # iterates until every replicate's joint-limit problem has converged, does far less
    # than in training (measured: docs/bench/README.md), so the parts would not add up to
    # the whole step.
    window_trainer = _train_setup(n_experts, window_steps, world=trainer.world)[0]
    recorded = _training_equilibrium_points(window_trainer, params, experiment, carry)
    replayed = jnp.resize(recorded, (steps, *recorded.shape[1:]))  # [steps, batch, 2]

    def world_step(state, t):
        new_state, reward, _, _ = jax.vmap(trainer.world.step, in_axes=(None, 0, 0))(
            params.world, state, replayed[t]
        )
        return new_state, reward.sum()

    def draws_step(state, t):
        # one window's draws, charged to each of its control steps: timed per window
        del t
        carry, total = state
        new_carry, draws = next_draws(carry)
        # every draw feeds the carry, so that the compiler can leave none of them out
        total = total + sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(draws))
        return (new_carry, total), None

    observe_vmapped = jax.vmap(trainer.observe, in_axes=(None, 0))

    def perception_step(carry, t):
        # the codes feed the carry, so that the compiler can neither skip nor fold them
        state, arm, gaze = carry
        moved = state._replace(qpos=state.qpos + 1e-4 * jnp.sin(t.astype(jnp.float32)))
        obs = observe_vmapped(params, moved)
        return (moved, 0.5 * arm + obs.arm, 0.5 * gaze + obs.gaze), None

    next_draws = jax.vmap(lambda c: window_trainer.next_draws(c, params, experiment, window_steps))
    result: dict = {"batch": batch, "steps": steps, "rounds": rounds}
    one_step = {  # name: (step(state, t) -> (state, out), state, control steps it covers)
        "world": (world_step, world0, 1),
        "perception": (perception_step, (world0, obs0.arm, obs0.gaze), 1),
        "agent": (agent_step, carry.agent, 1),
        "draws": (draws_step, (carry, jnp.zeros((), jnp.float32)), window_steps),
    }
    runs, bytes_per = {}, {}
    for name, (step, state, covers) in one_step.items():
        one = jax.jit(lambda s, step=step: step(s, jnp.int32(0)))
        bytes_per[name] = _bytes_per_call(one, state) / (batch * covers)
        length = max(1, steps // covers)
        runs[name] = (_scan_runner(step, length), jax.tree.map(jnp.copy, state), length * covers)

    # The whole control step as the training loop runs it (``measure_training``'s program
    # on one device: windows of ``window_steps``, whose random draws are made at their
    # start; the carry donated and sharded as in the sweep runner), so that this row and
    # the training table agree. Bytes: a one-step window's program.
    def window_of(n: int):
        window_trainer = _train_setup(n_experts, n, world=trainer.world)[0]
        vmapped = jax.vmap(window_trainer.run_window, in_axes=(0, None, None))
        return jax.jit(lambda c: vmapped(c, params, experiment)[0], donate_argnums=0)

    bytes_per["control_step"] = _bytes_per_call(window_of(1), carry) / batch
    window, window_carry = _window_runner(batch, n_experts, window_steps)
    runs["control_step"] = (window, window_carry, window_steps)
    floor_step, floor_state = _floor_runner(batch, n_experts)
    runs["floor"] = (_scan_runner(floor_step, steps), floor_state, steps)
    bytes_per["floor"] = _floor_bytes(batch, n_experts) / batch
    # Every part, the whole step and the floor timed in turn, round after round, each
    # figure the median of its rounds: on a shared machine the speed drifts by tens of
    # per cent between minutes, and parts timed minutes apart would not add up.
    times = _interleaved(runs, rounds)
    for name, seconds in times.items():
        per_step = 1e6 * float(np.median(seconds)) / batch
        result[name] = {
            "replicate_steps_per_s": 1e6 / per_step,
            "us_per_replicate_step": per_step,
            "bytes_per_replicate_step": bytes_per[name],
        }
    parts_us = sum(result[name]["us_per_replicate_step"] for name in BREAKDOWN_PARTS)
    result["step_over_parts"] = result["control_step"]["us_per_replicate_step"] / parts_us
    result["agent_over_floor"] = (
        result["agent"]["us_per_replicate_step"] / result["floor"]["us_per_replicate_step"]
    )
    return result


def _scan_runner(step, length: int):
    """``jit(scan(step))`` over ``length`` steps, the carry donated: ``state -> state``."""
    import jax
    import jax.numpy as jnp

    return jax.jit(lambda c: jax.lax.scan(step, c, jnp.arange(length))[0], donate_argnums=0)


def _window_runner(batch: int, n_experts: int, window_steps: int):
    """(``carry -> carry``: one training window at ``batch`` on one device, as
    ``measure_training`` runs it, and its first carry)."""
    import jax
    import jax.numpy as jnp

    from mjx_reach.training.parallel import replicate_map, shard_replicates

    devices = jax.local_devices()[:1]
    trainer, params, experiment = _train_setup(n_experts, window_steps)

    def batched(tree):
        return shard_replicates(
            jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *jnp.shape(x))), tree), devices
        )

    keys = shard_replicates(jax.random.split(jax.random.key(0), batch), devices)
    params, experiment = batched(params), batched(experiment)
    carry = replicate_map(trainer.init, devices)(keys, params, experiment)
    window = replicate_map(trainer.run_window, devices, donate=True)
    return (lambda c: window(c, params, experiment)[0]), carry


def _floor_runner(batch: int, n_experts: int):
    """The floor kernel (``measure_floor``, the breakdown's ``floor``): (``step(state, t)``,
    one read and write of every weight and trace of ``batch`` replicates, and its state)."""
    import jax
    import jax.numpy as jnp

    from mjx_reach.world.perception import ARM_UNITS, GAZE_UNITS

    e, n, g = n_experts, ARM_UNITS, GAZE_UNITS
    state = (
        jnp.zeros((batch, e, 2, n)),
        jnp.zeros((batch, e, n)),
        jnp.zeros((batch, e, 2, n)),
        jnp.zeros((batch, e, n)),
        jnp.zeros((batch, 2, e, g)),
    )
    x = jax.random.uniform(jax.random.key(0), (batch, n))

    def step(state, t):
        actor_w, critic_w, actor_e, critic_e, gates = state
        s = jnp.sin(t.astype(jnp.float32))
        return (
            actor_w + 0.1 * s * actor_e,
            critic_w + 0.1 * s * critic_e,
            0.9 * actor_e + x[:, None, None, :],
            0.9 * critic_e + x[:, None, :],
            gates * (1.0 + 0.01 * s),
        ), None

    return step, state


def _interleaved(runs: dict, rounds: int) -> dict[str, list[float]]:
    """Seconds per control step of each run (``name: (call, state, control steps per
    call)``), one timed call of each in turn per round after a warm-up call each."""
    import jax

    states = {}
    for name, (call, state, _) in runs.items():
        states[name] = jax.block_until_ready(call(state))
    seconds: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, (call, _, covers) in runs.items():
            t0 = time.perf_counter()
            states[name] = jax.block_until_ready(call(states[name]))
            seconds[name].append((time.perf_counter() - t0) / covers)
    return seconds


def _training_equilibrium_points(window_trainer, params, experiment, carry):
    """The muscles' equilibrium points [window_steps, batch, 2] of one training window of
    ``window_trainer``, run from ``carry`` (a batch of fresh replicates) after two windows
    of warm-up."""
    import jax
    import jax.numpy as jnp

    def equilibrium_point(carry, draws, new_carry, transition):
        del carry, draws, new_carry
        return window_trainer.equilibrium_point(transition.info.executed_action)

    run = jax.jit(
        jax.vmap(lambda c: window_trainer.run_window(c, params, experiment, equilibrium_point)[::2])
    )
    for _ in range(3):
        carry, points = run(carry)
    return jnp.swapaxes(points, 0, 1)


def _floor_bytes(batch: int, n_experts: int) -> float:
    from mjx_reach.world.perception import ARM_UNITS, GAZE_UNITS

    per_replicate = n_experts * (2 * ARM_UNITS * 2 + ARM_UNITS * 2) + 2 * n_experts * GAZE_UNITS
    return 2.0 * 4.0 * per_replicate * batch  # read and write, float32


def _probe(args: list[str], env: dict | None = None) -> dict:
    """Run this module's hidden probe in a fresh process and return its JSON."""
    cmd = [sys.executable, "-m", "mjx_reach.tools.bench", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    if proc.returncode != 0:
        raise RuntimeError(f"bench probe {args} failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _compile_probe(n_experts: int, window_steps: int, batch: int) -> dict:
    """In a fresh process: seconds from nothing to a compiled, executed training chunk."""
    t0 = time.perf_counter()
    import jax

    trainer, params, experiment = _train_setup(n_experts, window_steps)
    keys = jax.random.split(jax.random.key(0), batch)
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    window = jax.jit(jax.vmap(trainer.run_window, in_axes=(0, None, None)))
    carry = init(keys, params, experiment)
    t1 = time.perf_counter()
    compiled = window.lower(carry, params, experiment).compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(carry, params, experiment))
    t3 = time.perf_counter()
    return {"setup_s": t1 - t0, "compile_s": t2 - t1, "first_chunk_s": t3 - t2, "total_s": t3 - t0}


def _memory_probe(n_experts: int, window_steps: int, batch: int) -> dict:
    """In a fresh process: peak RSS above the baseline (imports, world, compile of a
    batch-1 chunk) for a run at ``batch``."""
    import resource

    import jax

    def rss_mb() -> float:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    trainer, params, experiment = _train_setup(n_experts, window_steps)
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    window = jax.jit(jax.vmap(trainer.run_window, in_axes=(0, None, None)), donate_argnums=0)

    keys = jax.random.split(jax.random.key(0), batch)
    shapes = jax.eval_shape(init, keys, params, experiment)
    init_c = init.lower(keys, params, experiment).compile()
    window_c = window.lower(shapes, params, experiment).compile()
    baseline = rss_mb()  # imports, world, both executables: everything but the batch's data
    carry = init_c(keys, params, experiment)
    for _ in range(2):
        carry, _ = window_c(carry, params, experiment)
    jax.block_until_ready(carry)
    resident = rss_mb()
    del carry
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    per_replicate = max(resident - baseline, 1e-3) / batch
    return {
        "baseline_mb": baseline,
        "resident_mb": resident,
        "peak_mb": peak,
        "mb_per_replicate": per_replicate,
    }


# ------------------------------------------------------------------ the benchmark
def machine() -> dict:
    import jax

    return {
        "platform": jax.default_backend(),
        "devices": [str(d) for d in jax.local_devices()],
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "jax": jax.__version__,
    }


def run_sweep_bench(spec_path: str) -> dict:
    """``mjx-reach bench --sweep SPEC --sweep-only``: the sweep's wall time before and
    after the runner's chunks (:func:`_time_sweep`), without the rest of the bench."""
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine(),
        "sweep": _time_sweep(spec_path),
    }


def format_sweep(result: dict) -> str:
    return f"mjx-reach bench --sweep-only, {result['date']}\n" + _sweep_line(result["sweep"])


def _sweep_line(w: dict) -> str:
    if "wall_s" in w:  # runs from before the runner trained in chunks
        return f"sweep {w['spec']}: {w['wall_s'] / 60:.1f} min"
    return (
        f"sweep {w['spec']} ({w['cells']} cells) end to end, fresh process and cache "
        f"each: {w['before_wall_s'] / 60:.1f} min with every replicate of a device at "
        f"once, {w['after_wall_s'] / 60:.1f} min in the runner's chunks of "
        f"{w['after_chunk']} ({w['speedup']:.2f}x)"
    )


def run_bench(quick: bool = False, sweep: str | None = None, n_experts: int = 4) -> dict:
    import jax

    batches = QUICK_BATCHES if quick else FULL_BATCHES
    window_steps = 20 if quick else 200
    repeats = 1 if quick else 3
    devices = jax.local_devices()
    result: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "quick": quick,
        "machine": machine(),
        "n_experts": n_experts,
        "window_steps": window_steps,
        "training": [],
        "floor": [],
        "peer": [],
    }
    n_cores = os.cpu_count() or 1
    for batch in batches:
        one, one_busy = measure_training(batch, devices[:1], n_experts, window_steps, repeats)
        all_, all_busy = measure_training(batch, devices, n_experts, window_steps, repeats)
        floor = measure_floor(batch, n_experts, window_steps)
        result["training"].append(
            {
                "batch": batch,
                "one_device": one,
                "all_devices": all_,
                "n_devices": len(devices),
                "cores_busy_one_device": one_busy,
                "cores_busy_all_devices": all_busy,
            }
        )
        result["floor"].append({"batch": batch, "replicate_steps_per_s": floor})
        result["peer"].append(
            {
                "batch": batch,
                "one_process": measure_peer(batch, n_experts, 1, quick),
                "all_cores": measure_peer(batch, n_experts, min(n_cores, batch), quick),
                "processes": min(n_cores, batch),
                "steps": peer_steps(batch, quick),
            }
        )
    result["chunks"] = measure_chunks(
        QUICK_CHUNK_BATCH if quick else CHUNK_BATCH,
        devices,
        n_experts,
        window_steps,
        repeats,
        QUICK_CHUNKS if quick else CHUNKS,
        1 if quick else 2,
    )
    lapack_world = _lapack_world()  # built once: a World lays out its test grid on the host
    result["linalg_before_after"] = [
        measure_linalg_before_after(
            batch, devices, n_experts, window_steps, repeats, lapack_world, 1 if quick else 2
        )
        for batch in (QUICK_BATCHES if quick else LAPACK_BATCHES)
    ]
    result["solver_options"] = measure_solver_options(
        QUICK_BATCHES[0] if quick else 64, n_experts, window_steps, repeats, 1 if quick else 2
    )
    result["twin_steps_per_s"] = measure_twin(2.0 if quick else 20.0, n_experts)
    world_steps = 50 if quick else 1000
    result["world"] = {
        "mjx": [
            {
                "batch": b,
                "control_steps_per_s": measure_world_mjx(b, world_steps),
                "lapack_control_steps_per_s": measure_world_mjx(b, world_steps, lapack_world),
            }
            for b in ((2,) if quick else (1, 64, 256))
        ],
        "native_control_steps_per_s": measure_world_native(world_steps * (1 if quick else 20)),
        "substeps": _substeps(),
    }
    from mjx_reach.training.parallel import CPU_CHUNK

    # at the batch a device runs at a time in the sweep runner (its chunk), and at 64,
    # the batch of the earlier runs' breakdowns
    result["breakdown"] = measure_breakdown(
        2 if quick else CPU_CHUNK, n_experts, world_steps, window_steps
    )
    if not quick:
        result["breakdown_64"] = measure_breakdown(64, n_experts, world_steps, window_steps)
    with tempfile.TemporaryDirectory(prefix="mjx-reach-cache-") as cache:
        env = {"MJX_REACH_CACHE_DIR": cache}
        probe = ["--probe", "compile", str(n_experts), str(window_steps), "2"]
        result["compile"] = {"cold": _probe(probe, env), "warm": _probe(probe, env)}
    result["memory"] = [
        {"batch": b, **_probe(["--probe", "memory", str(n_experts), str(window_steps), str(b)])}
        for b in ((16,) if quick else (16, 64, 256, 1024))
    ]
    best = table_best = max(
        result["training"], key=lambda r: max(r["one_device"], r["all_devices"])
    )
    runner = result["chunks"]
    runner_rate = runner["best"].get(str(runner["runner_chunk"]))
    if runner_rate and runner_rate > max(best["one_device"], best["all_devices"]):
        # the sweep runner's way (its batch in chunks) beats every unchunked batch
        best = {
            "batch": runner["batch"],
            "one_device": 0.0,
            "all_devices": runner_rate,
            "chunk": runner["runner_chunk"],
        }
    best_peer = max(result["peer"], key=lambda r: max(r["one_process"], r["all_cores"]))
    best_one = max(result["training"], key=lambda r: r["one_device"])
    best_peer_one = max(result["peer"], key=lambda r: r["one_process"])
    floor_64 = [f for f in result["floor"] if f["batch"] == 64]
    step_64 = [t for t in result["training"] if t["batch"] == 64]
    result["summary"] = {
        "best_batch": best["batch"],
        "best_chunk": best.get("chunk"),
        "best_replicate_steps_per_s": max(best["one_device"], best["all_devices"]),
        "best_peer_batch": best_peer["batch"],
        "best_peer_replicate_steps_per_s": max(best_peer["one_process"], best_peer["all_cores"]),
        "speedup_over_peer": max(best["one_device"], best["all_devices"])
        / max(best_peer["one_process"], best_peer["all_cores"]),
        "speedup_over_peer_one_core": best_one["one_device"] / best_peer_one["one_process"],
        "step_time_over_floor_batch_64_one_device": (
            floor_64[0]["replicate_steps_per_s"] / step_64[0]["one_device"]
            if floor_64 and step_64
            else None
        ),
        "speedup_over_twin": max(best["one_device"], best["all_devices"])
        / result["twin_steps_per_s"],
        # of the table's best batch (every replicate at once)
        "all_devices_over_one": table_best["all_devices"] / table_best["one_device"],
        "step_time_over_floor": next(
            f["replicate_steps_per_s"] for f in result["floor"] if f["batch"] == table_best["batch"]
        )
        / max(table_best["one_device"], table_best["all_devices"]),
    }
    if sweep:
        result["sweep"] = _time_sweep(sweep)
    return result


CHUNK_BATCH = 256
"""The batch the chunks are measured at: ``max_batch``'s default, what the sweeps run."""
CHUNKS = (None, 8, 16, 32)
"""Replicates per device at a time (None: all at once), measured alternately."""
QUICK_CHUNK_BATCH, QUICK_CHUNKS = 8, (None, 2)


def measure_chunks(
    batch: int,
    devices,
    n_experts: int,
    window_steps: int,
    repeats: int,
    chunks: Sequence[int | None],
    rounds: int = 2,
) -> dict:
    """Training replicate-steps/s at ``batch`` on all ``devices``, each device's
    replicates all at once and ``chunk`` at a time (the sweep runner's way,
    :func:`mjx_reach.training.parallel.chunk_size`), in turn ``rounds`` times so that the
    machine's drift hits all alike: the best of each, every round, and the chunk the
    runner uses here."""
    from mjx_reach.training.parallel import default_chunk

    rates: dict[str, list[float]] = {str(c): [] for c in chunks}
    for _ in range(rounds):
        for c in chunks:
            rate = measure_training(batch, devices, n_experts, window_steps, repeats, chunk=c)[0]
            rates[str(c)].append(rate)
    return {
        "batch": batch,
        "n_devices": len(devices),
        "runner_chunk": default_chunk(devices),
        "best": {name: max(values) for name, values in rates.items()},
        "rounds": rates,
    }


def _alternating(worlds: dict, batch, devices, n_experts, window_steps, repeats, rounds):
    """Training replicate-steps/s in each of ``worlds`` (name: World), measured in turn
    ``rounds`` times so that the machine's drift hits all alike: (the best of each, every
    round's rates)."""
    rates: dict[str, list[float]] = {name: [] for name in worlds}
    for _ in range(rounds):
        for name, world in worlds.items():
            rates[name].append(
                measure_training(batch, devices, n_experts, window_steps, repeats, world)[0]
            )
    return {name: max(values) for name, values in rates.items()}, rates


def measure_linalg_before_after(
    batch: int,
    devices,
    n_experts: int,
    window_steps: int,
    repeats: int,
    lapack_world,
    rounds: int = 2,
) -> dict:
    """Training replicate-steps/s at ``batch`` on all ``devices`` with MJX's LAPACK
    Cholesky calls ("before", ``lapack_world``: :func:`_lapack_world`) and with
    mjx_reach.world.linalg's closed forms ("after", the default world), measured alternately
    ``rounds`` times each so that the machine's drift hits both alike; the best of each,
    and the ratio."""
    from mjx_reach.world.env import World

    worlds = {"before_lapack": lapack_world, "after_closed_form": World()}
    best, rates = _alternating(worlds, batch, devices, n_experts, window_steps, repeats, rounds)
    return {
        "batch": batch,
        "n_devices": len(devices),
        **best,
        "speedup": best["after_closed_form"] / best["before_lapack"],
        "rounds": rates,
    }


SOLVER_OPTIONS = {
    "iterations_1": {"iterations": "1"},
    "tolerance_1e-5": {"tolerance": "1e-5"},
}
"""MJX solver settings that would make the step cheaper but change the physics beyond
rounding (``measure_solver_options``: what each buys, and how far it moves the arm); the
package keeps the MJCF's (docs/world.md)."""


def _solver_variant_path(directory: str, settings: dict[str, str]) -> str:
    """The packaged MJCF with its ``<option>`` attributes overridden, written into
    ``directory`` (so that its relative asset paths still resolve: none today)."""
    import re

    from mjx_reach.world.env import default_model_path

    text = Path(default_model_path()).read_text()
    option = re.search(r"<option\b[^>]*/>", text).group(0)
    changed = option
    for name, value in settings.items():
        if re.search(rf'\b{name}="[^"]*"', changed):
            changed = re.sub(rf'\b{name}="[^"]*"', f'{name}="{value}"', changed)
        else:
            changed = changed.replace("/>", f' {name}="{value}"/>')
    path = Path(directory) / f"arm_{'_'.join(f'{k}{v}' for k, v in settings.items())}.xml"
    path.write_text(text.replace(option, changed))
    return str(path)


def solver_deviation(settings: dict[str, str], substeps: int = 20000, seed: int = 0) -> dict:
    """How far a solver setting moves the arm, in native MuJoCo (float64): from the same
    state, one substep under the packaged settings and one under ``settings``; the states
    follow a trajectory whose equilibrium point jumps every 10 substeps, clipped to the
    joint ranges half the time so that the joint limits bind. The largest difference of
    the joint angles after one substep (rad), over the substeps where a limit bound, and
    the share of those substeps."""
    import mujoco

    from mjx_reach.world.env import default_model_path

    with tempfile.TemporaryDirectory() as directory:
        variant = mujoco.MjModel.from_xml_path(_solver_variant_path(directory, settings))
    packaged = mujoco.MjModel.from_xml_path(default_model_path())
    for m in (packaged, variant):
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    trajectory, a, b = (mujoco.MjData(packaged), mujoco.MjData(packaged), mujoco.MjData(variant))
    rng = np.random.default_rng(seed)
    low, high = packaged.jnt_range[:2, 0], packaged.jnt_range[:2, 1]
    span = high - low
    worst, bound = 0.0, 0
    for t in range(substeps):
        if t % 10 == 0:
            trajectory.ctrl[:] = np.clip(
                rng.uniform(low - 0.3 * span, high + 0.3 * span), low, high
            )
        for data, model in ((a, packaged), (b, variant)):
            data.qpos[:], data.qvel[:] = trajectory.qpos, trajectory.qvel
            data.ctrl[:], data.qacc_warmstart[:] = trajectory.ctrl, trajectory.qacc_warmstart
            mujoco.mj_step(model, data)
        if a.nefc > 0:
            bound += 1
            worst = max(worst, float(np.abs(a.qpos - b.qpos).max()))
        mujoco.mj_step(packaged, trajectory)
    return {"max_one_substep_rad": worst, "substeps_with_a_limit": bound / substeps}


def mjx_deviation(packaged, variant, batch: int = 64, steps: int = 200, seed: int = 0) -> float:
    """The largest joint-angle difference (rad) after one control step of MJX (float32)
    between World ``variant`` and World ``packaged`` from the same states: ``batch`` arms
    follow ``packaged`` with equilibrium points drawn anew every step, clipped to the
    joint ranges half the time (so that the limits bind), for ``steps`` control steps."""
    import jax
    import jax.numpy as jnp

    from mjx_reach.training.train import Params

    params = Params().world
    low = jnp.asarray(packaged.joint_low, jnp.float32)
    high = jnp.asarray(packaged.joint_high, jnp.float32)
    keys = jax.random.split(jax.random.key(seed), batch)
    conditions = jnp.zeros(batch, jnp.int32)
    state = jax.vmap(packaged.reset, in_axes=(None, 0, 0))(params, keys, conditions)
    step_a = jax.vmap(packaged.step, in_axes=(None, 0, 0))
    step_b = jax.vmap(variant.step, in_axes=(None, 0, 0))

    def body(state, key):
        span = high - low
        ep = jax.random.uniform(key, (batch, 2), jnp.float32, low - 0.3 * span, high + 0.3 * span)
        nxt, *_ = step_a(params, state, ep)
        other, *_ = step_b(params, state, ep)
        return nxt, jnp.max(jnp.abs(nxt.qpos - other.qpos))

    run = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, steps)))
    _, worst = run(state, jax.random.key(seed + 1))
    return float(jnp.max(worst))


def measure_solver_options(
    batch: int, n_experts: int, window_steps: int, repeats: int, rounds: int = 2
) -> dict:
    """Training replicate-steps/s at ``batch`` on one device under the packaged solver
    settings and under each of ``SOLVER_OPTIONS``, alternately ``rounds`` times (the best
    of each), with each option's speed-up and its :func:`solver_deviation`."""
    import jax

    from mjx_reach.world.env import World, WorldConfig

    devices = jax.local_devices()[:1]
    with tempfile.TemporaryDirectory() as directory:
        worlds = {"packaged": World()}
        for name, settings in SOLVER_OPTIONS.items():
            path = _solver_variant_path(directory, settings)
            worlds[name] = World(WorldConfig(model_path=path))
        deviation = {
            name: mjx_deviation(worlds["packaged"], worlds[name]) for name in SOLVER_OPTIONS
        }
        best, rates = _alternating(worlds, batch, devices, n_experts, window_steps, repeats, rounds)
    return {
        "batch": batch,
        "packaged": best["packaged"],
        "options": {
            name: {
                "settings": settings,
                "replicate_steps_per_s": best[name],
                "speedup": best[name] / best["packaged"],
                "mjx_max_one_control_step_rad": deviation[name],
                **solver_deviation(settings),
            }
            for name, settings in SOLVER_OPTIONS.items()
        },
        "rounds": rates,
    }


def _lapack_world():
    """The world with MJX's own LAPACK Cholesky calls: the "before" of mjx_reach.world.linalg."""
    from mjx_reach.world.env import World, WorldConfig

    return World(WorldConfig(closed_form_linalg=False))


def _substeps() -> int:
    from mjx_reach.world.env import WorldConfig

    return WorldConfig().substeps


def _time_sweep(spec_path: str) -> dict:
    """The sweep's end-to-end wall time before and after the runner's chunks (issue 27):
    every replicate of a device at once, then the runner's chunk, each in a fresh process
    with an empty compilation cache (compiling counted in both), one after the other."""
    from mjx_reach.sweep import load_spec
    from mjx_reach.training.parallel import CPU_CHUNK

    spec = load_spec(spec_path)
    walls = {}
    for name, chunk in (("before", "none"), ("after", str(CPU_CHUNK))):
        with tempfile.TemporaryDirectory(prefix="mjx-reach-cache-") as cache:
            env = {"MJX_REACH_CACHE_DIR": cache}
            walls[name] = _probe(["--sweep-probe", spec_path, chunk], env)["wall_s"]
    return {
        "spec": spec_path,
        "cells": len(spec.cells()),
        "before_wall_s": walls["before"],
        "after_wall_s": walls["after"],
        "after_chunk": CPU_CHUNK,
        "speedup": walls["before"] / walls["after"],
    }


def _sweep_probe(spec_path: str, chunk: str) -> dict:
    """In a fresh process: one run of the sweep into a scratch directory, each device's
    replicates trained ``chunk`` at a time (``none``: all at once, as before issue 27)."""
    from mjx_reach.sweep import SweepRun, load_spec, read_spec_text
    from mjx_reach.training import parallel

    # this process's configuration of the runner, set before anything is compiled
    parallel.CPU_CHUNK = None if chunk == "none" else int(chunk)
    spec = load_spec(spec_path)
    with tempfile.TemporaryDirectory(prefix="mjx-reach-bench-sweep-") as out:
        t0 = time.perf_counter()
        SweepRun(spec, read_spec_text(spec_path), Path(out) / "results").run(progress=False)
        return {"wall_s": time.perf_counter() - t0}


def format_table(result: dict) -> str:
    lines = [
        f"mjx-reach bench ({'quick' if result['quick'] else 'full'}), {result['date']}, "
        f"{result['machine']['platform']} x {len(result['machine']['devices'])} devices, "
        f"{result['n_experts']} experts",
        f"{'batch':>6} {'1 device rs/s':>14} {'all devices':>12} {'peer 1 core':>12} "
        f"{'peer all':>10} {'floor rs/s':>12} {'cores busy 1 / all':>19}",
    ]
    for t, f, p in zip(result["training"], result["floor"], result["peer"], strict=True):
        lines.append(
            f"{t['batch']:>6} {t['one_device']:>14,.0f} {t['all_devices']:>12,.0f} "
            f"{p['one_process']:>12,.0f} {p['all_cores']:>10,.0f} "
            f"{f['replicate_steps_per_s']:>12,.0f} "
            f"{t['cores_busy_one_device']:>9.2f} / {t['cores_busy_all_devices']:.2f}"
        )
    c = result["compile"]
    s = result["summary"]
    lines += [
        f"NumPy/MuJoCo twin: {result['twin_steps_per_s']:,.0f} steps/s",
        "world alone (control steps/s, "
        f"{result['world']['substeps']} substeps): "
        + ", ".join(
            f"MJX B={w['batch']}: {w['control_steps_per_s']:,.0f} "
            f"(LAPACK {w['lapack_control_steps_per_s']:,.0f})"
            for w in result["world"]["mjx"]
        )
        + f"; native MuJoCo: {result['world']['native_control_steps_per_s']:,.0f}",
        "training, all devices, MJX's LAPACK Cholesky -> closed form (mjx_reach.world.linalg), "
        "alternating: "
        + ", ".join(
            f"B={t['batch']}: {t['before_lapack']:,.0f} -> {t['after_closed_form']:,.0f} "
            f"rs/s ({t['speedup']:.2f}x)"
            for t in result["linalg_before_after"]
        ),
        *_chunk_lines(result),
        *_breakdown_lines(result["breakdown"]),
        *(_breakdown_lines(result["breakdown_64"]) if "breakdown_64" in result else []),
        f"compile of the training chunk: cold {c['cold']['compile_s']:.1f} s "
        f"(process to first chunk {c['cold']['total_s']:.1f} s), "
        f"warm {c['warm']['compile_s']:.1f} s "
        f"(total {c['warm']['total_s']:.1f} s)",
        "memory: "
        + ", ".join(
            f"B={m['batch']}: {m['mb_per_replicate']:.2f} MB/replicate" for m in result["memory"]
        ),
        f"best: {s['best_replicate_steps_per_s']:,.0f} rs/s at batch {s['best_batch']}"
        + (f" in chunks of {s['best_chunk']} per device" if s.get("best_chunk") else "")
        + " = "
        f"{s['speedup_over_peer']:.2f}x the peer's best "
        f"({s['best_peer_replicate_steps_per_s']:,.0f} at batch {s['best_peer_batch']}); "
        f"one core against one core: {s['speedup_over_peer_one_core']:.2f}x; "
        f"{s['speedup_over_twin']:.1f}x the twin; all devices / one = "
        f"{s['all_devices_over_one']:.2f}; floor / step = {s['step_time_over_floor']:.2f}",
    ]
    if "solver_options" in result:  # runs from before issue 27 lack it
        o = result["solver_options"]
        lines.append(
            f"solver settings not taken (B={o['batch']}, one device, alternating; "
            f"packaged {o['packaged']:,.0f} rs/s): "
            + ", ".join(
                f"{name} {v['replicate_steps_per_s']:,.0f} rs/s ({v['speedup']:.2f}x), moves "
                f"the arm up to {v.get('mjx_max_one_control_step_rad', 0):.1e} rad in one "
                f"control step (MJX) and {v['max_one_substep_rad']:.1e} rad in one substep "
                f"(native float64, limits binding in {100 * v['substeps_with_a_limit']:.2f} % "
                "of substeps)"
                for name, v in o["options"].items()
            )
        )
    if "sweep" in result:
        lines.append(_sweep_line(result["sweep"]))
    return "\n".join(lines)


ALL_AT_ONCE = "None"
"""The key of ``chunks``' row in which a device trains all its replicates at once (the
JSON's keys are the chunk sizes as strings)."""


def chunk_order(names) -> list[str]:
    """``chunks``' keys in table order: all at once first, then by size (as strings they
    would sort 16 before 8)."""
    return sorted(names, key=lambda n: (n != ALL_AT_ONCE, 0 if n == ALL_AT_ONCE else int(n)))


def chunk_label(name: str) -> str:
    """``"all"`` for the row of a device's replicates all at once, else the chunk size."""
    return "all" if name == ALL_AT_ONCE else name


def _chunk_lines(result: dict) -> list[str]:
    if "chunks" not in result:  # runs from before the runner trained in chunks
        return []
    c = result["chunks"]
    return [
        f"training at batch {c['batch']} on {c['n_devices']} devices, each device's replicates "
        f"at a time (alternating; the runner: {c['runner_chunk']}): "
        + ", ".join(
            f"{chunk_label(name)}: {c['best'][name]:,.0f} rs/s" for name in chunk_order(c["best"])
        )
    ]


def _breakdown_lines(b: dict) -> list[str]:
    lines = [
        f"breakdown at batch {b['batch']}, one device: part, us per replicate-step, "
        "KB moved per replicate-step (XLA estimate)"
    ]
    for name in (*BREAKDOWN_PARTS, "control_step", "floor"):
        if name not in b:  # a run from before the part was measured
            continue
        part = b[name]
        lines.append(
            f"  {name:<13} {part['us_per_replicate_step']:>8.1f} us "
            f"{part['bytes_per_replicate_step'] / 1e3:>9.0f} KB"
        )
    if "step_over_parts" in b:
        lines.append(
            f"  the whole step over the sum of its parts: {b['step_over_parts']:.2f}x; "
            f"the agent over the floor kernel: {b['agent_over_floor']:.2f}x"
        )
    return lines


BREAKDOWN_PARTS = ("world", "perception", "agent", "draws")
"""The parts of a control step the breakdown times alone; what the whole step adds beyond
their sum is the loop's own work (the scan, the trial resets' selects, the window's sums)."""


MAY_BE_ZERO = ("max_one_substep_rad", "substeps_with_a_limit", "mjx_max_one_control_step_rad")
"""Figures that are measured deviations or shares: zero is a result, not a failure."""


def check_result(result: dict) -> None:
    """Every figure is a positive finite number (the tests' check; never a threshold)."""

    def walk(value, path):
        if path.rsplit(".", 1)[-1] in MAY_BE_ZERO and value == 0:
            return
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{path}.{k}")
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, f"{path}[{i}]")
        elif isinstance(value, bool) or isinstance(value, str):
            return
        elif isinstance(value, (int, float)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"bench figure {path} = {value} is not positive and finite")

    walk({k: v for k, v in result.items() if k not in ("machine", "date", "quick")}, "result")


def main_probe(argv: list[str]) -> None:
    kind, n_experts, window_steps, batch = argv[0], int(argv[1]), int(argv[2]), int(argv[3])
    fn = _compile_probe if kind == "compile" else _memory_probe
    print(json.dumps(fn(n_experts, window_steps, batch)))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--sweep-probe":
        from mjx_reach.training.devices import configure_cpu_devices

        configure_cpu_devices(None)  # one device per core, as mjx-reach sweep runs
        print(json.dumps(_sweep_probe(sys.argv[2], sys.argv[3])))
    elif len(sys.argv) > 1 and sys.argv[1] == "--probe":
        from mjx_reach.training.devices import configure_cpu_devices

        configure_cpu_devices(1)
        main_probe(sys.argv[2:])
