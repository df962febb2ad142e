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

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._frd import FRDPlant
from ._hosidf import chain_hosidf
from ._loop import Loop, open_loop_hosidf_compiled, open_loop_hosidf_unchecked
from ._validate import as_float_array, check_positive, check_type, require_x64

__all__ = ["PhaseMargin", "phase_margin", "crossover_newton", "DEFAULT_GRID", "StabilityMargins", "stability_margins",
           "Margin", "margin"]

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
    return _illinois(lambda w: np.asarray(open_loop_hosidf_compiled(loop, w, 1)), lambda L: np.log(np.abs(L)),
                     lo, hi, f_lo, f_hi, max_iter)


def phase_margin(loop: Loop, omega=None) -> PhaseMargin:
    """``(phase margin in degrees, crossover in rad/s)`` from ``L_1`` (the DF for reset loops).

    With no gain crossover on the grid the result is ``(inf, nan)``, as python-control's, and a
    RuntimeWarning says on which side of the grid ``|L_1|`` stayed (a crossover outside the grid
    is not excluded).

    Parameters
    ----------
    loop : Loop
    omega : array_like, optional
        1-D increasing grid (rad/s, > 0, at least 2 points) on which crossovers are bracketed;
        default ``logspace(-2, 8, 6001)``, or 6001 log-spaced points over the data's range for an
        FRD plant (:class:`cloc_jax.FRDPlant`: between its points the crossover is refined on its
        interpolation; outside them a ValueError).

    Returns
    -------
    PhaseMargin

    Raises
    ------
    TypeError
        ``loop`` is not a :class:`cloc_jax.Loop`.
    ValueError
        ``omega`` not 1-D, shorter than 2 points, not increasing or not > 0; a reset element
        without an attracting periodic steady state (:func:`cloc_jax.hosidf`).

    Warns
    -----
    RuntimeWarning
        No gain crossover on the grid.
    """
    require_x64("phase_margin")
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    if omega is None:
        omega = _margin_grid(None, "phase_margin", loop)
    omega = as_float_array("omega", omega)
    check_positive("omega", omega, unit="rad/s")
    om = np.asarray(omega)
    if om.ndim != 1 or om.size < 2:
        raise ValueError(f"omega must be a 1-D grid of at least 2 frequencies (rad/s) to bracket a crossover, got "
                         f"shape {om.shape}")
    if not np.all(np.diff(om) > 0):
        raise ValueError("omega must be strictly increasing (rad/s)")
    lg = np.log(np.abs(np.asarray(chain_hosidf(loop.hosidf_chain(), om, 1, check_orbit="phase_margin"))))
    idx = np.nonzero(np.sign(lg[:-1]) != np.sign(lg[1:]))[0]
    if idx.size == 0:
        side = ("above 1: a crossover above" if lg[-1] > 0 else "below 1: a crossover below")
        warnings.warn(
            f"phase_margin: no gain crossover on the grid [{om[0]:.4g}, {om[-1]:.4g}] rad/s; |L_1| stays {side} "
            f"the grid is not excluded (|L_1| = {np.exp(lg[0]):.3g} .. {np.exp(lg[-1]):.3g} at its ends): extend "
            "omega. Returning (inf, nan) as python-control does.", RuntimeWarning, stacklevel=2)
        return PhaseMargin(float("inf"), float("nan"))
    wc, L = _refine_crossovers(loop, np.log(om[idx]), np.log(om[idx + 1]), lg[idx], lg[idx + 1])
    pm = np.degrees(np.angle(-L))
    i = int(np.argmin(pm))
    return PhaseMargin(float(pm[i]), float(wc[i]))


# ----------------------------------------------------------------------------- stability_margins
class StabilityMargins(NamedTuple):
    """Result of :func:`stability_margins`, python-control's six values in its order:
    ``gm, pm, sm, wpc, wgc, wms = stability_margins(loop)``.

    Attributes
    ----------
    gm : float
        Gain margin ``1 / |L_1(j wpc)|``, absolute (not dB; ``inf`` without a phase crossover).
    pm : float
        Phase margin in degrees at the gain crossover ``wgc`` (``inf`` without one).
    sm : float
        Stability margin ``min |1 + L_1(j omega)|`` over the local minima (``inf`` without one).
    wpc : float
        Phase crossover (``L_1`` on the negative real axis), rad/s (``nan`` without one).
    wgc : float
        Gain crossover (``|L_1| = 1``), rad/s (``nan`` without one).
    wms : float
        Frequency of ``sm``, rad/s (``nan`` without one).
    """

    gm: float
    pm: float
    sm: float
    wpc: float
    wgc: float
    wms: float

    @property
    def gm_db(self) -> float:
        """The gain margin in dB, ``20 log10 gm``."""
        return float(20.0 * np.log10(self.gm)) if self.gm > 0 else float("-inf")


class Margin(NamedTuple):
    """Result of :func:`margin`, python-control's ``gm, pm, wcg, wcp = margin(sys)``.

    Attributes
    ----------
    gm : float
        Gain margin (absolute).
    pm : float
        Phase margin, degrees.
    wcg : float
        Phase crossover frequency (where the gain margin is read), rad/s.
    wcp : float
        Gain crossover frequency (where the phase margin is read), rad/s.
    """

    gm: float
    pm: float
    wcg: float
    wcp: float


def _margin_response(loop, where: str):
    """``L(omega) -> L_1(j omega)`` (numpy) of a Loop (the DF for a reset loop) or of an open-loop block."""
    if not isinstance(loop, Loop):
        from ._loop import make_loop

        try:
            loop = make_loop(loop)
        except TypeError:
            raise TypeError(f"{where}: loop must be a cloc_jax.Loop or an open-loop transfer function (LTI, "
                            f"python-control system), got {type(loop).__name__}") from None
    chain = loop.hosidf_chain()
    return loop, lambda w: np.asarray(chain_hosidf(chain, np.asarray(w, np.float64), 1, check_orbit=where))


def _margin_grid(omega, where: str, loop=None) -> np.ndarray:
    if omega is None:
        a, b, k = DEFAULT_GRID
        if loop is not None and isinstance(loop.plant, FRDPlant):  # the data's range (no extrapolation)
            a, b = loop.plant.omega_range
            return np.clip(np.logspace(np.log10(a), np.log10(b), k), a, b)
        return np.logspace(np.log10(a), np.log10(b), k)
    omega = as_float_array("omega", omega)
    check_positive("omega", omega, unit="rad/s")
    om = np.asarray(omega, np.float64)
    if om.ndim != 1 or om.size < 3 or not np.all(np.diff(om) > 0):
        raise ValueError(f"{where}: omega must be a strictly increasing 1-D grid of at least 3 frequencies (rad/s), "
                         f"got shape {om.shape}")
    return om


def _illinois(evaluate, value, lo, hi, f_lo, f_hi, max_iter: int = 100):
    """Roots of ``value(L(exp x))`` in the brackets ``[lo, hi]`` of ``x = log omega`` (signs differ):
    Illinois steps for every bracket in one evaluation each. Returns ``(omega, L)`` at the roots."""
    lo, hi, f_lo, f_hi = (np.array(a, dtype=np.float64) for a in (lo, hi, f_lo, f_hi))
    best_x, best_f = lo.copy(), np.full(lo.shape, np.inf)
    best_L = np.full(lo.shape, np.nan, complex)
    side = np.zeros(lo.shape, int)
    x_prev = np.full(lo.shape, np.inf)
    active = np.ones(lo.shape, bool)
    for _ in range(max_iter):
        x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        x = np.where(np.isfinite(x) & (x > lo) & (x < hi), x, 0.5 * (lo + hi))
        L = evaluate(np.exp(x))
        f = value(L)
        better = active & (np.abs(f) <= np.abs(best_f))
        best_x, best_f, best_L = np.where(better, x, best_x), np.where(better, f, best_f), np.where(better, L, best_L)
        same = np.sign(f) == np.sign(f_hi)
        move_hi, move_lo = active & same, active & ~same
        f_lo = np.where(move_hi & (side == -1), 0.5 * f_lo, f_lo)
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


def _roots(evaluate, value, x, L):
    """Every root of ``value(L_1)`` seen on the grid ``x = log omega``: grid points where it is exactly
    zero, and sign changes refined by :func:`_illinois`; sorted by frequency."""
    f = value(L)
    i = np.nonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0)[0]
    w, v = _illinois(evaluate, value, x[i], x[i + 1], f[i], f[i + 1]) if i.size else (np.zeros(0), np.zeros(0, complex))
    exact = np.nonzero(f == 0)[0]
    w, v = np.concatenate([w, np.exp(x[exact])]), np.concatenate([v, L[exact]])
    k = np.argsort(w)
    return w[k], v[k]


def _golden_minima(evaluate, lo, hi, max_iter: int = 80):
    """Minima of ``|1 + L(exp x)|`` in the brackets ``[lo, hi]`` of ``x = log omega`` (golden section,
    every bracket at once). Returns ``(omega, L)`` at the minima."""
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    a, b = np.array(lo, np.float64), np.array(hi, np.float64)
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = np.abs(1 + evaluate(np.exp(c))), np.abs(1 + evaluate(np.exp(d)))
    for _ in range(max_iter):
        left = fc < fd  # the minimum lies in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        keep_c, keep_d = c.copy(), d.copy()
        c = np.where(left, b - g * (b - a), keep_d)
        d = np.where(left, keep_c, a + g * (b - a))
        x_new = np.where(left, c, d)
        f_new = np.abs(1 + evaluate(np.exp(x_new)))
        fd, fc = np.where(left, fc, f_new), np.where(left, f_new, fd)
        if np.all(b - a <= 4 * np.finfo(float).eps * np.maximum(1.0, np.abs(b))):
            break
    x = 0.5 * (a + b)
    return np.exp(x), evaluate(np.exp(x))


def stability_margins(loop, omega=None, *, returnall: bool = False) -> StabilityMargins:
    """Gain, phase and stability margins with their frequencies, as python-control's function.

    ``gm, pm, sm, wpc, wgc, wms = stability_margins(loop)`` from ``L_1``: the loop transfer
    function of a linear loop, the describing function of a reset loop (the margins of the
    DF are an approximation there: the higher harmonics are left out). Crossovers are
    bracketed on the grid ``omega`` and refined to rounding level (Illinois steps in
    ``log omega``: ``|L_1| = 1``; ``Im L_1 / |L_1| = 0`` with ``Re L_1 < 0``); the stability
    margin's local minima of ``|1 + L_1|`` by golden section. The selection follows python-control:
    the gain margin closest to 1 (smallest ``|log gm|``), the phase margin smallest in
    magnitude, the smallest stability margin. :func:`phase_margin` instead reports the most
    negative phase margin when there are several crossovers; the two agree when all margins
    are positive. Delays are included (python-control's systems have none).

    Parameters
    ----------
    loop : Loop, LTI or python-control system
        A :class:`cloc_jax.Loop`, or the open-loop transfer function ``L`` itself (also as
        frequency-response data: an :class:`cloc_jax.FRDPlant` or python-control FRD).
    omega : array_like, optional
        Strictly increasing 1-D grid (rad/s, > 0, at least 3 points) on which crossovers and
        minima are bracketed; default ``logspace(-2, 8, 6001)`` (for an FRD plant: 6001 points
        over the data's range). Features between two grid points (a pair of crossings) are not seen.
    returnall : bool
        Every margin found, as arrays sorted by frequency (python-control's ``returnall``).

    Returns
    -------
    StabilityMargins
        Floats, or 1-D arrays with ``returnall=True``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax as cj
    >>> gm, pm, sm, wpc, wgc, wms = cj.stability_margins(cj.tf([1.0], [1.0, 2.0, 1.0, 0.0]))
    >>> round(gm, 6), round(wpc, 6)
    (2.0, 1.0)
    """
    require_x64("stability_margins")
    loop, evaluate = _margin_response(loop, "stability_margins")
    om = _margin_grid(omega, "stability_margins", loop)
    x = np.log(om)
    L = evaluate(om)
    # gain crossovers: log|L_1| = 0
    wgc, Lc = _roots(evaluate, lambda v: np.log(np.abs(v)), x, L)
    pm = np.degrees(np.angle(-Lc))  # 180 deg + angle L_1, in (-180, 180]
    # phase crossovers: Im L_1 = 0 on the negative real axis
    wpc, Lp = _roots(evaluate, lambda v: np.imag(v) / np.abs(v), x, L)
    neg = np.real(Lp) < 0
    wpc, Lp = wpc[neg], Lp[neg]
    with np.errstate(divide="ignore"):
        gm = 1.0 / np.abs(Lp)
    # stability margin: interior local minima of |1 + L_1|
    dist = np.abs(1 + L)
    d, tol = dist[1:-1], 1e-12 * dist[1:-1]  # a minimum above rounding noise (|1 + L_1| -> 1 where L_1 -> 0)
    i = np.nonzero((dist[:-2] - d > tol) & (dist[2:] - d > tol))[0] + 1
    wms, Lm = _golden_minima(evaluate, x[i - 1], x[i + 1]) if i.size else (np.zeros(0), np.zeros(0, complex))
    sm = np.abs(1 + Lm)
    if returnall:
        return StabilityMargins(gm, pm, sm, wpc, wgc, wms)
    out = [float("inf"), float("inf"), float("inf"), float("nan"), float("nan"), float("nan")]
    if gm.size and not np.all(np.isinf(gm)):
        with np.errstate(divide="ignore"):
            k = int(np.argmin(np.abs(np.log(gm))))
        out[0], out[3] = float(gm[k]), float(wpc[k])
    if pm.size:
        k = int(np.argmin(np.abs(pm)))
        out[1], out[4] = float(pm[k]), float(wgc[k])
    if sm.size:
        k = int(np.argmin(sm))
        out[2], out[5] = float(sm[k]), float(wms[k])
    return StabilityMargins(*out)


def margin(loop, omega=None) -> Margin:
    """``gm, pm, wcg, wcp``: gain and phase margins and their crossovers, as python-control's ``margin``.

    The selection of :func:`stability_margins` (``wcg`` is its ``wpc``, ``wcp`` its ``wgc``).

    Parameters
    ----------
    loop : Loop, LTI or python-control system
        A :class:`cloc_jax.Loop` (the DF of a reset loop), or the open-loop transfer function.
    omega : array_like, optional
        The bracketing grid of :func:`stability_margins`.

    Returns
    -------
    Margin
    """
    m = stability_margins(loop, omega)
    return Margin(m.gm, m.pm, m.wpc, m.wgc)
