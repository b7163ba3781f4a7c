"""Measurement tools: the benchmark (:mod:`.bench`) and the per-step diagnosis of one
cell (:mod:`.diagnose`).
"""
