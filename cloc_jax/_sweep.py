"""Simulated sensitivity ``||e||_2/||r||_2`` against frequency, and the steady-state error of sine tracking.

The paper estimates the closed-loop sensitivity of the reset loop by simulating the tracking
of ``r = sin(2 pi f t)`` at a series of frequencies (its Fig. "sensitivity"), and shows the
tracking error for ``r = sin(2 pi t)`` (Fig. "sin"). Here:

- every frequency gets ``dt = 1/(f steps_per_period)``, so all of them have the same number of
  steps and run as one batch of :func:`cloc_jax.simulate_batch` (a step pays for the crossing
  search only in the frequencies that reset in it);
- the horizon is ``n_periods`` periods: enough periods for the slowest frequency-independent
  transient at the highest frequency (``t_settle`` seconds, default from the slowest pole of
  the base linear loop) plus ``n_measure`` measured periods;
- each run starts (``warm_start=True``) on the base linear loop's sinusoidal steady state
  ``x(0) = Im((j w I - A)^-1 B)``, which shortens the transient of the reset loop;
- ``ratio = ||e||_2/||r||_2`` over the last ``n_measure`` periods (periodic rectangle rule), and
  ``convergence = max(| ||e||_last - ||e||_previous |, | ||e||_last - ||e||_mid |) / ||e||_last``
  with the norms over one period: the last, the one before, and the one in the middle of the
  run (a slow drift leaves consecutive periods alike: the paper's CLOC driven at 1.7 kHz has a
  slow motion of the output's mean, up to 0.74 after 0.94 s, while the last two of its first
  800 periods differ by only 5e-4); a warning names the frequencies whose ``convergence`` exceeds ``tol``.

Above about 1.7 kHz the paper's CLOC does not settle on a T-periodic response within seconds
(checked against the event-exact reference over the first 100 periods at 1.7 kHz: 3e-9): no
horizon from the base linear loop's poles fixes that, and those points are flagged.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import closed_loop, sine_steady_state
from ._floquet import loop_matrices, orbit_multipliers, sine_orbit_multiplier
from ._loop import Loop
from ._references import Reference, sine
from ._reset_timing import as_regularization, as_timing
from ._simulate import _check_loop, _default_block, flow_bits, simulate, simulate_batch
from ._validate import as_float_array, check_finite, check_int, check_positive, check_scalar, require_x64

__all__ = ["SweepResult", "TrackingResult", "default_settle_time", "sensitivity_sweep", "tracking_error"]


def _convergence(e_periods):
    """Relative change of the one-period norm of ``e`` (rows: periods, in time order): the larger
    of last vs previous and last vs the middle period (a slow drift leaves consecutive periods
    alike). Pure jnp: used inside the jitted sweep and on numpy arrays."""
    ep = jnp.sqrt(jnp.sum(e_periods * e_periods, axis=1))
    change = jnp.maximum(jnp.abs(ep[-1] - ep[-2]), jnp.abs(ep[-1] - ep[ep.shape[0] // 2]))
    return change / jnp.maximum(ep[-1], 1e-300)


class SweepResult(NamedTuple):
    """Result of :func:`sensitivity_sweep`; unpacks as ``freqs_hz, ratio, ...``.

    Attributes
    ----------
    freqs_hz : ndarray, shape (F,)
        The sweep frequencies, Hz.
    ratio : ndarray, shape (F,)
        ``||e||_2/||r||_2`` over the last ``n_measure`` periods (``ratio_db``: in dB).
    convergence : ndarray, shape (F,)
        Relative change of the one-period norm of ``e``: the larger of last vs previous period
        and last vs the middle period of the run.
    converged : ndarray of bool, shape (F,)
        ``convergence <= tol`` and ``multiplier < 1``: the response settled, on a periodic orbit
        shown to attract.
    resets_per_period : ndarray of int, shape (F,)
        Resets in the last period.
    n_multiple_crossings : ndarray of int, shape (F,)
        Steps in which the reset signal crossed more than once (only one reset applied).
    dt : ndarray, shape (F,)
        Step size of each frequency, s (``1 / (f steps_per_period)``).
    n_periods : int
        Simulated periods per frequency (transient and measured ones).
    multiplier : ndarray, shape (F,)
        Largest ``|Floquet multiplier|`` of the period map on the periodic orbit through the last
        period's reset instants (:mod:`cloc_jax._floquet`): < 1 where that orbit attracts; ``inf``
        where it cannot be shown (grazing reset, singular orbit equation).
    """

    freqs_hz: np.ndarray
    ratio: np.ndarray
    convergence: np.ndarray
    converged: np.ndarray
    resets_per_period: np.ndarray
    n_multiple_crossings: np.ndarray
    dt: np.ndarray
    n_periods: int
    multiplier: np.ndarray

    @property
    def ratio_db(self):
        return 20 * np.log10(self.ratio)

    def plot(self, ax=None, db: bool = True, **kwargs):
        """``||e||/||r||`` against frequency (Hz, log axis); returns the figure."""
        import matplotlib.pyplot as plt

        if ax is None:
            fig, ax = plt.subplots()
        else:
            fig = ax.figure
        ax.semilogx(self.freqs_hz, self.ratio_db if db else self.ratio, **kwargs)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("||e||/||r|| [dB]" if db else "||e||/||r||")
        return fig


# More periods than this per frequency would not fit in memory (a horizon of 1e8 periods is an input
# error, e.g. t_settle in ms given as s).
_MAX_PERIODS = 10**8


def _settle(name, t_settle) -> float:
    """A transient length in s: a finite scalar >= 0."""
    check_scalar(name, t_settle)
    check_finite(name, t_settle)
    ts = float(t_settle)
    if ts < 0:
        raise ValueError(f"{name} must be >= 0 seconds, got {ts}")
    return ts


def _periods(t_settle: float, f_max: float) -> int:
    n = math.ceil(t_settle * f_max)
    if n > _MAX_PERIODS:
        raise ValueError(f"t_settle = {t_settle:g} s is {n} periods at {f_max:g} Hz (more than {_MAX_PERIODS:.0e}); "
                         "give a shorter t_settle or n_periods")
    return n


def _multipliers(matrices, omegas, amplitude, resets, fracs, dts, spp):
    """:func:`cloc_jax._floquet.orbit_multipliers` on the resets of one simulated period of each
    frequency (steps ``resets[i]`` with fractions ``fracs[i]``, starting where the sine starts a
    period); ``matrices`` from :func:`cloc_jax._floquet.loop_matrices`."""
    taus = []
    for reset, frac, dt in zip(resets, fracs, dts):
        k = np.nonzero(np.asarray(reset))[0]
        taus.append(np.mod((k + np.asarray(frac)[k]) * dt, spp * dt))
    return orbit_multipliers(matrices, omegas, amplitude, taus)


def default_settle_time(loop: Loop, tol: float = 1e-6) -> float:
    """``ln(1/tol) / sigma`` with ``sigma`` the slowest decay rate of the base linear loop
    (s); 1 s when the base linear loop is not stable (its rate says nothing then)."""
    A = np.asarray(closed_loop(loop).A)
    if A.size == 0:
        return 0.0
    sigma = float(np.min(-np.linalg.eigvals(A).real))
    if sigma <= 0:
        return 1.0
    return float(math.log(1.0 / tol) / sigma)


def _sweep_core(loop, omegas, dts, amplitude, timing, regularization, *, n_steps, spp, n_measure, n_bits,
                warm_start, block=None):
    """One batch of frequencies (its own dt each) through :func:`cloc_jax.simulate_batch`."""
    F = omegas.shape[0]
    refs = Reference(jnp.full((F,), amplitude), omegas, jnp.zeros((F,)), None, kind="sine")
    x0 = amplitude * jax.vmap(lambda w: sine_steady_state(loop, w))(omegas) if warm_start else None
    loops = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (F,) + jnp.shape(a)), loop)
    out = simulate_batch(loops, refs, n_steps, dts, method=timing, regularization=regularization, n_bits=n_bits,
                         checkpoint=False, delay=0.0, x0=x0, stacked=True, block=block)
    e_all = out.e[:, 1:].reshape(F, -1, spp)  # samples t_k, k = 1..n: whole periods
    e = e_all[:, -n_measure:]
    r = out.r[:, 1:].reshape(F, -1, spp)[:, -n_measure:]
    ratio = jnp.sqrt(jnp.sum(e * e, axis=(1, 2)) / jnp.sum(r * r, axis=(1, 2)))
    conv = jax.vmap(_convergence)(e_all)
    last = out.reset.reshape(F, -1, spp)[:, -1]
    resets = jnp.sum(last, axis=1)
    extra = jnp.sum(out.n_extra, axis=1)
    frac = out.reset_frac.reshape(F, -1, spp)[:, -1]
    return ratio, conv, resets, extra, out.diverged_step, last, frac


_sweep_jit = jax.jit(_sweep_core, static_argnames=("n_steps", "spp", "n_measure", "n_bits", "warm_start", "block"))


def sensitivity_sweep(loop: Loop, freqs_hz, *, steps_per_period: int = 128, amplitude=1.0, n_measure: int = 2,
                      t_settle=None, n_periods: int | None = None, method="interp", temperature=None,
                      regularization=None, warm_start: bool = True, tol: float = 1e-3, n_bits: int | None = None,
                      batch_size: int | None = None, block: int | None = None) -> SweepResult:
    """Simulated ``||e||_2/||r||_2`` for ``r = amplitude sin(2 pi f t)`` at each ``f`` in ``freqs_hz``.

    Parameters
    ----------
    loop : Loop
        The reset (or linear) loop; no plant delay.
    freqs_hz : array_like
        Frequencies (Hz, > 0), 1-D.
    steps_per_period : int
        Steps per period of each frequency (its own dt), >= 8.
    amplitude : float
        Amplitude of the reference sine, > 0 (default 1).
    n_measure : int
        Periods measured at the end (>= 2: the last two also give the convergence measure).
    t_settle : float, optional
        Transient length in seconds, >= 0 (default :func:`default_settle_time`), converted to
        periods of the highest frequency.
    n_periods : int, optional
        Total number of simulated periods per frequency, > ``n_measure``; overrides ``t_settle``.
    method, temperature, regularization : as in :func:`cloc_jax.simulate`.
    warm_start : bool
        Start on the base linear loop's sinusoidal steady state (module docstring).
    tol : float
        Warn when ``convergence`` exceeds it at some frequency (> 0, default 1e-3).
    n_bits : int, optional
        Cap on the binary sub-steps of the exact flow (static; default from the loop and the
        largest dt, :func:`cloc_jax._simulate.flow_bits`).
    batch_size : int or None
        ``None`` (default): all frequencies as one batch of :func:`cloc_jax.simulate_batch` (each
        with its own dt; a step pays for the crossing search only in the frequencies that reset
        in it). An int (>= 1): batches of that many frequencies, run one after the other through
        one compiled program (the last one padded), to bound memory.
    block : int or None
        Steps per block of the simulator's reset-free path (static, >= 1), as in
        :func:`cloc_jax.simulate_batch` (default: 16 for sweeps of at least 100,000 steps in all,
        else 1); 1 runs every step on its own.

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        A setting outside its range, a plant delay.
    ArithmeticError
        The closed loop diverged at some frequency (the message names the frequencies and the
        times at which ``|y|`` or ``|e|`` left the bounds).
    """
    require_x64("sensitivity_sweep")
    _check_loop(loop)
    spp = check_int("steps_per_period", steps_per_period, minimum=8)
    n_measure = check_int("n_measure", n_measure, minimum=2)
    timing = as_timing(method, temperature)
    reg = as_regularization(regularization)
    f = np.atleast_1d(np.asarray(as_float_array("freqs_hz", freqs_hz)))
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"freqs_hz must be a 1-D sequence of at least one frequency (Hz), got shape {f.shape}")
    check_positive("freqs_hz", f, unit="Hz")
    check_scalar("amplitude", amplitude)
    check_positive("amplitude", amplitude)
    check_scalar("tol", tol)
    check_positive("tol", tol)
    if float(loop.plant.delay) != 0.0:
        raise ValueError("sensitivity_sweep does not support plant delays yet; use simulate() per frequency")
    if n_periods is None:
        ts = default_settle_time(loop) if t_settle is None else _settle("t_settle", t_settle)
        n_periods = _periods(ts, float(f.max())) + n_measure
    n_periods = check_int("n_periods", n_periods, minimum=n_measure + 1)
    dts = 1.0 / (f * spp)
    if batch_size is not None:
        batch_size = check_int("batch_size", batch_size, minimum=1)
    if block is not None:
        block = check_int("block", block, minimum=1)
    else:  # as simulate_batch's default, on the whole sweep (its batches share one compiled program)
        block = _default_block(f.size, n_periods * spp)
    if n_bits is None:  # a cap rounded up to a multiple of 8: sweeps of other frequencies share the program
        n_bits = 8 * -(-max(1, flow_bits(loop, sine(float(f.min())), float(dts.max()))) // 8)
    size = f.size if batch_size is None else min(batch_size, f.size)
    n_total = -(-f.size // size) * size
    w_all = np.concatenate([2 * np.pi * f, np.full(n_total - f.size, 2 * np.pi * f[-1])])  # padding repeats
    dt_all = np.concatenate([dts, np.full(n_total - f.size, dts[-1])])
    parts = [_sweep_jit(loop, jnp.asarray(w_all[i:i + size]), jnp.asarray(dt_all[i:i + size]),
                        jnp.asarray(float(amplitude)), timing, reg, n_steps=n_periods * spp, spp=spp,
                        n_measure=n_measure, n_bits=n_bits, warm_start=bool(warm_start), block=block)
             for i in range(0, n_total, size)]
    ratio, conv, resets, extra, div, last, frac = (np.concatenate([np.asarray(p[j]) for p in parts])[:f.size]
                                                   for j in range(7))
    if np.any(div >= 0):
        bad = div >= 0
        when = ", ".join(f"{fi:g} Hz at t = {k * d:.4g} s" for fi, k, d in zip(f[bad], div[bad], dts[bad]))
        raise ArithmeticError(f"the closed loop diverged ({when}: |y| or |e| out of bounds)")
    mats = loop_matrices(loop)
    mult = _multipliers(mats, 2 * np.pi * f, float(amplitude), last, frac, dts, spp)
    attracting = mult < 1.0
    if not np.all(attracting):
        warnings.warn(
            f"sensitivity_sweep: at {np.sum(~attracting)} frequencies (e.g. {f[~attracting][:5]} Hz) the simulated "
            f"periodic response is not shown to attract (largest |Floquet multiplier| {mult[~attracting][:5]} >= 1: "
            "the closed loop is unstable there, or a reset grazes); those points are not converged",
            RuntimeWarning,
            stacklevel=2,
        )
    converged = (conv <= tol) & attracting
    if not np.all(conv <= tol):
        warnings.warn(
            f"sensitivity_sweep: not converged to tol={tol:g} at {np.sum(conv > tol)} frequencies "
            f"(e.g. {f[conv > tol][:5]} Hz, relative change of the period norm {conv[conv > tol][:5]}); "
            "raise n_periods or t_settle",
            RuntimeWarning,
            stacklevel=2,
        )
    return SweepResult(f, ratio, conv, converged, resets.astype(int), extra.astype(int), dts, n_periods, mult)


class TrackingResult(NamedTuple):
    """Steady-state sine tracking (:func:`tracking_error`).

    Attributes
    ----------
    t : ndarray
        Instants of the last period, s from the run's start.
    e : ndarray
        The error ``r - y`` at ``t``.
    e_max : float
        Peak ``|e|`` over the last period.
    e_rms : float
        RMS of ``e`` over the last period.
    ratio : float
        ``||e||_2/||r||_2`` over the last period.
    convergence : float
        As in :class:`SweepResult` (last vs previous and vs middle period).
    result : SimulationResult
        The whole run.
    multiplier : float
        As in :class:`SweepResult`: the largest ``|Floquet multiplier|`` on the periodic orbit
        through the last period's resets (< 1: it attracts).
    """

    t: np.ndarray
    e: np.ndarray
    e_max: float
    e_rms: float
    ratio: float
    convergence: float
    result: object
    multiplier: float


def tracking_error(loop: Loop, freq_hz=1.0, amplitude=1.0, *, steps_per_period: int = 2000,
                   n_periods: int | None = None, t_settle=None, method="interp", temperature=None,
                   regularization=None, tol: float = 1e-3) -> TrackingResult:
    """Steady-state error of tracking ``r = amplitude sin(2 pi freq_hz t)`` (paper's Fig. "sin": 1 Hz).

    Simulates ``n_periods`` periods (default: :func:`default_settle_time` plus 2) from rest and
    reports the last period.

    Parameters
    ----------
    loop : Loop
        The reset (or linear) loop.
    freq_hz : float
        Reference frequency, Hz (> 0; default 1, the paper's figure).
    amplitude : float
        Reference amplitude (finite; default 1).
    steps_per_period : int
        Steps per period, >= 8 (default 2000).
    n_periods : int, optional
        Simulated periods, >= 3; default from ``t_settle``.
    t_settle : float, optional
        Transient length, s (default :func:`default_settle_time`).
    method, temperature, regularization
        As in :func:`cloc_jax.simulate`.
    tol : float
        Warn when ``convergence`` exceeds it (default 1e-3).

    Returns
    -------
    TrackingResult
    """
    require_x64("tracking_error")
    _check_loop(loop)
    check_positive("freq_hz", freq_hz, unit="Hz")
    check_finite("amplitude", amplitude)
    spp = check_int("steps_per_period", steps_per_period, minimum=8)
    check_scalar("freq_hz", freq_hz)
    check_scalar("amplitude", amplitude)
    f = float(freq_hz)
    if n_periods is None:
        ts = default_settle_time(loop) if t_settle is None else _settle("t_settle", t_settle)
        n_periods = _periods(ts, f) + 2
    n_periods = check_int("n_periods", n_periods, minimum=3)
    dt = 1.0 / (f * spp)
    res = simulate(loop, sine(f, amplitude), n_periods / f, dt, method=method, temperature=temperature,
                   regularization=regularization)
    e = res.e[1:].reshape(-1, spp)
    r = res.r[1:].reshape(-1, spp)
    conv = float(_convergence(e))
    if conv > tol:
        warnings.warn(f"tracking_error: not converged (relative change of the period norm {conv:.2g} > tol={tol:g});"
                      " raise n_periods", RuntimeWarning, stacklevel=2)
    t_last = res.t[1:].reshape(-1, spp)[-1]
    t0 = (n_periods - 1) / f  # the last period starts where the sine starts one
    taus = (res.reset_times - t0) * f  # in periods
    taus = taus[(taus > -1e-9) & (taus < 1.0 - 1e-9)]
    mult = sine_orbit_multiplier(loop, 2 * np.pi * f, float(amplitude), np.clip(taus, 0.0, 1.0) / f)
    if not mult < 1.0:
        warnings.warn(f"tracking_error: the simulated periodic response is not shown to attract (largest |Floquet "
                      f"multiplier| {mult:.4g} >= 1: the closed loop is unstable, or a reset grazes)", RuntimeWarning,
                      stacklevel=2)
    return TrackingResult(t_last, e[-1], float(np.max(np.abs(e[-1]))), float(np.sqrt(np.mean(e[-1] ** 2))),
                          float(np.sqrt(np.sum(e[-1] ** 2) / np.sum(r[-1] ** 2))), conv, res, mult)
