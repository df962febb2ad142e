"""The zoomed chatter term (``ResetWindowTerm``): its window is the tracking run's own trajectory
seen at a finer step (checked against an independent fine-step run of the whole tracking
horizon), its value is the count and lobe depth of that window, its gradient agrees between
modes and with central differences, and its options are checked."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jit_call import jit_call
from mode_programs import mode_programs

import cloc_jax as cj
from cloc_jax._reset_timing import as_regularization
from cloc_jax._tune_objective import _bls_start, run_requests
from cloc_jax._tune_sim_terms import excess_lobes

PLANT = cj.tf([4.0e4], [1.0, 40.0, 0.0])  # a damped mass, crossover near 30 Hz
LOOP = cj.make_loop(PLANT, pre=cj.first_order(50.0, 2000.0), reset=cj.fore(2 * np.pi * 20.0, 0.0), kp=1.0)
F, N_PER, WIN_STEPS = 5.0, 3, 256
# (steps per period of the tracking run, window step = its step / refine)
# both windows 12.5 ms: every reset of a half period (the last 8.6 ms after the first) falls in them
COARSE = (128, 32)  # the tracking run misses a crossing pair in each half period (step 14 holds three resets)
FINE = (2048, 2)  # the tracking run resolves every crossing


def _term(spp, refine, method="interp", **kw):
    return cj.ResetWindowTerm((F,), steps_per_period=spp, n_periods=N_PER, method=method,
                              window=WIN_STEPS / refine / (F * spp), n_steps=WIN_STEPS, **kw)


@functools.cache
def _runs(spp, refine):
    """(tracking run, its window, a run of the whole horizon at the window's step), numpy, one start."""
    loops = {"loop": LOOP}
    obj = cj.LoopObjective((_term(spp, refine),)).prepared(loops)
    reqs, _ = obj._plan(loops)
    assert [bool(r.zoom) for r in reqs] == [False, True]
    lb = {"loop": jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], LOOP)}
    sims = jit_call(run_requests, lb, reqs, obj.n_bits, None, as_regularization(None))
    parent, window = ({k: np.asarray(v[0]) for k, v in s.items()} for s in sims)
    # independent: the same tracking run from the same warm start, every step `refine` times finer
    n = N_PER * spp * refine
    fine = jit_call(cj.simulate_batch, LOOP, cj.sine(F), n, 1.0 / (F * spp * refine),
                    x0=_bls_start(LOOP, 2 * np.pi * F, True), block=1)
    fine = {k: np.asarray(getattr(fine, k)[0]) for k in ("e", "reset_signal", "reset")}
    return parent, window, fine


def _window_slice(parent, spp, refine):
    last = parent["reset"][-spp:]
    assert last.any()
    k_first = (N_PER - 1) * spp + int(np.argmax(last))
    i0 = (k_first - 1) * refine  # one tracking step before the first reset of the last period
    return k_first, i0


def test_the_window_is_the_tracking_run_seen_at_a_finer_step():
    spp, refine = FINE
    parent, window, fine = _runs(spp, refine)
    k_first, i0 = _window_slice(parent, spp, refine)
    sl = slice(i0, i0 + WIN_STEPS + 1)
    np.testing.assert_allclose(window["e"], fine["e"][sl], rtol=0, atol=1e-10 * np.abs(fine["e"][sl]).max())
    np.testing.assert_allclose(window["rl"], fine["reset_signal"][sl], rtol=0,
                               atol=1e-10 * np.abs(fine["reset_signal"][sl]).max())
    got = np.nonzero(window["reset"])[0]
    np.testing.assert_array_equal(got, np.nonzero(fine["reset"][i0:i0 + WIN_STEPS])[0])
    # the tracking run's first reset of its last period is the window's first one
    assert got.size >= 2 and k_first * refine <= i0 + got[0] < (k_first + 1) * refine


def test_the_window_sees_the_resets_the_tracking_runs_steps_hide():
    spp, refine = COARSE
    parent, window, fine = _runs(spp, refine)
    k_first, i0 = _window_slice(parent, spp, refine)
    got = np.nonzero(window["reset"])[0]
    want = np.nonzero(fine["reset"][i0:i0 + WIN_STEPS])[0]
    np.testing.assert_array_equal(got, want)
    # the tracking run acts on fewer crossings over the same stretch (a pair hides in one of its steps)
    seen = int(parent["reset"][k_first - 1:k_first - 1 + WIN_STEPS // refine].sum())
    assert seen < got.size
    # the window starts from the tracking run's state, whose missed pairs of the earlier half periods left
    # it off the fine run by ~1e-8 of an error of 2e-2: the window carries that, nothing of its own
    sl = slice(i0, i0 + WIN_STEPS + 1)
    off0 = abs(parent["e"][k_first - 1] - fine["e"][i0])
    assert off0 > 1e-9 * np.abs(fine["e"][sl]).max()
    np.testing.assert_allclose(window["e"], fine["e"][sl], rtol=0, atol=5 * off0)


def test_term_value_is_the_count_above_the_allowance_plus_the_lobe_depth():
    spp, refine = FINE
    parent, window, fine = _runs(spp, refine)
    _, i0 = _window_slice(parent, spp, refine)
    rl = fine["reset_signal"][i0 + 1:i0 + WIN_STEPS + 1]
    reset = fine["reset"][i0:i0 + WIN_STEPS]
    n = int(reset.sum())
    cases = ((0.0, 1.0), (1.0, 2.0), (float(n), 1.0), (n + 1.0, 3.0))
    terms = tuple(_term(spp, refine, max_resets=m, depth=d, name=f"w{i}") for i, (m, d) in enumerate(cases))
    obj = cj.LoopObjective(terms).prepared({"loop": LOOP})  # one program: the terms share their two runs
    vals = jit_call(obj.values, {}, {"loop": LOOP})
    for i, (max_resets, depth) in enumerate(cases):
        got = float(vals[f"w{i}"])
        # independent of the window run: the fine run's stretch, lobes by excess_lobes (checked against a
        # numpy walk in test_chatter_depth)
        want = max(n - max_resets, 0.0) + depth * float(excess_lobes(jnp.asarray(rl), jnp.asarray(reset), max_resets))
        assert got == pytest.approx(want, rel=1e-8, abs=1e-12), (max_resets, depth)
        assert (want > max(n - max_resets, 0.0)) == (max_resets < n)  # the lobe depth counts below the allowance only
    assert n >= 2


@functools.cache
def _smoothed():
    """Value, reverse and forward gradient of the window term: smoothed tracking runs (temperature an
    input), hard-reset windows, as in the paper objective."""
    spp, refine = COARSE
    term = _term(spp, refine, method=cj.Smoothed(1.0), max_resets=0.0, depth=1.0, window_method="interp")
    fn = cj.loop_objective_function(LOOP, cj.LoopObjective((term,)), {"kp": 1.0, "gamma": 0.2})
    return (fn, *mode_programs(fn))


@pytest.mark.parametrize("T", [0.01, 1.0])
def test_window_gradient_reverse_equals_forward_mode(T):
    fn, _, rev, fwd = _smoothed()
    u = jnp.asarray(fn.u0)
    g_rev, g_fwd = rev(u, T), fwd(u, T)
    assert np.all(np.isfinite(g_rev)) and np.abs(g_rev).max() > 0
    np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-8, atol=1e-12 * np.abs(g_rev).max())


def test_window_gradient_matches_central_differences_where_smooth():
    fn, loss, rev, _ = _smoothed()
    u = jnp.asarray(fn.u0)
    h = 1e-5
    fd = np.array([(loss(u.at[i].add(h), 1.0) - loss(u.at[i].add(-h), 1.0)) / (2 * h) for i in range(u.size)])
    np.testing.assert_allclose(rev(u, 1.0), fd, rtol=1e-2)


@pytest.mark.parametrize("kw, match", [
    (dict(window=0.0), "window"), (dict(window=-1e-3), "window"), (dict(n_steps=4), "n_steps"),
    (dict(max_resets=-1.0), "max_resets"), (dict(depth=float("nan")), "depth"),
    (dict(steps_per_period=4), "steps_per_period"), (dict(window_method="bogus"), "bogus")])
def test_bad_options_name_themselves(kw, match):
    term = cj.ResetWindowTerm((F,), **kw)
    with pytest.raises(ValueError, match=match):
        cj.LoopObjective((term,)).prepared({"loop": LOOP})


def test_a_window_needs_its_parent_among_the_requests():
    spp, refine = FINE
    reqs = _term(spp, refine).requests({"loop": LOOP})
    lb = {"loop": jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], LOOP)}
    with pytest.raises(ValueError, match="parent"):
        run_requests(lb, reqs[1:], 16, None, as_regularization(None))


def test_settle_passes_keep_a_start_on_the_orbit_and_move_one_off_it_towards_the_fine_run():
    """The half-period map (window, exact linear flow to the next half period, sign flip): a tracking run
    that resolves every crossing is on the orbit already, and the map leaves its window alone; a coarse
    run's start (off the orbit by its hidden pairs) is carried towards the fine run's. The windows hold
    every reset of the half period (the map assumes none outside)."""
    lb = {"loop": jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], LOOP)}
    for (spp, refine), moved in ((FINE, False), (COARSE, True)):
        parent, window, fine = _runs(spp, refine)
        reqs = _term(spp, refine, settle=1).requests({"loop": LOOP})
        obj = cj.LoopObjective((_term(spp, refine),)).prepared({"loop": LOOP})
        settled = np.asarray(jit_call(run_requests, lb, reqs, obj.n_bits, None, as_regularization(None))[1]["e"][0])
        _, i0 = _window_slice(parent, spp, refine)
        want = fine["e"][i0:i0 + WIN_STEPS + 1]
        scale = np.abs(want).max()
        before, after = np.abs(window["e"] - want).max(), np.abs(settled - want).max()
        if moved:
            # from 6e-7 of the error to the fine run's own distance from the orbit (~1.5e-7: it too started
            # 2 periods before on the base linear steady state; the on-orbit case below measures it)
            assert after < 0.5 * before and after < 2.5e-7 * scale, (before / scale, after / scale)
        else:
            # on the orbit to its residual transient (the run started 2 periods before on the base linear
            # loop's steady state): a wrong flow, sign or phase would be off by the error itself
            assert after < 1e-6 * scale and np.abs(settled - window["e"]).max() < 1e-6 * scale
