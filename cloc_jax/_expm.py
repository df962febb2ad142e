"""Matrix exponential that never silently returns NaN and keeps full float64 accuracy.

Two problems of ``jax.scipy.linalg.expm`` (jax 0.10) are avoided here:

* it returns a NaN matrix when ``log2(||A||_1 / 5.37)`` exceeds its ``max_squarings``
  (16 by default, i.e. ``||A||_1`` above about 3.5e5). The shaping filter's poles reach
  1e8 rad/s, so ``A * pi / omega`` easily passes that. We allow 64 squarings (norms up to
  ~1e20); beyond that the result is NaN (callers check for it and raise).
* it picks the number of squarings with ``floor`` instead of ``ceil``, so the scaled matrix
  can have a norm up to twice the bound theta_13 = 5.37 of the degree-13 Pade approximant
  (Higham 2005, SIAM J. Matrix Anal. Appl. 26(4), Table 2.3): ``exp(10.0)`` comes out with
  a relative error of 2e-8 and ``exp(10.7)`` of 1.6e-7 instead of ~1e-15.

So we use the scaling-and-squaring algorithm of Higham (2005) with the degree-13 Pade
approximant alone: ``s = max(0, ceil(log2(||A||_1 / theta_13)))``, ``r_13(A / 2^s)``, then
``s`` squarings; squarings past ``s`` are skipped by ``lax.cond`` (masked under ``vmap``). A
stack of matrices (``(..., n, n)``) is one computation: each matrix squared its own ``s`` times
(a select), the loop's iterations past the stack's largest ``s`` skipped by a ``lax.cond`` on that
unbatched count (under ``vmap`` every iteration ran for every matrix: 64 products each, while a
simulator's stack needs ~5-25; the same products, bit for bit).
(The lower Pade degrees of Higham's algorithm only save flops for small norms; dropping them
halves the compile time, which dominates in this library.)
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from ._linalg import solve as _solve

MAX_SQUARINGS = 64
_THETA13 = 5.371920351148152  # Higham (2005), Table 2.3, m = 13, double precision
# Pade [13/13] coefficients of exp (Higham 2005, eq. 2.3 / Table 2.2 ordering b_0..b_13)
_B = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
      129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
      40840800.0, 960960.0, 16380.0, 182.0, 1.0)


def _dot(x, y):
    return jnp.matmul(x, y, precision=lax.Precision.HIGHEST)


def _expm2(a):
    """``exp`` of ``a`` (n, n), or of each matrix of a stack (S, n, n) with its own scaling."""
    norm = jnp.max(jnp.sum(jnp.abs(a), axis=-2), axis=-1)
    s = jnp.maximum(0.0, jnp.ceil(jnp.log2(norm / _THETA13)))
    ok = s <= MAX_SQUARINGS
    s = jnp.where(ok, s, 0.0)
    x = a / (2.0 ** s).astype(a.dtype)[..., None, None]
    b = _B
    eye = jnp.eye(a.shape[-1], dtype=a.dtype)
    x2 = _dot(x, x)
    x4 = _dot(x2, x2)
    x6 = _dot(x4, x2)
    u = _dot(x, _dot(x6, b[13] * x6 + b[11] * x4 + b[9] * x2) + b[7] * x6 + b[5] * x4 + b[3] * x2 + b[1] * eye)
    v = _dot(x6, b[12] * x6 + b[10] * x4 + b[8] * x2) + b[6] * x6 + b[4] * x4 + b[2] * x2 + b[0] * eye
    r = _solve(v - u, v + u)  # plain jnp, not LAPACK: batched LAPACK can deadlock XLA:CPU (cloc_jax._linalg)
    s_max = jnp.max(s)
    mask = s[..., None, None]

    def square(i, r):
        return lax.cond(i < s_max, lambda y: jnp.where(i < mask, _dot(y, y), y), lambda y: y, r)

    r = lax.fori_loop(0, MAX_SQUARINGS, square, r)
    return jnp.where(ok[..., None, None], r, jnp.nan)


def expm(a):
    """``exp(a)`` for a (batched) square matrix, real or complex, safe for large norms.

    Parameters
    ----------
    a : array_like
        Square matrix ``(n, n)`` or a batch ``(..., n, n)``.

    Returns
    -------
    jax.Array
        The matrix exponential, same shape and (inexact) dtype; NaN only when ``||a||_1``
        exceeds ``5.37 * 2**64`` (about 1e20).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import numpy as np, cloc_jax
    >>> bool(abs(float(cloc_jax.expm(np.array([[10.0]]))[0, 0]) / np.exp(10.0) - 1) < 1e-13)
    True
    """
    a = jnp.asarray(a)
    if not jnp.issubdtype(a.dtype, jnp.inexact):
        a = a.astype(jnp.result_type(float))
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"expm needs a (batched) square matrix, got shape {a.shape}")
    if a.ndim > 3:
        return _expm2(a.reshape((-1,) + a.shape[-2:])).reshape(a.shape)
    return _expm2(a)
