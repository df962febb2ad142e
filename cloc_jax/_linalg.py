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

:func:`spectral_abscissas` (``max Re eig`` of several matrices, the base linear loops' stability
margin of :class:`cloc_jax.StabilityTerm`) has no plain-jnp eigenvalue solver to fall back on, so
it keeps the hazard to one LAPACK call at a time: one batched ``eigvals`` per matrix shape, the calls
chained by data dependencies (``lax.optimization_barrier``), and a derivative without LAPACK (the
simple eigenvalue's ``u^H dA v / u^H v``, its eigenvectors by inverse iteration with :func:`solve`).
``jnp.linalg.eigvals`` differentiates through ``eig`` and a complex ``solve``: a batched tuning
program held one ``eig`` per loop and their solves, and with 8 starts of the paper's three loops it
never finished (session 18: threads parked in ``ParallelBatchMap`` of ``lapack_dgeev_ffi`` and
``lapack_zgetrf_ffi``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["solve", "spectral_abscissas"]


def solve(a, b, *, zero_pivot=None):
    """Solve ``a x = b`` for a square ``a`` of static size ``n`` (batch dimensions allowed).

    Parameters
    ----------
    a : array_like, shape ``(..., n, n)``
    b : array_like, shape ``(..., n)`` or ``(..., n, k)``
    zero_pivot : array_like, optional
        A pivot that comes out exactly zero is replaced by this value (broadcast over the batch):
        the perturbation inverse iteration needs for a matrix that is singular to working precision
        (LAPACK's ``zlaein`` perturbs small pivots to ``eps * ||a||``); every other pivot is kept as it
        is. Default None: a zero pivot gives inf/NaN.

    Returns
    -------
    jax.Array
        ``x`` with the shape of ``b`` and the common dtype; inf/NaN where ``a`` is singular
        (as ``jnp.linalg.solve``) and no ``zero_pivot`` is given.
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
    if zero_pivot is None:
        pivot = lambda p: p  # noqa: E731
    else:
        sub = jnp.broadcast_to(jnp.asarray(zero_pivot).astype(dtype), batch)

        def pivot(p):  # an exactly zero pivot replaced (the pivots are u's diagonal: also in back)
            return jnp.where(p == 0, sub, p)

    def eliminate(j, m):  # column j: partial pivoting, then elimination below the pivot
        col = jnp.take(m, j, axis=-1)  # (..., n)
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(col), -1.0), axis=-1)  # pivot row
        is_p = rows == p[..., None]
        is_j = rows == j
        row_j = jnp.sum(jnp.where(is_j[:, None], m, 0), axis=-2)  # exact: one non-zero term each
        row_p = jnp.sum(jnp.where(is_p[..., :, None], m, 0), axis=-2)
        m = jnp.where(is_j[:, None], row_p[..., None, :], jnp.where(is_p[..., :, None], row_j[..., None, :], m))
        piv = pivot(jnp.take(row_p, j, axis=-1))
        f = jnp.where(rows > j, jnp.take(m, j, axis=-1) / piv[..., None], 0)  # multipliers below row j
        return m - f[..., :, None] * row_p[..., None, :]

    m = lax.fori_loop(0, n, eliminate, m)
    u, y = m[..., :, :n], m[..., :, n:]
    diag = pivot(jnp.diagonal(u, axis1=-2, axis2=-1))

    def back(k, x):  # row i = n-1-k: x_i = (y_i - u_i . x) / u_ii (x_i and x_<i still zero)
        i = n - 1 - k
        ui = jnp.take(u, i, axis=-2)  # (..., n)
        yi = jnp.take(y, i, axis=-2)  # (..., nrhs)
        xi = (yi - jnp.sum(ui[..., :, None] * x, axis=-2)) / jnp.take(diag, i, axis=-1)[..., None]
        return jnp.where((rows == i)[:, None], xi[..., None, :], x)

    x = lax.fori_loop(0, n, back, jnp.zeros_like(y))
    return x[..., 0] if vec else x


_INVERSE_ITERATIONS = 2


def _eigvector(A, lam):
    """A unit eigenvector of ``A`` (complex, ``(n, n)``) for its simple eigenvalue ``lam``: inverse
    iteration, :data:`_INVERSE_ITERATIONS` solves with ``A - lam I``. ``lam`` from LAPACK is within
    rounding of the eigenvalue, so the solve is near singular by design and each step multiplies the
    other eigen-directions down by ~``|lam error| / gap`` (elimination with pivoting stays accurate in
    the direction that matters, the classical argument for inverse iteration)."""
    n = A.shape[-1]
    # a shift off lam by a rounding-sized amount, and an exactly zero pivot replaced by eps ||Ms||: the
    # elimination of a matrix singular to working precision can still meet one (it did on a paper loop
    # whose entries reach 2e12: a NaN gradient, where LAPACK's getrf found a pivot of rounding size)
    shift = lam + 1e-14 * (1.0 + jnp.abs(lam))
    Ms = A - shift * jnp.eye(n, dtype=A.dtype)
    tiny = jnp.finfo(jnp.float64).eps * jnp.max(jnp.abs(Ms))
    x = jnp.ones((n,), A.dtype) / jnp.sqrt(n)
    for _ in range(_INVERSE_ITERATIONS):
        x = solve(Ms, x, zero_pivot=tiny)
        x = x / jnp.linalg.norm(x)
    return x


@jax.custom_jvp
def _abscissa(A):
    """``max Re eig(A)`` of one real square matrix, one LAPACK ``eigvals`` (vmapped: one batched call)."""
    return jnp.max(jnp.real(jnp.linalg.eigvals(A)))


@_abscissa.defjvp
def _abscissa_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    ev = jnp.linalg.eigvals(jax.lax.stop_gradient(A))
    i = jnp.argmax(jnp.real(ev))
    lam = ev[i]
    Ac = A.astype(ev.dtype)
    v = _eigvector(Ac, lam)  # right: A v = lam v
    u = _eigvector(Ac.conj().T, jnp.conj(lam))  # left: u^H A = lam u^H
    dlam = jnp.vdot(u, dA.astype(ev.dtype) @ v) / jnp.vdot(u, v)  # simple eigenvalue: u^H dA v / u^H v
    return jnp.real(lam), jnp.real(dlam)


def spectral_abscissas(matrices):
    """``[max Re eig(A) for A in matrices]`` (real square matrices; batch dimensions allowed under
    ``vmap``), differentiable where the rightmost eigenvalue is simple (module docstring).

    The matrices of one shape go through one batched LAPACK ``eigvals``; the calls of different shapes
    run one after the other (each takes its input through a ``lax.optimization_barrier`` with the
    previous call's result), and the derivative uses no LAPACK: at no time do two batched LAPACK calls
    of this function wait on XLA's intra-op pool together.

    Parameters
    ----------
    matrices : sequence of array_like
        Real square matrices ``(n_i, n_i)``.

    Returns
    -------
    list of jax.Array
        The spectral abscissas, in the order given.
    """
    mats = [jnp.asarray(A) for A in matrices]
    for i, A in enumerate(mats):
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"spectral_abscissas: matrices[{i}] must be square, got shape {A.shape}")
    groups: dict = {}
    for i, A in enumerate(mats):
        groups.setdefault(A.shape, []).append(i)
    out = [None] * len(mats)
    prev = None
    for idx in groups.values():
        stack = jnp.stack([mats[i] for i in idx])
        if prev is not None:  # after the previous call: its result is an input of this one's barrier
            stack, _ = lax.optimization_barrier((stack, prev))
        prev = jax.vmap(_abscissa)(stack)
        for j, i in enumerate(idx):
            out[i] = prev[j]
    return out
