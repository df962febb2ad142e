"""Objective terms of the loop tuner that simulate: sine tracking, step response, reset chatter.

A simulated term says which runs it needs (:meth:`requests`: loop name, reference, ``dt``, warm
start, step count, reset timing) and reduces their signals to its value (:meth:`reduce`, one
parameter set, pure jnp). The objective (:mod:`cloc_jax._tune_objective`) runs the requests of
all terms and all starts as ONE :func:`cloc_jax.simulate_batch` per (step count, timing) — a
step pays for the crossing search only in the runs that reset in it — and shares identical
requests between terms (:class:`ChatterTerm` reads the runs of the :class:`TrackingTerm` with
the same settings).

- :class:`TrackingTerm`: ``ln(||e||_2/||r||_2)`` of ``r = sin(2 pi f t)`` over the last period,
  each run from the base linear loop's sinusoidal steady state;
- :class:`StepTerm`: step overshoot ``max(y_peak - 1, 0)`` (Hermite-refined peak) or ``ln ITAE``;
- :class:`ChatterTerm`: resets per period of steady sine tracking above the two the describing
  function assumes, and crossings the steps could not resolve: a design may not buy its numbers
  with chattering. With :class:`cloc_jax.Smoothed` timing the reset count is the sum of the
  blend weights (differentiable: a graze pair fades in); with hard resets a count.
- :class:`ResetWindowTerm`: the same count in a short window around the first reset of the last
  period, simulated again at a fine step from the tracking run's state there (a zoom): at low
  frequencies the tracking runs' steps (1.25 ms at 1 Hz) hide the bursts of resets that the
  reset-induced transient produces a few ms after the main crossing.

Reset timing (``method``): a :class:`cloc_jax.ResetTiming` or its shorthand; a
:class:`cloc_jax.Smoothed` temperature is annealed by the objective when it has an
:class:`cloc_jax.Anneal` schedule (one compiled program for every temperature).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._metrics import itae
from ._reset_timing import as_timing
from ._tune_terms import COMBINES, FrequencySet, combine_values, select_loops
from ._validate import check_int, check_positive, is_concrete

__all__ = ["ChatterTerm", "MAX_LOBES", "ResetWindowTerm", "SimRequest", "StepTerm", "TrackingTerm", "excess_lobes", "hermite_peak",
           "timing_key"]


def timing_key(method) -> tuple:
    """``(kind, temperature)`` of a reset timing (hashable; temperature 0.0 unless smoothed)."""
    t = as_timing(method)
    if t.kind == "smooth":
        if not is_concrete(t.temperature):
            raise ValueError("a term's Smoothed temperature must be a number (anneal it with cloc_jax.Anneal)")
        return ("smooth", float(t.temperature))
    return (t.kind, 0.0)


class SimRequest(NamedTuple):
    """One simulation a term asks for: loop name, reference ``sin(omega t + phase)`` (tiny ``omega``,
    ``phase = pi/2``: a unit step), step ``dt`` (s), ``warm`` start on the base linear loop's
    sinusoidal steady state, ``n_steps`` (static) and the reset timing ``(kind, temperature)``.

    ``zoom = (parent, period_steps, settle)`` (default ``()``: none) makes the run a window of
    another request's run, ``parent`` (a :class:`SimRequest` of the same loop and ``omega``): it
    starts at the beginning of the step before the parent's first reset in its last
    ``period_steps`` steps (the start of that stretch when it has none), from the parent's state
    there, with the parent's reference continued (``phase`` and ``warm`` are then ignored), and
    runs ``n_steps`` steps of its own ``dt``. With ``settle`` > 0 that start is first improved by
    ``settle`` fixed-point passes of the half-period map (the window, then the exact linear flow to
    the next half period, sign flipped: :func:`cloc_jax._tune_objective.run_requests`). The
    objective runs the windows after their parents."""

    loop: str
    omega: float
    phase: float
    dt: float
    warm: bool
    n_steps: int
    method: tuple
    zoom: tuple = ()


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



@dataclasses.dataclass(frozen=True)
class TrackingTerm(FrequencySet):
    """``ln(||e||_2/||r||_2)`` for ``r = sin(2 pi f t)``, combined over loops and frequencies.

    ``freqs_hz``: a tuple (the same frequencies for every loop in ``loops``, default all) or a
    mapping loop name -> tuple. Each run: ``n_periods`` periods of ``steps_per_period`` steps
    from the base linear loop's sinusoidal steady state; the last period is measured.
    ``reference`` (optional, mapping loop name -> ratio or tuple of ratios per frequency):
    each value becomes ``ln(ratio / reference)``, the change against a reference design.
    ``combine``: ``"mean"``, ``"softmax"`` (``temperature * ln mean exp(v / temperature)``, a
    smooth maximum: the worst loop/frequency leads) or ``"hinge"`` (with a ``reference``: a
    constraint, the sum over runs of ``temperature * ln(1 + exp(v / temperature))``, what each run's
    ``ln`` ratio exceeds 0 by; a run below its reference costs almost nothing).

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
    method : ResetTiming or str
        Reset timing of the runs (:class:`cloc_jax.Interpolated` by default, ``"interp"``;
        :class:`cloc_jax.Smoothed` with a number as temperature, annealed by the objective's
        :class:`cloc_jax.Anneal` if it has one).
    reference : mapping, optional
        Loop name -> reference ratio (one number, or a tuple with one per frequency), > 0;
        each value becomes ``ln(ratio / reference)``. Default None: plain ``ln(ratio)``.
    combine : str
        ``"mean"`` (default), ``"softmax"`` (smooth maximum over loops and frequencies) or
        ``"hinge"`` (a constraint: every run below its ``reference``; needs one).
    temperature : float
        Temperature of ``"softmax"`` and ``"hinge"``, > 0 (in units of ``ln`` ratio); default 0.05.
    name : str
        Key of the term in the result's ``terms``; default ``"tracking"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    steps_per_period: int = 256
    n_periods: int = 3
    method: object = "interp"
    reference: object = None
    combine: str = "mean"
    temperature: float = 0.05
    name: str = "tracking"

    def requests(self, loops):
        n = self.n_periods * self.steps_per_period
        key = timing_key(self.method)
        return [SimRequest(k, 2 * math.pi * f, 0.0, 1.0 / (f * self.steps_per_period), True, n, key)
                for k, fs in self.freqs(loops) for f in fs]

    def reduce(self, sims, p, loops):
        spp = self.steps_per_period
        vals = []
        for out, ref in zip(sims, self.refs(loops)):
            e = out["e"][1:].reshape(-1, spp)[-1]
            r = out["r"][1:].reshape(-1, spp)[-1]
            vals.append(0.5 * jnp.log(jnp.sum(e * e) / jnp.sum(r * r)) - math.log(ref))  # ln(||e||/||r|| / ref)
        return combine_values(jnp.stack(vals), self.combine, self.temperature)

    def prepared(self, loops):
        _check_tracking_runs(self, loops)
        return self


def _check_tracking_runs(term, loops) -> None:
    """The settings of a term's sine-tracking runs (:class:`TrackingTerm` and the terms that read its
    runs): step and period counts, reset timing, frequencies (and references) against the loops."""
    check_int("steps_per_period", term.steps_per_period, minimum=8)
    check_int("n_periods", term.n_periods, minimum=1)
    timing_key(term.method)
    term.check_frequencies(loops)


def _check_nonnegative(term, *names) -> None:
    """Each named field of ``term`` a finite number >= 0, else a ValueError naming the term and field."""
    for name in names:
        v = getattr(term, name)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)) and v >= 0):
            raise ValueError(f"{type(term).__name__} {name} must be a number >= 0, got {v!r}")


#: Lobes of the reset signal a period holds at most, for :func:`excess_lobes` (static).
MAX_LOBES = 32


def excess_lobes(rl, reset, max_resets):
    """``sum sqrt(h_i / h_max)`` over the ``ceil((n - max_resets) / 2)`` lowest lobes of one period
    of the reset signal (pure jnp, differentiable in ``rl``): the depth of the extra crossings.

    ``rl`` (P,) are the samples of a period (the value at the end of each step), ``reset`` (P,) the
    steps that reset, ``n`` their number. The lobes are the stretches between consecutive resets
    (the one before the first and the one after the last are one lobe: the period wraps), each of
    height ``h_i = max |rl|`` over it. A pair of resets beyond the main ones is born where the
    signal dips across zero and back: the lobe between them is the dip's depth, which falls
    continuously to 0 as the pair merges and vanishes (its two neighbours become one lobe: ``n``
    falls by 2, hence half the excess). So this measure is continuous where the reset count jumps,
    and its gradient says how to make an extra pair vanish; the count itself is flat in the
    parameters once the resets are hard. ``sqrt``: the nearer a pair is to vanishing, the steeper
    the descent to it. Lobes beyond :data:`MAX_LOBES` are not seen."""
    reset = reset.astype(jnp.int32)
    n = jnp.sum(reset)
    seg = jnp.cumsum(reset)  # a reset step's sample (the end of the step) opens the next lobe
    seg = jnp.where(seg >= n, 0, seg)  # after the last reset: the first lobe again (the period wraps)
    seg = jnp.minimum(seg, MAX_LOBES - 1)
    a = jnp.abs(rl)
    # each lobe's height is its largest sample: found without derivative, then taken by a sum (the
    # derivative of a scatter-max is NaN for an empty segment's -inf)
    top = jax.ops.segment_max(jax.lax.stop_gradient(a), seg, num_segments=MAX_LOBES)
    at = jax.lax.stop_gradient(a) == top[seg]
    cnt = jax.ops.segment_sum(at.astype(a.dtype), seg, num_segments=MAX_LOBES)
    h = jax.ops.segment_sum(jnp.where(at, a, 0.0), seg, num_segments=MAX_LOBES) / jnp.maximum(cnt, 1.0)
    exists = (jnp.arange(MAX_LOBES) < jnp.maximum(n, 1)) & (cnt > 0)
    h = jnp.where(exists, h, jnp.inf)  # lobes that do not exist
    h_max = jnp.max(jnp.where(jnp.isfinite(h), h, 0.0))
    low = jnp.sort(h)
    rank = jnp.arange(MAX_LOBES)
    take = (rank < jnp.ceil((n - max_resets) / 2)) & jnp.isfinite(low)
    ratio = jnp.where(take, low, 0.0) / jnp.where(h_max > 0, h_max, 1.0)
    pos = take & (ratio > 0)  # sqrt(0) = 0, without its infinite derivative
    return jnp.sum(jnp.where(pos, jnp.sqrt(jnp.where(pos, ratio, 1.0)), 0.0))


@dataclasses.dataclass(frozen=True)
class ChatterTerm(FrequencySet):
    """Reset chatter in steady sine tracking: ``relu(resets in the last period - max_resets)^2 +
    crossings the steps could not resolve + depth * excess lobes``, averaged over loops and
    frequencies.

    The runs are those of a :class:`TrackingTerm` with the same ``freqs_hz``, ``loops``,
    ``steps_per_period``, ``n_periods`` and ``method`` (the objective runs them once). The
    reset count is the sum of the reset weights (1 for a hard reset; the blend ``lam`` of
    :class:`cloc_jax.Smoothed`, which fades in a graze pair, so the count is differentiable
    there); the unresolved crossings (``SimArrays.n_extra``: a pair hidden in a step, a
    re-crossing right after a jump that would matter) are a count, with no gradient: keep the
    steps fine enough that it is zero.

    Parameters
    ----------
    freqs_hz : sequence of float or mapping
        As :class:`TrackingTerm` (Hz, > 0).
    loops : tuple of str, optional
        As :class:`TrackingTerm`.
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    steps_per_period, n_periods, method
        As :class:`TrackingTerm` (defaults 256, 3, ``"interp"``).
    max_resets : float
        Resets per period that cost nothing, >= 0; default 2 (the describing function's two).
    depth : float
        Weight (>= 0) of :func:`excess_lobes` of the last period, the part of the term with a
        gradient: the count and the unresolved crossings are flat in the parameters once the
        resets are hard (the annealed runs end there), so without it the descent cannot remove a
        crossing pair. Default 0 (the count alone, as the built-in result was tuned).
    name : str
        Key of the term in the result's ``terms``; default ``"chatter"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    steps_per_period: int = 256
    n_periods: int = 3
    method: object = "interp"
    max_resets: float = 2.0
    depth: float = 0.0
    name: str = "chatter"
    reference = None
    combine = "mean"
    temperature = 0.05

    def requests(self, loops):
        return TrackingTerm.requests(self, loops)

    def reduce(self, sims, p, loops):
        spp = self.steps_per_period
        vals = []
        for out in sims:
            count = jnp.sum(out["reset_weight"].reshape(-1, spp)[-1])
            unresolved = jnp.sum(out["n_extra"].reshape(-1, spp)[-1]).astype(jnp.float64)
            v = jax.nn.relu(count - self.max_resets) ** 2 + unresolved
            if self.depth:
                v = v + self.depth * excess_lobes(out["rl"][1:].reshape(-1, spp)[-1],
                                                  out["reset"].reshape(-1, spp)[-1], self.max_resets)
            vals.append(v)
        return jnp.mean(jnp.stack(vals))

    def prepared(self, loops):
        _check_tracking_runs(self, loops)
        _check_nonnegative(self, "max_resets", "depth")
        return self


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
    method : ResetTiming or str
        Reset timing of the runs, as :class:`TrackingTerm` (default ``"interp"``).
    reference : float or mapping, optional
        The value to beat per loop (one number for every loop, or a mapping loop name ->
        number): an overshoot fraction > 0 (e.g. a PID's), each loop's value becomes
        ``overshoot / reference`` (1 = as the reference); with ``kind="itae"`` an ITAE in s^2
        > 0, the value ``ln(ITAE / reference)``. Default None: the plain values.
    combine : str
        ``"mean"`` (default), ``"softmax"`` over the loops (the smooth maximum of
        :class:`TrackingTerm`: the worst loop leads; with a ``reference``, every loop has to
        beat its own) or ``"hinge"`` (a constraint, needs a ``reference``: the sum over the loops
        of the smooth ``max(v - 1, 0)`` for overshoot ratios, ``max(v, 0)`` for ``ln`` ITAE ratios).
    temperature : float
        Temperature of ``"softmax"`` and ``"hinge"``, > 0, in the values' units; default 0.05.
    name : str
        Key of the term in the result's ``terms``; default ``"step"``.
    """

    t_end: object
    loops: tuple | None = None
    kind: str = "overshoot"
    weight: float = 1.0
    n_steps: int = 768
    method: object = "interp"
    reference: object = None
    combine: str = "mean"
    temperature: float = 0.05
    name: str = "step"

    def _refs(self, keys):
        if self.reference is None:
            return None
        if isinstance(self.reference, (int, float)):
            return [float(self.reference)] * len(keys)
        ref = dict(self.reference)
        return [float(ref[k]) for k in keys]

    def _t_end(self, keys):
        if isinstance(self.t_end, (int, float)):
            return [float(self.t_end)] * len(keys)
        te = dict(self.t_end)
        return [float(te[k]) for k in keys]

    def requests(self, loops):
        keys = select_loops(loops, self.loops)
        key = timing_key(self.method)
        # the unit step as r = cos(w0 t) = sin(w0 t + pi/2) with w0 = 1e-4/t_end (|r - 1| < 5e-9 over
        # the horizon), so that steps and sines share one simulator graph; w0 = 0 exactly makes the
        # simulator's gradient NaN (a degenerate reference generator)
        return [SimRequest(k, 1e-4 / te, math.pi / 2, te / self.n_steps, False, self.n_steps, key)
                for k, te in zip(keys, self._t_end(keys))]

    def reduce(self, sims, p, loops):
        refs = self._refs(select_loops(loops, self.loops))
        vals = []
        for i, out in enumerate(sims):
            if self.kind == "itae":
                v = jnp.log(itae(out["t"], out["e"]))
                vals.append(v if refs is None else v - math.log(refs[i]))
            else:
                v = jax.nn.relu(hermite_peak(out["t"], out["y"], out["dy"]) - 1.0)
                vals.append(v if refs is None else v / refs[i])
        # a run as good as its reference: ln ratio 0 (ITAE), overshoot ratio 1
        at = 1.0 if self.kind == "overshoot" else 0.0
        return combine_values(jnp.stack(vals), self.combine, self.temperature, at)

    def prepared(self, loops):
        if self.kind not in ("overshoot", "itae"):
            raise ValueError(f"StepTerm kind must be 'overshoot' or 'itae', got {self.kind!r}")
        keys = select_loops(loops, self.loops)
        timing_key(self.method)
        try:
            self._t_end(keys)
        except KeyError as exc:
            raise ValueError(f"StepTerm t_end has no horizon for loop {exc}") from None
        check_int("n_steps", self.n_steps, minimum=2)
        for te in self._t_end(keys):
            check_positive("t_end", te, unit="s")
        if self.combine not in COMBINES:
            raise ValueError(f"StepTerm combine must be one of {COMBINES}, got {self.combine!r}")
        if self.combine != "mean":
            check_positive("temperature", self.temperature)
        if self.combine == "hinge" and self.reference is None:
            raise ValueError("StepTerm combine='hinge' needs a reference (the value each loop has to stay below)")
        try:
            refs = self._refs(keys)
        except KeyError as exc:
            raise ValueError(f"StepTerm reference has no value for loop {exc}") from None
        except (TypeError, ValueError):
            raise ValueError(f"StepTerm reference must be a number or a mapping loop name -> number, "
                             f"got {self.reference!r}") from None
        for r in refs or ():
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"StepTerm reference must be finite and > 0 (an overshoot fraction or an "
                                 f"ITAE in s^2), got {r!r}")
        return self


@dataclasses.dataclass(frozen=True)
class ResetWindowTerm(FrequencySet):
    """Resets in a fine-step window around the main reset of steady sine tracking:
    ``relu(resets in the window - max_resets) + depth * excess lobes``, averaged over loops and
    frequencies (linear in the count, not squared as :class:`ChatterTerm`: a burst at the window's
    fine step holds hundreds of resets).

    Why: after the main reset of a period (the zero crossing of the reset signal) the reset
    jump excites the loop, and a few milliseconds later its transient can bring the reset signal
    back across zero, graze it, or slide along it (a reset every step, a Zeno-like burst whose
    count grows as the step shrinks). At low reference frequencies the tracking runs' steps
    (``1 / (f steps_per_period)``: 1.25 ms at 1 Hz for 800 steps a period) hold the whole burst in
    one or two steps, where the simulator acts on one crossing per step: the burst that the
    hard-reset simulator shows at ``dt = 1e-5`` s (54 resets a period) costs such a run almost
    nothing. This term zooms in: for each tracking run (the runs of a :class:`TrackingTerm` with the
    same ``freqs_hz``, ``loops``, ``steps_per_period``, ``n_periods`` and ``method``, shared with it)
    it simulates ``window`` seconds again with ``n_steps`` steps (``dt = window / n_steps``), from the
    run's exact state at the beginning of the step before its first reset in the last period, the
    reference continued (:class:`SimRequest` ``zoom``). The flow between resets is exact in both runs,
    so the window is the tracking run's own trajectory, seen at the finer step. The window starts
    with the :class:`cloc_jax.Regularization`'s memory (dwell time, running peak) empty.

    The count is the sum of the reset weights (as :class:`ChatterTerm`: the blend of a
    :class:`cloc_jax.Smoothed` reset fades a graze pair in); ``depth`` adds :func:`excess_lobes` of
    the window (its first and last stretch taken as one lobe, as the wrap of a period: the lobes
    beyond ``max_resets`` are the ones between extra resets), the part with a gradient. A reset
    loop's window normally holds the main reset and, in the paper's loops, one re-crossing 2-3 ms
    later: ``max_resets = 2`` per half period is the "at most 4 resets per period" of the paper
    example's claims. Unresolved crossings (``n_extra``) are not counted: at 1 Hz the paper's loops
    re-cross within microseconds of the main crossing (a wiggle of 1e-4 of the signal's peak),
    unresolvable at any step the window affords.

    Parameters
    ----------
    freqs_hz : sequence of float or mapping
        As :class:`TrackingTerm` (Hz, > 0).
    loops : tuple of str, optional
        As :class:`TrackingTerm`.
    weight : float
        Weight of this term in the objective, >= 0; default 1.
    steps_per_period, n_periods, method
        Of the tracking runs, as :class:`TrackingTerm` (defaults 256, 3, ``"interp"``).
    window_method : ResetTiming or str, optional
        Reset timing of the windows; default None: ``method``. A cold :class:`cloc_jax.Smoothed`
        still fades a crossing whose local parabola puts a graze partner within a few temperatures
        of a step, and the re-crossings of the paper's loops are that tangent: on a tuned design
        ``Smoothed(1e-3)`` gave the 200 Hz loop's window weights 1 + 0.0015 where the hard reset
        (:class:`cloc_jax.Interpolated`) resets three times, as the hard-reset simulator does.
    settle : int
        Fixed-point passes (static, >= 0; default 0) that carry the window's start towards the
        reset orbit: the window is simulated, the state at its end flows exactly (base linear loop,
        no reset) to the same phase half a period later and is sign-flipped (a sine-tracking orbit
        is half-wave symmetric), and that is the next start; the map contracts by the base linear
        loop's decay over half a period. The tracking run's own state is off the orbit where its
        coarse steps hid crossings of the previous half period; on the paper's tuned loops at
        1 Hz the passes changed nothing measurable (the windows' resets fell in the same steps
        with 0, 1 and 3 passes), so the default spares their cost. Assumes the reset signal keeps
        its sign between the window's end and the next start (true of a period with its resets in
        the window).
    window : float
        Length of the window in seconds, > 0; default 0.01 (the paper's loops' bursts lie within
        5 ms of the main crossing at 50-200 Hz).
    n_steps : int
        Steps of the window (static), >= 8; default 2400 (the paper objective's runs: one step count
        for all runs keeps the simulations to two batches).
    max_resets : float
        Resets in the window that cost nothing, >= 0; default 2.
    depth : float
        Weight (>= 0) of :func:`excess_lobes` of the window; default 1.
    name : str
        Key of the term in the result's ``terms``; default ``"chatter_window"``.
    """

    freqs_hz: object
    loops: tuple | None = None
    weight: float = 1.0
    steps_per_period: int = 256
    n_periods: int = 3
    method: object = "interp"
    window: float = 0.01
    n_steps: int = 2400
    max_resets: float = 2.0
    depth: float = 1.0
    window_method: object = None
    settle: int = 0
    name: str = "chatter_window"
    reference = None
    combine = "mean"
    temperature = 0.05

    def requests(self, loops):
        parents = TrackingTerm.requests(self, loops)
        dt = float(self.window) / self.n_steps
        key = timing_key(self.method if self.window_method is None else self.window_method)
        return parents + [SimRequest(r.loop, r.omega, 0.0, dt, False, self.n_steps, key,
                                     (r, self.steps_per_period, int(self.settle))) for r in parents]

    def reduce(self, sims, p, loops):
        vals = []
        for out in sims[len(sims) // 2:]:
            v = jax.nn.relu(jnp.sum(out["reset_weight"]) - self.max_resets)
            if self.depth:
                v = v + self.depth * excess_lobes(out["rl"][1:], out["reset"], self.max_resets)
            vals.append(v)
        return jnp.mean(jnp.stack(vals))

    def prepared(self, loops):
        _check_tracking_runs(self, loops)
        check_int("n_steps", self.n_steps, minimum=8)
        check_int("settle", self.settle, minimum=0)
        check_positive("window", self.window, unit="s")
        _check_nonnegative(self, "max_resets", "depth")
        if self.window_method is not None:
            timing_key(self.window_method)
        return self
