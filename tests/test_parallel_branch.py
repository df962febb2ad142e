"""The generalized loop (issue 14): a linear branch ``C_par`` in parallel with the reset element.

Structure (Zhang, Kaczmarek, HosseinNia, arXiv:2412.13086; the TU Delft toolbox's parallel path):
``e -> pre -> v``, ``u_r = R v + C_par v``, ``u_r -> post -> kp -> plant``. Judges, none of which
shares the code under test:

- open-loop HOSIDFs: :func:`cloc_jax.steady_state_harmonics` (exact period map) of one combined
  reset element built here from the blocks, states ``[pre, R, C_par]`` with only R's reset,
  resetting where ``SF pre e`` crosses zero;
- closed-loop state space: ``tests/closed_loop_reference.loop_model`` (its own assembly, the
  branch's states last) through the transfer functions of every signal and the spectrum;
- closed-loop HOSIDFs: ``tests/closed_loop_reference.steady_state`` (exact periodic orbit) at
  frequencies where it finds two resets and the prediction is ``trusted``;
- the simulator: ``tests/reference_sim.simulate_exact`` (event-exact), a step and a sine.

Loop (normalised, crossover 1 rad/s): a damped mass ``1/(s (s + 0.2))``, a lead ``pre``, a FORE
(omega_r 0.5, gamma 0) with the branch ``0.5 + 0.1/s`` (a PI beside the FORE, the integrator in the
branch) for the closed-loop judges; ``0.5/(s/2 + 1)`` (no integrator: the combined element has an
open-loop periodic orbit) for the open-loop judge, with a lead shaping filter on the reset signal.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings

import closed_loop_reference as ref
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jit_call import jit_call
from reference_sim import simulate_exact

import cloc_jax as cj
from cloc_jax._closed_loop_hosidf import closed_loop_hosidf_unchecked
from cloc_jax._loop import open_loop_hosidf_unchecked

PLANT = cj.tf([1.0], [1.0, 0.2, 0.0])
PRE = cj.tf([1 / 0.3, 1.0], [1 / 3.0, 1.0])
SHAPING = cj.tf([1 / 0.5, 1.0], [1 / 5.0, 1.0])
POST = cj.tf([1 / 0.5, 1.0], [1 / 8.0, 1.0])
FORE = cj.fore(0.5, 0.0)
PI_BRANCH = cj.tf([0.5, 0.1], [1.0, 0.0])  # 0.5 + 0.1/s
LOWPASS_BRANCH = cj.tf([0.5], [1 / 2.0, 1.0])  # 0.5/(s/2 + 1)
W8 = np.logspace(-1.0, 1.2, 8)  # one grid for the formula tests (rad/s)
N_MAX = 15


@functools.cache
def pi_loop(parallel=PI_BRANCH):
    loop = cj.make_loop(PLANT, pre=PRE, reset=FORE, parallel=parallel, kp=1.0)
    kp = cj.set_bandwidth(cj.make_loop(PLANT, pre=PRE, reset=FORE, parallel=PI_BRANCH, kp=1.0), 1 / (2 * np.pi)).kp
    return loop.replace(kp=kp)


@functools.cache
def lowpass_loop():
    return cj.make_loop(PLANT, pre=PRE, reset=FORE, shaping=SHAPING, parallel=LOWPASS_BRANCH, post=POST, kp=0.7)


def _np(sys):
    return tuple(np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))


def combined_element(loop) -> cj.ResetElement:
    """pre, R and C_par as one reset element from e to u_r = R v + C_par v (only R's states reset)."""
    Ap, Bp, Cp, Dp = _np(loop.pre)
    Ar, Br, Cr, Dr = _np(loop.reset)
    Aq, Bq, Cq, Dq = _np(loop.parallel)
    n1, n2, n3 = Ap.shape[0], Ar.shape[0], Aq.shape[0]
    n = n1 + n2 + n3
    p, r, q = slice(0, n1), slice(n1, n1 + n2), slice(n1 + n2, n)
    A = np.zeros((n, n))
    A[p, p] = Ap
    A[r, r], A[r, p] = Ar, Br @ Cp  # v = Cp x_pre + Dp e
    A[q, q], A[q, p] = Aq, Bq @ Cp
    B = np.concatenate([Bp[:, 0], Br[:, 0] * Dp[0, 0], Bq[:, 0] * Dp[0, 0]])
    C = np.concatenate([(Dr[0, 0] + Dq[0, 0]) * Cp[0], Cr[0], Cq[0]])
    rho = np.eye(n)
    rho[r, r] = np.asarray(loop.reset.A_rho)
    return cj.ResetElement(A, B, C, (Dr[0, 0] + Dq[0, 0]) * Dp[0, 0], rho)


def _freq(sys, s):
    A, B, C, D = _np(sys)
    s = np.atleast_1d(s)
    return np.array([(C @ np.linalg.solve(si * np.eye(A.shape[0]) - A, B))[0, 0] + D[0, 0] if A.size else D[0, 0]
                     for si in s])


# ------------------------------------------------------------------------------------------
# open loop


@pytest.mark.parametrize("n", [1, 3, 5])
def test_open_loop_hosidf_matches_exact_steady_state(n):
    loop = lowpass_loop()
    w = W8
    # the reset signal SF pre e leads e = sin(w t) by angle SF pre: the combined element resets there
    phi = np.angle(_freq(SHAPING, 1j * w) * _freq(PRE, 1j * w))
    exact = np.asarray(cj.steady_state_harmonics(combined_element(loop), w, phi, n_max=5))[:, n - 1]
    expected = exact * float(loop.kp) * _freq(POST, 1j * n * w) * _freq(PLANT, 1j * n * w)
    got = np.asarray(cj.open_loop_hosidf(loop, w, n))  # traced harmonic number (the shared program)
    got_static = np.asarray(open_loop_hosidf_unchecked(loop, w, n))  # Python int n
    scale = np.abs(np.asarray(cj.open_loop_hosidf(loop, w, 1)))
    np.testing.assert_array_less(np.abs(got - expected), 1e-9 * scale)
    np.testing.assert_array_less(np.abs(got_static - expected), 1e-9 * scale)
    if n == 1:  # the branch's share of L_1, C_par pre kp post P, is far above the tolerance
        share = _freq(LOWPASS_BRANCH, 1j * w) * _freq(PRE, 1j * w) * expected / exact
        assert np.min(np.abs(share) / scale) > 1e-2


def test_open_loop_with_integrator_branch_is_finite_and_adds_its_response():
    # the open-loop orbit of R + 0.1/s does not exist (a free offset), the first harmonic does
    loop = pi_loop()
    w = W8
    got = np.asarray(cj.open_loop_hosidf(loop, w, 1))
    la = float(loop.kp) * _freq(PLANT, 1j * w) * np.abs(_freq(PRE, 1j * w)) * np.exp(1j * np.angle(_freq(PRE, 1j * w)))
    h_r = np.asarray(cj.hosidf(FORE, w))
    np.testing.assert_allclose(got, (h_r + _freq(PI_BRANCH, 1j * w)) * la, rtol=1e-12)


def test_linear_controller_and_to_control():
    loop = pi_loop()
    s = 1j * W8
    expected = _freq(PRE, s) * (_freq(cj.base_linear_system(FORE), s) + _freq(PI_BRANCH, s)) * float(loop.kp)
    ctrl = cj.linear_controller(loop)
    np.testing.assert_allclose(np.asarray(ctrl(s)), expected, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(cj.open_loop_linear(loop, W8)), expected * _freq(PLANT, s), rtol=1e-12)
    control = pytest.importorskip("control")
    c = cj.to_control(loop, which="controller", bls=True)
    np.testing.assert_allclose(np.asarray(c(s)).reshape(-1), expected, rtol=1e-10)
    T = cj.to_control(loop, which="closed", bls=True)
    L = expected * _freq(PLANT, s)
    np.testing.assert_allclose(np.asarray(T(s)).reshape(-1), L / (1 + L), rtol=1e-10)
    assert isinstance(c, control.StateSpace)
    # with cglp=: the branch is beside the CgLp's FORE, before its lead
    g = cj.cglp(0.5, 0.2, 5.0)
    cl = cj.make_loop(PLANT, pre=PRE, cglp=g, parallel=PI_BRANCH, kp=2.0)
    assert cl.parallel is not None
    want = (_freq(PRE, s) * (_freq(cj.base_linear_system(g.reset_element), s) + _freq(PI_BRANCH, s))
            * _freq(g.lead, s) * 2.0)
    np.testing.assert_allclose(np.asarray(cj.linear_controller(cl)(s)), want, rtol=1e-12)


# ------------------------------------------------------------------------------------------
# closed-loop state space


def test_closed_loop_matches_the_judges_assembly():
    loop = pi_loop()
    cl = cj.closed_loop(loop)
    model = ref.loop_model(loop)
    A, B = np.asarray(cl.A), np.asarray(cl.B)
    n = A.shape[0]
    assert n == model.A.shape[0] == 5  # pre 1, FORE 1, branch 1, post 0, plant 2
    assert cl.reset_slice == (1, 2)  # the branch's state (index 2) is not reset
    J = np.asarray(cl.J)
    np.testing.assert_array_equal(J, np.diag([1.0, 0.0, 1.0, 1.0, 1.0]))
    for s in (0.3j, 1j, 0.5 + 2j, 7j):  # transfer function r -> every signal, state order aside
        for name in ("e", "v", "u_r", "u", "y", "rl"):
            c, d = cl.row(name)
            got = np.asarray(c) @ np.linalg.solve(s * np.eye(n) - A, B) + float(d)
            mc, md = model.rows[name]
            want = mc @ np.linalg.solve(s * np.eye(n) - model.A, model.B[:, 0]) + md[0]
            assert abs(got - want) <= 1e-12 * max(1.0, abs(want)), (name, s)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(model.A)),
                               rtol=1e-10)
    # the traced (jnp) assembly is the concrete (numpy) one
    At = jax.jit(lambda lp: cj.closed_loop(lp).A)(loop)
    np.testing.assert_allclose(np.asarray(At), A, rtol=0, atol=1e-14)


def test_bls_stability_includes_the_branch():
    assert np.max(np.linalg.eigvals(ref.loop_model(pi_loop()).A).real) < 0
    assert cj.closed_loop_hosidf(pi_loop(), W8, n_max=N_MAX).bls_stable is True
    # a negative branch that destabilises the base linear loop (the series loop, without it, is stable)
    bad = pi_loop(cj.tf([-3.0, 0.1], [1.0, 0.0]))
    assert np.max(np.linalg.eigvals(ref.loop_model(bad).A).real) > 0
    assert np.max(np.linalg.eigvals(ref.loop_model(bad.replace(parallel=None)).A).real) < 0
    assert cj.closed_loop_hosidf(bad, W8, n_max=N_MAX).bls_stable is False


# ------------------------------------------------------------------------------------------
# closed-loop HOSIDFs against the exact periodic orbit

JUDGE_W = (0.12, 0.15, 1.3, 2.3, 3.9)


@pytest.fixture(scope="module")
def judged():
    loop = pi_loop()
    res = cj.closed_loop_hosidf(loop, np.array(JUDGE_W), n_max=N_MAX)
    with ref.single_threaded_blas():
        exact = [ref.steady_state(loop, w, n_max=N_MAX) for w in JUDGE_W]
        exact_d = [ref.steady_state(loop, w, which="d", n_max=N_MAX) for w in JUDGE_W[1:3]]
    return loop, res, exact, exact_d


def test_closed_loop_hosidf_against_the_exact_orbit(judged):
    loop, res, exact, _ = judged
    S = np.asarray(res.S)
    for i, ss in enumerate(exact):
        assert ss.n_resets == 2 and bool(res.trusted[i]), JUDGE_W[i]  # the judge's two-reset range
        Se = ss.harmonics["e"]
        s1, d = abs(Se[0]), float(res.rl_distortion[i])
        # the documented accuracy of the prediction (tests/test_closed_loop_hosidf.py): 40 |S_1| d^2
        assert np.max(np.abs(S[i] - Se)) / s1 <= 40 * s1 * d**2 + 1e-9, JUDGE_W[i]
        # the third harmonic itself to 10 % (measured <= 7.5 %; leaving C_par out of the base linear
        # loop through which it circulates gives 30 .. 130 % at 0.12, 0.15, 1.3 rad/s)
        assert abs(S[i, 2] - Se[2]) <= 0.1 * abs(Se[2]), JUDGE_W[i]


def test_process_sensitivity_against_the_exact_orbit(judged):
    loop, res, _, exact_d = judged
    PS = np.asarray(res.PS)
    for j, ss in enumerate(exact_d):
        i = j + 1
        Ye = ss.harmonics["y"]
        d = float(res.rl_distortion[i])
        s1 = abs(res.S[i, 0])
        assert np.max(np.abs(PS[i] - Ye)) / abs(Ye[0]) <= 40 * s1 * d**2 + 1e-9, JUDGE_W[i]
        assert abs(PS[i, 2] - Ye[2]) <= 0.1 * abs(Ye[2]), JUDGE_W[i]


# ------------------------------------------------------------------------------------------
# the simulator against the event-exact reference

T_END = 16.0
DT = 2e-3
N_STEPS = 8000


SINE_W = 2.0
OTHER_BRANCH = cj.tf([0.2, 0.1], [1.0, 0.0])  # the same structure, other values


@pytest.fixture(scope="module")
def simulated():
    """Step: ``simulate``; sine: ``simulate_batch`` of two branches (one program each). Each run
    with its event-exact reference: ``(t, y, e, reset times, exact run)``."""
    loop = pi_loop()
    other = loop.replace(parallel=OTHER_BRANCH)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cj.simulate(loop, cj.step(), T_END, DT)
        batch = jit_call(cj.simulate_batch, [loop, other], cj.sine(SINE_W / (2 * np.pi)), N_STEPS, DT, delay=0.0)
    out = {"step": (np.asarray(res.t), np.asarray(res.y), np.asarray(res.e), np.asarray(res.reset_times),
                    simulate_exact(loop, ("step", 1.0), T_END, h_max=0.02))}
    for i, (name, lp) in enumerate((("sine", loop), ("sine, other branch", other))):
        t = np.asarray(batch.t[i])
        fired = np.asarray(batch.reset[i])
        times = t[:-1][fired] + np.asarray(batch.reset_frac[i])[fired] * DT
        out[name] = (t, np.asarray(batch.y[i]), np.asarray(batch.e[i]), times,
                     simulate_exact(lp, ("sine", SINE_W, 1.0, 0.0), T_END, h_max=0.02))
    return out


@pytest.mark.parametrize("name", ["step", "sine", "sine, other branch"])
def test_simulate_matches_event_exact(simulated, name):
    t, y, e, times, ex = simulated[name]
    assert len(times) >= (2 if name == "step" else 8)
    np.testing.assert_allclose(times, np.asarray(ex.reset_times)[:len(times)], atol=1e-9)
    k = np.round(np.linspace(0.5, T_END - 0.5, 25) / DT).astype(int)
    np.testing.assert_allclose(y[k], ex.signal_at("y", t[k]), atol=1e-9)
    np.testing.assert_allclose(e[k], ex.signal_at("e", t[k]), atol=1e-9)


def test_batch_members_differ_by_the_branch(simulated):
    assert np.max(np.abs(simulated["sine"][1] - simulated["sine, other branch"][1])) > 1e-2


# ------------------------------------------------------------------------------------------
# special cases


def test_zero_branch_reproduces_the_series_loop(simulated):
    series = pi_loop().replace(parallel=None)
    # a branch with a state and zero output: the structure of pi_loop (its compiled programs)
    zero = pi_loop().replace(parallel=cj.ss([[-1.0]], [1.0], [0.0], 0.0))
    ca, cb = cj.closed_loop(series.replace(parallel=cj.gain(0.0))), cj.closed_loop(series)
    for m in ("A", "B", "C", "D", "J"):
        np.testing.assert_array_equal(np.asarray(getattr(ca, m)), np.asarray(getattr(cb, m)))
    for n in (1, 3):
        np.testing.assert_allclose(np.asarray(cj.open_loop_hosidf(zero, W8, n)),
                                   np.asarray(cj.open_loop_hosidf(series, W8, n)), rtol=1e-12, atol=0)
    a, b = cj.closed_loop_hosidf(zero, W8, n_max=N_MAX), cj.closed_loop_hosidf(series, W8, n_max=N_MAX)
    np.testing.assert_allclose(np.asarray(a.S), np.asarray(b.S), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(a.resets_per_period), np.asarray(b.resets_per_period))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ra, rb = (cj.simulate(lp, cj.step(), T_END, DT) for lp in (zero, series))
    np.testing.assert_allclose(np.asarray(ra.y), np.asarray(rb.y), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ra.reset_times, rb.reset_times, rtol=1e-12, atol=0)


def test_gain_branch_is_the_element_with_added_feedthrough():
    k = 0.35
    loop = pi_loop(k)
    el = FORE
    fed = pi_loop().replace(parallel=None, reset=cj.ResetElement(el.A, el.B, el.C, float(el.D[0, 0]) + k, el.A_rho))
    for n in (1, 3):
        np.testing.assert_allclose(np.asarray(cj.open_loop_hosidf(loop, W8, n)),
                                   np.asarray(cj.open_loop_hosidf(fed, W8, n)), rtol=1e-12, atol=0)
    a, b = cj.closed_loop_hosidf(loop, W8, n_max=N_MAX), cj.closed_loop_hosidf(fed, W8, n_max=N_MAX)
    np.testing.assert_allclose(np.asarray(a.S), np.asarray(b.S), rtol=1e-12, atol=1e-14)
    ca, cb = cj.closed_loop(loop), cj.closed_loop(fed)
    for m in ("A", "B", "C", "D", "J"):
        np.testing.assert_allclose(np.asarray(getattr(ca, m)), np.asarray(getattr(cb, m)), rtol=1e-12, atol=1e-14)


def test_gradient_through_the_branch():
    loop = pi_loop()
    w = np.array([1.3])
    g = jax.jit(jax.grad(lambda lp: closed_loop_hosidf_unchecked(lp, jnp.asarray(w), N_MAX, 1024).e_rms_ratio[0]))(
        loop).parallel.D[0, 0]
    h = 1e-6

    def f(dd):  # the public, concrete path (the program the judge tests compiled)
        lp = loop.replace(parallel=dataclasses.replace(PI_BRANCH, D=PI_BRANCH.D + dd))
        return float(cj.closed_loop_hosidf(lp, w, n_max=N_MAX).e_rms_ratio[0])

    fd = (f(h) - f(-h)) / (2 * h)
    assert abs(float(g) - float(fd)) <= 1e-6 * max(1.0, abs(float(fd)))
    assert abs(float(fd)) > 1e-3


# ------------------------------------------------------------------------------------------
# bad input


def test_bad_input_names_the_parameter():
    with pytest.raises(ValueError, match=r"parallel= needs a reset element .*post=cloc_jax.parallel"):
        cj.make_loop(PLANT, parallel=PI_BRANCH)
    with pytest.raises(ValueError, match="parallel: must have no input delay"):
        cj.make_loop(PLANT, reset=FORE, parallel=cj.ss([[-1.0]], [1.0], [1.0], delay=0.01))
    with pytest.raises(TypeError, match="parallel"):
        cj.make_loop(PLANT, reset=FORE, parallel="PI")
    with pytest.raises(ValueError, match="parallel branch"):
        cj.hbeta_test(pi_loop())
