"""What the paper reports (docs/model.md section 8), as data: Table 1 and the thresholds
of the claims that the package checks across seeds."""

from __future__ import annotations

TABLE1: dict[tuple[str, str], dict[int, float | None]] = {
    ("one", "right"): {1: 100.0, 4: 100.0},
    ("two", "right"): {1: 14.06, 4: 98.44},
    ("two", "left"): {1: 82.81, 4: 90.62},
    ("three", "right"): {1: None, 4: 93.75},
    ("three", "left"): {1: None, 4: 90.62},
    ("three", "centre"): {1: None, 4: 98.43},
}
"""The paper's Table 1 (one seed; success in %): (experiment, condition) -> experts ->
success (None: not run)."""

PAPER_EXPERTS = 4
"""The paper's number of experts (and the one-expert control: 1)."""

SUCCESS_ONE = 0.90
"""One handle: "both models reach at least 90 %"."""
SUCCESS_MULTI = 0.85
"""Two and three handles: "at least 85 % on every handle"."""
ONE_EXPERT_FAILS = 0.50
"""Two handles, the lenient reading: "the 1-expert model stays at or below 50 % on one
handle"."""
PAPER_LEARNED, PAPER_FAILED = 0.75, 0.25
"""Two handles, the paper's own pattern (Table 1: 82.81 / 14.06): the 1-expert model learns
one handle (>= 75 %) and not the other (<= 25 %); the worlds study's definition."""
EARLY_FRACTION = 0.125
""""Early" = the first eighth of training (1000 s of 8000 s)."""
EARLY_PHASE_FRACTION = 0.05
"""Fig. 6's early phase: the first 5 % of training."""
STABLE_SHARE = 0.90
""""Mainly one expert", seed by seed: the expert on top at the end is on top in at least
this share of the last half's log windows."""
SKILL_LOST = 0.50
"""Knock-out: "the skill lives in the top expert" when removing it keeps less than this
fraction of the intact success."""
TOLERANCE_COVERAGE = 0.90
TOLERANCE_CONFIDENCE = 0.95
"""Table 1's tolerance intervals: 90 % of seeds with 95 % confidence."""


def paper_success(experiment: str, condition: str, n_experts: int) -> str:
    """The paper's Table 1 cell as text ("98.44%", or "-" where it did not run)."""
    value = TABLE1.get((experiment, condition), {}).get(n_experts)
    return "-" if value is None else f"{value:.2f}%"
