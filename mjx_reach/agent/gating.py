"""Gating networks of the actor and the critic (paper eq. 1; docs/model.md sections 3, 3a).

A gating network maps the eye-posture code ``x^G`` [G] to one gate per expert [E]:
potentials ``p_e = sum_i w_ei x^G_i``, then the paper's rank-based competition or one of the
ablations: softmax (Jacobs et al. 1991), top-k softmax (Shazeer et al. 2017; k = 1 is
switch-style routing, Fedus et al. 2021), noisy top-k, hard winner-take-all, softmax with an
annealed temperature, Gumbel-softmax samples (Jang et al. 2017), or a gate registered by a
user's plugin (:func:`register_gate`). The kind is a traced integer so that one compiled
batch holds replicates of every kind. Gates are computed in log space, which the posterior
responsibilities (eqs. 7, 9) need anyway; a gate that is exactly 0 has log gate ``-inf``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_reach.core import names

GATING_KINDS = {name: code for code, name in enumerate(names.GATING_KINDS)}
"""Gating kinds by name and traced code, in the order of
:data:`mjx_reach.core.names.GATING_KINDS`; plugins' gates are added after them."""
RANK = GATING_KINDS[names.RANK]
"""Gating kind: rank-based competition, eq. 1 (the paper's)."""
SOFTMAX = GATING_KINDS[names.SOFTMAX]
"""Gating kind: softmax of the potentials (ablation)."""
TOP_K = GATING_KINDS[names.TOP_K]
"""Gating kind: softmax over the k largest potentials, the others exactly 0."""
NOISY_TOP_K = GATING_KINDS[names.NOISY_TOP_K]
"""Gating kind: top-k softmax of potentials plus fixed-scale Gaussian noise."""
WINNER_TAKE_ALL = GATING_KINDS[names.WINNER_TAKE_ALL]
"""Gating kind: gate 1 for the largest potential, 0 for the others."""
ANNEALED_SOFTMAX = GATING_KINDS[names.ANNEALED_SOFTMAX]
"""Gating kind: softmax whose temperature falls geometrically over the run."""
GUMBEL_SOFTMAX = GATING_KINDS[names.GUMBEL_SOFTMAX]
"""Gating kind: a Gumbel-softmax sample of the softmax distribution."""
STOCHASTIC = (names.NOISY_TOP_K, names.GUMBEL_SOFTMAX)
"""Kinds that draw noise at every step (``GateSettings.noise``)."""
SPARSE_KINDS = (TOP_K, NOISY_TOP_K, WINNER_TAKE_ALL)
"""Kinds whose gates are exactly 0 outside a selection; a knock-out removes experts before
the selection (docs/model.md section 3a)."""


class GateSettings(NamedTuple):
    """The numbers a gate reads, all traceable ([] each; a sweep may vmap over them).

    ``progress`` is the run's training progress in [0, 1] (the annealed temperature's
    clock); ``noise`` [E] is this step's standard-uniform draw in (0, 1) for the stochastic
    kinds, ``None`` for a noise-free gate (the tests after training)."""

    rank_base: jax.Array | float = 6.0
    temperature: jax.Array | float = 1.0
    top_k: jax.Array | float = 2.0
    noise_scale: jax.Array | float = 1.0
    anneal_start: jax.Array | float = 1.0
    anneal_end: jax.Array | float = 0.1
    progress: jax.Array | float = 1.0
    noise: jax.Array | None = None


GateFunction = Callable[[jax.Array, jax.Array], jax.Array]
"""A plugin's gate: ``gates = f(potentials [E], ranks [E])``, non-negative, summing to 1."""

_PLUGIN_GATES: dict[str, GateFunction] = {}


def register_gate(name: str) -> Callable[[GateFunction], GateFunction]:
    """Register a gate under ``name`` (a decorator) so that sweep files may name it under
    ``gating``; it takes the next traced code after the built-in kinds and every gate
    registered before it. The function must be traceable by JAX (``jnp`` operations)::

        from mjx_reach.agent.gating import register_gate

        @register_gate("sharp_softmax")
        def sharp_softmax(potentials, ranks):
            return jax.nn.softmax(potentials / 0.1)
    """
    if name in GATING_KINDS and name not in _PLUGIN_GATES:
        raise ValueError(f"gate {name!r} is a built-in gating kind")

    def register(fn: GateFunction) -> GateFunction:
        if name not in _PLUGIN_GATES:
            GATING_KINDS[name] = len(GATING_KINDS)
        _PLUGIN_GATES[name] = fn
        return fn

    return register


def unregister_gate(name: str) -> None:
    """Forget a plugin's gate (a plugin that failed its checks), and the codes after it
    move down one, as if it had never been registered."""
    if name not in _PLUGIN_GATES:
        raise ValueError(f"gate {name!r} is not a registered plugin gate")
    del _PLUGIN_GATES[name]
    del GATING_KINDS[name]
    for code, other in enumerate([*names.GATING_KINDS, *_PLUGIN_GATES]):
        GATING_KINDS[other] = code


def plugin_gates() -> dict[str, GateFunction]:
    """The registered plugin gates by name, in the order of their codes."""
    return dict(_PLUGIN_GATES)


def potentials(gate_weights: jax.Array, gaze_code: jax.Array) -> jax.Array:
    """[E] gate potentials ``p = W x^G`` of weights [E, G] and input [G]."""
    return gate_weights @ gaze_code


def ranks(potential: jax.Array) -> jax.Array:
    """[E] rank of each potential in decreasing order (0 = largest); ties go to the lower
    expert index. An E x E comparison instead of a sort: exact and cheap for small E."""
    e = potential.shape[-1]
    index = jnp.arange(e)
    beats = (potential[None, :] > potential[:, None]) | (
        (potential[None, :] == potential[:, None]) & (index[None, :] < index[:, None])
    )
    return jnp.sum(beats, axis=-1)


def rank_log_gates(potential: jax.Array, rank_base: jax.Array | float) -> jax.Array:
    """[E] log of eq. 1: ``g_e = b^(-k_e) / sum_e' b^(-k_e')`` with ranks ``k``."""
    score = -ranks(potential).astype(potential.dtype) * jnp.log(rank_base)
    return score - jax.nn.logsumexp(score)


def softmax_log_gates(potential: jax.Array, temperature: jax.Array | float) -> jax.Array:
    """[E] log softmax of ``potential / tau``."""
    return jax.nn.log_softmax(potential / temperature)


def top_k_log_gates(
    potential: jax.Array, k: jax.Array | float, temperature: jax.Array | float
) -> jax.Array:
    """[E] log gates of top-k softmax (Shazeer et al. 2017, eqs. 3-5 without noise):
    ``g = softmax(KeepTopK(p / tau, k))``, the experts outside the k largest potentials at
    exactly 0 (log ``-inf``). k = 1 routes everything to one expert (switch-style)."""
    z = jnp.where(ranks(potential) < k, potential / temperature, -jnp.inf)
    return z - jax.nn.logsumexp(z)


def winner_take_all_log_gates(potential: jax.Array) -> jax.Array:
    """[E] log of the hard winner-take-all gate: 1 for the largest potential (ties to the
    lower index), 0 for the others; the same gates as top-k with k = 1."""
    return jnp.where(ranks(potential) == 0, 0.0, -jnp.inf).astype(potential.dtype)


def annealed_temperature(
    start: jax.Array | float, end: jax.Array | float, progress: jax.Array | float
) -> jax.Array:
    """[] ``tau(u) = tau_0 (tau_1 / tau_0)^u``: geometric from ``start`` at progress 0 to
    ``end`` at progress 1."""
    return start * (end / start) ** jnp.clip(progress, 0.0, 1.0)


def standard_normal(uniform: jax.Array) -> jax.Array:
    """Standard-normal draws from standard-uniform ones in (0, 1) (the inverse CDF)."""
    return jax.scipy.special.ndtri(uniform)


def standard_gumbel(uniform: jax.Array) -> jax.Array:
    """Standard-Gumbel draws ``-log(-log u)`` from standard-uniform ones in (0, 1)."""
    return -jnp.log(-jnp.log(uniform))


def _plugin_log_gates(fn: GateFunction, potential: jax.Array) -> jax.Array:
    gates = fn(potential, ranks(potential))
    return jnp.log(jnp.asarray(gates, potential.dtype))


def log_gates(
    potential: jax.Array,
    kind: jax.Array | int,
    settings: GateSettings,
    keep: jax.Array | None = None,
    kinds: Sequence[str] | None = None,
) -> jax.Array:
    """[E] log gates of the selected ``kind`` (may be traced) for potentials [E].

    ``settings.noise`` [E] (standard uniform) makes the stochastic kinds sample (noisy top-k,
    Gumbel-softmax); without it they are noise-free (noisy top-k is top-k, Gumbel-softmax is
    softmax at its temperature). ``keep`` [E] bool: for the sparse kinds, the experts where
    it is False are removed before the selection, so that the k best survivors are chosen
    (the others' gates are left for :func:`knocked_out` to renormalise).

    ``kinds`` (static): the names of the kinds this program can run, rank and softmax
    always among them; ``None``: every kind registered when it is traced. A kind outside
    ``kinds`` gets rank's gates: the trainer builds ``kinds`` from its cells
    (``AgentConfig.gating_kinds``). The default program of the paper and the ablation,
    ``("rank", "softmax")``, is the one this function compiled to before the other kinds
    existed, so its results stay bitwise (every extra kind changes XLA's fusion, and with
    it the float32 rounding of the rank and softmax gates, by about 1e-6)."""
    kind = jnp.asarray(kind)
    selecting = potential
    if keep is not None:
        sparse = jnp.isin(kind, jnp.asarray(SPARSE_KINDS))
        selecting = jnp.where(sparse & ~keep, -jnp.inf, potential)
    if settings.noise is None:
        normal = gumbel = jnp.zeros_like(potential)
    else:
        normal = standard_normal(settings.noise)
        gumbel = standard_gumbel(settings.noise)
    candidates = [
        (SOFTMAX, lambda: softmax_log_gates(potential, settings.temperature)),
        (TOP_K, lambda: top_k_log_gates(selecting, settings.top_k, settings.temperature)),
        (
            NOISY_TOP_K,
            lambda: top_k_log_gates(
                selecting + settings.noise_scale * normal, settings.top_k, settings.temperature
            ),
        ),
        (WINNER_TAKE_ALL, lambda: winner_take_all_log_gates(selecting)),
        (
            ANNEALED_SOFTMAX,
            lambda: softmax_log_gates(
                potential,
                annealed_temperature(settings.anneal_start, settings.anneal_end, settings.progress),
            ),
        ),
        (GUMBEL_SOFTMAX, lambda: softmax_log_gates(potential + gumbel, settings.temperature)),
    ] + [
        (GATING_KINDS[name], lambda fn=fn: _plugin_log_gates(fn, potential))
        for name, fn in _PLUGIN_GATES.items()
    ]
    wanted = set(GATING_KINDS) if kinds is None else {names.RANK, names.SOFTMAX, *kinds}
    unknown = wanted - set(GATING_KINDS)
    if unknown:
        raise ValueError(f"unknown gating kind(s) {sorted(unknown)}: load their plugin first")
    codes = {GATING_KINDS[name] for name in wanted}
    # a chain of selects rather than lax.switch: under vmap a switch over a traced kind
    # computes every branch anyway
    out = rank_log_gates(potential, settings.rank_base)
    for code, branch in candidates:
        if code in codes:
            out = jnp.where(kind == code, branch(), out)
    return out


def knocked_out(log_gate: jax.Array, keep: jax.Array, sparse: bool = False) -> jax.Array:
    """[E] gates, from log gates [E], with the experts where ``keep`` [E] is False
    removed: their gates set to 0 and the rest renormalised, ``g_e keep_e / sum_e' g_e'
    keep_e'`` (ranks are not recomputed: the survivors keep their shares). In log space,
    because saturated softmax gates of the survivors may all be 0.0 in float32 while their
    ratios are not. ``sparse`` (static): a program whose gates may be exactly 0 for every
    survivor (plugins) falls back to equal shares there. At least one expert must be kept
    (``mjx_reach.training.train.Knockout`` checks that on the host)."""
    kept = jnp.where(keep, log_gate, -jnp.inf)
    total = jax.nn.logsumexp(kept)
    if not sparse:
        return jnp.exp(kept - total)
    # (static) gates that may be exactly 0 for every survivor (a plugin's sparse gate) leave
    # nothing to renormalise: the survivors then share equally rather than give NaN
    uniform = keep.astype(log_gate.dtype) / jnp.sum(keep)
    return jnp.where(jnp.isfinite(total), jnp.exp(kept - total), uniform)


def posterior(log_gate: jax.Array, log_likelihood: jax.Array) -> jax.Array:
    """[E] posterior responsibilities ``h_e = c_e g_e / sum_e' c_e' g_e'`` (eqs. 7, 9),
    as ``softmax(log g + log c)``: the plain ratio is 0/0 once every ``c`` underflows."""
    return jax.nn.softmax(log_gate + log_likelihood)
