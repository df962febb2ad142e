"""Gradient tuning of a reset loop against frequency- and time-domain objectives.

``tune_loop(builder, objective, params)`` runs an optax optimizer (default Adam on a schedule)
on named parameters, through the tuning session of :mod:`cloc_jax._tune_session` (starts,
checkpoints, resume, Ctrl-C; the same as :func:`cloc_jax.tune_cglp`). ``builder(p)`` maps a
dict of parameter values (JAX scalars) to a :class:`cloc_jax.Loop` or to a dict of named loops
(e.g. one controller at several bandwidths, kp rescaled for each); a plain ``Loop`` is accepted
too, with ``kp`` (and ``gamma`` of a one-state reset element) as its parameters. ``objective``
is a :class:`LoopObjective`: a weighted sum of terms, each a pure jnp function of the
parameters and the loops:

- :class:`PhaseSlopeTerm`: the CgLp phase-slope loss of :func:`cloc_jax.tune_cglp` (the
  parameters ``zeta, eta, gamma, omega_r, kappa, omega_f`` and optionally ``omega_l``);
- :class:`PhaseMarginTerm`: ``relu(target - PM)^2`` (deg^2), the DF phase margin at the
  crossover found by Newton as in :func:`cloc_jax.crossover_newton`, with the implicit
  derivative carried by one last step (:func:`phase_margin_implicit`);
- :class:`TrackingTerm`: mean of ``ln(||e||_2/||r||_2)`` for ``r = sin(2 pi f t)`` over the
  chosen frequencies and loops, each simulated by :func:`cloc_jax.simulate_arrays` from the
  base linear loop's sinusoidal steady state, measured over the last period;
- :class:`StepTerm`: mean step overshoot ``max(y_peak - 1, 0)`` (Hermite-refined peak,
  :func:`hermite_peak`) or mean ``ln ITAE``.

Gradients go through the simulator's default method (``"interp"``: the crossing instant
carries the implicit-function derivative); ``method="smooth"`` is available in the terms.
Parameters are constrained by reparametrization (:class:`Param`): with both bounds a scaled
sigmoid, with a lower bound ``lower + e^u``, with none the identity.

The simulations' ``n_bits`` (static) is fixed from the start point with 3 spare bits (an 8x
margin on ``||M|| dt``) because the flow table's size is a shape.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import closed_loop
from ._loop import Loop
from ._metrics import itae
from ._references import Reference
from ._simulate import flow_bits, simulate_arrays
from ._tune_cglp import _make_problem
from ._tune_engine import EngineState
from ._tune_session import TuneInterrupted, TuningSession, check_real, check_run_settings
from ._validate import check_int, check_positive, check_range, require_x64

__all__ = [
    "DFTrackingTerm",
    "LoopObjective",
    "LoopObjectiveFunction",
    "LoopTuneInterrupted",
    "LoopTuneResult",
    "Param",
    "PhaseMarginTerm",
    "PhaseSlopeTerm",
    "StepTerm",
    "TrackingTerm",
    "loop_objective_function",
    "phase_margin_implicit",
    "tune_loop",
]

_DEFAULT_BOUNDS = {"gamma": (-1.0, 1.0), "zeta": (1.0, None), "eta": (1.0, None)}


# ----------------------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True)
class Param:
    """A tuned parameter: ``start`` value and open bounds (``None``: unbounded on that side).

    The optimiser works on an unconstrained ``u``: with both bounds ``x = lower + (upper -
    lower) sigmoid(u)``, with ``lower`` only ``x = lower + e^u``, with ``upper`` only ``x =
    upper - e^-u``, with neither ``x = u``. A plain number given to :func:`tune_loop` as a
    parameter's start gets the default bounds of its name: ``gamma`` in (-1, 1),
    ``zeta``/``eta`` > 1, anything else > 0.

    Parameters
    ----------
    start : float
        Start value, finite, strictly inside the bounds (units those of the parameter:
        rad/s for frequencies).
    lower : float or None
        Open lower bound; default 0.0 (a positive parameter). None: no lower bound.
    upper : float or None
        Open upper bound, > ``lower``; default None (no upper bound).

    Raises
    ------
    ValueError
        ``start`` not a finite number, ``lower >= upper``, or ``start`` outside ``(lower, upper)``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> p = cloc_jax.Param(2.0, lower=1.0, upper=4.0)
    >>> round(float(p.to_x(p.to_u(3.0))), 9)
    3.0
    """

    start: float
    lower: float | None = 0.0
    upper: float | None = None

    def __post_init__(self):
        check_finite_scalar("start", self.start)
        lo, hi = self.lower, self.upper
        for name, b in (("lower", lo), ("upper", hi)):
            if b is not None and not math.isfinite(float(b)):
                raise ValueError(f"Param {name} bound must be finite or None (no bound), got {b}")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"Param bounds must satisfy lower < upper, got ({lo}, {hi})")
        if (lo is not None and not self.start > lo) or (hi is not None and not self.start < hi):
            raise ValueError(f"Param start {self.start} must lie inside the open bounds ({lo}, {hi})")

    def to_x(self, u):
        lo, hi = self.lower, self.upper
        if lo is not None and hi is not None:
            return lo + (hi - lo) / (1.0 + jnp.exp(-u))
        if lo is not None:
            return lo + jnp.exp(u)
        if hi is not None:
            return hi - jnp.exp(-u)
        return u

    def to_u(self, x: float) -> float:
        lo, hi = self.lower, self.upper
        if lo is not None and hi is not None:
            t = (x - lo) / (hi - lo)
            return math.log(t / (1.0 - t))
        if lo is not None:
            return math.log(x - lo)
        if hi is not None:
            return -math.log(hi - x)
        return float(x)


def check_finite_scalar(name, v):
    if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v))):
        raise ValueError(f"{name} must be a finite number, got {v!r}")


def _as_param(name, spec) -> Param:
    if isinstance(spec, Param):
        return spec
    lo, hi = _DEFAULT_BOUNDS.get(name, (0.0, None))
    try:
        return Param(float(spec), lo, hi)
    except ValueError as exc:
        raise ValueError(f"parameter {name!r}: {exc}") from None


# ----------------------------------------------------------------------------- terms
def _stack(loops: Sequence[Loop]):
    """Stack loops of one structure into one batched pytree (for lax.map), else None."""
    leaves0, tdef = jax.tree_util.tree_flatten(loops[0])
    for lp in loops[1:]:
        lv, td = jax.tree_util.tree_flatten(lp)
        if td != tdef or any(jnp.shape(a) != jnp.shape(b) for a, b in zip(lv, leaves0)):
            return None
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *loops)


def _select(loops: Mapping[str, Loop], keys):
    if keys is None:
        return list(loops)
    keys = [keys] if isinstance(keys, str) else list(keys)
    missing = [k for k in keys if k not in loops]
    if missing:
        raise ValueError(f"objective term names loop(s) {missing}, but the builder returned {list(loops)}")
    return keys


@dataclasses.dataclass(frozen=True)
class PhaseSlopeTerm:
    """The CgLp phase-slope loss of :func:`cloc_jax.tune_cglp` (deg^2 + dB^2 + %^2 terms, its
    default weights unless ``weights``) on ``[omega_l, omega_h]`` for ``s^(j beta)``.

    It reads the parameters ``zeta, eta, gamma, omega_r, kappa, omega_f`` (tuned or fixed; a
    missing one is a ValueError) and, if present, ``omega_l`` (the first corner of ``Q``; the
    band stays this term's ``omega_l``) from the parameter dict, not from the loops; the loss
    uses 41 band points and 11 harmonic points, as :func:`cloc_jax.tune_cglp`'s defaults.

    Parameters
    ----------
    omega_l, omega_h : float
        Band in rad/s, ``0 < omega_l < omega_h``.
    beta : float
        Target imaginary order, > 0.
    M, N : int
        Numbers of zeros and poles of ``Q`` (static), ``M <= N``; they must match the
        builder's shaping filter. The band, ``beta``, ``M`` and ``N`` are not validated by the
        term.
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    weights : tuple
        ``(name, value)`` pairs overriding :data:`cloc_jax._tune_cglp.DEFAULT_WEIGHTS`
        (names ``phase``, ``gain``, ``harmonics``, ``level``; a tuple so that the term stays
        hashable); default ``()``: the defaults.
    name : str
        Key of the term in the result's ``terms``; default ``"phase_slope"``.
    """

    omega_l: float
    omega_h: float
    beta: float
    M: int
    N: int
    weight: float = 1.0
    weights: tuple = ()
    name: str = "phase_slope"

    def __call__(self, p, loops):
        prob = _make_problem(self.omega_l, self.omega_h, self.beta, self.M, self.N, dict(self.weights) or None, 0.0,
                             41, 11, 1e6 * self.omega_h)
        need = ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_f")
        missing = [k for k in need if k not in p]
        if missing:
            raise ValueError(f"PhaseSlopeTerm needs the parameters {missing} (tuned or fixed)")
        return prob.weighted(prob.terms_at(*(p[k] for k in need), omega_l=p.get("omega_l")))

    def prepared(self, loops):
        return self


def phase_margin_implicit(loop: Loop, omega0, iters: int = 8):
    """``(pm_deg, omega_c)`` of ``loop``'s DF at the gain crossover found by Newton from ``omega0``
    (rad/s), as :func:`cloc_jax.crossover_newton`, but cheap to differentiate: the Newton
    iterations run in a ``fori_loop`` on stop-gradient values, and one last step
    ``log w* = log w - f(log w)/f'`` (``f = log|L_1|``, ``f'`` held) carries the implicit-function
    derivative ``d log w*/d theta = -(df/d theta)/f'`` exactly at the root. Differentiating
    ``crossover_newton`` itself (8 unrolled ``jvp`` iterations, second-order AD) compiles
    about 10x slower (measured 110 s vs 11 s for a step simulation's gradient here)."""
    from ._loop import open_loop_hosidf_unchecked

    def f(lp, lw):
        return jnp.log(jnp.abs(open_loop_hosidf_unchecked(lp, jnp.exp(lw), 1)))

    ls = jax.lax.stop_gradient(loop)

    def newton(_, lw):
        val, slope = jax.jvp(lambda x: f(ls, x), (lw,), (jnp.ones_like(lw),))
        return lw - val / slope

    lw = jax.lax.fori_loop(0, iters, newton, jnp.log(jnp.asarray(omega0, jnp.float64)))
    slope = jax.jvp(lambda x: f(ls, x), (lw,), (jnp.ones_like(lw),))[1]
    lw_star = lw - f(loop, lw) / slope  # implicit step (f = 0 at the root)
    w = jnp.exp(lw_star)
    L = open_loop_hosidf_unchecked(loop, w, 1)
    return jnp.degrees(jnp.angle(-L)), w


@dataclasses.dataclass(frozen=True)
class PhaseMarginTerm:
    """``relu(target_deg - PM)^2`` (deg^2) with PM the DF phase margin of loop ``loop`` at the
    crossover found by Newton from ``omega0`` (rad/s) (:func:`phase_margin_implicit`).

    Parameters
    ----------
    target_deg : float
        Phase margin below which the term is positive, degrees.
    loop : str
        Name of the loop in the builder's dict (``"loop"`` when the builder returns one
        ``Loop``).
    omega0 : float
        Start of the Newton search (in ``log omega``) for the gain crossover, rad/s, > 0;
        choose it near the expected crossover (not validated: a bad start gives a NaN or
        another crossing).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    name : str
        Key of the term in the result's ``terms``; default ``"phase_margin"`` (give distinct
        names to several phase-margin terms).
    """

    target_deg: float
    loop: str
    omega0: float
    weight: float = 1.0
    name: str = "phase_margin"

    def pm(self, loops):
        return phase_margin_implicit(loops[self.loop], self.omega0)[0]

    def __call__(self, p, loops):
        return jax.nn.relu(self.target_deg - self.pm(loops)) ** 2

    def prepared(self, loops):
        _select(loops, self.loop)
        return self


def hermite_peak(t, y, dy):
    """Largest value of ``y`` from its samples and exact derivatives ``dy``: the largest sample,
    refined by the maximum of the cubic Hermite interpolant on the interval next to it (jnp,
    differentiable). Same construction as :func:`cloc_jax._metrics.peak_value`, whose square root
    ``sqrt(max(disc, 0))`` gives a NaN gradient whenever ``disc <= 0`` (0 x inf in reverse mode);
    here the root is guarded (``sqrt(where(disc > 0, disc, 1))``)."""
    n = y.shape[0]
    j = jnp.argmax(y)
    i = jnp.clip(jnp.where(dy[j] < 0, j - 1, j), 0, n - 2)
    h = t[i + 1] - t[i]
    y0, y1, d0, d1 = y[i], y[i + 1], h * dy[i], h * dy[i + 1]
    a = 2 * y0 + d0 - 2 * y1 + d1  # p(s) = a s^3 + b s^2 + c s + y0 on s in [0, 1] (cubic Hermite)
    b = -3 * y0 - 2 * d0 + 3 * y1 - d1
    c = d0
    disc = b * b - 3 * a * c  # p'(s) = 3a s^2 + 2b s + c = 0
    pos = disc > 0
    sq = jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1.0)), 0.0)
    a_ok = jnp.abs(a) > 1e-300
    a_safe = jnp.where(a_ok, a, 1.0)
    b_safe = jnp.where(b == 0, 1.0, b)
    best = y[j]
    for sgn in (1.0, -1.0):
        s = jnp.where(a_ok, (-b + sgn * sq) / (3 * a_safe), -c / (2 * b_safe))
        ok = (pos | ~a_ok) & (s > 0) & (s < 1)
        s = jnp.where(ok, s, 0.0)
        v = ((a * s + b) * s + c) * s + y0
        best = jnp.where(ok & (v > best), v, best)
    return best


class SimRequest(NamedTuple):
    """One simulation a term asks for: loop name, reference ``sin(omega t + phase)`` (tiny ``omega``,
    ``phase = pi/2``: a unit step), step ``dt`` (s), ``warm`` start on the base linear loop's
    sinusoidal steady state, ``n_steps`` (static) and ``method`` (static)."""

    loop: str
    omega: float
    phase: float
    dt: float
    warm: bool
    n_steps: int
    method: str


@dataclasses.dataclass(frozen=True)
class TrackingTerm:
    """``ln(||e||_2/||r||_2)`` for ``r = sin(2 pi f t)``, combined over loops and frequencies.

    ``freqs_hz``: a tuple (the same frequencies for every loop in ``loops``, default all) or a
    mapping loop name -> tuple. Each run: ``n_periods`` periods of ``steps_per_period`` steps
    from the base linear loop's sinusoidal steady state; the last period is measured.
    ``reference`` (optional, mapping loop name -> ratio or tuple of ratios per frequency):
    each value becomes ``ln(ratio / reference)``, the change against a reference design.
    ``combine``: ``"mean"`` or ``"softmax"`` (``temperature * ln mean exp(v / temperature)``, a
    smooth maximum: the worst loop/frequency leads).

    Parameters
    ----------
    freqs_hz : sequence of float or mapping
        Reference frequencies in Hz, > 0: a tuple used for every loop in ``loops``, or a
        mapping loop name -> tuple of frequencies.
    loops : tuple of str, optional
        Loop names to simulate; default None: every loop of the builder (with a mapping
        ``freqs_hz``: its keys).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    steps_per_period : int
        Simulation steps per reference period (static), >= 8; default 256 (``dt = 1/(f
        steps_per_period)`` s).
    n_periods : int
        Periods simulated per run (static), >= 1; default 3; the last one is measured.
    method : str
        Simulator method of :func:`cloc_jax.simulate_arrays` (static), ``"interp"`` (default)
        or ``"smooth"``.
    reference : mapping, optional
        Loop name -> reference ratio (one number, or a tuple with one per frequency), > 0;
        each value becomes ``ln(ratio / reference)``. Default None: plain ``ln(ratio)``.
    combine : str
        ``"mean"`` (default) or ``"softmax"`` (smooth maximum over loops and frequencies).
    temperature : float
        Temperature of ``"softmax"``, > 0 (in units of ``ln`` ratio); default 0.05.
    name : str
        Key of the term in the result's ``terms``; default ``"tracking"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    steps_per_period: int = 256
    n_periods: int = 3
    method: str = "interp"
    reference: object = None
    combine: str = "mean"
    temperature: float = 0.05
    name: str = "tracking"

    def _freqs(self, loops):
        if isinstance(self.freqs_hz, Mapping):
            keys = _select(loops, self.loops if self.loops is not None else tuple(self.freqs_hz))
            missing = [k for k in keys if k not in self.freqs_hz]
            if missing:
                raise ValueError(f"TrackingTerm freqs_hz has no frequencies for loop(s) {missing}")
            return [(k, tuple(float(f) for f in self.freqs_hz[k])) for k in keys]
        return [(k, tuple(float(f) for f in self.freqs_hz)) for k in _select(loops, self.loops)]

    def requests(self, loops):
        n = self.n_periods * self.steps_per_period
        return [SimRequest(k, 2 * math.pi * f, 0.0, 1.0 / (f * self.steps_per_period), True, n, self.method)
                for k, fs in self._freqs(loops) for f in fs]

    def _refs(self, loops):
        out = []
        for k, fs in TrackingTerm._freqs(self, loops):
            if self.reference is None:
                out += [1.0] * len(fs)
                continue
            ref = self.reference[k]
            ref = [float(ref)] * len(fs) if isinstance(ref, (int, float)) else [float(v) for v in ref]
            out += ref
        return out

    def reduce(self, sims, p, loops):
        spp = self.steps_per_period
        vals = []
        for out, ref in zip(sims, self._refs(loops)):
            e = out["e"][1:].reshape(-1, spp)[-1]
            r = out["r"][1:].reshape(-1, spp)[-1]
            vals.append(0.5 * jnp.log(jnp.sum(e * e) / jnp.sum(r * r)) - math.log(ref))  # ln(||e||/||r|| / ref)
        return _combine(jnp.stack(vals), self.combine, self.temperature)

    def prepared(self, loops):
        fr = TrackingTerm._freqs(self, loops)
        if hasattr(self, "steps_per_period"):
            check_int("steps_per_period", self.steps_per_period, minimum=8)
            check_int("n_periods", self.n_periods, minimum=1)
        if self.combine not in ("mean", "softmax"):
            raise ValueError(f"TrackingTerm combine must be 'mean' or 'softmax', got {self.combine!r}")
        if self.combine == "softmax":
            check_positive("temperature", self.temperature)
        for f in (f for _, fs in fr for f in fs):
            check_positive("freqs_hz", f, unit="Hz")
        if self.reference is not None:
            refs = TrackingTerm._refs(self, loops)
            if len(refs) != sum(len(fs) for _, fs in fr) or not all(math.isfinite(v) and v > 0 for v in refs):
                raise ValueError("TrackingTerm reference must give one positive ratio per loop (or per loop and "
                                 "frequency)")
        return self


@dataclasses.dataclass(frozen=True)
class DFTrackingTerm:
    """``ln |1/(1 + L_1(j 2 pi f))|``, the describing-function estimate of ``||e||_2/||r||_2`` for
    ``r = sin(2 pi f t)`` (first harmonic only: no simulation, cheap to compile), combined over
    loops and frequencies as :class:`TrackingTerm` (same ``freqs_hz``, ``loops``, ``reference``,
    ``combine``, ``temperature``). It neglects the higher harmonics of the reset, so it is a
    good guide only while the reset stays moderate; judge the result with the simulator.

    Parameters
    ----------
    freqs_hz : sequence of float or mapping
        Frequencies in Hz, > 0: a tuple for every loop in ``loops``, or a mapping loop name ->
        tuple of frequencies.
    loops : tuple of str, optional
        Loop names; default None: every loop of the builder (with a mapping ``freqs_hz``: its
        keys).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    reference : mapping, optional
        Loop name -> reference ``|S_1|`` (one number, or a tuple with one per frequency), > 0;
        each value becomes ``ln(|S_1| / reference)``. Default None: plain ``ln |S_1|``.
    combine : str
        ``"mean"`` (default) or ``"softmax"`` (smooth maximum over loops and frequencies).
    temperature : float
        Temperature of ``"softmax"``, > 0; default 0.05.
    name : str
        Key of the term in the result's ``terms``; default ``"tracking_df"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    reference: object = None
    combine: str = "mean"
    temperature: float = 0.05
    name: str = "tracking_df"

    def __call__(self, p, loops):
        from ._loop import open_loop_hosidf_unchecked

        vals = []
        for (k, fs), ref in zip(TrackingTerm._freqs(self, loops), _chunks(TrackingTerm._refs(self, loops),
                                                                        TrackingTerm._freqs(self, loops))):
            for f, rf in zip(fs, ref):
                L = open_loop_hosidf_unchecked(loops[k], jnp.asarray(2 * math.pi * f), 1)
                vals.append(-jnp.log(jnp.abs(1.0 + L)) - math.log(rf))  # e/r ~ S_1 = 1/(1 + L_1), DF
        return _combine(jnp.stack(vals), self.combine, self.temperature)

    def prepared(self, loops):
        return TrackingTerm.prepared(self, loops)


def _combine(v, combine, temperature):
    """The per-frequency values ``v`` as one number: their mean, or a soft maximum
    ``T (logsumexp(v / T) - ln n)`` (-> max as ``T`` -> 0, mean + O(1/T) as ``T`` grows)."""
    if combine == "softmax":
        return temperature * (jax.nn.logsumexp(v / temperature) - math.log(v.shape[0]))
    return jnp.mean(v)


def _chunks(flat, groups):
    out, i = [], 0
    for _, fs in groups:
        out.append(flat[i:i + len(fs)])
        i += len(fs)
    return out


@dataclasses.dataclass(frozen=True)
class StepTerm:
    """Mean step overshoot ``max(y_peak - 1, 0)`` (``kind="overshoot"``) or mean ``ln ITAE``
    (``kind="itae"``) over ``loops``; ``t_end`` seconds per loop (a number or a mapping
    loop name -> seconds), ``n_steps`` steps each.

    Each run starts from rest; the unit step is simulated as ``r = cos(w0 t)``, ``w0 =
    1e-4/t_end`` (within 5e-9 of 1 over the horizon), so that steps and sines share one
    compiled simulator. The peak is refined between samples (:func:`hermite_peak`).

    Parameters
    ----------
    t_end : float or mapping
        Horizon in seconds, > 0: one number for every loop, or a mapping loop name -> seconds.
    loops : tuple of str, optional
        Loop names to simulate; default None: every loop of the builder.
    kind : str
        ``"overshoot"`` (default; ``max(y_peak - 1, 0)``, a fraction, not %) or ``"itae"``
        (``ln ITAE``, ITAE in s^2).
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    n_steps : int
        Simulation steps per run (static), >= 2; default 768 (``dt = t_end / n_steps``).
    method : str
        Simulator method of :func:`cloc_jax.simulate_arrays` (static), ``"interp"`` (default)
        or ``"smooth"``.
    name : str
        Key of the term in the result's ``terms``; default ``"step"``.
    """

    t_end: object
    loops: tuple | None = None
    kind: str = "overshoot"
    weight: float = 1.0
    n_steps: int = 768
    method: str = "interp"
    name: str = "step"

    def _t_end(self, keys):
        if isinstance(self.t_end, (int, float)):
            return [float(self.t_end)] * len(keys)
        te = dict(self.t_end)
        return [float(te[k]) for k in keys]

    def requests(self, loops):
        keys = _select(loops, self.loops)
        # the unit step as r = cos(w0 t) = sin(w0 t + pi/2) with w0 = 1e-4/t_end (|r - 1| < 5e-9 over
        # the horizon), so that steps and sines share one simulator graph; w0 = 0 exactly makes the
        # simulator's gradient NaN (a degenerate reference generator)
        return [SimRequest(k, 1e-4 / te, math.pi / 2, te / self.n_steps, False, self.n_steps, self.method)
                for k, te in zip(keys, self._t_end(keys))]

    def reduce(self, sims, p, loops):
        vals = []
        for out in sims:
            if self.kind == "itae":
                vals.append(jnp.log(itae(out["t"], out["e"])))
            else:
                vals.append(jax.nn.relu(hermite_peak(out["t"], out["y"], out["dy"]) - 1.0))
        return jnp.mean(jnp.stack(vals))

    def prepared(self, loops):
        if self.kind not in ("overshoot", "itae"):
            raise ValueError(f"StepTerm kind must be 'overshoot' or 'itae', got {self.kind!r}")
        keys = _select(loops, self.loops)
        try:
            self._t_end(keys)
        except KeyError as exc:
            raise ValueError(f"StepTerm t_end has no horizon for loop {exc}") from None
        check_int("n_steps", self.n_steps, minimum=2)
        return self


def _run_sims(loops: Mapping[str, Loop], reqs: Sequence[SimRequest], n_bits: int) -> list:
    """Run the requests, one ``lax.map`` (one compiled simulator body) per (n_steps, method)."""
    keys = sorted({r.loop for r in reqs})
    stacked = _stack([loops[k] for k in keys])
    out = [None] * len(reqs)
    groups = {}
    for i, r in enumerate(reqs):
        groups.setdefault((r.n_steps, r.method), []).append(i)
    for (n_steps, method), idx in groups.items():

        def one(loop, omega, phase, dt, warm, n_steps=n_steps, method=method):
            cl = closed_loop(loop)
            k = cl.n_states
            w = jnp.where(warm, omega, 0.0)
            xs = jnp.imag(jnp.linalg.solve(1j * w * jnp.eye(k) - cl.A.astype(jnp.complex128),
                                           cl.B.astype(jnp.complex128)))  # BLS steady state under sin(w t)
            x0 = jnp.where(warm, xs, 0.0)
            ref = Reference(jnp.ones(()), omega, phase, None, kind="sine")
            o = simulate_arrays(loop, ref, n_steps, dt, method=method, n_bits=n_bits, checkpoint=False, delay=0.0,
                                x0=x0)
            return dict(t=o.t, e=o.e, r=o.r, y=o.y, dy=o.dy)

        args = [jnp.asarray([getattr(reqs[i], f) for i in idx], dtype) for f, dtype in
                (("omega", jnp.float64), ("phase", jnp.float64), ("dt", jnp.float64), ("warm", bool))]
        if stacked is not None:
            li = jnp.asarray([keys.index(reqs[i].loop) for i in idx])
            res = jax.lax.map(lambda a: one(jax.tree_util.tree_map(lambda x: x[a[0]], stacked), *a[1:]),
                              (li, *args))
            for j, i in enumerate(idx):
                out[i] = {k: v[j] for k, v in res.items()}
        else:  # loops of different structures: one simulator graph each
            for j, i in enumerate(idx):
                out[i] = one(loops[reqs[i].loop], *(a[j] for a in args))
    return out


@dataclasses.dataclass(frozen=True)
class LoopObjective:
    """A weighted sum of terms (each has ``weight`` and ``name``). Terms that simulate
    (:class:`TrackingTerm`, :class:`StepTerm`) hand their runs to the objective, which runs all
    of them with the same ``n_steps`` as one batch (one compiled simulator body; a step is
    the reference ``cos(w0 t)``, ``w0 = 1e-4/t_end``). ``n_bits`` (static): the most any run needs at the
    start point, plus 3.

    Parameters
    ----------
    terms : sequence of terms
        :class:`PhaseSlopeTerm`, :class:`PhaseMarginTerm`, :class:`TrackingTerm`,
        :class:`DFTrackingTerm`, :class:`StepTerm` (or objects with the same interface), with
        distinct ``name`` and finite ``weight >= 0``; stored as a tuple.
    n_bits : int, optional
        Size (in bits) of the simulator's flow table (static), shared by every simulation.
        Default None: fixed when the objective is prepared at the start point
        (:func:`tune_loop` does this) as 3 + the most any run needs.

    Raises
    ------
    ValueError
        Two terms with the same name, or a weight that is negative or not finite.
    """

    terms: tuple
    n_bits: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "terms", tuple(self.terms))
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"objective terms need distinct names, got {names} (set name=...)")
        for t in self.terms:
            check_finite_scalar(f"weight of term {t.name!r}", t.weight)
            if t.weight < 0:
                raise ValueError(f"weight of term {t.name!r} must be >= 0, got {t.weight}")

    def values(self, p, loops) -> dict:
        sim_terms = [t for t in self.terms if hasattr(t, "requests")]
        reqs, spans = [], {}
        for t in sim_terms:
            r = t.requests(loops)
            spans[t.name] = (len(reqs), len(reqs) + len(r))
            reqs.extend(r)
        sims = _run_sims(loops, reqs, self.n_bits) if reqs else []
        out = {}
        for t in self.terms:
            if t.name in spans:
                a, b = spans[t.name]
                out[t.name] = t.reduce(sims[a:b], p, loops)
            else:
                out[t.name] = t(p, loops)
        return out

    def total(self, values: Mapping):
        return sum(t.weight * values[t.name] for t in self.terms)

    def prepared(self, loops) -> LoopObjective:
        terms = tuple(t.prepared(loops) for t in self.terms)
        reqs = [r for t in terms if hasattr(t, "requests") for r in t.requests(loops)]
        bits = self.n_bits
        if bits is None and reqs:
            bits = 3 + max(int(flow_bits(loops[r.loop], Reference(jnp.ones(()), jnp.asarray(r.omega),
                                                                  jnp.asarray(r.phase), None, kind="sine"), r.dt))
                           for r in reqs)
        return LoopObjective(terms, bits)


# ----------------------------------------------------------------------------- result
@dataclasses.dataclass(frozen=True)
class LoopTuneResult:
    """Result of :func:`tune_loop`: ``params`` (tuned, fixed included), ``start``, loss and its
    terms before/after, ``history`` (per step, smallest loss over the starts), ``steps``,
    ``status`` (``max_steps``, ``converged``, ``interrupted``). ``loops()`` rebuilds the loops.

    Attributes
    ----------
    params : dict
        Parameter name -> value (float) at the best point found, fixed parameters included.
    start : dict
        Parameter name -> start value (float).
    loss, start_loss : float
        Weighted objective at ``params`` and at ``start``.
    terms, start_terms : dict
        Term name -> unweighted term value at ``params`` and at ``start``.
    history : tuple of float
        Per optimizer step, the smallest current loss over the live starts.
    steps : int
        Optimizer steps done (those of a resumed checkpoint included).
    status : str
        ``"max_steps"``, ``"converged"`` (``tol`` met) or ``"interrupted"``.
    free : tuple of str
        The tuned (not fixed) parameter names, in the order of ``params``.
    builder : callable
        The loop builder ``p -> Loop | dict[str, Loop]`` (for a plain ``Loop``, the internal
        builder that sets ``kp``/``gamma``); ``loops()`` calls it. Left out of the repr.
    """

    params: dict
    start: dict
    loss: float
    start_loss: float
    terms: dict
    start_terms: dict
    history: tuple
    steps: int
    status: str
    free: tuple
    builder: Callable = dataclasses.field(repr=False, default=None)

    def loops(self) -> dict:
        return _as_dict(self.builder({k: jnp.asarray(v) for k, v in self.params.items()}))

    def to_dict(self) -> dict:
        return dict(params=self.params, start=self.start, loss=self.loss, start_loss=self.start_loss,
                    terms=self.terms, start_terms=self.start_terms, history=list(self.history), steps=self.steps,
                    status=self.status, free=list(self.free))


# one interrupt class for every tuner (``except cloc_jax.TuneInterrupted`` catches tune_loop's too)
LoopTuneInterrupted = TuneInterrupted


def _as_dict(out) -> dict:
    if isinstance(out, Loop):
        return {"loop": out}
    if isinstance(out, Mapping) and out and all(isinstance(v, Loop) for v in out.values()):
        return {str(k): v for k, v in out.items()}
    raise TypeError(f"the loop builder must return a cloc_jax.Loop or a dict of Loops, got {type(out).__name__}")


@dataclasses.dataclass(frozen=True, eq=False)
class _LoopParams:
    """The builder for a plain ``Loop``: ``kp`` and/or ``gamma`` (one-state reset element) replaced."""

    loop: Loop
    names: tuple

    def __call__(self, p):
        lp = self.loop
        if "kp" in p:
            lp = lp.replace(kp=p["kp"])
        if "gamma" in p:
            lp = lp.replace(reset=dataclasses.replace(lp.reset, A_rho=jnp.reshape(p["gamma"], (1, 1))))
        return lp

    def __eq__(self, other):
        return isinstance(other, _LoopParams) and other.loop is self.loop and other.names == self.names

    def __hash__(self):
        return hash((id(self.loop), self.names))


def _loop_builder(loop: Loop, names):
    bad = [n for n in names if n not in ("kp", "gamma")]
    if bad:
        raise ValueError(f"a plain Loop can tune 'kp' and 'gamma' only (got {bad}); pass a builder function "
                         "p -> Loop for other parameters")
    if "gamma" in names and (loop.reset is None or loop.reset.n_states != 1):
        raise ValueError("'gamma' needs a loop with a one-state reset element")
    return _LoopParams(loop, tuple(names))


# ----------------------------------------------------------------------------- tuner
@dataclasses.dataclass(frozen=True, eq=False)
class LoopObjectiveFunction:
    """``loss(u)`` and ``values(u)`` (per term) in the unconstrained coordinates ``u`` (order of
    ``names``), ``to_p(u)`` the parameter dict, ``u0`` the start; the objective is prepared
    (static ``n_bits`` fixed) at the start point. Two of them are equal when builder,
    objective (by its repr, which spells out every setting) and parameters are, so repeated
    runs of one problem reuse the compiled optimizer chunk."""

    names: tuple
    u0: np.ndarray
    builder: Callable
    objective: LoopObjective
    specs: dict

    def _key(self):
        return (self.names, self.builder, repr(self.objective), repr(sorted(self.specs.items())))

    def __eq__(self, other):
        return isinstance(other, LoopObjectiveFunction) and self._key() == other._key()

    def __hash__(self):
        try:
            return hash(self._key())
        except TypeError:  # an unhashable builder: identity
            return id(self)

    def to_p(self, u):
        return {n: self.specs[n].to_x(u[i]) for i, n in enumerate(self.names)}

    def values(self, u):
        p = self.to_p(u)
        return self.objective.values(p, _as_dict(self.builder(p)))

    def loss(self, u):
        return self.objective.total(self.values(u))

    def __call__(self, u):
        return self.loss(u)


def loop_objective_function(loop_builder_or_loop, objective, params: Mapping) -> LoopObjectiveFunction:
    """The function :func:`tune_loop` minimises (for inspection, gradients checks and custom optimisers)."""
    specs = {str(k): _as_param(str(k), v) for k, v in params.items()}
    names = tuple(specs)
    builder = _loop_builder(loop_builder_or_loop, names) if isinstance(loop_builder_or_loop, Loop) \
        else loop_builder_or_loop
    if not callable(builder):
        raise TypeError("loop_builder_or_loop must be a Loop or a callable p -> Loop")
    if not isinstance(objective, LoopObjective):
        objective = LoopObjective(tuple(objective))
    loops0 = _as_dict(builder({k: jnp.asarray(s.start) for k, s in specs.items()}))
    objective = objective.prepared(loops0)
    u0 = np.array([specs[n].to_u(specs[n].start) for n in names])
    return LoopObjectiveFunction(names, u0, builder, objective, specs)


@functools.lru_cache(maxsize=16)
def _jitted_values(fn: LoopObjectiveFunction):
    return jax.jit(fn.values)


def tune_loop(loop_builder_or_loop, objective, params: Mapping, *, fixed: Sequence[str] = (), steps: int = 60,
              learning_rate: float | None = None, optimizer=None, optimizer_name=None, n_starts: int = 1,
              spread: float = 0.1, seed: int = 0, tol: float | None = None, patience: int = 20, chunk: int = 5,
              callback: Callable | None = None, checkpoint=None, checkpoint_every: int | None = None,
              resume=None) -> LoopTuneResult:
    """Tune loop parameters by gradient descent on ``objective``.

    Parameters
    ----------
    loop_builder_or_loop : callable or Loop
        ``builder(p: dict) -> Loop | dict[str, Loop]`` (pure jnp in ``p``), or a ``Loop``
        (parameters ``kp`` and ``gamma``).
    objective : LoopObjective or sequence of terms
        The weighted sum to minimise; prepared (validated, ``n_bits`` fixed) at the start point.
    params : mapping name -> start value or :class:`Param`
        Every parameter the builder and the terms read, at least one; a plain number gets
        the default bounds of :class:`Param`. Names in ``fixed`` are held.
    fixed : sequence of str
        Names of ``params`` held at their start values (default none); at least one name
        must stay free.
    steps : int
        Optimizer steps, >= 1; default 60.
    learning_rate : float, optional
        Peak learning rate of the default optimizer (Adam on a warm-up + cosine schedule, as
        :func:`cloc_jax.tune_cglp`) in the unconstrained coordinates of :class:`Param`, > 0;
        default 0.03. Not allowed with ``optimizer``.
    optimizer : optax.GradientTransformation, optional
        Any optax optimizer, used instead of the default; default None.
    optimizer_name : str, optional
        A name for a custom ``optimizer`` (required with ``checkpoint`` or ``resume``), as in
        :func:`cloc_jax.tune_cglp`.
    chunk : int
        Steps per jitted chunk, >= 1 (default 5): progress, checkpoints, early stopping and
        Ctrl-C act between chunks.
    n_starts : int
        Starts run at once (vmapped), >= 1; default 1. Start 0 is ``params``.
    spread : float
        Standard deviation of the other starts around start 0, in the unconstrained
        coordinates of the free parameters; default 0.1.
    seed : int
        Seed of those draws (``jax.random.PRNGKey(seed)``), >= 0; default 0.
    tol, patience, callback, checkpoint, checkpoint_every, resume
        As in :func:`cloc_jax.tune_cglp` (defaults ``tol=None``, else > 0; ``patience=20``,
        >= 1); ``checkpoint_every`` (>= 1) needs ``checkpoint``; a resume follows the one
        rule of :mod:`cloc_jax._tune_session` (the same configuration, a state that fits).

    Returns
    -------
    LoopTuneResult

    Raises
    ------
    ValueError
        A setting outside its range, no or unknown parameter names, every name fixed, a
        start outside its bounds, a bad term setting, a NaN/inf objective at the start point,
        ``learning_rate`` with ``optimizer``, a checkpoint of another problem or with contents
        that do not fit the run.
    TypeError
        ``loop_builder_or_loop`` neither a ``Loop`` nor a callable, or a builder that does not
        return a ``Loop`` or a dict of them; ``optimizer`` not an
        ``optax.GradientTransformation``; a count that is not an int.
    FloatingPointError
        The loss or its gradient became NaN/inf at every start.
    cloc_jax.TuneInterrupted
        On Ctrl-C (``cloc_jax.LoopTuneInterrupted`` is the same class); ``.result`` is the
        best :class:`LoopTuneResult` so far (checkpointed if asked).
    """
    require_x64("tune_loop")
    run = check_run_settings(steps=steps, n_starts=n_starts, chunk=chunk, seed=seed, patience=patience,
                             learning_rate=learning_rate, tol=tol, checkpoint=checkpoint,
                             checkpoint_every=checkpoint_every, optimizer=optimizer, optimizer_name=optimizer_name,
                             default_learning_rate=0.03)
    spread = check_real("spread", spread)
    check_range("spread", spread, 0.0, float("inf"), hi_open=True)
    if not isinstance(params, Mapping) or not params:
        raise ValueError("params must be a mapping that names at least one parameter")
    if isinstance(fixed, str):
        raise TypeError(f"fixed must be a sequence of parameter names, got the string {fixed!r} "
                        f"(write fixed=({fixed!r},))")
    specs = {str(k): _as_param(str(k), v) for k, v in params.items()}
    bad = [n for n in fixed if n not in specs]
    if bad:
        raise ValueError(f"fixed names {bad} are not in params {list(specs)}")
    names = list(specs)
    free = tuple(n for n in names if n not in fixed)
    if not free:
        raise ValueError("no parameter left to tune: every name is fixed")
    fn = loop_objective_function(loop_builder_or_loop, objective, specs)
    builder, objective, to_p, u0 = fn.builder, fn.objective, fn.to_p, fn.u0
    start = {n: float(specs[n].start) for n in names}
    mask = np.array([1.0 if n in free else 0.0 for n in names])
    problem = dict(kind="tune_loop", params={n: dataclasses.asdict(specs[n]) for n in names}, free=list(free),
                   objective=repr(objective), spread=spread)
    vals_jit = _jitted_values(fn)

    def result(st: EngineState) -> LoopTuneResult:
        i = st.best_index
        u = u0 if not np.isfinite(st.best_loss[i]) else st.best_U[i]
        p = {k: float(v) for k, v in to_p(jnp.asarray(u)).items()}
        both = [{k: float(v) for k, v in vals_jit(jnp.asarray(x)).items()} for x in (u, u0)]
        tot = [float(objective.total(b)) for b in both]
        return LoopTuneResult(p, dict(start), tot[0], tot[1], both[0], both[1], tuple(st.history), st.step,
                              st.status, free, builder)

    session = TuningSession(run, fn, u0, mask, spread * mask, problem, result,
                            start_error=f"the loop objective is NaN/inf at the start point {start}", resume=resume,
                            name="tune_loop")
    return session.run(callback)
