"""mjx_reach: the hierarchical mixture-of-experts actor-critic of Caligiore et al. (2010)
learning to reach a cup handle with a 2-DOF arm simulated in MuJoCo MJX, batched with JAX.

Layout, in the order of the paper (docs/architecture.md draws the layers):
:mod:`mjx_reach.world` (the MJCF + MJX environment, the geometry, the population codes) ->
:mod:`mjx_reach.agent` (gating, experts, learning, noise) -> :mod:`mjx_reach.training` (one
replicate as a pure function) -> :mod:`mjx_reach.sweep` (many replicates, their results
directory) -> :mod:`mjx_reach.trained` (saved agents: re-tests, videos) ->
:mod:`mjx_reach.analysis` (reports) -> :mod:`mjx_reach.cli`. :mod:`mjx_reach.core` holds the
plumbing every layer uses; :mod:`mjx_reach.baselines` the NumPy / native-MuJoCo twin and peer;
:mod:`mjx_reach.tools` the benchmark and the per-step diagnosis.

Importing the package imports neither JAX nor MuJoCo: :mod:`mjx_reach.analysis` reads
results directories without them. JAX's persistent compilation cache
(:mod:`mjx_reach.core._cache`) is switched on where the simulation is imported
(:mod:`mjx_reach.world._mjx`, which :mod:`mjx_reach.world.env` imports).
"""

__version__ = "0.2.1"


def __getattr__(name: str):
    # The saved-agents loader needs JAX; importing the package does not.
    if name == "load_agents":
        from mjx_reach.trained.agents import load_agents

        return load_agents
    raise AttributeError(f"module 'mjx_reach' has no attribute {name!r}")
