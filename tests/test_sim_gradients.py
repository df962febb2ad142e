"""Gradients through the simulator (default method "interp") against central finite differences
of the same simulator, with respect to gamma, zeta, eta, omega_r, kappa and kp.

Set-ups chosen where the number of resets does not change within the finite-difference step
(asserted): the paper's CLOC at 200 Hz (step, ITAE over 12 ms) and at 100 Hz tracking
sin(2 pi 20 t) (||e||_2 over 0.15 s). Step sizes: the loss carries rounding noise of ~1e-7
relative (stiff, ill-conditioned shaping filter), so h is 1e-4 (step) and 3e-5 (sine) relative.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax._references import Reference

WC = 2 * np.pi * 100
WL = 0.1**0.5 * WC
WH = 10**0.5 * WC
N = 6000
N_BITS = 22
PARAMS = ("zeta", "eta", "gamma", "omega_r", "kappa", "kp")


def make_loop(p):
    """The paper's CLOC (omega_l fixed) from differentiable parameters."""
    sf = cj.shaping_filter(WL, p["zeta"], p["eta"], 8, 8, p["omega_r"])
    c = cj.CgLp(p["omega_r"], p["gamma"], p["kappa"], jnp.asarray(10 * WH), sf)
    loop = cj.make_loop(cj.mass_plant(), pre=cj.first_order(WC / 1.5, 1.5 * WC), cglp=c,
                        post=cj.pi_block(WC / 10), kp=1.0)
    return loop.replace(kp=p["kp"])


def params_at(bw):
    kp = float(cj.paper_example("cloc", bw).kp)
    vals = {"zeta": 3.314, "eta": 7.714, "gamma": 0.0, "omega_r": WL, "kappa": float(cj.default_kappa(0.0)), "kp": kp}
    return {k: jnp.asarray(v, jnp.float64) for k, v in vals.items()}


# a step is the generator of a sine with omega = 0 and phase pi/2: both cases share compiled code
STEP = Reference(jnp.asarray(1.0, jnp.float64), jnp.asarray(0.0, jnp.float64), jnp.asarray(np.pi / 2, jnp.float64),
                 None, kind="sine")


def losses(p, ref, dt, method="interp", temperature=None, checkpoint=None):
    out = cj.simulate_arrays(make_loop(p), ref, N, dt, method=method, temperature=temperature, n_bits=N_BITS,
                             delay=0.0, checkpoint=checkpoint)
    itae = cj.itae(out.t, out.e) * 1e3
    l2 = jnp.sqrt(jnp.sum(out.e**2) * dt) * 1e2
    return jnp.stack([itae, l2]), jnp.sum(out.reset)


_f = jax.jit(losses, static_argnames="method")
_grad = jax.jit(jax.grad(lambda p, ref, dt, w: jnp.dot(w, losses(p, ref, dt)[0])))  # one backward pass

CASES = {
    "step-itae-200Hz": (200, STEP, 2e-6, 0, 1e-4),
    "sine20Hz-l2-100Hz": (100, cj.sine(20.0), 1 / (20 * 2000), 1, 3e-5),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    bw, ref, dt, i, hr = CASES[request.param]
    p0 = params_at(bw)
    g = _grad(p0, ref, dt, jnp.eye(2)[i])
    jac = {k: jnp.eye(2)[i] * g[k] for k in PARAMS}
    _v0, n0 = _f(p0, ref, dt)
    fds = {}
    for k in PARAMS:
        h = hr * (10.0 if k == "gamma" else abs(float(p0[k])))
        vp, n_p = _f({**p0, k: p0[k] + h}, ref, dt)
        vm, n_m = _f({**p0, k: p0[k] - h}, ref, dt)
        fds[k] = ((float(vp[i]) - float(vm[i])) / (2 * h), int(n_p), int(n_m))
    return request.param, p0, ref, dt, i, jac, int(n0), fds


@pytest.mark.parametrize("name", PARAMS)
def test_gradient_matches_finite_differences(case, name):
    label, _p0, _ref, _dt, i, jac, n0, fds = case
    fd, n_p, n_m = fds[name]
    assert n_p == n_m == n0, f"{label}: the reset count changed inside the FD step"
    g = float(jac[name][i])
    assert abs(g - fd) <= 1e-2 * abs(fd), (label, name, g, fd)


def test_gradient_is_finite_and_nonzero_everywhere(case):
    _, _, _, _, i, jac, n0, _ = case
    assert n0 >= 8
    for k in PARAMS:
        assert np.isfinite(float(jac[k][i])) and float(jac[k][i]) != 0.0


def test_smooth_surrogate_small_temperature_is_interp_and_large_one_fades_the_graze_pair():
    """Smoothed blends a reset by lam = 1 - exp(-(h/T)^2), h the half-distance (steps) to the graze
    partner. The paper's CLOC crosses in triplets (a transversal crossing and a graze pair within
    ~1e-3 of a period); with gamma = 0.5 the pair matters. The pair-free loss comes from another
    mechanism: a dwell time of 2 steps suppresses the pair (Regularization). As T grows the
    smoothed loss must move from the hard-reset value to the pair-free one, monotonically.
    (h comes from exact differences of rl; the analytic rl'' = c M^2 z is rounding noise on this
    loop, and an earlier blend computed from it faded transversal crossings too.)"""
    ref, dt = cj.sine(20.0), 1 / (20 * 2000)
    p0 = {**params_at(100), "gamma": jnp.asarray(0.5)}
    v_interp, _ = _f(p0, ref, dt)
    v_small, _ = _f(p0, ref, dt, "smooth", 0.01)
    assert float(v_small[1]) == pytest.approx(float(v_interp[1]), rel=1e-8)
    out = cj.simulate_arrays(make_loop(p0), ref, N, dt, n_bits=N_BITS, delay=0.0,
                             regularization=cj.Regularization(dwell=2 * dt))
    assert int(out.suppressed.sum()) >= 1
    v_free = float(jnp.sqrt(jnp.sum(out.e**2) * dt) * 1e2)
    gap = v_free - float(v_interp[1])
    assert abs(gap) > 1e-3 * abs(v_free)  # the pair moves the loss
    frac = [(float(_f(p0, ref, dt, "smooth", T)[0][1]) - float(v_interp[1])) / gap for T in (1.0, 10.0)]
    assert 0.2 < frac[0] < frac[1] and 0.9 < frac[1] < 1.05, frac


def test_checkpointed_gradient_equals_plain_one():
    """Chunked jax.checkpoint (the 1e6-step memory path) changes memory, not the gradient; the
    runs cross resets inside chunks, so the rematerialized reset branch is exercised."""
    p0 = params_at(100)
    ref, dt, w = cj.sine(20.0), 1 / (20 * 2000), jnp.eye(2)[1]
    # the plain gradient: _grad's program (N = 6000 steps in chunks of 78, checkpoint off below
    # 25,000 steps), compiled by the sine case above; its twin below differs only by checkpoint=True,
    # so one more program is compiled here, not two
    g_plain, n_plain = _grad(p0, ref, dt, w), _f(p0, ref, dt)[1]

    def checkpointed(p):
        vals, n_res = losses(p, ref, dt, checkpoint=True)
        return jnp.dot(w, vals), n_res

    g_ck, n_ck = jax.jit(jax.grad(checkpointed, has_aux=True))(p0)
    assert int(n_plain) == int(n_ck) >= 2
    for k in PARAMS:
        assert float(g_ck[k]) == pytest.approx(float(g_plain[k]), rel=1e-9, abs=0.0), k
        assert float(g_plain[k]) != 0.0


def test_reverse_equals_forward_and_fd_through_near_graze_resets():
    """The paper's CLOC step at dt = 10 us (1600 steps: 11 resets, 7 steps with a re-crossing
    after the jump, slow crossings with rl' ~ 1e-5 per step). The crossing instant's gradient
    -ds/s' once used s' = C M z, a sum with cancellation (condition ~4e11): its rounding noise
    (~1e-4 relative, different in each compiled program) made jax.grad and jax.jacfwd differ by
    8e-3 and miss finite differences by 3e-3..8e-3 here (7 % / 15 % over 2000 steps). Now: the
    slope is a secant of exact rl values, the refinement converges in a bracket, and the reset's
    value is computed by the same code in every program (measured: AD vs FD 3e-6). The crossing
    instants of these slow crossings amplify last-bit differences of the trajectory (~1e3), so
    the two modes agree this well only on one trajectory."""
    loop = cj.paper_example("cloc")
    dt, n = 1e-5, 1600
    ref = cj.step()
    bits = cj.flow_bits(loop, ref, dt)
    kp0, omega_r = loop.kp, -loop.reset.A[0, 0]

    def loss(theta):
        lp = loop.replace(kp=kp0 * jnp.exp(theta[0]), reset=cj.fore(omega_r, jnp.tanh(theta[1])))
        out = cj.simulate_arrays(lp, ref, n, dt, n_bits=bits, delay=0.0)
        val = jnp.sum(out.t * jnp.abs(out.e)) * dt * 1e3
        return val, (jnp.sum(out.reset), jnp.sum(out.n_extra), val)

    th = jnp.array([0.0, 0.1])
    g_rev, (n_res, n_extra, _) = jax.jit(jax.grad(loss, has_aux=True))(th)
    # forward mode also returns the loss (its primal, the aux): the finite differences below evaluate
    # this program at th +- h instead of compiling a third one for the loss alone
    fwd = jax.jit(jax.jacfwd(loss, has_aux=True))
    g_fwd, _ = fwd(th)
    assert int(n_res) >= 10 and int(n_extra) >= 5  # the near-graze resets are exercised
    g_rev, g_fwd = np.asarray(g_rev), np.asarray(g_fwd)
    assert np.max(np.abs(g_rev - g_fwd)) <= 1e-8 * np.max(np.abs(g_fwd)), (g_rev, g_fwd)

    def f(theta):
        _, (n_r, n_e, val) = fwd(theta)
        return val, (n_r, n_e)

    h = 1e-5
    for i in range(2):
        (vp, (np_, _)), (vm, (nm, _)) = f(th.at[i].add(h)), f(th.at[i].add(-h))
        assert int(np_) == int(nm) == int(n_res), "the reset count changed inside the FD step"
        fd = (float(vp) - float(vm)) / (2 * h)
        assert abs(g_rev[i] - fd) <= 1e-4 * abs(fd), (i, g_rev[i], fd)
