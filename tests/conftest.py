import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

# Two CPU devices, so that sharding is exercised even on a one-core runner; must come
# before JAX creates its backends.
jax.config.update("jax_num_cpu_devices", 2)

import pytest  # noqa: E402

from mjx_reach.world.env import World, WorldConfig  # noqa: E402


@pytest.fixture(scope="session")
def world() -> World:
    return World(WorldConfig())
