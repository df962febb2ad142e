"""Step-response and tracking-error metrics of a simulated loop.

All metrics use the samples on the simulator's grid together with the exact derivative
``dy`` the simulator returns (``dy = C_y M z``), so instants between samples (peak, 10 %/90 %
crossings, settling) come from the cubic Hermite interpolant of ``y`` (error O(dt^4) where ``y``
is smooth; ``y`` is C1 across resets for a strictly proper plant). Integrals (ITAE, IAE, ISE)
use the trapezoidal rule on the grid.

The jnp functions :func:`itae`, :func:`iae`, :func:`ise`, :func:`l2_ratio` and
:func:`peak_value` are differentiable and jittable (losses for the tuner).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._validate import check_positive, check_range, check_samples, is_concrete

__all__ = ["StepMetrics", "iae", "ise", "itae", "l2_ratio", "peak_value", "step_metrics"]


def _trapz(f, t):
    return jnp.sum(0.5 * (f[1:] + f[:-1]) * (t[1:] - t[:-1]))


def itae(t, e):
    """``int t |e(t)| dt`` (trapezoid on the grid).

    Parameters
    ----------
    t : array_like
        Sample instants in s, shape ``(N,)``, increasing (need not be uniform). The weight is
        ``t`` itself, so start the grid at the step instant (``t[0] = 0``).
    e : array_like
        Error samples at ``t``, shape ``(N,)``.

    Returns
    -------
    jax.Array
        0-d float64, in units of ``e`` times s^2 (differentiable, jittable).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> float(cloc_jax.itae(t, np.ones_like(t)))  # int_0^1 t dt
    0.5
    """
    check_samples("t", t, "e", e)
    t = jnp.asarray(t)
    return _trapz(t * jnp.abs(e), t)


def iae(t, e):
    """``int |e(t)| dt`` (trapezoid).

    Parameters
    ----------
    t : array_like
        Sample instants in s, shape ``(N,)``, increasing (need not be uniform).
    e : array_like
        Error samples at ``t``, shape ``(N,)``.

    Returns
    -------
    jax.Array
        0-d float64, in units of ``e`` times s (differentiable, jittable).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> float(cloc_jax.iae(t, 1.0 - t))  # int_0^1 (1 - t) dt
    0.5
    """
    check_samples("t", t, "e", e)
    t = jnp.asarray(t)
    return _trapz(jnp.abs(e), t)


def ise(t, e):
    """``int e(t)^2 dt`` (trapezoid)."""
    check_samples("t", t, "e", e)
    t = jnp.asarray(t)
    return _trapz(jnp.asarray(e) ** 2, t)


def l2_ratio(e, r):
    """``||e||_2 / ||r||_2`` from samples on a uniform grid covering whole periods (the periodic
    rectangle rule: pass ``n`` samples per period, not ``n + 1``).

    Parameters
    ----------
    e : array_like
        Error samples on the uniform grid.
    r : array_like
        Reference samples on the same grid (not all zero). Both arrays are summed over all
        their elements: there is no batch axis.

    Returns
    -------
    jax.Array
        0-d float64, dimensionless (differentiable, jittable).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax, numpy as np
    >>> th = np.linspace(0.0, 2 * np.pi, 100, endpoint=False)
    >>> round(float(cloc_jax.l2_ratio(0.5 * np.sin(th) + 0.1 * np.sin(3 * th), np.sin(th))), 6)
    0.509902
    """
    if np.shape(e) != np.shape(r):
        raise ValueError(f"e and r must have the same shape, got {np.shape(e)} and {np.shape(r)}")
    if is_concrete(r) and not np.any(np.asarray(r) != 0):
        raise ValueError("r must not be all zero (||r||_2 = 0: the ratio is undefined)")
    return jnp.sqrt(jnp.sum(jnp.asarray(e) ** 2) / jnp.sum(jnp.asarray(r) ** 2))


def _hermite_coeffs(y0, y1, d0, d1, h):
    # p(s) on s in [0, 1]: y0 h00 + h d0 h10 + y1 h01 + h d1 h11 (cubic Hermite)
    a = 2 * y0 + h * d0 - 2 * y1 + h * d1
    b = -3 * y0 - 2 * h * d0 + 3 * y1 - h * d1
    c = h * d0
    return a, b, c, y0


def peak_value(t, y, dy):
    """``(t_peak, y_peak)``: the largest sample refined by the cubic Hermite maximum next to it (jnp)."""
    t = jnp.asarray(t)
    y = jnp.asarray(y)
    dy = jnp.asarray(dy)
    n = y.shape[0]
    j = jnp.argmax(y)
    # interval [i, i+1] holding the maximum: before j when dy[j] < 0, after j otherwise
    i = jnp.clip(jnp.where(dy[j] < 0, j - 1, j), 0, n - 2)
    h = t[i + 1] - t[i]
    a, b, c, d = _hermite_coeffs(y[i], y[i + 1], dy[i], dy[i + 1], h)
    # p'(s) = 3a s^2 + 2b s + c = 0
    disc = b * b - 3 * a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    cands = []
    for sgn in (1.0, -1.0):
        s = jnp.where(a == 0, -c / jnp.where(b == 0, 1.0, 2 * b), (-b + sgn * sq) / jnp.where(a == 0, 1.0, 3 * a))
        cands.append(jnp.clip(s, 0.0, 1.0))
    vals = [((a * s + b) * s + c) * s + d for s in cands]
    best_s = jnp.where(vals[0] >= vals[1], cands[0], cands[1])
    best_v = jnp.maximum(vals[0], vals[1])
    ok = (disc >= 0) & (best_v >= y[j])
    return jnp.where(ok, t[i] + best_s * h, t[j]), jnp.where(ok, best_v, y[j])


class StepMetrics(NamedTuple):
    """Step-response metrics (returned by :func:`step_metrics`). ``overshoot`` is a fraction of
    the final value (0.41 = 41 %); ``overshoot_percent`` is the same in percent, the unit of
    python-control's ``step_info()["Overshoot"]`` (the other values match its ``RiseTime``
    (10-90 %), ``SettlingTime`` (2 % band), ``Peak``, ``PeakTime`` and ``SteadyStateValue``,
    up to the interpolation between samples done here); times in seconds; ``settling_time``
    is ``inf`` when the response is still outside the band at the end of the horizon,
    ``rise_time`` ``inf`` when 90 % is never reached.

    Attributes
    ----------
    overshoot : float
        ``max(0, (peak - y_f) / y_f)`` with ``y_f`` the final value (both taken in the direction
        of ``y_f``), a fraction >= 0.
    peak : float
        Largest value of ``y`` in the direction of the final value (the smallest for a negative
        step), refined between samples by the cubic Hermite interpolant.
    peak_time : float
        Instant of ``peak``, s.
    rise_time : float
        Time from the first 10 % to the first 90 % crossing of the final value, s (``inf`` when
        90 % is never reached).
    settling_time : float
        Last instant at which ``|y - y_f|`` leaves the band ``settling_band |y_f|``, s
        (``t[0]`` when it never leaves it, ``inf`` when it is outside at the last sample).
    itae : float
        ``int t |e(t)| dt`` over the horizon (:func:`itae`), units of ``e`` times s^2.
    iae : float
        ``int |e(t)| dt`` over the horizon (:func:`iae`), units of ``e`` times s.
    final_value : float
        The value ``y_f`` the metrics refer to (non-zero).
    """

    overshoot: float
    peak: float
    peak_time: float
    rise_time: float
    settling_time: float
    itae: float
    iae: float
    final_value: float

    @property
    def overshoot_percent(self) -> float:
        """``100 overshoot``: percent of the final value, as python-control's ``step_info``."""
        return 100.0 * self.overshoot


@jax.jit
def _step_integrals(t, ys, dys, e):
    """The jnp parts of :func:`step_metrics` as one program: ``(peak_value, itae, iae)``
    (eagerly they are some forty one-operation programs, each compiled on a first call)."""
    return peak_value(t, ys, dys), itae(t, e), iae(t, e)


def _first_crossing(t, y, dy, level, start=0):
    """First instant after ``t[start]`` where ``y`` reaches ``level`` from below (Hermite root)."""
    above = np.nonzero(y[start:] >= level)[0]
    if above.size == 0:
        return np.inf
    k = start + int(above[0])
    if k == 0:
        return float(t[0])
    return _hermite_root(t, y - level, dy, k - 1)


def _hermite_root(t, f, df, i):
    h = t[i + 1] - t[i]
    a, b, c, d = (float(v) for v in _hermite_coeffs(f[i], f[i + 1], df[i], df[i + 1], h))
    lo, hi = 0.0, 1.0
    flo = d
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        fm = ((a * mid + b) * mid + c) * mid + d
        if (fm > 0) == (flo > 0) and fm != 0:
            lo, flo = mid, fm
        else:
            hi = mid
    return float(t[i] + 0.5 * (lo + hi) * h)


def step_metrics(result, *, settling_band: float = 0.02, final_value=None) -> StepMetrics:
    """Metrics of a step response from :func:`cloc_jax.simulate`.

    Parameters
    ----------
    result : SimulationResult
        Needs ``t, y, e, dy`` (and ``reference`` or ``r`` for the final value).
    settling_band : float
        Settling band as a fraction of the final value (0.02: 2 %, the default), > 0.
    final_value : float, optional
        The value ``y`` settles to, non-zero; default the step amplitude of a
        :func:`cloc_jax.step` reference (the loops here have integral action), otherwise the
        last sample of ``r``.

    Returns
    -------
    StepMetrics
        Overshoot, peak, peak time, 10-90 % rise time, settling time, ITAE, IAE and the final
        value used.

    Raises
    ------
    ValueError
        ``settling_band`` not in (0, 1), or a zero final value.
    """
    check_range("settling_band", settling_band, 0.0, 1.0, lo_open=True, hi_open=True)
    t = np.asarray(result.t, float)
    y = np.asarray(result.y, float)
    dy = np.asarray(result.dy, float)
    e = np.asarray(result.e, float)
    if final_value is None:
        ref = getattr(result, "reference", None)
        final_value = float(ref.amplitude) if ref is not None and ref.kind == "step" else float(np.asarray(result.r)[-1])
    yf = float(final_value)
    if yf == 0:
        raise ValueError("final_value must be non-zero for relative step metrics")
    sgn = np.sign(yf)
    ys, dys = sgn * y, sgn * dy
    (tp, yp), itae_v, iae_v = _step_integrals(t, ys, dys, e)
    tp, yp = float(tp), float(yp)
    overshoot = max(0.0, (yp - abs(yf)) / abs(yf))
    t10 = _first_crossing(t, ys, dys, 0.1 * abs(yf))
    t90 = _first_crossing(t, ys, dys, 0.9 * abs(yf))
    rise = t90 - t10 if np.isfinite(t90) else np.inf
    dev = np.abs(ys - abs(yf)) - settling_band * abs(yf)
    outside = np.nonzero(dev > 0)[0]
    if outside.size == 0:
        settle = float(t[0])
    elif outside[-1] == t.size - 1:
        settle = np.inf
    else:
        k = int(outside[-1])
        sgn_dev = np.sign(ys[k] - abs(yf))
        f = sgn_dev * (ys - abs(yf)) - settling_band * abs(yf)
        settle = _hermite_root(t, f, sgn_dev * dys, k)
    return StepMetrics(
        overshoot=float(overshoot), peak=float(sgn * yp), peak_time=tp, rise_time=float(rise),
        settling_time=float(settle), itae=float(itae_v), iae=float(iae_v), final_value=yf,
    )
