"""Many replicates at once on every local device: the one place that builds the device
mesh (the sweep runner and the bench both use it)."""

from __future__ import annotations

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


def replicate_map(fn: Callable, devices: Sequence, donate: bool = False) -> Callable:
    """``jit(shard_map(vmap(fn)))`` over a leading [replicate] axis of every argument,
    split evenly over ``devices``.

    ``shard_map`` rather than a plain ``jit`` over sharded inputs: with the latter, GSPMD
    partitions the program globally, and the batched ``while_loop`` of the rejection-sampled
    resets (whose predicate is "any replicate still rejecting") becomes a cross-device
    all-reduce at every control step, which kept the two CPU devices waiting on each other
    (all devices ran at 0.75x one device). Under ``shard_map`` each device runs its own
    replicates with no communication at all."""
    spec = PartitionSpec(REPLICATE_AXIS)
    mapped = jax.shard_map(
        jax.vmap(fn), mesh=replicate_mesh(devices), in_specs=spec, out_specs=spec, check_vma=False
    )
    return jax.jit(mapped, donate_argnums=0 if donate else ())


MIN_REPLICATES_PER_DEVICE = 2
"""The fewest replicates a device runs: with one, XLA:CPU compiles the vmapped program
without its batch dimension (matrix-vector products in place of matrix products, other
fusions) and a replicate's arithmetic rounds differently, so that its training diverges
from the same cell's in a larger batch (measured in the reproduce-check, issue 30: two
cells on two devices gave other gates after one window). From two on, a cell's results
do not depend on its batch (the committed sweeps ran 3 to 96 per device)."""


def padded_size(n: int, n_devices: int, min_per_device: int = 1) -> int:
    """``n`` rounded up to a multiple of the device count, and to ``min_per_device``
    replicates per device (:data:`MIN_REPLICATES_PER_DEVICE` where results must not
    depend on the batch)."""
    per_device = max(-(-n // n_devices), min_per_device)
    return per_device * n_devices
