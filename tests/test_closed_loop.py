"""Closed-loop state space (cloc_jax.closed_loop) against transfer-function algebra."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj

W = np.logspace(0, 5, 11)


def _signal_responses(cl, w):
    """r -> signal frequency responses from the closed-loop state space (numpy)."""
    A, B = np.asarray(cl.A), np.asarray(cl.B)
    out = {}
    for name in ("e", "v", "u_r", "u", "y", "rl"):
        c, d = (np.asarray(x) for x in cl.row(name))
        out[name] = np.array([c @ np.linalg.solve(1j * wi * np.eye(A.shape[0]) - A, B) + d for wi in w])
    return out


def _expected(loop, w):
    """Every signal from the blocks' responses: e = 1/(1 + L), v = pre e, u_r = BLS v, ..."""
    fr = lambda g: np.asarray(g.frequency_response(w))
    mid = fr(cj.base_linear_system(loop.reset)) if loop.is_reset else 1.0
    pre, post, plant = fr(loop.pre), fr(loop.post), fr(cj.LTI(loop.plant.A, loop.plant.B, loop.plant.C, loop.plant.D, 0.0))
    L = pre * mid * post * float(loop.kp) * plant
    e = 1 / (1 + L)
    v = pre * e
    u_r = mid * v
    u = float(loop.kp) * post * u_r
    sf = fr(loop.shaping) if loop.shaping is not None else 1.0
    return {"e": e, "v": v, "u_r": u_r, "u": u, "y": plant * u, "rl": sf * v}


@pytest.mark.parametrize("name", ["pid", "cloc"])
def test_signals_match_transfer_algebra(name):
    loop = cj.paper_example(name)
    cl = cj.closed_loop(loop)
    got, want = _signal_responses(cl, W), _expected(loop, W)
    for sig in want:
        assert np.allclose(got[sig], want[sig], rtol=1e-7, atol=0), sig
    # the base linear closed loop of both printed designs is stable
    assert np.all(np.linalg.eigvals(np.asarray(cl.A)).real < 0)


def test_structure_reset_map_and_slices():
    loop = cj.paper_example("cloc")
    cl = cj.closed_loop(loop)
    n = loop.pre.n_states + loop.reset.n_states + loop.post.n_states + loop.plant.n_states + loop.shaping.n_states
    assert cl.n_states == n == cl.A.shape[0]
    r0, r1 = cl.reset_slice
    p0, p1 = cl.plant_slice
    assert (r0, r1) == (loop.pre.n_states, loop.pre.n_states + 1) and p1 - p0 == loop.plant.n_states
    J = np.asarray(cl.J)
    want = np.eye(n)
    want[r0:r1, r0:r1] = np.asarray(loop.reset.A_rho)
    assert np.array_equal(J, want)
    # the plant output row reads the plant states only
    cy, dy = (np.asarray(x) for x in cl.row("y"))
    assert np.all(cy[:p0] == 0) and np.all(cy[p1:] == 0) and dy == 0
    lin = cj.closed_loop(cj.paper_example("pid"))
    assert np.array_equal(np.asarray(lin.J), np.eye(lin.n_states))


def test_delay_is_not_in_the_state_space_and_grad():
    plant = cj.tf([1.0], [1.0, 1.0, 0.0], delay=0.01)
    loop = cj.make_loop(plant, pre=cj.first_order(2.0, 20.0), kp=3.0)
    cl = cj.closed_loop(loop)
    got = _signal_responses(cl, W)["y"]
    s = 1j * W
    L = 3.0 * (1 + s / 2) / (1 + s / 20) / (s * (s + 1))  # no e^{-s tau}
    assert np.allclose(got, L / (1 + L), rtol=1e-10)

    def y_mag(k):
        c = cj.closed_loop(loop.replace(kp=k))
        x = jnp.linalg.solve(5j * jnp.eye(c.n_states) - c.A, c.B.astype(jnp.complex128))
        return jnp.abs(c.row("y")[0] @ x)

    def exact(k):
        Ls = k * (1 + 5j / 2) / (1 + 5j / 20) / (5j * (5j + 1))
        return abs(Ls / (1 + Ls))

    g = float(jax.jit(jax.grad(y_mag))(3.0))
    assert g == pytest.approx((exact(3.0 + 1e-6) - exact(3.0 - 1e-6)) / 2e-6, rel=1e-6)


@pytest.mark.parametrize("f_hz", [1.0, 37.0, 400.0])
def test_sine_steady_state_is_the_periodic_orbit(f_hz):
    """``sine_steady_state`` against the exact flow: one period of ``x' = A x + B sin(w t)`` from
    it (the augmented matrix exponential, scipy) comes back to it, and its output rows give the
    transfer algebra's ``Im`` of ``e``'s and ``y``'s responses."""
    import scipy.linalg

    from cloc_jax._closed_loop import sine_steady_state

    loop = cj.paper_example("cloc", 100.0)
    cl = cj.closed_loop(loop)
    A, B = np.asarray(cl.A), np.asarray(cl.B)
    n = A.shape[0]
    w = 2 * np.pi * f_hz
    x0 = np.asarray(jax.jit(sine_steady_state)(loop, w))
    # [x; s; c]' = [[A, B, 0], [0, 0, w], [0, -w, 0]] [x; s; c] with s = sin(w t), c = cos(w t)
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n] = A, B
    M[n, n + 1], M[n + 1, n] = w, -w
    z = scipy.linalg.expm(M * (2 * np.pi / w)) @ np.concatenate([x0, [0.0, 1.0]])
    # the reference's own accuracy: 7e-8 relative at 1 Hz (|eig A| from 62 to 3e8 rad/s, the
    # solve's condition number 1e13; the orbit from numpy's LAPACK solve misses by the same)
    assert np.max(np.abs(z[:n] - x0)) <= 1e-6 * np.max(np.abs(x0))
    # the row of e at t = 0 (r = 0): Im of e's response, the transfer algebra's 1/(1 + L)
    expect = _expected(loop, np.array([w]))
    for name in ("e", "y"):
        c, _ = (np.asarray(v) for v in cl.row(name))
        np.testing.assert_allclose(c @ x0, np.imag(expect[name][0]), rtol=1e-9, atol=1e-14)
