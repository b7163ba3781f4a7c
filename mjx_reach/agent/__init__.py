"""The agent: gating (eq. 1), experts (eqs. 2-3), learning (eqs. 4-13), noise (eq. 14)."""

from mjx_reach.agent.gating import GATING_KINDS, RANK, SOFTMAX
from mjx_reach.agent.model import (
    AgentConfig,
    AgentParams,
    AgentState,
    Policy,
    StepInfo,
    init,
    policy,
    step,
)

__all__ = [
    "GATING_KINDS",
    "RANK",
    "SOFTMAX",
    "AgentConfig",
    "AgentParams",
    "AgentState",
    "Policy",
    "StepInfo",
    "init",
    "policy",
    "step",
]
