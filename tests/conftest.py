import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest  # noqa: E402

from mjx_reach.world import World, WorldConfig  # noqa: E402


@pytest.fixture(scope="session")
def world() -> World:
    return World(WorldConfig())
