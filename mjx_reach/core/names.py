"""Names the package and its analysis share, without importing JAX or MuJoCo.

The world, the agent and the sweep files use these names; the analysis of a results
directory (``mjx_reach.analysis``) reads them from here, so that loading results and
building a report need neither JAX nor MJX.
"""

from __future__ import annotations

CONDITIONS: tuple[str, ...] = ("left", "centre", "right")
"""The handle conditions, in the order of the world's condition index."""

EXPERIMENTS: dict[str, tuple[str, ...]] = {
    "one": ("right",),
    "two": ("left", "right"),
    "three": ("left", "centre", "right"),
}
"""The paper's experiments and the conditions each trains on."""

RANK, SOFTMAX = "rank", "softmax"
TOP_K, NOISY_TOP_K, WINNER_TAKE_ALL = "top_k", "noisy_top_k", "winner_take_all"
ANNEALED_SOFTMAX, GUMBEL_SOFTMAX = "annealed_softmax", "gumbel_softmax"
GATING_KINDS: tuple[str, ...] = (
    RANK,
    SOFTMAX,
    TOP_K,
    NOISY_TOP_K,
    WINNER_TAKE_ALL,
    ANNEALED_SOFTMAX,
    GUMBEL_SOFTMAX,
)
"""The built-in gating kinds by name, in the order of their traced codes: rank (eq. 1, the
paper's), softmax, and the mixture-of-experts field's gates of docs/model.md section 3a.
Gates registered by a plugin take the codes after these (``mjx_reach.agent.gating``)."""
RANK_AND_SOFTMAX: tuple[str, ...] = (RANK, SOFTMAX)
"""The two kinds the rank-against-softmax ablation (``sweeps/gating_ablation.toml``) compares."""

NOISE_READINGS: tuple[str, ...] = ("literal", "calibrated", "unit")
"""Readings of eq. 14's normalisation by name, in the order of their traced codes."""

ABILITY_SCHEDULES: tuple[str, ...] = ("run", "phase")
"""How the ability A rises in sequential training."""

NETWORKS: tuple[str, ...] = ("actor", "critic")
"""The two gated networks of the model."""

MODEL_OPTIONS: tuple[str, ...] = (
    "noise_reading",
    "noise_max",
    "actor_distance_scale",
    "init_expert_scale",
    "actor_gate_critic_mix",
    "gating",
    "rank_base",
    "ability",
)
"""The readings and options of docs/model.md section 9, which every report states."""
