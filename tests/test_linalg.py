"""cloc_jax._linalg.solve (plain-jnp Gaussian elimination, used instead of batched LAPACK, which
can deadlock XLA:CPU on 2 cores) against numpy's LAPACK solve, and its derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cloc_jax._linalg import solve


@pytest.mark.parametrize("n", [1, 2, 5, 9, 17])
def test_matches_numpy_on_random_complex_systems_needing_pivots(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(30, n, n)) + 1j * rng.normal(size=(30, n, n))
    if n > 1:
        a[:, 0, 0] = 0.0  # no pivoting would divide by zero
    b = rng.normal(size=(30, n))
    want = np.linalg.solve(a, b[..., None])[..., 0]
    got = np.asarray(jax.jit(solve)(a, b))
    assert np.max(np.abs(got - want)) <= 1e-13 * np.max(np.abs(want))
    got2 = np.asarray(solve(a, np.stack([b, 2 * b], -1)))  # several right-hand sides
    np.testing.assert_allclose(got2[..., 1], 2 * want, rtol=1e-12, atol=1e-12)


def test_stiff_resolvent_of_a_corner_filter():
    # (j w I - A), A lower triangular with poles over 6 decades as the shaping filter's (cond ~1e10):
    # compared with the exact forward substitution in extended precision, as accurate as LAPACK
    rng = np.random.default_rng(0)
    A = np.tril(rng.normal(size=(9, 9))) * np.logspace(2, 8, 9)[:, None]
    M = 1j * 1e3 * np.eye(9) - A
    b = rng.normal(size=9)
    Ml = M.astype(np.clongdouble)
    exact = np.zeros(9, np.clongdouble)
    for i in range(9):
        exact[i] = (b[i] - Ml[i, :i] @ exact[:i]) / Ml[i, i]
    scale = np.max(np.abs(exact))
    err = float(np.max(np.abs(np.asarray(solve(M, b)) - exact)) / scale)
    err_lapack = float(np.max(np.abs(np.linalg.solve(M, b) - exact)) / scale)
    assert err < 1e-10 and err < 10 * max(err_lapack, 1e-15)


def test_vmap_and_gradient_match_finite_differences():
    def f(s):
        a = jnp.array([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.5, 0.0, 1.0]]) * s + jnp.eye(3)
        return jnp.sum(solve(a, jnp.array([1.0, 2.0, 3.0])) ** 2)

    g = jax.grad(f)(1.3)
    h = 1e-6
    assert float(g) == pytest.approx(float((f(1.3 + h) - f(1.3 - h)) / (2 * h)), rel=1e-6)
    xs = jax.vmap(lambda s: solve(jnp.eye(2) * s, jnp.ones(2)))(jnp.array([1.0, 2.0, 4.0]))
    np.testing.assert_allclose(np.asarray(xs), [[1, 1], [0.5, 0.5], [0.25, 0.25]], rtol=1e-15)


def test_singular_gives_inf_or_nan_and_bad_shapes_raise():
    x = np.asarray(solve(np.zeros((2, 2)), np.ones(2)))
    assert not np.all(np.isfinite(x))
    with pytest.raises(ValueError, match="square"):
        solve(np.zeros((2, 3)), np.ones(2))
    with pytest.raises(ValueError, match="rows"):
        solve(np.eye(2), np.ones(3))


def test_zero_pivot_is_replaced_only_when_asked():
    from cloc_jax._linalg import solve

    a = jnp.array([[0.0, 1.0], [0.0, 2.0]])  # column 0 all zero: the first pivot is exactly 0
    b = jnp.array([1.0, 1.0])
    assert not np.all(np.isfinite(np.asarray(solve(a, b))))
    x = np.asarray(solve(a, b, zero_pivot=1e-3))  # u = [[1e-3, 1], [0, 2]]: x = [0.5 / 1e-3, 0.5]
    np.testing.assert_allclose(x, [500.0, 0.5], rtol=1e-15)
    # a non-zero pivot, however small, is kept
    a2 = jnp.array([[1e-30, 1.0], [0.0, 2.0]])
    np.testing.assert_array_equal(np.asarray(solve(a2, b, zero_pivot=1e-3)), np.asarray(solve(a2, b)))
