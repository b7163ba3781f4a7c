"""Watching a saved agent (issue 20): noise-free trials of one replicate rolled out step by
step (postures and gates), rendered by :mod:`mjx_reach.trained.render` into a video, a contact
sheet or a policy field.

The trials are the grid test's (docs/model.md section 7): learning off, noise off, from
start postures of the test grid, so what a video shows is what the test scored.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_reach.trained.agents import AgentError, SavedAgent
from mjx_reach.training.evaluate import _test_policy
from mjx_reach.world.env import HANDLE_REWARD


def trainer_for(cell):
    """The trainer of ``cell``'s static config, one per config (the rollouts' programs are
    cached by it)."""
    from mjx_reach.sweep.plan import Batch
    from mjx_reach.sweep.runner import compiled_for

    config = Batch("watch", (cell,)).train_config(cell.resolved()["params"]["trial_timeout"])
    return compiled_for(config, jax.local_devices()[:1]).trainer


@functools.cache
def _rollout_fn(trainer, n_steps: int):
    def one_trial(agent_state, params, layout, start):
        act = _test_policy(trainer, agent_state, params._replace(layout=layout), None)
        world = trainer.world.reset_to(params.world, start, 0, layout)
        limit = jnp.round(params.world.trial_timeout / trainer.config.world.control_period)

        def body(carry, t):
            world, done, reward = carry
            action, actor_gates, critic_gates = act(world)
            stepped, r, terminated, _ = trainer.world.step(
                params.world, world, trainer.equilibrium_point(action)
            )
            ended = terminated | (t + 1 >= limit)
            out = (world.qpos, world.handle_pos, actor_gates, critic_gates, done)
            new = jax.tree.map(lambda a, b: jnp.where(done, b, a), stepped, world)
            reward = jnp.where(done, reward, jnp.where(terminated, r, 0.0))
            return (new, done | ended, reward), out

        init = (world, jnp.zeros((), bool), jnp.zeros((), jnp.float32))
        (last, _, reward), trace = jax.lax.scan(body, init, jnp.arange(n_steps))
        return trace, last.qpos, reward

    return jax.jit(jax.vmap(one_trial, in_axes=(None, None, None, 0)))


def rollout_clip(agent: SavedAgent, condition: str, starts: int = 4, title: str = ""):
    """A :class:`mjx_reach.trained.render.Clip` of ``starts`` noise-free trials of ``agent`` on
    ``condition`` (a name of its world or an angle such as ``a150``), from test-grid
    starts spread over the grid, back to back."""
    from mjx_reach.sweep.plan import stack_params
    from mjx_reach.trained.render import Clip
    from mjx_reach.trained.retest import parse_condition

    cell = agent.cell
    label, angle = parse_condition(condition, cell)
    trainer = trainer_for(cell)
    layout = trainer.world.layout(cell.geometry, [angle])
    params = jax.tree.map(lambda x: x[0], stack_params((cell,), trainer.world))
    grid = np.asarray(layout.test_grid[0])
    if not 1 <= starts <= len(grid):
        raise AgentError(f"--starts: {starts} is not in [1, {len(grid)}]")
    chosen = np.unique(np.linspace(0, len(grid) - 1, starts).round().astype(int))
    n_steps = trainer.config.max_trial_steps
    trace, final_qpos, reward = _rollout_fn(trainer, n_steps)(
        agent.carry.agent, params, jax.tree.map(jnp.asarray, layout), jnp.asarray(grid[chosen])
    )
    qpos, handle, actor, critic, done = (np.asarray(x) for x in trace)
    pieces, outcome = [], []
    for i in range(len(chosen)):
        length = int((~done[i]).sum())
        r = float(reward[i])
        outcome.append("handle" if r == HANDLE_REWARD else "cup" if r < 0 else "time-out")
        # the trial's postures, and the posture it ended in (the touch)
        q = np.concatenate([qpos[i, :length], np.asarray(final_qpos[i])[None]], 0)
        pieces.append((q, handle[i, : length + 1], actor[i, : length + 1], critic[i, : length + 1]))
        if len(pieces[-1][1]) < len(q):  # the touch ended the last recorded step
            pieces[-1] = (q, *(np.concatenate([p, p[-1:]], 0) for p in pieces[-1][1:]))
    period = trainer.config.world.control_period
    lengths = [len(p[0]) for p in pieces]
    return Clip(
        qpos=np.concatenate([p[0] for p in pieces]),
        handle_pos=np.concatenate([p[1] for p in pieces]),
        cup_pos=np.asarray(layout.cup_pos, np.float64),
        actor_gates=np.concatenate([p[2] for p in pieces]),
        critic_gates=np.concatenate([p[3] for p in pieces]),
        time=np.arange(sum(lengths)) * period,
        trial=np.repeat(np.arange(len(pieces)), lengths),
        outcome=outcome,
        title=title
        or f"cell {cell.cell_id}, {cell.experiment}, {cell.n_experts}E {cell.gating}, "
        f"seed {cell.seed}, window {agent.window}, {label}",
    )


def render_clip(clip, width: int = 480, height: int = 480, say=print):
    """Frames [T, H, W, 3] of a clip with its gate panel: MuJoCo's renderer headless, else
    (one line through ``say``) the same scene in 2-D with matplotlib."""
    from mjx_reach.trained import render

    frames, _ = render.arm_frames(clip, width, height, on_fallback=say)
    return render.compose_frames(frames, clip)


def watch(agent: SavedAgent, condition: str, out: str | Path, starts: int = 4, fps: int = 20):
    """Render ``starts`` trials of ``agent`` on ``condition`` into ``out`` (.mp4 or .gif)."""
    from mjx_reach.trained import render

    out = Path(out)
    if out.suffix not in (".mp4", ".gif"):
        raise AgentError(f"--out: {out}: the video is .mp4 or .gif, not {out.suffix or 'none'}")
    if not out.parent.is_dir():
        raise AgentError(f"--out: {out}: no directory {out.parent}")
    clip = rollout_clip(agent, condition, starts)
    frames = render_clip(clip)
    render.write_video(frames, out, fps=fps)
    return out, clip


def policy_field(agent: SavedAgent, conditions=None, grid: int = 11):
    """The actor's field over the posture space per condition: ``(postures [G, G, 2],
    equilibrium points [C, G, G, 2], top expert [C, G, G], condition names)``. The actor
    gate sees only the gaze (the handle), so the top expert is one per condition: the
    colours show which expert serves which handle."""
    from mjx_reach.agent import policy as agent_policy
    from mjx_reach.sweep.plan import stack_params

    cell = agent.cell
    trainer = trainer_for(cell)
    names = list(conditions or cell.conditions)
    params = jax.tree.map(lambda x: x[0], stack_params((cell,), trainer.world))
    low, high = trainer.world.joint_low, trainer.world.joint_high
    s = np.linspace(low[0], high[0], grid)
    e = np.linspace(low[1], high[1], grid)
    postures = np.stack(np.meshgrid(s, e, indexing="ij"), -1)  # [G, G, 2]
    index = [list(cell.condition_angles).index(n) for n in names]

    @jax.jit
    def field(q, c):
        world = trainer.world.reset_to(params.world, q, c, params.layout)
        out = agent_policy(
            params.agent,
            agent.carry.agent,
            trainer.observe(params, world),
            gate_kinds=trainer.config.agent.gating_kinds,
        )
        return trainer.equilibrium_point(out.action), jnp.argmax(out.actor_gates)

    flat = jnp.asarray(postures.reshape(-1, 2), jnp.float32)
    eps, tops = [], []
    for c in index:
        ep, top = jax.vmap(field, in_axes=(0, None))(flat, c)
        eps.append(np.asarray(ep).reshape(grid, grid, 2))
        tops.append(np.asarray(top).reshape(grid, grid))
    return postures, np.stack(eps), np.stack(tops), names
