"""What the package is measured against, kept apart from the product: the float64 NumPy
twin driven by native MuJoCo (:mod:`~mjx_reach.baselines.twin`, the test oracle of the
JAX model) and the batched NumPy/MuJoCo peer (:mod:`~mjx_reach.baselines.peer`, the speed
baseline of ``mjx-reach bench``), both reading the world through
:mod:`~mjx_reach.baselines.geometry`."""
