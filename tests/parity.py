"""What the two parity tests share: the JAX agent and the CPU peer are each checked against
the float64 NumPy twin on the same cases, with the same error measure."""

import numpy as np
import pytest

from mjx_reach import agent as agent_lib
from mjx_reach.agent import noise

CASES = pytest.mark.parametrize(
    "n_experts,gating_kind,critic_mix,reading",
    [
        (4, agent_lib.RANK, 0.0, noise.CALIBRATED),
        (3, agent_lib.SOFTMAX, 0.0, noise.LITERAL),
        (4, agent_lib.RANK, 0.5, noise.UNIT),
    ],
)
"""One case per reading of eq. 14, both gating kinds, with and without the critic mix."""


def relative_error(a, b) -> float:
    """Largest absolute difference relative to ``b``'s largest magnitude."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = max(np.max(np.abs(b)), 1e-12)
    return float(np.max(np.abs(a - b)) / scale)
