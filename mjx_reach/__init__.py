"""mjx_reach: the hierarchical mixture-of-experts actor-critic of Caligiore et al. (2010)
learning to reach a cup handle with a 2-DOF arm simulated in MuJoCo MJX, batched with JAX.

Layout, in the order of the paper: :mod:`mjx_reach.world` (MJCF + MJX environment) ->
:mod:`mjx_reach.perception` (population codes) -> :mod:`mjx_reach.agent` (gating, experts,
learning, noise) -> :mod:`mjx_reach.train` (one replicate) ; :mod:`mjx_reach.baselines.twin` is
the NumPy / native-MuJoCo twin.

Importing the package imports neither JAX nor MuJoCo: :mod:`mjx_reach.analysis` reads
results directories without them. JAX's persistent compilation cache
(:mod:`mjx_reach._cache`) is switched on where the simulation is imported
(:mod:`mjx_reach._mjx`, which :mod:`mjx_reach.world` imports).
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    # The saved-agents loader needs JAX; importing the package does not.
    if name == "load_agents":
        from mjx_reach.agents import load_agents

        return load_agents
    raise AttributeError(f"module 'mjx_reach' has no attribute {name!r}")
