"""One replicate's whole training run as a pure JAX function (:mod:`.train`), its tests
(:mod:`.evaluate`), and how replicates are batched and sharded over devices.
"""
