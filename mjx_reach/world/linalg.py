"""Closed-form Cholesky factorisation and solves for the arm's 2 x 2 systems.

Every MJX step of the 2-DOF arm factors and solves 2 x 2 symmetric systems several times:
the mass matrix (``smooth.factor_m``), the Newton Hessian of the constraint solver
(``solver``), and the implicit integrator's matrix (``forward.implicit``), all through
``jax.scipy.linalg.cho_factor`` / ``cho_solve``. On CPU each of those becomes a LAPACK
call looped over the batch (four Cholesky and eight triangular solves per substep) which
XLA cannot fuse with anything; for 2 x 2 matrices the call overhead is nearly all of it.
Written out element by element, the same factorisation is a dozen multiplies, a division
and two square roots that XLA fuses into the step around it. The world alone at batch 64 on
this 2-core machine (`mjx-reach bench`, two runs): 42.0k-54.3k control steps/s with
LAPACK, 88.2k-93.7k in closed form (docs/bench/README.md).

:func:`closed_form_cholesky` makes MJX use these forms while its step is traced
(``World.step`` wraps ``mjx.step`` in it). It swaps the two functions of
``jax.scipy.linalg`` for the duration of the ``with`` block and restores them after, even
on error: MJX looks them up as module attributes when it is traced, and offers no other way
to choose its linear algebra. The closed forms compute the same quantities as the LAPACK
routines (the unblocked Cholesky recurrence and forward / back substitution), so the
physics is the same to float32 rounding: ``tests/test_world.py`` compares trajectories,
and systems larger than ``MAX_CLOSED_FORM`` go to the original functions unchanged.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

MAX_CLOSED_FORM = 4
"""Largest matrix side written out element by element (the arm's is 2)."""

_ORIGINAL = (jsl.cho_factor, jsl.cho_solve)
_LOCK = threading.RLock()


def cholesky_lower(a: jax.Array) -> jax.Array:
    """[..., n, n] lower factor ``L`` of a symmetric positive-definite ``a`` (``a = L L^T``),
    zeros above the diagonal; reads only the lower triangle of ``a`` (as LAPACK's ``potrf``
    with ``uplo = 'L'``). A matrix that is not positive definite gives NaN, as there."""
    n = a.shape[-1]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        pivot = a[..., j, j]
        for k in range(j):
            pivot = pivot - low[j][k] * low[j][k]
        low[j][j] = jnp.sqrt(pivot)
        for i in range(j + 1, n):
            entry = a[..., i, j]
            for k in range(j):
                entry = entry - low[i][k] * low[j][k]
            low[i][j] = entry / low[j][j]
    zero = jnp.zeros_like(a[..., 0, 0])
    rows = [jnp.stack([low[i][j] if j <= i else zero for j in range(n)], -1) for i in range(n)]
    return jnp.stack(rows, -2)


def cholesky_solve_lower(low: jax.Array, b: jax.Array) -> jax.Array:
    """``x`` with ``L L^T x = b``: forward then back substitution. ``low`` [..., n, n],
    ``b`` [..., n] or [..., n, k]."""
    n = low.shape[-1]
    vector = b.ndim == low.ndim - 1
    rhs = b[..., None] if vector else b
    forward = []
    for i in range(n):
        entry = rhs[..., i, :]
        for k in range(i):
            entry = entry - low[..., i, k, None] * forward[k]
        forward.append(entry / low[..., i, i, None])
    x = [None] * n
    for i in reversed(range(n)):
        entry = forward[i]
        for k in range(i + 1, n):
            entry = entry - low[..., k, i, None] * x[k]
        x[i] = entry / low[..., i, i, None]
    out = jnp.stack(x, -2)
    return out[..., 0] if vector else out


def cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_factor`` in closed form for sides up to ``MAX_CLOSED_FORM``.

    The factor is triangular with zeros in the other half (``jax.scipy``'s leaves the
    other half unspecified)."""
    a = jnp.asarray(a)
    if a.shape[-1] > MAX_CLOSED_FORM:
        return _ORIGINAL[0](a, lower=lower, overwrite_a=overwrite_a, check_finite=check_finite)
    if lower:
        return cholesky_lower(a), lower
    # the upper factor U (a = U^T U) from a's upper triangle, as jax.scipy computes it:
    # the transpose of the lower factor of a^T
    return jnp.swapaxes(cholesky_lower(jnp.swapaxes(a, -1, -2)), -1, -2), lower


def cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_solve`` in closed form for sides up to ``MAX_CLOSED_FORM``."""
    c, lower = c_and_lower
    c, b = jnp.asarray(c), jnp.asarray(b)
    if c.shape[-1] > MAX_CLOSED_FORM:
        return _ORIGINAL[1]((c, lower), b, overwrite_b=overwrite_b, check_finite=check_finite)
    return cholesky_solve_lower(c if lower else jnp.swapaxes(c, -1, -2), b)


@contextlib.contextmanager
def closed_form_cholesky() -> Iterator[None]:
    """Within the block, ``jax.scipy.linalg.cho_factor`` and ``cho_solve`` are the closed
    forms of this module (for small systems; larger ones are passed through). Use it around
    the *tracing* of a function (the compiled program keeps the closed forms; nothing is
    swapped when it later runs). Blocks in several threads serialise on one lock; a block
    nested in another restores what the outer one set."""
    with _LOCK:
        saved = jsl.cho_factor, jsl.cho_solve
        jsl.cho_factor, jsl.cho_solve = cho_factor, cho_solve
        try:
            yield
        finally:
            jsl.cho_factor, jsl.cho_solve = saved
