"""The world and its inputs: the MJCF arm and its MJX environment (:mod:`.env`), the
geometry as parameters, the population codes (:mod:`.perception`), training phases, MJX's
closed-form linear algebra.

Importing this package imports neither JAX nor MuJoCo; its modules do.
"""
