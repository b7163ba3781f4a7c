"""Analysis: statistics across seeds, the paper's figures, reports."""
