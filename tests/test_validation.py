"""Bad input: every public entry point raises an error naming the parameter and the allowed
range; float32 is warned about; no NaN reaches a user."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import cloc_jax as cj

NAN = float("nan")


@pytest.fixture(scope="module")
def small():
    sf = cj.shaping_filter(30.0, 3.0, 5.0, 2, 3, 30.0)
    c = cj.cglp(30.0, 0.0, 3e3, shaping=sf)
    loop = cj.make_loop(cj.tf([1.0], [1.0, 0.0, 0.0]), pre=cj.first_order(20.0, 200.0), cglp=c, kp=50.0)
    return {"sf": sf, "c": c, "loop": loop, "el": cj.fore(3.0, 0.0)}


def _cases(d):
    el, c, loop, sf = d["el"], d["c"], d["loop"], d["sf"]
    yield "omega", "> 0", lambda: cj.hosidf(el, 0.0)
    yield "omega", "> 0", lambda: cj.hosidf(el, [1.0, -2.0])
    yield "omega", "finite", lambda: cj.hosidf(el, NAN)
    yield "phi", "finite", lambda: cj.hosidf(el, 1.0, 1, NAN)
    yield "n", ">= 1", lambda: cj.hosidf(el, 1.0, 0)
    yield "n", "int", lambda: cj.hosidf(el, 1.0, 1.5)
    yield "broadcast", "", lambda: cj.hosidf(el, np.ones(3), 1, np.ones(2))
    yield "omega", "> 0", lambda: cj.steady_state_harmonics(el, -1.0)
    yield "n_max", ">= 1", lambda: cj.steady_state_harmonics(el, 1.0, 0.0, 0)
    yield "omega", "> 0", lambda: cj.steady_state_orbit(el, 0.0)
    yield "phi", "finite", lambda: cj.steady_state_orbit(el, 1.0, NAN)
    yield "gamma", "[-1.0, 1.0]", lambda: cj.fore(1.0, 1.5)
    yield "gamma", "[-1.0, 1.0]", lambda: cj.fore(1.0, -1.01)
    yield "omega_r", "> 0", lambda: cj.fore(0.0, 0.0)
    yield "omega_r", "finite", lambda: cj.fore(NAN, 0.0)
    yield "gamma", "[-1.0, 1.0]", lambda: cj.clegg(2.0)
    yield "gamma", "(-1.0, 1.0]", lambda: cj.cglp(1.0, -1.0, 10.0)
    yield "gamma", "(-1.0, 1.0]", lambda: cj.default_kappa(-1.0)
    yield "omega_f", "> 0", lambda: cj.cglp(1.0, 0.0, -10.0)
    yield "kappa", "> 0", lambda: cj.cglp(1.0, 0.0, 10.0, kappa=0.0)
    yield "omega", "> 0", lambda: cj.cglp_hosidf(c, 0.0)
    yield "omega", "> 0", lambda: cj.reset_phase(sf, 0.0)
    yield "zeta", "(1.0, inf)", lambda: cj.recursive_filter(1.0, 1.0, 5.0, 3, 3)
    yield "eta", "(1.0, inf)", lambda: cj.shaping_filter(1.0, 3.0, 0.5, 3, 3, 1.0)
    yield "zeta", "(1.0, inf)", lambda: cj.phase_slope(0.9, 5.0)
    yield "eta", "finite", lambda: cj.phase_slope(3.0, NAN)
    yield "M", ">= 1", lambda: cj.recursive_filter(1.0, 3.0, 5.0, 0, 3)
    yield "N", ">= 1", lambda: cj.filter_corners(1.0, 3.0, 5.0, 1, 0)
    yield "M must be <= N", "", lambda: cj.recursive_filter(1.0, 3.0, 5.0, 4, 3)
    yield "M must be <= N", "", lambda: cj.shaping_filter(1.0, 3.0, 5.0, 4, 3, 1.0)
    yield "M", "int", lambda: cj.recursive_filter(1.0, 3.0, 5.0, 2.0, 3)
    yield "omega_l", "> 0", lambda: cj.recursive_filter(-1.0, 3.0, 5.0, 3, 3)
    yield "omega_r", "> 0", lambda: cj.shaping_filter(1.0, 3.0, 5.0, 3, 3, 0.0)
    yield "A", "square", lambda: cj.ResetElement(np.ones((2, 3)), [1, 1], [1, 1])
    yield "B", "2 entries", lambda: cj.ResetElement(-np.eye(2), [1.0], [1.0, 1.0])
    yield "C", "2 entries", lambda: cj.ResetElement(-np.eye(2), [1.0, 1.0], [1.0, 1.0, 1.0])
    yield "D", "scalar", lambda: cj.ResetElement(-np.eye(2), [1.0, 1.0], [1.0, 1.0], [1.0, 2.0])
    yield "A_rho", "2 x 2", lambda: cj.ResetElement(-np.eye(2), [1.0, 1.0], [1.0, 1.0], 0.0, np.eye(3))
    yield "A_rho", "[-1, 1]", lambda: cj.ResetElement(-np.eye(2), [1.0, 1.0], [1.0, 1.0], 0.0, [0.0, 1.5])
    yield "A", "finite", lambda: cj.ResetElement([[NAN]], [1.0], [1.0])
    yield "A", "square", lambda: cj.ss(np.ones((2, 3)), np.ones(2), np.ones(3))
    yield "A", "finite", lambda: cj.ss([[NAN]], [1.0], [1.0])
    yield "mismatched", "", lambda: cj.as_lti(cj.LTI(-np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.ones((1, 1))))
    yield "delay", ">= 0", lambda: cj.ss([[-1.0]], [1.0], [1.0], 0.0, delay=-1.0)
    yield "delay", "finite", lambda: cj.ss([[-1.0]], [1.0], [1.0], 0.0, delay=NAN)
    yield "not proper", "", lambda: cj.tf([1.0, 0.0, 0.0], [1.0, 1.0])
    yield "num", "finite", lambda: cj.tf([NAN], [1.0, 1.0])
    yield "den", "non-zero", lambda: cj.tf([1.0], [0.0, 0.0])
    yield "conjugate", "", lambda: cj.zpk([], [-1 + 1j], 1.0)
    yield "zeros", "<= the number of poles", lambda: cj.corners([1.0, 2.0], [3.0])
    yield "omega_p", "> 0", lambda: cj.first_order(1.0, -3.0)
    yield "omega_z", "> 0", lambda: cj.first_order(0.0, 3.0)
    yield "omega_p", "must be given", lambda: cj.first_order(1.0)
    yield "omega_i", "> 0", lambda: cj.pi_block(0.0)
    yield "k", "finite", lambda: cj.gain(NAN)
    yield "omega", "finite", lambda: cj.frequency_response(cj.gain(1.0), [1.0, NAN])
    yield "omega", "> 0", lambda: cj.complex_order_response(0.0, -1.0, 0.2)
    yield "alpha", "finite", lambda: cj.complex_order_response(1.0, NAN, 0.2)
    yield "omega", "> 0", lambda: cj.complex_order_phase(-1.0, -1.0, 0.2)
    yield "kp", "finite", lambda: cj.make_loop(cj.gain(1.0), kp=NAN)
    yield "omega", "> 0", lambda: cj.open_loop_hosidf(loop, 0.0)
    yield "omega", "> 0", lambda: cj.open_loop_linear(loop, -1.0)
    yield "n", ">= 1", lambda: cj.open_loop_hosidf(loop, 1.0, 0)
    yield "omega", "> 0", lambda: cj.phase_margin(loop, omega=[0.0, 1.0])
    yield "omega", "> 0", lambda: cj.hbeta_test(loop, omega=[0.0, 1.0])
    yield "omega", "> 0", lambda: cj.hbeta_curves(loop, [0.0, 1.0])
    yield "bandwidth_hz", "> 0", lambda: cj.set_bandwidth(loop, 0.0)
    yield "bandwidths_hz", "> 0", lambda: cj.set_bandwidths(loop, [50.0, -1.0])
    yield "bandwidths_hz", "at least one", lambda: cj.set_bandwidths(loop, [])
    yield "controller", "'pid' or 'cloc'", lambda: cj.paper_example("lqr")
    yield "bandwidth_hz", "> 0", lambda: cj.paper_example("pid", bandwidth_hz=-5.0)
    yield "omega", "finite", lambda: cj.to_frd([1.0, 2.0], [1.0, NAN])
    yield "values", "match", lambda: cj.to_frd([1.0, 2.0], [1.0, 2.0, 3.0])
    yield "expm", "square", lambda: cj.expm(np.ones((2, 3)))


def test_bad_input_raises_naming_the_parameter(small):
    failures = []
    for name, rng, call in _cases(small):
        try:
            call()
        except (ValueError, TypeError) as exc:
            msg = str(exc)
            if name not in msg or rng not in msg:
                failures.append(f"{name}: message {msg!r} lacks {name!r} or {rng!r}")
        else:
            failures.append(f"{name} ({rng}): no error")
    assert not failures, "\n".join(failures)


def test_float32_is_warned(small):
    f32 = np.float32
    calls = [
        lambda: cj.hosidf(small["el"], np.array([1.0, 2.0], f32)),
        lambda: cj.fore(f32(3.0), 0.0),
        lambda: cj.ss(np.array([[-1.0]], f32), [1.0], [1.0]),
        lambda: cj.frequency_response(cj.gain(1.0), np.array([1.0], f32)),
        lambda: cj.open_loop_hosidf(small["loop"], np.array([10.0], f32)),
        lambda: cj.complex_order_response(np.array([1.0], f32), -1.0, 0.2),
    ]
    for call in calls:
        with pytest.warns(RuntimeWarning, match="float32"):
            out = call()
        if hasattr(out, "dtype"):
            assert out.dtype in (np.complex128, np.float64)


def test_no_nan_reaches_the_user(small):
    """Extreme but valid inputs give finite values (or a clear error)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w = np.array([1e-9, 1e-3, 1e3, 1e9, 1e13])
        outs = [cj.hosidf(el, wi, n, p) for el in (cj.fore(1e9, 0.0), cj.fore(1e-6, -0.9), cj.clegg(0.5))
                for wi in w for n, p in ((1, 0.0), (3, 1.0))]
        outs += [
            cj.open_loop_hosidf(small["loop"], w, 3),  # its shaped CgLp, the shaping filter and the plant
            cj.complex_order_response(w, -1.0, 0.3),
            cj.hbeta_curves(small["loop"], w)[1],
        ]
        for i, out in enumerate(outs):
            assert np.all(np.isfinite(np.asarray(out))), i


@pytest.mark.parametrize("call, name", [
    (lambda: cj.step([1.0, 2.0]), "amplitude"),
    (lambda: cj.sine([1.0, 2.0]), "freq_hz"),
    (lambda: cj.sine(1.0, phase=np.zeros(2)), "phase"),
    (lambda: cj.iae([0.0, 1.0], np.ones((2, 3))), "t and e"),
    (lambda: cj.itae([0.0, 1.0, 2.0], np.ones(2)), "t and e"),
    (lambda: cj.l2_ratio(np.ones(3), np.zeros(3)), "r must not be all zero"),
    (lambda: cj.l2_ratio(np.ones(3), np.ones(4)), "same shape"),
])
def test_references_and_metrics_reject_bad_shapes(call, name):
    with pytest.raises(ValueError, match=name):
        call()


@pytest.mark.parametrize("kw, match", [
    (dict(dt=0.0), "dt must be > 0"),
    (dict(dt=-1e-5), "dt must be > 0"),
    (dict(temperature=0.0), "temperature applies only to method='smooth'"),
    (dict(method="smooth", temperature=0.0), "temperature"),
    (dict(method="smooth", temperature=-1.0), "temperature"),
    (dict(divergence_bound=-1.0), "divergence_bound"),
    (dict(n_active=11), "n_active must lie in"),
])
def test_simulate_arrays_checks_concrete_settings(kw, match):
    from cloc_jax._simulate import simulate_arrays
    args = dict(dt=1e-4)
    args.update(kw)
    dt = args.pop("dt")
    with pytest.raises(ValueError, match=match):
        simulate_arrays(cj.paper_example("pid", 100.0), cj.step(), 10, dt, **args)


def test_simulate_warns_when_dt_samples_the_sine_too_coarsely():
    # issue 13's reproducer: dt = half the period misses resets (12 where a fine dt sees 36) with no word
    loop = cj.make_loop(cj.tf([100.0], [1.0, 10.0]), pre=cj.first_order(None, 1000.0), reset=cj.clegg(0.0))
    with pytest.warns(RuntimeWarning, match="steps per period"):
        coarse = cj.simulate(loop, cj.sine(1.0), 6.0, 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fine = cj.simulate(loop, cj.sine(1.0), 6.0, 1e-3)
    assert coarse.n_resets < fine.n_resets  # the warning is about a real loss


def test_simulate_refuses_a_run_that_cannot_fit_in_memory_before_compiling():
    loop = cj.make_loop(cj.tf([100.0], [1.0, 10.0]), reset=cj.clegg(0.0))
    with pytest.raises(ValueError, match=r"t_end / dt .* GiB"):
        cj.simulate(loop, cj.step(), 1e4, 1e-5)  # 1e9 steps


def test_simulation_result_inputs_is_the_reference():
    loop = cj.make_loop(cj.tf([100.0], [1.0, 10.0]), reset=cj.clegg(0.0))
    res = cj.simulate(loop, cj.sine(2.0), 0.2, 1e-3)
    np.testing.assert_allclose(res.inputs, np.sin(2 * np.pi * 2.0 * res.t), rtol=0, atol=1e-12)
