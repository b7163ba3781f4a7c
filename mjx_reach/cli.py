"""The ``mjx-reach`` command line."""

from __future__ import annotations

import argparse
import sys
import time


def _rollout(args: argparse.Namespace) -> int:
    """A short batched rollout of the world with random equilibrium points."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_reach.world import CONDITIONS, World, WorldConfig, WorldParams

    world = World(WorldConfig(contact_mode=args.contact_mode))
    params = WorldParams()
    batch, steps = args.batch, args.steps
    low = jnp.asarray(world.joint_low, jnp.float32)
    high = jnp.asarray(world.joint_high, jnp.float32)

    def run(key):
        k_reset, k_cond, k_ep = jax.random.split(key, 3)
        condition = jax.random.randint(k_cond, (), 0, 3)
        state = world.reset(params, k_reset, condition)

        def body(carry, key):
            state, ep = carry
            k_new, k_switch, k_reset = jax.random.split(key, 3)
            # hold each random equilibrium point for about half a second
            switch = jax.random.uniform(k_switch) < 0.1
            ep = jnp.where(switch, jax.random.uniform(k_new, (2,), jnp.float32, low, high), ep)
            state, reward, terminated, truncated = world.step(params, state, ep)
            ended = terminated | truncated
            fresh = world.reset(params, k_reset, state.condition)
            state = jax.tree.map(lambda a, b: jnp.where(ended, a, b), fresh, state)
            return (state, ep), (reward, terminated, truncated)

        first_ep = jax.random.uniform(k_ep, (2,), jnp.float32, low, high)
        keys = jax.random.split(key, steps)
        return jax.lax.scan(body, (state, first_ep), keys)[1]

    fn = jax.jit(jax.vmap(run))
    keys = jax.random.split(jax.random.key(args.seed), batch)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    reward, terminated, truncated = jax.block_until_ready(fn(keys))
    run_s = time.perf_counter() - t0
    reward, terminated, truncated = map(np.asarray, (reward, terminated, truncated))
    print(
        f"world rollout: {batch} replicates x {steps} control steps "
        f"({world.config.control_period * 1000:.0f} ms, {world.config.substeps} substeps), "
        f"contact_mode={args.contact_mode}, conditions {', '.join(CONDITIONS)}"
    )
    print(
        f"  handle touches {int((terminated & (reward > 0)).sum())}, "
        f"cup touches {int((terminated & (reward < 0)).sum())}, "
        f"time-outs {int(truncated.sum())}"
    )
    print(
        f"  compile {compile_s:.1f} s, run {run_s:.2f} s: "
        f"{batch * steps / run_s:,.0f} control steps/s on {jax.devices()[0].platform}"
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    return _rollout(argparse.Namespace(batch=64, steps=400, seed=0, contact_mode="geometric"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mjx-reach", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="the small default demonstration")
    demo.set_defaults(func=_demo)
    rollout = sub.add_parser("rollout", help="random-EP rollout of the world")
    rollout.add_argument("--batch", type=int, default=64)
    rollout.add_argument("--steps", type=int, default=400)
    rollout.add_argument("--seed", type=int, default=0)
    rollout.add_argument("--contact-mode", choices=("geometric", "mjx"), default="geometric")
    rollout.set_defaults(func=_rollout)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
