"""Gradients of the simulated tuning terms one can descend on, and the annealed run (issue 11).

- For every reset-timing strategy (``Interpolated``, ``OnGrid``, ``Smoothed`` at temperatures
  0.01, 0.1, 1) reverse and forward mode of the simulated objective agree to 1e-8, and at
  temperature 1 (a smooth surrogate) both agree with central differences of the same surrogate
  to 1 %.
- An annealed run (``Anneal``: Smoothed resets cooled towards the hard reset) ends on numbers
  that the hard-reset simulator at a quarter of the step reproduces to 1 %: the step overshoot
  (``cloc_jax.simulate`` + ``step_metrics``) and ``||e||/||r||`` of the measured period
  (``sensitivity_sweep`` from the same base-linear start), both computed apart from the loss.
- The run compiles its value-and-gradient in the first chunk and nothing after it.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compile_counter import backend_compiles
from jit_call import jit_call
from mode_programs import mode_programs

import cloc_jax as cj
from cloc_jax._references import Reference
from cloc_jax._tune_objective import _bls_start

PLANT = cj.tf([4.0e4], [1.0, 40.0, 0.0])  # a damped mass, crossover near 30 Hz
LOOP = cj.make_loop(PLANT, pre=cj.first_order(50.0, 2000.0), reset=cj.fore(2 * np.pi * 20.0, 0.0), kp=1.0)
T_END, N_STEP = 0.15, 384  # = N_PER * SPP: the step and tracking runs share one batched simulation
F_TRACK, SPP, N_PER = 5.0, 128, 3
PARAMS = {"kp": 1.0, "gamma": 0.2}
# the annealed run: a loop whose step overshoots (8 %, DF phase margin 29 deg), so that the overshoot is compared
LOOP_OS = cj.make_loop(PLANT, pre=cj.first_order(20.0, 500.0), reset=cj.fore(2 * np.pi * 20.0, 0.2), kp=0.3)
PARAMS_OS = {"kp": 0.3, "gamma": 0.2}


def _objective(method, anneal=None):
    terms = (cj.StepTerm(T_END, n_steps=N_STEP, method=method),
             cj.TrackingTerm((F_TRACK,), steps_per_period=SPP, n_periods=N_PER, method=method))
    return cj.LoopObjective(terms, anneal=anneal)


def _total(fn, u, temperature=None):
    return fn.objective.total(fn.values(u, temperature))


@pytest.mark.parametrize("method", ["interp", "grid"])
def test_reverse_equals_forward_mode_for_hard_strategies(method):
    fn = cj.loop_objective_function(LOOP, _objective(method), PARAMS)
    u = jnp.asarray(fn.u0)
    g_rev = jax.jit(jax.grad(lambda u: _total(fn, u)))(u)
    g_fwd = jax.jit(jax.jacfwd(lambda u: _total(fn, u)))(u)
    assert np.all(np.isfinite(g_rev)) and np.abs(g_rev).max() > 0
    np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-8, atol=1e-12 * np.abs(g_rev).max())


@functools.cache
def _smoothed():
    """The smoothed objective's value, gradient (reverse) and Jacobian (forward), temperature an input
    (:func:`mode_programs`: one compile each for every temperature)."""
    fn = cj.loop_objective_function(LOOP, _objective(cj.Smoothed(1.0)), PARAMS)
    return (fn, *mode_programs(fn))


@pytest.mark.parametrize("T", [0.01, 0.1, 1.0])
def test_smoothed_reverse_equals_forward_mode(T):
    fn, _, rev, fwd = _smoothed()
    u = jnp.asarray(fn.u0)
    g_rev, g_fwd = rev(u, T), fwd(u, T)
    assert np.all(np.isfinite(g_rev)) and np.abs(g_rev).max() > 0
    np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-8, atol=1e-12 * np.abs(g_rev).max())


def test_smoothed_gradient_matches_central_differences_where_smooth():
    fn, loss, rev, fwd = _smoothed()
    u = jnp.asarray(fn.u0)
    h = 1e-5
    fd = np.array([(loss(u.at[i].add(h), 1.0) - loss(u.at[i].add(-h), 1.0)) / (2 * h) for i in range(u.size)])
    np.testing.assert_allclose(rev(u, 1.0), fd, rtol=1e-2)
    np.testing.assert_allclose(fwd(u, 1.0), fd, rtol=1e-2)


def test_annealed_run_ends_on_numbers_the_hard_simulator_reproduces_and_compiles_once():
    anneal = cj.Anneal(1.0, 1e-3, 0.5)
    obj = _objective(cj.Smoothed(1.0), anneal)
    late = []

    def callback(step, total, best):
        if step >= 2:  # after the first chunk: the value-and-gradient program exists
            late.append(step)

    with backend_compiles() as names:
        marks = []

        def cb(step, total, best):
            marks.append(len(names))
            callback(step, total, best)

        res = cj.tune_loop(LOOP_OS, obj, PARAMS_OS, steps=6, chunk=2, learning_rate=0.05, callback=cb)
    assert late and marks[-1] == marks[0], names[marks[0]:]  # nothing compiled after the first chunk
    # ... nor for the result: its terms at the best and start points come from the same compiled chunk
    assert len(names) == marks[0], names[marks[0]:]  # XXX
    assert res.loss < res.start_loss
    # the loss's own numbers at the end: the final (coldest) temperature
    fn = cj.loop_objective_function(LOOP_OS, obj, {k: res.params[k] for k in PARAMS_OS}, steps=6)
    T_end = anneal.temperature(6, 6)
    assert float(T_end) == pytest.approx(1e-3)
    # under jit: one program (~6 s) instead of ~300 eager kernels (~15 s); the same function of u and T
    vals = jax.jit(fn.values)(jnp.asarray(fn.u0), T_end)
    # the result reports the loss's own terms at its point, at the final temperature
    for k in vals:
        assert res.terms[k] == pytest.approx(float(vals[k]), rel=1e-9, abs=1e-12), k
    assert res.loss == pytest.approx(float(fn.objective.total(vals)), rel=1e-9, abs=1e-12)
    loop = res.loops()
    loop = loop if isinstance(loop, cj.Loop) else next(iter(loop.values()))
    # hard resets, a quarter of the step, apart from the loss: both judge runs in one batch (one compiled
    # program instead of simulate's and simulate_batch's). Member 0 is the step, as the sine generator at
    # omega 0 and phase pi/2 (sin(pi/2) = 1 exactly; measured: y equals cj.simulate(loop, cj.step(), T_END,
    # T_END / N_STEP / 4).y bit for bit, 4 * N_STEP = 4 * SPP * N_PER = 1536 steps both); member 1 is the
    # tracking run from the same start (the base linear loop's sinusoidal steady state)
    x0 = _bls_start(loop, 2 * np.pi * F_TRACK, True)
    step_as_sine = Reference(jnp.asarray(1.0), jnp.asarray(0.0), jnp.asarray(np.pi / 2), None, kind="sine")
    sim = jit_call(cj.simulate_batch, [loop, loop], [step_as_sine, cj.sine(F_TRACK)], 4 * SPP * N_PER,
                   np.array([T_END / N_STEP / 4, 1.0 / (F_TRACK * 4 * SPP)]), x0=np.stack([np.zeros_like(x0), x0]),
                   delay=0.0)
    step_run = jax.tree_util.tree_map(lambda a: np.asarray(a)[0], sim)
    assert float(step_run.t[-1]) == pytest.approx(T_END, rel=1e-12)
    overshoot = cj.step_metrics(step_run, final_value=1.0).overshoot  # the step's amplitude
    assert overshoot > 0.01  # a step response that does overshoot: a meaningful comparison
    assert float(vals["step"]) == pytest.approx(overshoot, rel=1e-2)
    # the tracking run, its last period measured here
    e, r = np.asarray(sim.e)[1, 1:][-4 * SPP:], np.asarray(sim.r)[1, 1:][-4 * SPP:]
    assert math.exp(float(vals["tracking"])) == pytest.approx(math.sqrt(np.sum(e * e) / np.sum(r * r)), rel=1e-2)


def test_a_second_equal_run_reuses_the_compiled_chunk():
    # equal objective functions built anew share the compiled optimizer chunk (after the test above,
    # or after a first run here when run alone)
    def run():
        obj = _objective(cj.Smoothed(1.0), cj.Anneal(1.0, 1e-3, 0.5))
        return cj.tune_loop(LOOP_OS, obj, PARAMS_OS, steps=6, chunk=2, learning_rate=0.05)

    first = run()
    with backend_compiles() as names:
        second = run()
    assert not [n for n in names if "chunk" in n or "run" in n], names
    assert second.params == first.params and second.history == first.history


def test_time_domain_terms_refuse_a_plant_with_an_input_delay():
    # the batched runs and the base-linear poles model no delay: refused, not silently wrong
    delayed = cj.make_loop(cj.tf([4.0e4], [1.0, 40.0, 0.0], delay=1e-4), pre=cj.first_order(20.0, 500.0),
                           reset=cj.fore(2 * np.pi * 20.0, 0.2), kp=0.3)
    for term in (cj.StepTerm(T_END, n_steps=N_STEP), cj.StabilityTerm()):
        with pytest.raises(ValueError, match="input delay"):
            cj.loop_objective_function(delayed, cj.LoopObjective((term,)), PARAMS_OS)
