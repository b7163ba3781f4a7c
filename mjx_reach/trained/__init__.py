"""What is done with trained agents: loading and selecting them by a sweep's tables
(:mod:`.agents`), re-testing, watching, rendering. Writing and reading an agent's arrays sits
below, in :mod:`mjx_reach.sweep.agent_files`.
"""
