"""The plumbing every layer uses: atomic writes, provenance, the compilation cache,
parameter declarations, option names, fusion barriers. Imports nothing of the package above it.
"""
