import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

# Two CPU devices, so that sharding is exercised even on a one-core runner; must come
# before JAX creates its backends.
jax.config.update("jax_num_cpu_devices", 2)

import time  # noqa: E402

import pytest  # noqa: E402

from mjx_reach.tools import compile_log  # noqa: E402
from mjx_reach.world.env import World, WorldConfig  # noqa: E402

# Where the suite's time goes (``mjx-reach bench --suite`` sets MJX_REACH_COMPILE_LOG):
# every process logs the programs each test traces and compiles.
COMPILE_LOG = compile_log.start_from_environment()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if COMPILE_LOG is None:
        yield
        return
    COMPILE_LOG.test_started(item.nodeid)
    started = time.perf_counter()
    yield
    COMPILE_LOG.test_finished(time.perf_counter() - started)


@pytest.fixture(scope="session")
def world() -> World:
    return World(WorldConfig())


@pytest.fixture(scope="session")
def smoke_results(tmp_path_factory):
    """The smoke sweep's results (tests/tiny_sweeps.py): tests/test_report.py's."""
    from tiny_sweeps import SMOKE, run_sweep_text

    return run_sweep_text(tmp_path_factory, "smoke", SMOKE)


@pytest.fixture(scope="session")
def study_results(tmp_path_factory):
    """The tiny study's results (tests/tiny_sweeps.py: rank and softmax, knock-outs,
    variants, sequences), which tests/test_report.py and tests/test_gating_zoo.py read,
    on one worker (``SHARED_PROGRAMS``), so it runs once."""
    from tiny_sweeps import STUDY, run_sweep_text

    return run_sweep_text(tmp_path_factory, "study", STUDY)


# Two workers take the files in the order below (``--no-loadscope-reorder``), one file
# (or group) at a time (``--dist loadgroup``). With an empty compilation cache, where the
# time goes is compiling, and a program two files share is compiled once only if the
# second starts after the first has written it to the persistent cache. Every test sweep
# has one shape (windows of 100 steps, batches of 4 cells: tests/tiny_sweeps.py), so the
# two files that build its programs start the two workers, each compiling its own share
# while the other compiles the rest: test_report.py's smoke sweep trains its 1-expert
# batch first, while test_sweep.py's first sweep (sequences of 4 experts, with knock-outs)
# compiles the 4-expert programs (init, window, tests, knock-out tests), which the smoke
# sweep's second batch and the study after it then read from the cache. The files with
# programs of their own come next; the files that reuse the sweeps' programs after those;
# the files that run no JAX (and any file not named here) last, to fill the gaps.
FIRST = ("test_report.py", "test_sweep.py")
OWN_PROGRAMS = (
    "test_geometry.py",
    "test_world_search.py",
    "test_world.py",
    "test_linalg.py",
    "test_agent.py",
    "test_fusion.py",
    "test_profile.py",
    "test_reference.py",
    "test_perception.py",
    "test_gating.py",
)
REUSE_PROGRAMS = (
    "test_train.py",  # on the smoke sweep's programs of 4 experts
    "test_agents.py",
    "test_reproduce.py",
    "test_gating_zoo.py",
    "test_accommodation.py",
    "test_interrupt.py",
    "test_provenance.py",
    "test_spec.py",
    "test_bench.py",
    "test_render.py",
    "test_peer.py",
    "test_analysis.py",
)
ORDER = {name: i for i, name in enumerate((*FIRST, *OWN_PROGRAMS, *REUSE_PROGRAMS))}
# Files that share a sweep's results or programs run on one worker, in this order, the
# second on the first's: the gating zoo's rows on the report's tiny study (one run of it);
# the world search's tiny sweep on the programs of test_geometry.py's named sweep (the
# same static world, 2 experts, windows of 25 steps; both in CI's integration tier).
SHARED_PROGRAMS = {
    "test_gating_zoo.py": "test_report.py",
    "test_world_search.py": "test_geometry.py",
}


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: ORDER.get(item.path.name, len(ORDER)))  # stable: files stay whole
    for item in items:
        group = SHARED_PROGRAMS.get(item.path.name, item.path.name)
        item.add_marker(pytest.mark.xdist_group(group))
