"""``cloc_jax.expm`` on stacks of matrices against scipy's (Al-Mohy and Higham 2009), matrix by matrix.

A stack is one computation (each matrix squared its own number of times, the squaring loop cut at
the stack's largest count): every matrix must come out as it would alone, bit for bit, and as
scipy's within the rounding its squarings amplify; a matrix past the squaring limit is NaN
without touching the others; derivatives through a stack are those of each matrix alone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import cloc_jax as cj
from cloc_jax._closed_loop import closed_loop

jax.config.update("jax_enable_x64", True)

_EPS = np.finfo(np.float64).eps


def _paper_A():
    A = np.asarray(closed_loop(cj.paper_example("cloc", 100.0)).A, np.float64)
    _, (d, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return A * d[None, :] / d[:, None]


_expm_jit = jax.jit(cj.expm)


def test_a_stack_computes_each_matrix_as_alone_and_as_scipy():
    A = _paper_A()
    hs = np.array([0.0, 1e-12, 1e-9, 3e-7, 1e-5, 2.5e-3, 0.3, 40.0])  # 1-norms 0 .. ~1e9: 0 to ~28 squarings
    stack = A[None] * hs[:, None, None]
    got = np.asarray(_expm_jit(jnp.asarray(stack)))
    for h, E in zip(hs, got):
        alone = np.asarray(_expm_jit(jnp.asarray(A * h)))
        np.testing.assert_array_equal(E, alone)
        ref = scipy.linalg.expm(A * h)
        tol = 10 * _EPS * max(1.0, float(np.max(np.sum(np.abs(A * h), axis=0))))
        assert np.max(np.abs(E - ref)) <= tol * max(1.0, np.max(np.abs(ref))), h


def test_a_matrix_past_the_squaring_limit_is_nan_alone():
    A = _paper_A()
    stack = np.stack([A * 1e-5, A * 1e30, A * 1e-3])  # the middle one needs > 64 squarings
    got = np.asarray(cj.expm(stack))
    assert np.all(np.isnan(got[1]))
    for i, h in ((0, 1e-5), (2, 1e-3)):
        np.testing.assert_array_equal(got[i], np.asarray(cj.expm(A * h)))


def test_batch_axes_beyond_one_keep_their_shape():
    A = _paper_A()
    hs = np.array([[1e-7, 1e-5, 1e-3], [3e-6, 3e-4, 0.03]])
    a = A[None, None] * hs[..., None, None]
    got = np.asarray(cj.expm(a))
    assert got.shape == a.shape
    for i in range(2):
        for j in range(3):
            ref = scipy.linalg.expm(a[i, j])
            tol = 10 * _EPS * max(1.0, float(np.max(np.sum(np.abs(a[i, j]), axis=0))))
            assert np.max(np.abs(got[i, j] - ref)) <= tol * max(1.0, np.max(np.abs(ref))), (i, j)


def test_derivatives_through_a_stack_are_those_of_each_matrix():
    A = jnp.asarray(_paper_A())
    hs = jnp.array([1e-6, 1e-4, 3e-3])
    w = jnp.asarray(np.random.default_rng(0).standard_normal(A.shape))

    def stacked(h):
        return jnp.sum(cj.expm(A[None] * h[:, None, None]) * w, axis=(1, 2))

    def alone(h):
        return jnp.sum(cj.expm(A * h) * w)

    J = jax.jacrev(stacked)(hs)
    for i, h in enumerate(hs):
        g = jax.grad(alone)(h)
        assert abs(J[i, i] - g) <= 1e-12 * abs(g)
        # and the derivative is d/dh sum(w * e^{A h}) = sum(w * A e^{A h}), checked with scipy
        ref = float(np.sum(np.asarray(w) * (np.asarray(A) @ scipy.linalg.expm(np.asarray(A) * float(h)))))
        assert abs(float(g) - ref) <= 1e-8 * abs(ref)
        assert np.all(np.asarray(J[i, np.arange(3) != i]) == 0)
