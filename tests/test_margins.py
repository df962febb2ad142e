"""Phase margin (cloc_jax.phase_margin) against python-control and the exact steady state."""

from __future__ import annotations

import control
import jax
import numpy as np
import pytest

import cloc_jax as cj

WC = 2 * np.pi * 100


def _pid_control(bandwidth_hz):
    """The printed PID loop built in python-control, kp set there so |L(j 2 pi f)| = 1."""
    L = control.tf([1 / (WC / 2.5), 1], [1 / (2.5 * WC), 1]) * control.tf([1, WC / 10], [1, 0]) * control.tf([1], [1, 0, 0])
    kp = 1 / abs(complex(L(2j * np.pi * bandwidth_hz)))
    return kp * L, kp


@pytest.mark.parametrize("bw, pm_expected", [(50.0, 28.7), (100.0, 40.7), (200.0, 37.2)])
def test_pid_phase_margin_matches_python_control(bw, pm_expected):
    loop = cj.paper_example("pid", bandwidth_hz=bw)
    L, kp = _pid_control(bw)
    assert float(loop.kp) == pytest.approx(kp, rel=1e-10)
    _gm, pm, _sm, _wg, wp, _ws = control.stability_margins(L)
    res = cj.phase_margin(loop)
    got_pm, got_wc = res  # unpacks like python-control's pair
    assert got_pm == pytest.approx(pm, abs=1e-6) and got_wc == pytest.approx(wp, rel=1e-8)
    assert got_wc == pytest.approx(2 * np.pi * bw, rel=1e-9) and res.crossover_hz == pytest.approx(bw, rel=1e-9)
    assert round(got_pm, 1) == pm_expected


def test_random_linear_loops_match_python_control():
    rng = np.random.default_rng(5)
    for _ in range(4):
        a, z, p = 10 ** rng.uniform(-1, 1), 10 ** rng.uniform(0, 1), 10 ** rng.uniform(1.5, 2.5)
        k = 10 ** rng.uniform(0.5, 1.5)
        plant = cj.tf([1.0], [1.0, a, 0.0])
        loop = cj.make_loop(plant, pre=cj.first_order(z, p), kp=k)
        L = k * control.tf([1 / z, 1], [1 / p, 1]) * control.tf([1.0], [1.0, a, 0.0])
        _gm, pm, _sm, _wg, wp, _ws = control.stability_margins(L)
        got = cj.phase_margin(loop)
        assert got.pm_deg == pytest.approx(pm, abs=1e-6) and got.omega_c == pytest.approx(wp, rel=1e-8)


def _composite(pre, el):
    Ap, Bp, Cp, Dp = (np.asarray(m) for m in (pre.A, pre.B, pre.C, pre.D))
    Ar, Br, Cr, Dr, Rr = (np.asarray(m) for m in (el.A, el.B, el.C, el.D, el.A_rho))
    n1, n2 = Ap.shape[0], Ar.shape[0]
    R = np.eye(n1 + n2)
    R[n1:, n1:] = Rr
    return cj.ResetElement(np.block([[Ap, np.zeros((n1, n2))], [Br @ Cp, Ar]]), np.vstack([Bp, Br @ Dp]),
                           np.hstack([Dr @ Cp, Cr]), Dr @ Dp, R)


@pytest.mark.parametrize("bw, pm_expected", [(50.0, 3.1), (100.0, 25.5), (200.0, 38.5)])
def test_cloc_phase_margin_at_an_exact_crossover(bw, pm_expected):
    """At the returned crossover, L_1 from the exact steady state of (pre-filter + FORE) with
    resets where SF(v) = 0 has |L_1| = 1 and 180 + angle L_1 = the reported margin."""
    loop = cj.paper_example("cloc", bandwidth_hz=bw)
    pm, wc = cj.phase_margin(loop)
    phi = float(np.angle(complex(loop.pre.frequency_response(wc)))) + float(np.angle(complex(loop.shaping.frequency_response(wc))))
    h1 = complex(cj.steady_state_harmonics(_composite(loop.pre, loop.reset), wc, phi, 3)[0])
    L1 = h1 * float(loop.kp) * complex(loop.post.frequency_response(wc)) * complex(loop.plant.frequency_response(wc))
    assert abs(L1) == pytest.approx(1.0, abs=1e-9)
    assert pm == pytest.approx(180 + np.degrees(np.angle(L1)), abs=1e-7)
    assert wc == pytest.approx(2 * np.pi * bw, rel=1e-8)  # kp alone set |L_1| = 1 there
    assert round(pm, 1) == pm_expected


def test_no_crossover_and_grad():
    loop = cj.make_loop(cj.tf([1.0], [1.0, 1.0]), kp=0.5)  # |L| < 1 everywhere
    pm, wc = cj.phase_margin(loop)
    assert pm == float("inf") and np.isnan(wc)
    # crossover_newton is differentiable: d pm/d kp for L = k/(s (s + 1)), pm = 180 - 90 - atan(wc),
    # wc^2 sqrt(1 + wc^2)... checked by central differences of the closed form
    from cloc_jax._margins import crossover_newton
    plant = cj.tf([1.0], [1.0, 1.0, 0.0])

    def pm_of(k):
        return crossover_newton(cj.make_loop(plant, kp=k), 1.0)[0]

    def exact(k):  # |k/(j w (j w + 1))| = 1  <=>  w^4 + w^2 - k^2 = 0
        w = np.sqrt((-1 + np.sqrt(1 + 4 * k**2)) / 2)
        return 90 - np.degrees(np.arctan(w))

    assert float(jax.jit(pm_of)(3.0)) == pytest.approx(exact(3.0), abs=1e-9)
    g = float(jax.jit(jax.grad(pm_of))(3.0))
    assert g == pytest.approx((exact(3.0 + 1e-6) - exact(3.0 - 1e-6)) / 2e-6, rel=1e-6)


def test_phase_margin_and_hosidf_share_one_program_per_loop_structure():
    """A loop of the same structure with other values, built another way, on another grid and at
    other harmonics compiles nothing: phase_margin and open_loop_hosidf reuse the first program."""
    from compile_counter import backend_compiles

    from cloc_jax._margins import crossover_newton

    first = cj.paper_example("cloc", bandwidth_hz=100.0)
    cj.phase_margin(first)
    cj.open_loop_hosidf(first, np.logspace(1, 4, 7), 3)
    other = cj.paper_example("cloc", bandwidth_hz=200.0, kappa=1.0, zeta=3.0, eta=8.0, gamma=0.2)
    rebuilt = cj.make_loop(other.plant, pre=other.pre, reset=other.reset, shaping=other.shaping, post=other.post,
                           kp=float(other.kp))
    weak = other.replace(kp=jax.numpy.asarray(1.0))  # a weakly typed kp, as set_bandwidth's unit loop has
    newton = jax.jit(crossover_newton)
    ref_pm, ref_wc = (float(x) for x in newton(other, 2 * np.pi * 200.0))  # compiled outside the count
    with backend_compiles() as names:
        pm, wc = cj.phase_margin(other)
        pm2, _ = cj.phase_margin(rebuilt, np.logspace(0, 6, 1234))
        for n in (1, 2, 5):
            cj.open_loop_hosidf(rebuilt, np.logspace(1, 4, 100 + n), n)
        cj.open_loop_hosidf(weak, 2 * np.pi * 200.0)
    assert names == []
    assert pm == pytest.approx(ref_pm, abs=1e-9) and wc == pytest.approx(ref_wc, rel=1e-12)
    assert pm2 == pytest.approx(pm, abs=1e-6)
    # the counter does see compilations: a new structure (third-order plant) compiles its program
    small = cj.make_loop(cj.tf([1.0], [1.0, 2.0, 1.0, 0.0]), cglp=cj.cglp(0.3, 0.0, 30.0), kp=3.0)
    with backend_compiles() as names:
        cj.phase_margin(small)
    assert names
    # ... and a weakly typed gain (jnp.asarray(2.0), 1.0 / x) does not make a second variant of it
    weak_small = small.replace(kp=jax.numpy.asarray(2.0))
    assert weak_small.kp.weak_type
    with backend_compiles() as names:
        cj.phase_margin(weak_small)
    assert names == []


def test_set_bandwidths_equals_set_bandwidth_per_bandwidth_values_and_gradients():
    """One vectorised DF evaluation for several crossovers: the same kp as one set_bandwidth call per
    bandwidth, |L_1| = 1 at each crossover, and the same gradient when traced."""
    import jax.numpy as jnp

    from cloc_jax.paper.design import paper_cloc

    bws = (50.0, 100.0, 200.0)
    loop = paper_cloc(None, M=8, N=8)
    many = cj.set_bandwidths(loop, bws)
    for lp, bw in zip(many, bws):
        one = cj.set_bandwidth(loop, bw)
        assert float(lp.kp) == pytest.approx(float(one.kp), rel=1e-13)
        assert abs(complex(cj.open_loop_hosidf(lp, 2 * np.pi * bw))) == pytest.approx(1.0, abs=1e-12)

    def total(zeta, vectorised):
        lp = paper_cloc(None, M=8, N=8, zeta=zeta)
        loops = cj.set_bandwidths(lp, bws) if vectorised else [cj.set_bandwidth(lp, b) for b in bws]
        return sum(jnp.log(l.kp) for l in loops)

    many = jax.jit(jax.value_and_grad(lambda z: total(z, True)))  # one program: the value and the slope
    _, g_many = many(3.3)
    g_one = jax.jit(jax.grad(lambda z: total(z, False)))(3.3)
    assert float(g_many) == pytest.approx(float(g_one), rel=1e-10)
    h = 1e-5  # and against central differences of the value
    fd = (float(many(3.3 + h)[0]) - float(many(3.3 - h)[0])) / (2 * h)
    assert float(g_many) == pytest.approx(fd, rel=1e-6)
