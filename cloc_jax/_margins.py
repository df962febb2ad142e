"""Phase margin from the first-harmonic (describing-function) open loop.

The gain crossovers are bracketed on a log grid and refined inside their brackets by the
Illinois method (regula falsi that halves the stale end's value) on ``log|L_1|`` against
``log omega``, every bracket at once, through the loop's shared HOSIDF program: a first call
compiles one program per loop structure, which later loops of that structure reuse.
:func:`crossover_newton` is the traceable, differentiable refinement (tuners). With several
gain crossovers the reported margin is the smallest (most negative) one; python-control's
``stability_margins`` reports the one smallest in magnitude instead (the two agree when all
margins are positive).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._loop import Loop, open_loop_hosidf_compiled, open_loop_hosidf_unchecked
from ._validate import as_float_array, check_positive, require_x64

__all__ = ["PhaseMargin", "phase_margin", "crossover_newton", "DEFAULT_GRID"]

DEFAULT_GRID = (1e-2, 1e8, 6001)  # rad/s: start, stop, points


class PhaseMargin(NamedTuple):
    """Result of :func:`phase_margin`; unpacks as ``pm_deg, omega_c = phase_margin(loop)``.

    Attributes
    ----------
    pm_deg : float
        Phase margin in degrees (``inf`` without a gain crossover).
    omega_c : float
        Gain crossover in rad/s (``nan`` without one); ``crossover_hz`` gives it in Hz.
    """
    pm_deg: float
    omega_c: float  # rad/s

    @property
    def crossover_hz(self) -> float:
        return self.omega_c / (2 * np.pi)


def _log_gain(loop, logw):
    return jnp.log(jnp.abs(open_loop_hosidf_unchecked(loop, jnp.exp(logw), 1)))


def crossover_newton(loop: Loop, omega0, iters: int = 8):
    """Refine a gain crossover from ``omega0`` (rad/s) by Newton on ``log|L_1|(log omega)``;
    returns ``(pm_deg, omega_c)``. Jittable and differentiable in the loop's parameters."""
    logw = jnp.log(jnp.asarray(omega0, jnp.float64))
    f = lambda lw: _log_gain(loop, lw)  # noqa: E731

    def newton(_, lw):  # a loop, not unrolled: one copy of the HOSIDF program (compile time)
        val, slope = jax.jvp(f, (lw,), (jnp.ones_like(lw),))
        return lw - val / slope

    logw = jax.lax.fori_loop(0, iters, newton, logw)  # static trip count: reverse-differentiable
    w = jnp.exp(logw)
    L = open_loop_hosidf_unchecked(loop, w, 1)
    return jnp.degrees(jnp.angle(-L)), w


def _refine_crossovers(loop: Loop, lo, hi, f_lo, f_hi, max_iter: int = 100):
    """Roots of ``log|L_1|`` in the brackets ``[lo, hi]`` of ``log omega`` (signs of ``f`` differ):
    Illinois steps for all brackets in one evaluation each, until the step is at rounding level.
    Returns ``(omega_c, L_1(omega_c))``, numpy."""
    lo, hi, f_lo, f_hi = (np.array(a, dtype=np.float64) for a in (lo, hi, f_lo, f_hi))
    best_x, best_f = lo.copy(), np.full(lo.shape, np.inf)
    best_L = np.full(lo.shape, np.nan, complex)
    side = np.zeros(lo.shape, int)  # which end moved last: -1 hi, +1 lo
    x_prev = np.full(lo.shape, np.inf)
    active = np.ones(lo.shape, bool)
    for _ in range(max_iter):
        x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        mid = 0.5 * (lo + hi)
        x = np.where(np.isfinite(x) & (x > lo) & (x < hi), x, mid)  # never leaves the bracket
        L = np.asarray(open_loop_hosidf_compiled(loop, np.exp(x), 1))
        f = np.log(np.abs(L))
        better = active & (np.abs(f) <= np.abs(best_f))
        best_x, best_f, best_L = np.where(better, x, best_x), np.where(better, f, best_f), np.where(better, L, best_L)
        same = np.sign(f) == np.sign(f_hi)
        move_hi, move_lo = active & same, active & ~same
        f_lo = np.where(move_hi & (side == -1), 0.5 * f_lo, f_lo)  # Illinois: halve the end that stays
        f_hi = np.where(move_lo & (side == 1), 0.5 * f_hi, f_hi)
        hi, f_hi = np.where(move_hi, x, hi), np.where(move_hi, f, f_hi)
        lo, f_lo = np.where(move_lo, x, lo), np.where(move_lo, f, f_lo)
        side = np.where(move_hi, -1, np.where(move_lo, 1, side))
        tiny = 4 * np.finfo(float).eps * np.maximum(1.0, np.abs(x))
        active &= ~((f == 0) | (np.abs(x - x_prev) <= tiny) | (hi - lo <= tiny))
        x_prev = x
        if not active.any():
            break
    return np.exp(best_x), best_L


def phase_margin(loop: Loop, omega=None) -> PhaseMargin:
    """``(phase margin in degrees, crossover in rad/s)`` from ``L_1`` (the DF for reset loops).

    With no gain crossover on the grid the result is ``(inf, nan)``, as python-control's.

    Parameters
    ----------
    loop : Loop
    omega : array_like, optional
        Grid (rad/s, > 0) on which crossovers are bracketed; default ``logspace(-2, 8, 6001)``.

    Returns
    -------
    PhaseMargin
    """
    require_x64("phase_margin")
    if omega is None:
        a, b, k = DEFAULT_GRID
        omega = np.logspace(np.log10(a), np.log10(b), k)
    omega = as_float_array("omega", omega)
    check_positive("omega", omega, unit="rad/s")
    om = np.asarray(omega).reshape(-1)
    lg = np.log(np.abs(np.asarray(open_loop_hosidf_compiled(loop, om, 1))))
    idx = np.nonzero(np.sign(lg[:-1]) != np.sign(lg[1:]))[0]
    if idx.size == 0:
        return PhaseMargin(float("inf"), float("nan"))
    wc, L = _refine_crossovers(loop, np.log(om[idx]), np.log(om[idx + 1]), lg[idx], lg[idx + 1])
    pm = np.degrees(np.angle(-L))
    i = int(np.argmin(pm))
    return PhaseMargin(float(pm[i]), float(wc[i]))
