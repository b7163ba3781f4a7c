"""mjx_reach: the hierarchical mixture-of-experts actor-critic of Caligiore et al. (2010)
learning to reach a cup handle with a 2-DOF arm simulated in MuJoCo MJX, batched with JAX.

Layout, in the order of the paper: :mod:`mjx_reach.world` (MJCF + MJX environment) ->
:mod:`mjx_reach.perception` (population codes) -> :mod:`mjx_reach.agent` (gating, experts,
learning, noise) -> :mod:`mjx_reach.train` (one replicate) ; :mod:`mjx_reach.reference` is
the NumPy / native-MuJoCo twin.
"""

from mjx_reach._cache import enable_compilation_cache

__version__ = "0.1.0"

enable_compilation_cache()
