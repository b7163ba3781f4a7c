"""Many replicates at once on every local device: the one place that builds the device
mesh (the sweep runner and the bench both use it)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

REPLICATE_AXIS = "replicate"


def replicate_mesh(devices: Sequence) -> Mesh:
    """A one-axis mesh over ``devices``: the replicate axis is split evenly across them."""
    return Mesh(np.array(list(devices)), (REPLICATE_AXIS,))


def replicate_sharding(devices: Sequence) -> NamedSharding:
    """Leading [replicate] axis split over ``devices``, every other axis whole."""
    return NamedSharding(replicate_mesh(devices), PartitionSpec(REPLICATE_AXIS))


def shard_replicates(tree, devices: Sequence):
    """Place every leaf of ``tree`` (leading [replicate] axis, a multiple of the device
    count) across ``devices``."""
    sharding = replicate_sharding(devices)
    return jax.tree.map(lambda x: jax.device_put(x, sharding), tree)


def replicate_map(
    fn: Callable, devices: Sequence, donate: bool = False, chunk: int | None = None
) -> Callable:
    """``jit(shard_map(vmap(fn)))`` over a leading [replicate] axis of every argument,
    split evenly over ``devices``; with ``chunk``, each device runs its replicates
    ``chunk`` at a time (:func:`chunk_size`, through ``lax.map``'s ``batch_size``) rather
    than all at once.

    ``shard_map`` rather than a plain ``jit`` over sharded inputs: with the latter, GSPMD
    partitions the program globally, and the batched ``while_loop`` of the rejection-sampled
    resets (whose predicate is "any replicate still rejecting") becomes a cross-device
    all-reduce at every control step, which kept the two CPU devices waiting on each other
    (all devices ran at 0.75x one device). Under ``shard_map`` each device runs its own
    replicates with no communication at all."""
    spec = PartitionSpec(REPLICATE_AXIS)

    def per_device(*args):
        n = jax.tree.leaves(args)[0].shape[0]
        size = chunk_size(n, chunk)
        if size == n:
            return jax.vmap(fn)(*args)
        return jax.lax.map(lambda one: fn(*one), args, batch_size=size)

    mapped = jax.shard_map(
        per_device, mesh=replicate_mesh(devices), in_specs=spec, out_specs=spec, check_vma=False
    )
    return jax.jit(mapped, donate_argnums=0 if donate else ())


MIN_REPLICATES_PER_DEVICE = 2
"""The fewest replicates a device runs: with one, XLA:CPU compiles the vmapped program
without its batch dimension (matrix-vector products in place of matrix products, other
fusions) and a replicate's arithmetic rounds differently, so that its training diverges
from the same cell's in a larger batch (measured in the reproduce-check, issue 30: two
cells on two devices gave other gates after one window). From two on, a cell's training
does not depend on its batch (the committed sweeps ran 3 to 96 per device, and the
reproduce-check reruns two seeds of each bit for bit), but the final tests' float32
arithmetic still rounds with the batch: the hand paths by up to 1.5e-5 m, softmax's
reported gates by up to 2.0e-6 of their size (``reproduce.PATH_TOLERANCE_M``,
``reproduce.GATE_RELATIVE_TOLERANCE``)."""


def padded_size(n: int, n_devices: int, min_per_device: int = 1) -> int:
    """``n`` rounded up to a multiple of the device count, and to ``min_per_device``
    replicates per device (:data:`MIN_REPLICATES_PER_DEVICE` where results must not
    depend on the batch)."""
    per_device = max(-(-n // n_devices), min_per_device)
    return per_device * n_devices


CPU_CHUNK = 16
"""Replicates a CPU device trains at once (the sweep runner's ``chunk``; issue 27), chosen
by measurement: ``mjx-reach bench`` times training at the sweeps' batch of 256 with a
device's replicates all at once and 8, 16 and 32 at a time, alternately (``chunks`` in
docs/bench/bench.json; docs/bench/README.md). A replicate's weights and traces are about
0.2 MB, so 16 of them stay in the core's cache for a whole window, where a device's 128
do not. Chunks change no result: from two replicates per device on, a cell's arithmetic
does not depend on how many run beside it (:data:`MIN_REPLICATES_PER_DEVICE`)."""


def chunk_size(per_device: int, chunk: int | None) -> int:
    """How many of a device's ``per_device`` replicates run at once for a wanted
    ``chunk``: ``per_device`` itself when no chunk is wanted or it is no larger; else the
    divisor of ``per_device`` nearest ``chunk`` by ratio (the larger on a tie), at least
    :data:`MIN_REPLICATES_PER_DEVICE`: equal chunks, since a remainder would compile a
    second copy of the program. 40 per device with a chunk of 16 run as 2 x 20."""
    if chunk is None or per_device <= chunk:
        return per_device
    divisors = [d for d in range(MIN_REPLICATES_PER_DEVICE, per_device + 1) if per_device % d == 0]
    return min(divisors, key=lambda d: (abs(math.log(d / chunk)), -d))


def default_chunk(devices: Sequence) -> int | None:
    """The runner's chunk on these devices: :data:`CPU_CHUNK` on CPU; none (every
    replicate at once) on accelerators, whose throughput grows with the batch."""
    return CPU_CHUNK if all(d.platform == "cpu" for d in devices) else None
