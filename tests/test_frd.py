"""Plants given as frequency-response data (cloc_jax.FRDPlant, issue 14 "Measured FRF plants").

The judge is the state-space analysis of the same plant: on the FRD's grid the plant's value is
the stored one, so every frequency-domain result must equal the state-space one to rounding
(1e-10); between grid points the interpolation error is bounded by the formula of
cloc_jax._frd's docstring, evaluated here from the state-space plant (finite differences of its
exact log-magnitude and phase), and the phase margin's error follows from it.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cloc_jax as cj
from cloc_jax._frd import frd_values
from cloc_jax.paper import mass_plant, paper_example

control = pytest.importorskip("control")

# input frequencies of the on-grid checks (rad/s); the grid holds every harmonic n w, n <= N_MAX
W = 2 * np.pi * np.array([3.7, 41.0, 97.0, 263.0, 1130.0])
N_MAX = 15
GRID = np.unique(np.concatenate([(W[:, None] * np.arange(1, N_MAX + 1)[None, :]).ravel(),
                                 np.logspace(-1, 6, 301)]))
RTOL = 1e-10

# a mass with a collocated anti-resonance / resonance pair near the 100 Hz crossover
WZ, WP, ZETA = 2 * np.pi * 150.0, 2 * np.pi * 200.0, 0.05
RESONANT = mass_plant() * cj.tf(np.array([1.0, 2 * ZETA * WZ, WZ**2]) * (WP**2 / WZ**2), [1.0, 2 * ZETA * WP, WP**2])


def _frd(plant, grid=GRID, **kw):
    return cj.FRDPlant(grid, np.asarray(plant(1j * grid)), **kw)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def pairs():
    """(state-space loop, the same loop with the plant as FRD data on GRID), one shape for all FRDs."""
    out = {}
    for ctrl in ("pid", "cloc"):
        loop = paper_example(ctrl, 100.0)
        out[ctrl] = (loop, loop.replace(plant=_frd(loop.plant)))
    loop = paper_example("cloc", 100.0).replace(plant=RESONANT)
    out["cloc_resonant"] = (loop, loop.replace(plant=_frd(RESONANT)))
    return out


# ----------------------------------------------------------------------------- on the grid: exact
@pytest.mark.parametrize("name", ["pid", "cloc", "cloc_resonant"])
def test_open_loop_hosidfs_on_the_grid_equal_the_state_space_ones(pairs, name):
    ss, frd = pairs[name]
    for n in (1, 3, 5, 15):
        want = np.asarray(cj.open_loop_hosidf(ss, W, n))
        got = np.asarray(cj.open_loop_hosidf(frd, W, n))
        if not ss.is_reset and n > 1:
            assert np.all(got == 0) and np.all(want == 0)
            continue
        assert _rel(got, want) <= RTOL, (name, n)
        np.testing.assert_array_equal(np.asarray(frd.hosidf(W, n)), got)
    assert _rel(cj.open_loop_linear(frd, W), cj.open_loop_linear(ss, W)) <= RTOL


@pytest.mark.parametrize("name", ["pid", "cloc", "cloc_resonant"])
def test_closed_loop_hosidfs_incl_harmonics_on_the_grid_equal_the_state_space_ones(pairs, name):
    ss, frd = pairs[name]
    a, b = cj.closed_loop_hosidf(ss, W, n_max=N_MAX), cj.closed_loop_hosidf(frd, W, n_max=N_MAX)
    for field in ("S", "PS", "V", "RL"):
        want, got = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        # harmonic by harmonic, relative to each harmonic's largest value (the small ones count too)
        scale = np.max(np.abs(want), axis=0)
        odd = scale > 0
        assert np.max(np.abs(got - want)[:, odd] / scale[odd]) <= RTOL, (name, field)
        assert np.all(got[:, ~odd] == 0)
    np.testing.assert_array_equal(np.asarray(b.resets_per_period), np.asarray(a.resets_per_period))
    assert _rel(cj.pseudo_sensitivity(frd, W), cj.pseudo_sensitivity(ss, W)) <= RTOL
    assert _rel(cj.pseudo_sensitivity(frd, W, which="PS"), cj.pseudo_sensitivity(ss, W, which="PS")) <= RTOL
    assert _rel(cj.sigma_2(frd, W), cj.sigma_2(ss, W)) <= RTOL if ss.is_reset else \
        np.all(np.asarray(cj.sigma_2(frd, W)) == 0)
    assert _rel(cj.nonlinearity_measure(b.S), cj.nonlinearity_measure(a.S)) <= RTOL if ss.is_reset else True
    # the data cannot show the base linear loop stable: nothing is marked trusted
    assert a.bls_stable is True and b.bls_stable is None and not np.any(np.asarray(b.trusted))


def test_hbeta_curves_from_data_and_the_test_refused(pairs):
    ss, frd = pairs["cloc"]
    for x, y in zip(cj.hbeta_curves(frd, W), cj.hbeta_curves(ss, W)):
        assert _rel(x, y) <= RTOL
    with pytest.raises(TypeError, match="hbeta_test.*plant"):
        cj.hbeta_test(frd)


def test_the_stored_value_is_returned_bit_for_bit_and_the_class_is_a_frequency_response():
    P = _frd(RESONANT)
    np.testing.assert_array_equal(np.asarray(P(1j * GRID)), np.asarray(P.complex))
    np.testing.assert_array_equal(np.asarray(P(1j * GRID * (1 + 5e-13))), np.asarray(P.complex))  # within 1e-12
    assert isinstance(P, cj.FrequencyResponse)
    mag, phase, omega = P
    np.testing.assert_array_equal(np.asarray(omega), GRID)
    np.testing.assert_array_equal(np.asarray(phase), np.angle(np.asarray(P.complex)))
    np.testing.assert_allclose(np.asarray(mag), np.abs(np.asarray(RESONANT(1j * GRID))), rtol=1e-13)
    # a pytree: it passes through jit and rebuilds with its static delay and name
    leaves, tree = jax.tree_util.tree_flatten(cj.FRDPlant(GRID[:4], np.ones(4), delay=1e-3, name="p"))
    back = jax.tree_util.tree_unflatten(tree, leaves)
    assert back.delay == 1e-3 and back.name == "p" and len(leaves) == 2
    got = jax.jit(frd_values)(P, jnp.asarray(W))
    np.testing.assert_array_equal(np.asarray(got), np.asarray(P.complex)[np.searchsorted(GRID, W)])
    # the function form takes data too (python-control's FRD included): the method's values
    for data in (P, cj.to_frd(P)):
        got = cj.frequency_response(data, W)
        assert isinstance(got, cj.FrequencyResponse)
        np.testing.assert_array_equal(np.asarray(got.complex), np.asarray(P.frequency_response(W).complex))
    with pytest.raises(ValueError, match="frequency_response.*range"):
        cj.frequency_response(P, [1.0, 3e6])
    # a FrequencyResponse is a plant too
    loop = cj.make_loop(cj.frequency_response(mass_plant(), GRID), kp=3.0)
    assert isinstance(loop.plant, cj.FRDPlant) and "FRD" in repr(loop)


# ----------------------------------------------------------------------------- between the points
def _bound(plant, x, h, end=None):
    """The documented interpolation bound at log-frequencies ``x`` for spacing ``h``: h^3 |y'''| / (36 sqrt 3)
    + 3 h^4 |y''''| / 128 (``end``: True where ``x`` lies in the first or last interval, whose one-sided
    slope makes the first term 2 h^3 |y'''| / 27), y = log|P| and the phase; derivatives of the exact
    plant by finite differences over +- 2h around each point (the nodes its interpolant uses)."""
    x = np.asarray(x, float)
    end = np.zeros(x.shape, bool) if end is None else np.asarray(end)
    xs = x[:, None] + np.linspace(-2 * h, 2 * h, 201)[None, :]
    v = np.asarray(plant(1j * np.exp(xs)))  # one evaluation for every point
    dx = xs[0, 1] - xs[0, 0]
    c3 = np.where(end, 2 / 27, 1 / (36 * np.sqrt(3)))
    out = []
    for y in (np.log(np.abs(v)), np.unwrap(np.angle(v), axis=1)):
        d3 = np.gradient(np.gradient(np.gradient(y, dx, axis=1), dx, axis=1), dx, axis=1)
        d4 = np.gradient(d3, dx, axis=1)
        out.append(c3 * h**3 * np.max(np.abs(d3[:, 5:-5]), 1) + 3 * h**4 * np.max(np.abs(d4[:, 5:-5]), 1) / 128)
    return np.array(out)  # (2, len(x)): log-magnitude, phase


def test_interpolation_between_points_within_the_documented_bound():
    ppd = 100
    grid = np.logspace(2, 4, 2 * ppd + 1)  # the resonance pair, 100 points per decade
    P = _frd(RESONANT, grid)
    h = np.log(10) / ppd
    x = np.log(grid[:-1]) + h * np.array([0.21, 0.5, 0.79])[:, None]  # inside every interval
    end = np.zeros(x.shape, bool)
    end[:, [0, -1]] = True
    x, end = x.ravel(), end.ravel()
    got = np.asarray(P(1j * np.exp(x)))
    want = np.asarray(RESONANT(1j * np.exp(x)))
    em, ep = np.abs(np.log(np.abs(got / want))), np.abs(np.angle(got / want))
    bm, bp = _bound(RESONANT, x, h, end)
    assert np.all(em <= bm) and np.all(ep <= bp)
    # tight: near the resonance the error reaches a good share of the bound
    assert np.max(ep / bp) > 0.2 and np.max(em / bm) > 0.2
    # a complex linear interpolation on the same grid is far worse (why log-magnitude and phase):
    # measured 1800x the relative error at the median point, 10x at the worst (the resonance)
    lin = np.interp(x, np.log(grid), np.asarray(P.complex).real) + 1j * np.interp(x, np.log(grid),
                                                                                 np.asarray(P.complex).imag)
    err, err_lin = np.abs(got / want - 1), np.abs(lin / want - 1)
    assert np.median(err_lin / err) > 100 and np.max(err_lin) > 5 * np.max(err)


def test_pure_mass_data_interpolate_exactly_so_margins_equal_the_state_space_ones(pairs):
    # log|1/s^2| is linear in log omega and its phase constant: the Hermite interpolant with parabola
    # slopes reproduces polynomials of degree <= 2 exactly, so between the points only rounding is left
    # (GRID is irregular: 43 points per decade plus the harmonics)
    lo, hi = GRID[0], GRID[-1]
    for ctrl in ("pid", "cloc"):
        ss, frd = pairs[ctrl]
        pm_ss, pm_frd = cj.phase_margin(ss), cj.phase_margin(frd)
        assert abs(pm_frd.pm_deg - pm_ss.pm_deg) <= 1e-8 and abs(pm_frd.omega_c / pm_ss.omega_c - 1) <= 1e-10
        got = cj.stability_margins(frd)  # default grid: 6001 points over the data's range
        want = cj.stability_margins(ss, np.clip(np.logspace(np.log10(lo), np.log10(hi), 6001), lo, hi))
        np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-8)


def _pm_bound(loop, h):
    """Phase-margin error (deg) that interpolation errors em (log|P|) and ep (phase) at the crossover cause:
    the crossover moves by em / (dlog|L|/dlog w), the phase there by ep + that times dangle L/dlog w."""
    _, wc = cj.phase_margin(loop)
    x = np.log(wc) + np.linspace(-1e-3, 1e-3, 3)
    L = np.asarray(loop.hosidf(np.exp(x), 1))
    m_slope = np.gradient(np.log(np.abs(L)), x)[1]
    p_slope = np.gradient(np.unwrap(np.angle(L)), x)[1]
    bm, bp = _bound(loop.plant, [np.log(wc)], h)
    return float(np.degrees(bp[0] + bm[0] * abs(p_slope / m_slope)))


def test_phase_margin_from_dense_data_within_the_interpolation_bound_and_a_coarser_grid_breaks_it():
    ss = paper_example("pid", 100.0).replace(plant=RESONANT)  # linear: a cheap program per grid length
    pm, wc = cj.phase_margin(ss)
    errs = {}
    for ppd in (50, 200):
        frd = ss.replace(plant=_frd(RESONANT, np.logspace(0, 5, 5 * ppd + 1)))
        got = cj.phase_margin(frd)
        errs[ppd] = abs(got.pm_deg - pm)
        assert abs(got.omega_c / wc - 1) <= 1e-4
    # tolerance: the bound that the interpolation error at 200 points per decade gives (_pm_bound:
    # 6.9e-6 deg here); measured 1.6e-6 deg (0.23 of it), and the 4x coarser grid's 1.4e-4 deg
    # breaks it (its own bound is 1.0e-3 deg: the error falls like h^3)
    tol = _pm_bound(ss, np.log(10) / 200)
    assert 1e-6 < tol < 1e-4
    assert errs[200] <= tol
    assert errs[50] > tol


# ----------------------------------------------------------------------------- python-control FRD
def test_python_control_frd_in_and_out_and_its_margins():
    pid = paper_example("pid", 100.0).replace(plant=RESONANT)
    grid = np.logspace(0, 5, 1001)
    data = np.asarray(RESONANT(1j * grid))
    frd = control.frd(data, grid, name="P")
    P = cj.from_control(frd)
    assert isinstance(P, cj.FRDPlant) and P.name == "P" and P.delay == 0.0
    np.testing.assert_array_equal(np.asarray(P.omega), frd.omega)
    np.testing.assert_array_equal(np.asarray(P.complex), frd.frdata.reshape(-1))
    # python-control evaluates its FRD at its own points: the same values
    np.testing.assert_array_equal(np.asarray(P(1j * grid[::50])), frd.eval(grid[::50]).reshape(-1))
    for back in (cj.to_control(P), cj.to_frd(P), P.to_control()):
        assert isinstance(back, control.FrequencyResponseData) and back.name == "P"
        np.testing.assert_array_equal(back.omega, frd.omega)
        np.testing.assert_array_equal(back.frdata, frd.frdata)
    # make_loop takes python-control's FRD directly: the same analysis as with the FRDPlant
    loop = cj.make_loop(frd, pre=pid.pre, post=pid.post, kp=pid.kp)
    assert isinstance(loop.plant, cj.FRDPlant)
    np.testing.assert_array_equal(np.asarray(loop.hosidf(W[:3])), np.asarray(pid.replace(plant=P).hosidf(W[:3])))
    # margins of an open-loop FRD against python-control's own (its smooth spline, ours Hermite: both
    # within ~1e-6 of the exact margins at 200 points per decade)
    L = control.frd(np.asarray(pid.hosidf(grid)), grid, name="L")
    ours, theirs = cj.stability_margins(L), control.stability_margins(L)
    exact = cj.stability_margins(pid)
    np.testing.assert_allclose(np.array(ours[:3]), np.array(theirs[:3], float), rtol=1e-5)
    np.testing.assert_allclose(np.array(ours[:3]), np.array(exact[:3]), rtol=2e-6)
    np.testing.assert_allclose(np.array(ours[3:5]), np.array(exact[3:5]), rtol=2e-6)


def test_from_control_with_a_delay():
    tau = 2.5e-3
    g = control.tf([2.0], [1.0, 2.0])
    gd = cj.from_control(g, delay=tau)
    assert isinstance(gd, cj.LTI) and float(gd.delay) == tau
    np.testing.assert_allclose(np.asarray(gd(1j * W)), g(1j * W) * np.exp(-1j * W * tau), rtol=1e-13)
    assert float(cj.from_control(g).delay) == 0.0
    # an FRD with a delay: its data are the delay-free part, the delay stays exact between the points
    grid = np.logspace(0, 5, 101)  # 20 per decade: the delay's phase turns by up to 29 rad between points
    P = cj.from_control(control.frd(np.asarray(mass_plant()(1j * grid)), grid), delay=tau)
    assert P.delay == tau
    np.testing.assert_array_equal(np.asarray(P.complex), np.asarray(mass_plant()(1j * grid)) * np.exp(-1j * grid * tau))
    w = np.sqrt(grid[:-1] * grid[1:])
    np.testing.assert_allclose(np.asarray(P(1j * w)), np.exp(-1j * w * tau) / (1j * w) ** 2, rtol=1e-12)
    # the same margins as the delayed state-space plant
    ss = paper_example("pid", 100.0).replace(plant=cj.tf([1.0], [1.0, 0.0, 0.0], delay=1e-4))
    frd = ss.replace(plant=cj.FRDPlant(grid, np.asarray(mass_plant()(1j * grid)), delay=1e-4))
    a, b = cj.phase_margin(ss), cj.phase_margin(frd)
    assert abs(a.pm_deg - b.pm_deg) <= 1e-8 and abs(a.omega_c / b.omega_c - 1) <= 1e-10
    # to python-control: the delay is in the data
    np.testing.assert_array_equal(cj.to_control(P).frdata.reshape(-1), np.asarray(P.complex))
    for bad in (-1e-3, np.nan, np.inf):
        with pytest.raises(ValueError, match="delay"):
            cj.from_control(g, delay=bad)
        with pytest.raises(ValueError, match="delay"):
            cj.FRDPlant(grid, np.ones(grid.size), delay=bad)
    with pytest.raises(ValueError, match="delay"):
        cj.from_control(g, delay=[1e-3, 2e-3])


# ----------------------------------------------------------------------------- refusals and errors
def test_the_simulator_and_the_state_space_tools_refuse_an_frd_plant(pairs):
    frd = pairs["cloc"][1]
    lin = pairs["pid"][1]
    calls = {
        "simulate": lambda: cj.simulate(frd, cj.step(), 0.01, 1e-5),
        "simulate_arrays": lambda: cj.simulate_arrays(frd, cj.step(), 100, 1e-5),
        "simulate_batch": lambda: cj.simulate_batch([frd, frd], cj.step(), 100, 1e-5),
        "sensitivity_sweep": lambda: cj.sensitivity_sweep(lin, [10.0, 20.0]),
        "tracking_error": lambda: cj.tracking_error(frd, 1.0),
        "closed_loop": lambda: cj.closed_loop(frd),
        "to_control": lambda: cj.to_control(lin),
        "to_control(closed)": lambda: cj.to_control(lin, which="closed"),
        "hbeta_test": lambda: cj.hbeta_test(frd),
        "StepTerm": lambda: cj.loop_objective_function(frd, cj.LoopObjective((cj.StepTerm(0.01, n_steps=64),)),
                                                       {"kp": float(frd.kp)}),
        # refused when the objective is built (before any value is computed)
        "StabilityTerm": lambda: cj.loop_objective_function(frd, cj.LoopObjective((cj.StabilityTerm(),)),
                                                            {"kp": float(frd.kp)}),
    }
    for what, call in calls.items():
        with pytest.raises(TypeError, match="state-space or transfer-function plant.*plant is frequency-response"):
            call()
            pytest.fail(f"{what} did not refuse the FRD plant")
    # the controller alone converts
    want = cj.to_control(pairs["pid"][0], which="controller")
    got = cj.to_control(lin, which="controller")
    np.testing.assert_allclose(got(1j * W), want(1j * W), rtol=1e-13)


def test_frequencies_outside_the_data_raise_naming_frequency_range_and_harmonic(pairs):
    frd = pairs["cloc"][1]
    hi = frd.plant.omega_range[1]
    with pytest.raises(ValueError, match=r"open_loop_hosidf.*2e\+06 rad/s.*range \[0.1, 1e\+06\]"):
        cj.open_loop_hosidf(frd, 2e6)
    with pytest.raises(ValueError, match=r"open_loop_hosidf.*harmonic 3: 3 x 500000.*omega <= 333333"):
        cj.open_loop_hosidf(frd, 5e5, 3)
    with pytest.raises(ValueError, match=r"0.05 rad/s.*\[0.1, 1e\+06\]"):
        cj.open_loop_hosidf(frd, 0.05)
    with pytest.raises(ValueError, match=r"closed_loop_hosidf.*harmonic 15:.*omega <= 66666.7"):
        cj.closed_loop_hosidf(frd, 1e5)
    with pytest.raises(ValueError, match=r"pseudo_sensitivity.*harmonic 13"):  # the highest odd n <= n_max
        cj.pseudo_sensitivity(frd, 1e5, n_max=14)
    with pytest.raises(ValueError, match=r"sigma_2.*harmonic|closed_loop_hosidf.*harmonic"):
        cj.sigma_2(frd, 1e5)
    with pytest.raises(ValueError, match=r"phase_margin.*rad/s, outside its data's range \[0.1, 1e\+06\]"):
        cj.phase_margin(frd, np.logspace(0, 7, 50))
    with pytest.raises(ValueError, match=r"stability_margins.*0.01 rad/s"):
        cj.stability_margins(frd, np.logspace(-2, 3, 50))
    with pytest.raises(ValueError, match=r"hbeta_curves.*2e\+06"):
        cj.hbeta_curves(frd, [1.0, 2e6])
    # at the harmonic limit itself it works (a linear loop needs only n = 1)
    cj.closed_loop_hosidf(frd, hi / 15)
    cj.closed_loop_hosidf(pairs["pid"][1], hi)
    P = frd.plant
    with pytest.raises(ValueError, match="imaginary axis"):
        P(1.0 + 1j)
    with pytest.raises(ValueError, match="frequency_response.*range"):
        P.frequency_response([1.0, 3e6])
    # under a trace there is no error to raise: NaN, never a made-up value
    assert np.isnan(complex(jax.jit(frd_values)(P, 3e6)))
    assert np.isnan(complex(jax.jit(frd_values)(P, 0.0)))


def test_bad_frd_inputs_raise_naming_the_parameter():
    w = np.logspace(0, 2, 5)
    r = 1 / (1j * w)
    cases = [
        (ValueError, "omega.*1-D", lambda: cj.FRDPlant(w.reshape(5, 1), r.reshape(5, 1))),
        (ValueError, "omega.*at least 2", lambda: cj.FRDPlant(w[:1], r[:1])),
        (ValueError, "response.*shape", lambda: cj.FRDPlant(w, r[:4])),
        (ValueError, "omega must be > 0", lambda: cj.FRDPlant(-w, r)),
        (ValueError, "omega.*finite", lambda: cj.FRDPlant(np.r_[w[:4], np.nan], r)),
        (ValueError, "response.*finite", lambda: cj.FRDPlant(w, np.r_[r[:4], np.inf])),
        (ValueError, "response must be non-zero.*omega = 100", lambda: cj.FRDPlant(w, np.r_[r[:4], 0.0])),
        (ValueError, "omega must not repeat", lambda: cj.FRDPlant(np.r_[w[:4], w[3] * (1 + 1e-13)], r)),
        (TypeError, "omega must be real", lambda: cj.FRDPlant(w * 1j, r)),
        (TypeError, "response must be a number", lambda: cj.FRDPlant(w, ["a"] * 5)),
        (TypeError, "name must be a string", lambda: cj.FRDPlant(w, r, name=3)),
        (TypeError, "concrete", lambda: jax.jit(lambda x: cj.FRDPlant(w, x))(jnp.asarray(r))),
        (ValueError, "only SISO", lambda: cj.from_control(control.frd(np.ones((2, 1, 5)), w))),
        (TypeError, "plant", lambda: cj.make_loop("not a plant")),
    ]
    for exc, pattern, call in cases:
        with pytest.raises(exc, match=pattern):
            call()
    # unsorted data are sorted (as python-control does)
    P = cj.FRDPlant(w[::-1], r[::-1])
    np.testing.assert_array_equal(np.asarray(P.omega), w)
    np.testing.assert_array_equal(np.asarray(P.complex), r)
    # a grid too coarse for the phase warns (values on it stay exact)
    wr = np.logspace(2, 4, 9)
    with pytest.warns(RuntimeWarning, match="too coarse"):
        cj.FRDPlant(wr, np.asarray(RESONANT(1j * wr)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cj.FRDPlant(GRID, np.asarray(RESONANT(1j * GRID)))


def test_on_the_grid_the_derivative_is_the_interpolants():
    # the value is the stored one, the derivative in omega that of the (C1) interpolant, so crossover
    # refinements (Newton, implicit gradients) see the data's slope at a node too
    P = _frd(RESONANT, np.logspace(0, 5, 1001))
    node = float(np.asarray(P.omega)[600])  # 1000 rad/s, between the anti-resonance and the resonance
    f = jax.jit(jax.value_and_grad(lambda w: jnp.log(jnp.abs(frd_values(P, w)))))
    _, slope = f(node)
    assert complex(np.asarray(P.complex)[600]) == complex(P(1j * node))
    d = 1e-7 * node
    fd = (float(f(node + d)[0]) - float(f(node - d)[0])) / (2 * d)  # off the grid on both sides
    assert abs(float(slope) / fd - 1) <= 1e-6
    # and it is the plant's slope up to the slope error h^2 |y'''| / 6 of the module docstring
    h = np.log(10) / 200
    xs = np.log(node) + np.linspace(-h, h, 401)
    y = np.log(np.abs(np.asarray(RESONANT(1j * np.exp(xs)))))
    dx = xs[1] - xs[0]
    d1 = np.gradient(y, dx)
    d3 = np.gradient(np.gradient(d1, dx), dx)
    err = abs(float(slope) * node - d1[200])  # d/dlog omega
    bound = h**2 * np.max(np.abs(d3[10:-10])) / 6
    assert 0.2 * bound < err <= bound  # measured 0.49 of it: the interpolant's slope, not the exact one
