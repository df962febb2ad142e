"""Small dense linear solves in plain ``jax.numpy`` (no LAPACK custom call).

Why. With jaxlib 0.10.2 on CPU a batched LAPACK call (``jnp.linalg.solve`` / ``inv`` / ``svd``
under ``vmap`` over more than a few hundred systems) is split over XLA's intra-op thread pool
(``jax::ParallelBatchMap``) and the calling worker blocks until the parts are done. When a
compiled program contains as many independent batched LAPACK calls as the pool has threads
(2 on a 2-core machine: e.g. the loop's and the shaping filter's frequency responses in one
program), every worker blocks waiting for the others and the program never finishes. The
library's frequency responses, HOSIDFs and H_beta curves have that shape. jaxlib 0.11.2
compiles the parallel path out of open-source builds; this module avoids it for every version.

:func:`solve` is Gaussian elimination with partial (row) pivoting followed by back
substitution, two ``lax.fori_loop`` over the static size ``n`` (the library's systems have
n <= ~20 states; the loops keep the program small, so it compiles fast; ``n = 1``, every
first-order reset element, is the one division without loops), written with
elementwise operations only: ``vmap`` batches it into vector arithmetic and ``grad``
differentiates it. Accuracy is that of LAPACK's ``getrf``/``getrs`` (the same algorithm);
checked against ``numpy.linalg.solve`` in ``tests/test_linalg.py``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

__all__ = ["solve"]


def solve(a, b):
    """Solve ``a x = b`` for a square ``a`` of static size ``n`` (batch dimensions allowed).

    Parameters
    ----------
    a : array_like, shape ``(..., n, n)``
    b : array_like, shape ``(..., n)`` or ``(..., n, k)``

    Returns
    -------
    jax.Array
        ``x`` with the shape of ``b`` and the common dtype; inf/NaN where ``a`` is singular
        (as ``jnp.linalg.solve``).
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    n = a.shape[-1]
    if a.ndim < 2 or a.shape[-2] != n:
        raise ValueError(f"solve needs a (batched) square matrix, got shape {a.shape}")
    vec = b.ndim == a.ndim - 1
    if vec:
        b = b[..., None]
    if b.shape[-2] != n:
        raise ValueError(f"solve: b has {b.shape[-2]} rows, a is {n} x {n}")
    dtype = jnp.result_type(a.dtype, b.dtype)
    if not jnp.issubdtype(dtype, jnp.inexact):
        dtype = jnp.result_type(float)
    batch = jnp.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    if n == 1:  # one pivot, nothing to eliminate: the division the loops below would do, without them
        x = jnp.broadcast_to(b, batch + b.shape[-2:]).astype(dtype) / jnp.broadcast_to(a, batch + (1, 1)).astype(dtype)
        return x[..., 0] if vec else x
    m = jnp.concatenate([jnp.broadcast_to(a, batch + a.shape[-2:]).astype(dtype),
                         jnp.broadcast_to(b, batch + b.shape[-2:]).astype(dtype)], axis=-1)
    rows = jnp.arange(n)

    def eliminate(j, m):  # column j: partial pivoting, then elimination below the pivot
        col = jnp.take(m, j, axis=-1)  # (..., n)
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(col), -1.0), axis=-1)  # pivot row
        is_p = rows == p[..., None]
        is_j = rows == j
        row_j = jnp.sum(jnp.where(is_j[:, None], m, 0), axis=-2)  # exact: one non-zero term each
        row_p = jnp.sum(jnp.where(is_p[..., :, None], m, 0), axis=-2)
        m = jnp.where(is_j[:, None], row_p[..., None, :], jnp.where(is_p[..., :, None], row_j[..., None, :], m))
        piv = jnp.take(row_p, j, axis=-1)
        f = jnp.where(rows > j, jnp.take(m, j, axis=-1) / piv[..., None], 0)  # multipliers below row j
        return m - f[..., :, None] * row_p[..., None, :]

    m = lax.fori_loop(0, n, eliminate, m)
    u, y = m[..., :, :n], m[..., :, n:]
    diag = jnp.diagonal(u, axis1=-2, axis2=-1)

    def back(k, x):  # row i = n-1-k: x_i = (y_i - u_i . x) / u_ii (x_i and x_<i still zero)
        i = n - 1 - k
        ui = jnp.take(u, i, axis=-2)  # (..., n)
        yi = jnp.take(y, i, axis=-2)  # (..., nrhs)
        xi = (yi - jnp.sum(ui[..., :, None] * x, axis=-2)) / jnp.take(diag, i, axis=-1)[..., None]
        return jnp.where((rows == i)[:, None], xi[..., None, :], x)

    x = lax.fori_loop(0, n, back, jnp.zeros_like(y))
    return x[..., 0] if vec else x
