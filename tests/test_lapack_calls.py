"""Batched LAPACK calls in the tuner's programs, and the spectral abscissa that replaces ``eigvals``.

With jaxlib 0.10.2 on a 2-core CPU a compiled program in which two batched LAPACK calls wait on
XLA's intra-op pool at the same time never finishes (cloc_jax._linalg). Session 18 found
``tune_paper_cloc(stage="simulated", n_starts=8)`` hanging in its first chunk, forever, on the
code before this test: the stability term's ``eigvals`` of each loop (their derivative an ``eig``
and a complex ``solve`` each) beside the tracking runs' base-linear start (a batched complex
``solve``). A hang cannot be a test that fails quickly, so this one checks the program's structure:
a vmapped value-and-gradient of a stability + tracking objective over loops of two shapes holds
exactly one LAPACK call per shape, ``eigvals`` only, the calls ordered by a data dependency.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax._linalg import spectral_abscissas

PLANT = cj.tf([4.0e4], [1.0, 40.0, 0.0])


def _builder(p):
    loop = cj.make_loop(PLANT, pre=cj.first_order(50.0, 2000.0), reset=cj.fore(2 * np.pi * 20.0, p["gamma"]), kp=1.0)
    lead = cj.make_loop(PLANT, pre=cj.first_order(50.0, 2000.0), reset=cj.fore(2 * np.pi * 20.0, p["gamma"]),
                        post=cj.pi_block(10.0), kp=1.0)  # one state more: a second matrix shape
    return {"a": loop.replace(kp=p["kp"]), "b": loop.replace(kp=1.5 * p["kp"]), "c": lead.replace(kp=p["kp"])}


def test_a_batched_tuning_program_holds_one_lapack_call_per_matrix_shape_in_sequence():
    terms = (cj.StabilityTerm(margin=1.0), cj.TrackingTerm((5.0,), steps_per_period=64, n_periods=2))
    fn = cj.loop_objective_function(_builder, cj.LoopObjective(terms), {"kp": 1.0, "gamma": 0.2})
    u = jnp.asarray(fn.u0)
    U = jnp.stack([u + 0.01 * i for i in range(8)])  # 8 starts, as the run that hung

    def total(u):
        return fn.objective.total(fn.values(u, None))

    text = jax.jit(jax.vmap(jax.value_and_grad(total))).lower(U).as_text()
    targets = re.findall(r"custom_call @(\w+)", text) + re.findall(r'call_target_name = "(\w+)"', text)
    lapack = [t for t in targets if "lapack" in t]
    assert sorted(lapack) == ["lapack_dgeev_ffi"] * 2, lapack  # two shapes: two calls, no solve, no eig vectors
    # the second call's input passes a barrier with the first call's result
    assert text.count("optimization_barrier") >= 1


@pytest.mark.parametrize("n", [2, 6, 11])
def test_spectral_abscissas_against_numpy_and_central_differences(n):
    rng = np.random.default_rng(n)
    mats = [rng.normal(size=(n, n)) - 0.5 * np.eye(n) for _ in range(3)] + [rng.normal(size=(n + 1, n + 1))]
    got = [float(a) for a in jax.jit(spectral_abscissas)(mats)]
    want = [float(np.max(np.linalg.eigvals(A).real)) for A in mats]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # derivative along a direction: forward = reverse mode, and central differences of numpy's eigenvalues
    D = [rng.normal(size=A.shape) for A in mats]

    def f(t):
        return jnp.stack(spectral_abscissas([A + t * d for A, d in zip(mats, D)]))

    fwd = np.asarray(jax.jacfwd(f)(0.0))
    rev = np.asarray(jax.jacrev(f)(0.0))
    np.testing.assert_allclose(rev, fwd, rtol=1e-10, atol=1e-12)
    h = 1e-6
    fd = [(np.max(np.linalg.eigvals(A + h * d).real) - np.max(np.linalg.eigvals(A - h * d).real)) / (2 * h)
          for A, d in zip(mats, D)]
    np.testing.assert_allclose(fwd, fd, rtol=1e-5, atol=1e-8)


def test_spectral_abscissa_of_the_stiff_paper_loops_equals_the_lapack_derivative():
    # the base linear loops of the paper's CLOC (shaping-filter poles to ~1e7 rad/s, the matrices the
    # stability term sees), d/dkappa: against jax's own eigvals derivative (LAPACK eig and solve)
    def mats(kappa):
        return [cj.closed_loop(cj.paper_cloc(bw, kappa=kappa)).A for bw in (50.0, 100.0, 200.0)]

    kappa = jnp.asarray(1.3)
    ours = jax.jacfwd(lambda k: jnp.stack(spectral_abscissas(mats(k))))(kappa)
    lapack = jax.jacfwd(lambda k: jnp.stack([jnp.max(jnp.real(jnp.linalg.eigvals(A))) for A in mats(k)]))(kappa)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(lapack), rtol=1e-8)


def test_spectral_abscissas_refuses_a_non_square_matrix():
    with pytest.raises(ValueError, match=r"matrices\[1\] must be square"):
        spectral_abscissas([np.eye(2), np.ones((2, 3))])


def test_abscissa_derivative_where_the_inverse_iteration_meets_an_exactly_zero_pivot():
    """The base linear 100 Hz loop of a paper-CLOC design an 8-start tuning run reached (session 19:
    zeta 3.36, eta 7.42, gamma 0.233, omega_r 186.6, kappa 1.29, omega_d 388.5, omega_t 1069.8,
    omega_i 70.4; entries up to 2e12): the left eigenvector's elimination met an exactly zero
    pivot, and the stability term's gradient was NaN at a finite loss (the start was frozen). Now
    the derivative is finite and equals central differences of numpy's eigenvalues."""
    import os

    A = np.load(os.path.join(os.path.dirname(__file__), "data", "paper_loop_zero_pivot_A.npy"))
    D = np.random.default_rng(0).normal(size=A.shape) * np.abs(A)  # entrywise relative perturbation
    fwd = float(jax.jacfwd(lambda t: spectral_abscissas([A + t * D])[0])(0.0))
    rev = float(jax.grad(lambda t: spectral_abscissas([A + t * D])[0])(0.0))
    h = 1e-7
    fd = (np.max(np.linalg.eigvals(A + h * D).real) - np.max(np.linalg.eigvals(A - h * D).real)) / (2 * h)
    assert np.isfinite(fwd) and rev == pytest.approx(fwd, rel=1e-10)
    assert fwd == pytest.approx(fd, rel=1e-5)
