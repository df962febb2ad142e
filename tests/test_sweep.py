"""sensitivity_sweep and tracking_error against exact results: the closed-form sensitivity of a
linear loop, and the event-exact reference simulator for the paper's CLOC."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from reference_sim import assemble, simulate_exact

import cloc_jax as cj


def _s_exact(loop, f):
    return np.abs(1.0 / (1.0 + np.asarray(cj.open_loop_linear(loop, 2 * np.pi * np.asarray(f)))))


def test_linear_sweep_is_the_sensitivity_and_chunks_equal_one_batch():
    pid = cj.paper_example("pid", 100)
    f = np.array([2.0, 20.0, 80.0, 150.0, 400.0])
    s = cj.sensitivity_sweep(pid, f, steps_per_period=64, n_periods=4)  # warm start: no transient
    np.testing.assert_allclose(s.ratio, _s_exact(pid, f), rtol=1e-8)
    assert np.all(s.converged) and np.all(s.convergence < 1e-8)
    assert np.all(s.resets_per_period == 0)
    np.testing.assert_allclose(s.dt, 1 / (64 * f))
    v = cj.sensitivity_sweep(pid, f, steps_per_period=64, n_periods=4, batch_size=2)  # 3 chunks, the last padded
    np.testing.assert_allclose(v.ratio, s.ratio, rtol=1e-12)
    freqs, ratio = s[:2]
    assert freqs is s.freqs_hz and ratio is s.ratio
    np.testing.assert_allclose(s.ratio_db, 20 * np.log10(s.ratio))


def test_cloc_sweep_point_matches_event_exact():
    loop = cj.paper_example("cloc", 100)
    f, n_periods, spp = 20.0, 6, 4096
    w = 2 * np.pi * f
    s = cj.sensitivity_sweep(loop, [f], steps_per_period=spp, n_periods=n_periods, tol=1.0)
    # the same start (the base linear loop's steady state), computed here from our own assembly
    a = assemble(loop)
    x0 = np.imag(np.linalg.solve(1j * w * np.eye(a["n"]) - a["A"], a["Br"]))
    ex = simulate_exact(loop, ("sine", w, 1.0, 0.0), n_periods / f, h_max=2e-6, x0=x0)
    tt = (np.arange(2 * spp) + 1) / (f * spp) + (n_periods - 2) / f
    e = ex.signal_at("e", tt)
    ratio_exact = np.sqrt(np.sum(e**2) / np.sum(np.sin(w * tt) ** 2))
    assert s.ratio[0] == pytest.approx(ratio_exact, rel=1e-6)
    assert s.resets_per_period[0] >= 2


def test_sweep_warns_when_not_converged():
    loop = cj.paper_example("cloc", 100)
    with pytest.warns(RuntimeWarning, match="not converged"):
        s = cj.sensitivity_sweep(loop, [5.0, 50.0], steps_per_period=64, n_periods=3, warm_start=False, tol=1e-6)
    assert not np.all(s.converged)
    assert np.all(s.convergence > 0)


def test_tracking_error_pid_is_the_sensitivity():
    pid = cj.paper_example("pid", 100)
    tr = cj.tracking_error(pid, 1.0, steps_per_period=2000)
    s = _s_exact(pid, 1.0)
    assert tr.e_max == pytest.approx(s, rel=1e-4)
    assert tr.ratio == pytest.approx(s, rel=1e-6)
    assert tr.t.shape == tr.e.shape == (2000,)


@pytest.mark.parametrize(
    "kwargs, err, match",
    [
        ({"freqs_hz": [0.0, 1.0]}, ValueError, "freqs_hz must be > 0"),
        ({"freqs_hz": [np.nan]}, ValueError, "freqs_hz must be finite"),
        ({"steps_per_period": 4}, ValueError, "steps_per_period must be an integer >= 8"),
        ({"n_measure": 1}, ValueError, "n_measure must be an integer >= 2"),
        ({"method": "euler"}, ValueError, "method must be one of"),
        ({"steps_per_period": 64.0}, TypeError, "steps_per_period must be a Python int"),
    ],
)
def test_sweep_bad_input(kwargs, err, match):
    args = {"freqs_hz": [10.0]}
    args.update(kwargs)
    with pytest.raises(err, match=match):
        cj.sensitivity_sweep(cj.paper_example("pid", 100), **args)


def test_tracking_bad_input():
    with pytest.raises(ValueError, match="freq_hz must be > 0"):
        cj.tracking_error(cj.paper_example("pid", 100), -1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RuntimeWarning, match="not converged"):
            cj.tracking_error(cj.paper_example("cloc", 100), 50.0, steps_per_period=64, n_periods=3, tol=1e-9)
    with pytest.raises(ValueError, match="n_periods must be an integer >= 3"):
        cj.tracking_error(cj.paper_example("pid", 100), 50.0, n_periods=2)
    with pytest.raises(ValueError, match="amplitude"):
        cj.tracking_error(cj.paper_example("pid", 100), 50.0, amplitude=float("nan"))


def test_convergence_measure_sees_a_slow_drift():
    """The paper's CLOC driven at 1.7 kHz drifts slowly (the output's mean moves by ~0.7 over a
    second; ours agrees with the event-exact reference over the first 100 periods to 3e-9, see
    the module docstring of cloc_jax._sweep): after 400 periods the last two periods are alike,
    but the middle one is not. The per-period norms here come from a separate simulate_arrays
    run from the same start."""
    import jax.numpy as jnp
    from jit_call import jit_call

    loop = cj.paper_example("cloc", 100)
    f, spp, n_per = 1700.0, 32, 400
    with pytest.warns(RuntimeWarning, match="not converged"):
        s = cj.sensitivity_sweep(loop, [f], steps_per_period=spp, n_periods=n_per, tol=1e-3)
    a = assemble(loop)
    w = 2 * np.pi * f
    x0 = np.imag(np.linalg.solve(1j * w * np.eye(a["n"]) - a["A"], a["Br"]))
    out = jit_call(cj.simulate_arrays, loop, cj.sine(f), n_per * spp, 1 / (f * spp), x0=jnp.asarray(x0), delay=0.0)
    ep = np.sqrt(np.sum(np.asarray(out.e[1:]).reshape(-1, spp) ** 2, axis=1))
    last_two = abs(ep[-1] - ep[-2]) / ep[-1]
    mid = abs(ep[-1] - ep[n_per // 2]) / ep[-1]
    assert last_two < 1e-3 < mid  # the case the last-two-periods measure alone would call converged
    assert s.convergence[0] == pytest.approx(max(last_two, mid), rel=1e-6)
    assert not s.converged[0]


def test_diverging_loop_is_reported_with_frequency_and_time():
    loop = cj.paper_example("pid", 100.0)
    bad = loop.replace(kp=-loop.kp)  # positive feedback: the closed loop is unstable
    with pytest.raises(ArithmeticError, match=r"diverged \(10 Hz at t = [0-9.e+-]+ s"):
        cj.sensitivity_sweep(bad, [10.0], steps_per_period=32, n_periods=40)
