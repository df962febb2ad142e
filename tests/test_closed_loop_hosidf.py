"""Closed-loop HOSIDFs (issue 7) against the exact periodic steady state (closed_loop_reference).

Loops: the paper's PID and CLOC at 100 Hz bandwidth, and a FORE-based loop with conventional
reset (FORE gamma = 0 + lead + PID on the mass plant, the CLOC's CgLp without its shaping
filter). Frequencies are in Hz here (crossover f_c = 100 Hz).

Tolerances (measured with ``python tests/closed_loop_reference.py``, see the report):
- linear loop: the prediction is exact; judge and prediction agree to ~1e-10, asserted 1e-6.
- two resets per period (``trusted``), f >= 0.95 f_c: the HOSIDF error is second order in the
  reset signal's distortion d = ``rl_distortion`` and scales with the sensitivity |S_1|:
  measured |S_n - S_n,exact| / |S_1| <= 27 |S_1| d^2 (CLOC at 95 Hz; 12 for FORE), asserted
  40 |S_1| d^2; at 95 Hz that is 0.21 (error 0.14), above 3 f_c below 2e-2.
"""

from __future__ import annotations

import functools

import closed_loop_reference as ref
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax._closed_loop_hosidf import (
    DISTORTION_LIMIT,
    closed_loop_hosidf,
    closed_loop_hosidf_unchecked,
    pseudo_sensitivity,
)
from cloc_jax._nonlinearity import nonlinearity_measure

TWO_PI = 2 * np.pi
WC = TWO_PI * 100.0
N_MAX = 15
# one frequency grid for the formula tests: every jitted function compiles once per shape
W16 = TWO_PI * np.logspace(0, 3.5, 16)


@functools.cache
def loops():
    p = cj.PAPER
    wl = p["cloc"]["l"] * WC
    zs, ps = cj.filter_corners(wl, p["zeta"], p["eta"], p["M"], p["N"])
    # the judge's own realisation of the printed SF = Q / (s/omega_r + 1), omega_r = omega_l
    shaping = ref.modal_shaping(list(np.asarray(zs)), list(np.asarray(ps)) + [wl])
    fore = cj.make_loop(cj.mass_plant(), pre=cj.first_order(WC / 1.5, 1.5 * WC),
                        cglp=cj.cglp(wl, 0.0, 10 * p["cloc"]["h"] * WC), post=cj.pi_block(WC / 10))
    fore = cj.set_bandwidth(fore, 100.0)
    out = {"pid": cj.paper_example("pid"), "cloc": cj.paper_example("cloc"), "fore": fore}
    models = {"pid": ref.loop_model(out["pid"]), "cloc": ref.loop_model(out["cloc"], shaping),
              "fore": ref.loop_model(out["fore"])}
    return out, models, shaping


@functools.cache
def judge(name, f_hz, which="r"):
    return ref.steady_state(loops()[1][name], TWO_PI * f_hz, which=which, n_max=N_MAX)


@functools.cache
def predict(name, freqs):
    loop = loops()[0][name]
    w = TWO_PI * np.asarray(freqs)
    res = closed_loop_hosidf(loop, w, n_max=N_MAX)
    return res, np.asarray(pseudo_sensitivity(loop, w)), np.asarray(pseudo_sensitivity(loop, w, which="PS"))


def resolved_resets(ss, f_hz, n_max=N_MAX):
    """Judge's reset instants merged where closer than T/(2 n_max): what a sum of n_max
    harmonics can resolve (the micro re-crossings a reset triggers fall inside one cluster)."""
    t = np.sort(ss.resets * f_hz)
    if t.size == 0:
        return 0
    gaps = np.diff(np.concatenate([t, t[:1] + 1.0]))
    return int(np.sum(gaps > 1.0 / (2 * n_max)))


def rel_harmonic_error(pred, exact, n=7):
    """Largest complex error of harmonics 1..n (magnitude and phase), relative to |S_1|."""
    return float(np.max(np.abs(pred[:n] - exact[:n])) / abs(exact[0]))


# ----------------------------------------------------------------------------------------
# The judge itself


@pytest.mark.parametrize("name", ["pid", "cloc", "fore"])
def test_judge_assembly_matches_closed_loop(name):
    loop = loops()[0][name]
    m = ref.loop_model(loop)  # the loop's own shaping realisation, to compare state by state
    cl = cj.closed_loop(loop)
    np.testing.assert_allclose(m.A, np.asarray(cl.A), rtol=1e-13, atol=0)
    np.testing.assert_allclose(m.B[:, 0], np.asarray(cl.B), rtol=1e-13, atol=0)
    np.testing.assert_array_equal(m.J, np.asarray(cl.J))
    for i, sig in enumerate(ref.SIGNALS):
        c, d = m.rows[sig]
        np.testing.assert_allclose(c, np.asarray(cl.C[i]), rtol=1e-13, atol=1e-300)
        assert d[0] == pytest.approx(float(cl.D[i]), rel=1e-13)


def test_judge_modal_shaping_is_the_printed_filter():
    loop = loops()[0]["cloc"]
    A, B, C, D = loops()[2]
    w = np.logspace(0, 9, 91)
    modal = (C @ (B / (1j * w[None, :] + np.diag(-A)[:, None])))[0] + D[0, 0]  # diagonal A
    np.testing.assert_allclose(modal, np.asarray(loop.shaping.frequency_response(w)), rtol=1e-9)


@pytest.mark.parametrize("name,f_hz", [("fore", 30.0), ("cloc", 30.0), ("cloc", 300.0)])
def test_judge_open_loop_limit_matches_hosidf(name, f_hz):
    """kp -> 0: the reset element sees v = pre(r); its exact harmonics must be the validated
    open-loop HOSIDF H_n(omega, angle SF) |pre| e^{j n angle pre}."""
    loop = loops()[0][name]
    small = loop.replace(kp=loop.kp * 1e-9)
    shaping = loops()[2] if name == "cloc" else None
    ss = ref.steady_state(ref.loop_model(small, shaping), TWO_PI * f_hz, n_max=7)
    w = TWO_PI * f_hz
    phi = cj.reset_phase(loop.shaping, w)
    pre = complex(loop.pre.frequency_response(w))
    for n in (1, 3, 5, 7):
        h = complex(cj.hosidf(loop.reset, w, n, phi)) * abs(pre) * np.exp(1j * n * np.angle(pre))
        assert abs(ss.harmonics["u_r"][n - 1] - h) <= 1e-7 * abs(pre), n
    assert ss.n_resets == 2


def test_judge_parseval_and_half_wave_symmetry():
    ss = ref.steady_state(loops()[1]["fore"], TWO_PI * 94.868, n_max=63)
    e = ss.harmonics["e"]
    assert np.max(np.abs(e[1::2])) < 1e-9 * abs(e[0])  # not assumed by the judge
    parseval = np.sum(np.abs(e) ** 2) / 2
    assert parseval == pytest.approx(ss.mean_square["e"], rel=1e-5)  # truncation at 63 harmonics
    assert ss.replay < 1e-9 and ss.rl_residual < 1e-8


# ----------------------------------------------------------------------------------------
# Formulas


@pytest.mark.parametrize("name", ["cloc", "fore", "pid"])
def test_first_harmonic_is_the_df_sensitivity(name):
    loop = loops()[0][name]
    w = W16
    res = closed_loop_hosidf(loop, w)
    L1 = np.asarray(cj.open_loop_hosidf(loop, w, 1))
    np.testing.assert_allclose(np.asarray(res.df), 1 / (1 + L1), rtol=1e-10)
    P = np.asarray(loop.plant.frequency_response(w))
    np.testing.assert_allclose(np.asarray(res.PS[:, 0]), P / (1 + L1), rtol=1e-10)
    assert np.all(np.asarray(res.S[:, 1::2]) == 0) and np.all(np.asarray(res.PS[:, 1::2]) == 0)


@pytest.mark.parametrize("name", ["cloc", "fore"])
def test_higher_harmonics_match_the_open_loop_form(name):
    """Zhang et al.: S_n = -L_n(w) S_bl(j n w) |S_1| e^{j n angle S_1}, from the open-loop HOSIDF
    (input disturbance: PS_n = L_n S_bl |P S_1| e^{j n angle(-P S_1)})."""
    loop = loops()[0][name]
    w = W16
    res = closed_loop_hosidf(loop, w)
    S1 = np.asarray(res.df)
    V1d = -np.asarray(loop.plant.frequency_response(w)) * S1
    for n in (3, 9):
        Ln = np.asarray(cj.open_loop_hosidf(loop, w, n))
        Sbl = 1 / (1 + np.asarray(cj.open_loop_linear(loop, n * w)))
        np.testing.assert_allclose(np.asarray(res.S[:, n - 1]), -Ln * Sbl * np.abs(S1) * np.exp(1j * n * np.angle(S1)),
                                   rtol=1e-10)
        np.testing.assert_allclose(np.asarray(res.PS[:, n - 1]),
                                   Ln * Sbl * np.abs(V1d) * np.exp(1j * n * np.angle(V1d)), rtol=1e-10)


def test_input_disturbance_is_an_equivalent_reference():
    """d at the plant input acts as the reference r' = -P d (homogeneity and time invariance):
    PS_n = -S_n |P| e^{j n angle(-P)}, for the prediction and for the exact steady state."""
    loop = loops()[0]["cloc"]
    res = closed_loop_hosidf(loop, W16)
    mp = -np.asarray(loop.plant.frequency_response(W16))
    n = np.arange(1, N_MAX + 1)
    expect = -np.asarray(res.S) * np.abs(mp)[:, None] * np.exp(1j * n[None, :] * np.angle(mp)[:, None])
    np.testing.assert_allclose(np.asarray(res.PS), expect, rtol=1e-10, atol=1e-14 * np.abs(expect).max())
    f = 94.868
    mp1 = -complex(loop.plant.frequency_response(TWO_PI * f))
    exact = -judge("cloc", f).harmonics["e"] * abs(mp1) * np.exp(1j * n * np.angle(mp1))
    np.testing.assert_allclose(judge("cloc", f, "d").harmonics["y"], exact, rtol=0, atol=1e-8 * abs(exact[0]))


def test_pseudo_sensitivity_is_the_peak_of_the_predicted_sum():
    loop = loops()[0]["cloc"]
    w = TWO_PI * np.array([20.0, 95.0, 400.0])
    res = closed_loop_hosidf(loop, w)
    theta = np.linspace(0, 2 * np.pi, 400001)
    table = np.exp(1j * np.outer(np.arange(1, N_MAX + 1), theta))
    for which, harm in (("S", res.S), ("PS", res.PS)):
        brute = np.max(np.abs(np.imag(np.asarray(harm) @ table)), axis=1)
        np.testing.assert_allclose(np.asarray(pseudo_sensitivity(loop, w, which=which)), brute, rtol=1e-9)


def test_nonlinearity_measure():
    assert float(nonlinearity_measure(np.array([1.0, 0, 0]))) == 0.0
    assert float(nonlinearity_measure(np.array([1.0, 0, 1j]))) == pytest.approx(0.5)
    assert float(nonlinearity_measure(np.zeros(3))) == 0.0
    np.testing.assert_allclose(nonlinearity_measure(np.array([[3.0, 4.0], [1.0, 0.0]])), [16 / 25, 0.0])


# ----------------------------------------------------------------------------------------
# Against the exact steady state

PID_F = (1.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


def test_pid_judge_df_and_harmonic_prediction_agree():
    res, peak, peak_ps = predict("pid", PID_F)
    loop = loops()[0]["pid"]
    L = np.asarray(cj.open_loop_linear(loop, TWO_PI * np.asarray(PID_F)))
    assert not res.is_reset
    assert np.all(np.asarray(res.resets_per_period) == 0) and np.all(np.asarray(res.trusted))
    np.testing.assert_array_equal(np.asarray(res.nonlinearity), 0.0)
    for i, f in enumerate(PID_F):
        ss, ssd = judge("pid", f), judge("pid", f, "d")
        exact = ss.harmonics["e"][0]
        for value in (1 / (1 + L[i]), complex(res.S[i, 0])):  # DF-only and harmonic prediction
            assert abs(value - exact) <= 1e-6 * abs(exact)
        parseval = np.sqrt(np.sum(np.abs(ss.harmonics["e"]) ** 2))  # (the judge's Kronecker mean
        assert float(res.e_rms_ratio[i]) == pytest.approx(parseval, rel=1e-6)  # square cancels at 1 Hz)
        assert peak[i] == pytest.approx(ss.peak["e"], rel=1e-6)
        assert abs(complex(res.PS[i, 0]) - ssd.harmonics["y"][0]) <= 1e-6 * abs(ssd.harmonics["y"][0])
        assert peak_ps[i] == pytest.approx(ssd.peak["y"], rel=1e-6)
        assert ss.n_resets == 0


AGREE_F = (94.868, 126.509, 168.702, 300.0, 533.484, 948.683, 2249.683)
C_LAW = 40.0  # measured max 27 (CLOC at 0.95 f_c), 12 for the FORE loop


def law(res, i):
    """Tolerance C |S_1| d^2: the HOSIDF error is second order in the reset signal's distortion
    d (the reset-induced part of the output and the shift of the reset instants are both O(d)),
    amplified by the loop's sensitivity |S_1| like any error of the describing function."""
    return C_LAW * abs(complex(res.S[i, 0])) * float(res.rl_distortion[i]) ** 2


@pytest.mark.parametrize("name", ["cloc", "fore"])
def test_two_reset_agreement_from_crossover_up(name):
    """Complex harmonics 1..7, ||e||_2 and the peak within C |S_1| d^2 where ``trusted``."""
    res, peak, _ = predict(name, AGREE_F)
    checked = 0
    for i, f in enumerate(AGREE_F):
        ss = judge(name, f)
        assert resolved_resets(ss, f) == 2 and bool(res.two_resets[i]), f
        if not bool(res.trusted[i]):
            assert (name, f) == ("fore", 94.868)  # rl_distortion 0.118 > DISTORTION_LIMIT
            continue
        tol = law(res, i)
        assert rel_harmonic_error(np.asarray(res.S[i]), ss.harmonics["e"]) <= tol, f
        assert abs(float(res.e_rms_ratio[i]) / ss.rms_ratio("e") - 1) <= tol, f
        assert abs(peak[i] / ss.peak["e"] - 1) <= tol, f
        nu_exact = float(nonlinearity_measure(ss.harmonics["e"]))
        assert abs(float(res.nonlinearity[i]) - nu_exact) <= 0.01, f
        checked += 1
        if f >= 300.0:
            assert tol < 0.02, f  # not vacuous: d ~ 1/f, the bound tightens as 1/f^2
    assert checked >= 6


@pytest.mark.parametrize("name", ["cloc", "fore"])
def test_process_sensitivity_against_the_judge(name):
    freqs = (126.509, 948.683)
    res, _, peak_ps = predict(name, freqs)
    for i, f in enumerate(freqs):
        ss = judge(name, f, "d")
        assert resolved_resets(ss, f) == 2 and bool(res.two_resets_ps[i]) and bool(res.trusted[i])
        tol = law(res, i)
        assert rel_harmonic_error(np.asarray(res.PS[i]), ss.harmonics["y"]) <= tol, f
        assert abs(peak_ps[i] / ss.peak["y"] - 1) <= tol, f


FLAG_F = {"cloc": (16.87, 30.0, 53.348, 94.868, 300.0, 948.683), "fore": (16.87, 30.0, 53.348, 94.868, 300.0, 948.683)}


@pytest.mark.parametrize("name", ["cloc", "fore"])
def test_reset_count_flags_against_the_judge(name):
    """``trusted`` never holds where the exact reset signal crosses zero other than twice per
    period (at the harmonics' resolution); ``two_resets`` agrees with the judge except in the
    two measured cases, where ``trusted`` catches the miss through the distortion."""
    freqs = FLAG_F[name]
    res, _, _ = predict(name, freqs)
    known_misses = {("cloc", 30.0), ("fore", 53.348)}  # predicted 2 crossings, exact 4
    for i, f in enumerate(freqs):
        exact2 = resolved_resets(judge(name, f), f) == 2
        if bool(res.trusted[i]):
            assert exact2, f
        if (name, f) in known_misses:
            assert bool(res.two_resets[i]) and not exact2
            assert float(res.rl_distortion[i]) > DISTORTION_LIMIT
        else:
            assert bool(res.two_resets[i]) == exact2, f


def test_cloc_resets_more_than_twice_at_the_exact_level():
    """The paper's CLOC: every crossing of the reset signal near crossover triggers two more
    resets within 1e-3 T (the shaping filter's 1e10 high-frequency gain meets the jump of the
    plant input); above ~500 Hz the steady state resets exactly twice."""
    for f in (94.868, 300.0):
        ss = judge("cloc", f)
        t = np.sort(ss.resets * f)
        assert ss.n_resets == 6
        assert t[2] - t[0] < 1e-3 and t[5] - t[3] < 1e-3
        assert resolved_resets(ss, f) == 2
    assert judge("cloc", 948.683).n_resets == 2


def test_fixed_step_simulator_agrees_with_the_judge():
    """Cross-check of two independent time-domain computations (issue 3's simulator is not used
    by any other test here): measured 4e-7 at 256 steps per period on the FORE loop."""
    if not hasattr(cj, "sensitivity_sweep"):
        pytest.skip("cloc_jax.sensitivity_sweep not available")
    freqs = (94.868, 300.0)
    sw = cj.sensitivity_sweep(loops()[0]["fore"], freqs, steps_per_period=256)
    for i, f in enumerate(freqs):
        assert float(sw.ratio[i]) == pytest.approx(judge("fore", f).rms_ratio("e"), rel=1e-5)


# ----------------------------------------------------------------------------------------
# API


def test_unpack_and_shapes():
    loop = loops()[0]["cloc"]
    w = TWO_PI * np.array([[50.0, 100.0], [200.0, 400.0]])
    res = closed_loop_hosidf(loop, w)
    S, PS, omega = res
    assert S.shape == (2, 2, N_MAX) and PS.shape == (2, 2, N_MAX) and omega.shape == (2, 2)
    assert res.two_resets.shape == (2, 2) and res.e_rms_ratio.shape == (2, 2) and res.trusted.shape == (2, 2)
    flat = closed_loop_hosidf(loop, w.ravel())
    np.testing.assert_array_equal(np.asarray(S).reshape(4, N_MAX), np.asarray(flat.S))
    assert float(pseudo_sensitivity(loop, 2 * np.pi * 100.0)) == pytest.approx(float(pseudo_sensitivity(loop, w)[0, 1]))


def test_differentiable_in_loop_parameters():
    """Gradient through the whole prediction (HOSIDFs, shaping-filter phase, Lur'e loop) under
    jit, as the tuner uses it, against central differences."""
    loop = loops()[0]["cloc"]
    w = jnp.asarray(W16[8:12])

    @jax.jit
    def loss(scale, omega):
        lp = loop.replace(kp=loop.kp * scale)
        res = closed_loop_hosidf_unchecked(lp, omega)
        return jnp.sum(res.e_rms_ratio) + jnp.sum(jnp.abs(res.PS[..., 2]))

    vg = jax.jit(jax.value_and_grad(loss))
    _, g = vg(1.0, w)
    h = 1e-5
    fd = (float(vg(1.0 + h, w)[0]) - float(vg(1.0 - h, w)[0])) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=1e-6)


def test_bad_input_names_the_parameter():
    loop = loops()[0]["cloc"]
    with pytest.raises(ValueError, match="omega"):
        closed_loop_hosidf(loop, [100.0, -1.0])
    with pytest.raises(ValueError, match="omega"):
        closed_loop_hosidf(loop, np.nan)
    with pytest.raises(TypeError, match="n_max"):
        closed_loop_hosidf(loop, 100.0, n_max=7.0)
    with pytest.raises(ValueError, match="n_grid"):
        closed_loop_hosidf(loop, 100.0, n_max=15, n_grid=16)
    with pytest.raises(ValueError, match="which"):
        pseudo_sensitivity(loop, 100.0, which="T")


def test_one_program_per_loop_structure_for_any_grid():
    """Other values of the same loop structure on a grid of another length compile nothing."""
    from compile_counter import backend_compiles

    first = loops()[0]["cloc"]
    closed_loop_hosidf(first, W16, n_max=N_MAX)
    pseudo_sensitivity(first, W16)
    other = cj.paper_example("cloc", bandwidth_hz=200.0, kappa=1.0, zeta=3.0, eta=8.0, gamma=0.2)
    w = TWO_PI * np.logspace(0.5, 3, 37)
    with backend_compiles() as names:
        res = closed_loop_hosidf(other, w, n_max=N_MAX)
        peaks = [np.asarray(pseudo_sensitivity(other, w[:5], which=k)) for k in ("S", "PS")]
    assert names == []
    # the shared program computed this loop's values: the DF sensitivity from its own L_1
    L1 = np.asarray(cj.open_loop_hosidf(other, w))
    np.testing.assert_allclose(np.asarray(res.df), 1.0 / (1.0 + L1), rtol=1e-12)
    assert res.S.shape == (37, N_MAX) and all(p.shape == (5,) for p in peaks)
