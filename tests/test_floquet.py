"""The attracting-orbit check (``cloc_jax._floquet``) against the simulator, which it does not use.

The check builds the periodic orbit through given reset instants from the loop's matrices alone
(period map, fixed point) and its Floquet multipliers from saltation matrices. Here the
simulator (validated against event-exact references elsewhere) is the independent judge:

- the orbit's reset signal at the simulated reset instants is ~0, and its rate just before each
  reset is the slope of the simulated reset signal there (the paper's CLOC at a few Hz, where the
  dot product ``c . f`` of the rate has terms of 1e13: at 1.73 Hz it gave 4.6e-3 for 7.6e-4, or
  exactly 0, read as a graze; and at 50 Hz);
- the largest multiplier is the per-period decay of a small perturbation of the simulated steady
  state;
- a sweep's multipliers (all exponentials as one stack, each matrix its own squarings) are those of
  each frequency alone, and the stack's exponentials are scipy's within the rounding of their
  squarings.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from jit_call import jit_call

import cloc_jax as cj
from cloc_jax._closed_loop import closed_loop
from cloc_jax._floquet import loop_matrices, orbit_multiplier, orbit_resets

jax.config.update("jax_enable_x64", True)

# one program for every run here (two members, SPP x PERIODS steps): the loop, reference, dt and
# x0 traced, so the paper's CLOC at every bandwidth and frequency shares it (an eager call runs its
# setup as hundreds of small kernels each time)
SPP = 4096  # steps per period
PERIODS = 12
_batch = jax.jit(cj.simulate_batch, static_argnames=("n_steps", "return_states", "block", "delay"))


def _steady(loop, f, x0=None, periods=PERIODS, spp=SPP):
    """Two simulated members (from rest, or from the rows of ``x0``) over ``periods`` periods."""
    dt = 1.0 / (f * spp)
    n_loop = closed_loop(loop).n_states
    x0 = np.zeros((2, n_loop)) if x0 is None else x0
    out = _batch(loop, cj.sine(f), n_steps=periods * spp, dt=dt, x0=x0, return_states=True, block=1, delay=0.0)
    return out, dt, n_loop


@pytest.mark.parametrize("bw, f", [(100.0, 1.7301957388458942), (200.0, 2.154434690031884), (100.0, 51.79474679231211)])
def test_orbit_rate_at_resets_is_the_simulated_slope(bw, f):
    loop = cj.paper_example("cloc", bw)
    out, dt, _ = _steady(loop, f)
    k = np.nonzero(np.asarray(out.reset[0]))[0]
    frac = np.asarray(out.reset_frac[0])[k]
    t_reset = (k + frac) * dt  # the reset lies in step k: between t_k and t_{k+1}
    t0 = (PERIODS - 1) / f
    last = (t_reset >= t0) & (t_reset < t0 + 1.0 / f)
    assert np.sum(last) >= 2
    rl, rate = orbit_resets(loop_matrices(loop), 2 * np.pi * f, 1.0, t_reset[last] - t0)
    s = np.asarray(out.reset_signal[0])
    tt = np.asarray(out.t[0])
    scale = np.max(np.abs(s[int(t0 / dt):]))
    assert np.max(np.abs(rl)) <= 1e-4 * scale, (rl, scale)  # the orbit crosses where the simulation does
    checked = 0
    for j in np.nonzero(last)[0]:
        kk, tau, r = k[j], t_reset[j], rate[j - np.nonzero(last)[0][0]]
        if j > 0 and k[j - 1] >= kk - 3:
            continue  # a re-crossing right after a reset (1.73 Hz): its three samples straddle that reset
        # slope just before the reset: the quadratic through the three exact samples before it
        c = np.polyfit(tt[kk - 2:kk + 1] - tau, s[kk - 2:kk + 1], 2)
        assert abs(r - c[1]) <= 0.01 * abs(c[1]), (tau, r, c[1])
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("bw, f", [(100.0, 80.30857221391511), (200.0, 193.06977288832496)])
def test_largest_multiplier_is_the_decay_of_a_perturbation(bw, f):
    loop = cj.paper_example("cloc", bw)
    out, dt, n_loop = _steady(loop, f)
    half = PERIODS // 2
    k = np.nonzero(np.asarray(out.reset[0]))[0]
    t_reset = (k + np.asarray(out.reset_frac[0])[k]) * dt
    t0 = (half - 1) / f
    last = (t_reset >= t0) & (t_reset < t0 + 1.0 / f)
    mu = orbit_multiplier(loop_matrices(loop), 2 * np.pi * f, 1.0, t_reset[last] - t0)
    assert 0.2 < mu < 0.95
    # the steady state at a period boundary, and the same state perturbed by 1e-4 of each state's size
    x_ss = np.asarray(out.states[0, half * SPP, :n_loop])
    size = np.abs(x_ss) + 1e-12 * np.max(np.abs(x_ss))
    v = np.random.RandomState(0).randn(n_loop) * size
    pert, _, _ = _steady(loop, f, np.stack([x_ss, x_ss + 1e-4 * v]))
    X = np.asarray(pert.states[:, ::SPP, :n_loop])  # (2, PERIODS + 1, n) at the period boundaries
    d = np.linalg.norm((X[1] - X[0]) / size, axis=1)  # each state in its own size
    # periods 4 to 12: past the faster modes, above the rounding floor (1e-12 of a state's size)
    est = (d[12] / d[4]) ** (1.0 / 8)
    assert math.isfinite(est) and abs(est - mu) <= 0.02 * mu, (est, mu, d)


def test_stacked_exponentials_match_scipy_matrix_by_matrix():
    # the sweep's exponentials are one stack, each matrix with its own number of squarings (0 to ~25
    # here): a mask that squares the wrong members, or scales by the stack's largest norm, shows as
    # a relative error far above rounding in the matrices of small norm
    import scipy.linalg

    from cloc_jax._floquet import _expm

    A = np.asarray(closed_loop(cj.paper_example("cloc", 100.0)).A, np.float64)
    _, (d, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A * d[None, :] / d[:, None]
    hs = np.array([0.0, 1e-9, 3e-7, 1e-5, 2.5e-3, 0.3])  # 1-norms from 0 to ~1e7
    got = _expm(Ab[None] * hs[:, None, None])
    eps = np.finfo(np.float64).eps
    for h, E in zip(hs, got):
        # the stack computes each matrix as it alone would (same scaling, same products)
        np.testing.assert_array_equal(E, _expm(Ab * h))
        # and agrees with scipy's (Al-Mohy and Higham 2009) within the rounding that s squarings
        # amplify, ~2^s eps ~ ||A h||_1 eps (measured: 2.3e-9 relative at ||A h||_1 = 1e8)
        ref = scipy.linalg.expm(Ab * h)
        tol = 10 * eps * max(1.0, float(np.max(np.sum(np.abs(Ab * h), axis=0))))
        assert np.max(np.abs(E - ref)) <= tol * max(1.0, np.max(np.abs(ref))), h


def test_a_sweeps_multipliers_are_those_of_each_frequency_alone():
    # orbit_multipliers (one stack of exponentials for all frequencies) against one call each
    from cloc_jax._floquet import orbit_multipliers

    loop = cj.paper_example("cloc", 100.0)
    mats = loop_matrices(loop)
    fs = np.array([1.7301957388458942, 20.0, 51.79474679231211, 300.0])
    out = jit_call(cj.simulate_batch, loop, [cj.sine(float(f)) for f in fs], 12 * 512, 1.0 / (512 * fs), block=1)
    taus = []
    for i, f in enumerate(fs):
        k = np.nonzero(np.asarray(out.reset[i])[-512:])[0]
        taus.append((k + np.asarray(out.reset_frac[i])[-512:][k]) / (512 * f))
    assert all(t.size >= 2 for t in taus)
    batched = orbit_multipliers(mats, 2 * np.pi * fs, 1.0, taus)
    alone = np.array([orbit_multiplier(mats, 2 * np.pi * f, 1.0, t) for f, t in zip(fs, taus)])
    assert np.all(np.isfinite(batched)) and np.all(batched < 1)  # attracting orbits: a meaningful comparison
    np.testing.assert_allclose(batched, alone, rtol=1e-12)
