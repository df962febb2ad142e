"""The loss functions of the paper-example tuner: what "better than the printed CLOC" means.

Two objectives, one per stage of :func:`cloc_jax.tune_paper_cloc`:

- :func:`paper_df_objective` (stage ``"df"``, the default): describing-function terms only,
  no simulation: the DF sensitivity ``|1/(1 + L_1)|`` at bw/20 of each loop against the
  printed CLOC's (soft maximum of the log ratios), the DF phase margin at 100 Hz above the
  PID's + 0.8 deg, floors on the margins at 50 and 200 Hz (the DF has no step response; the
  overshoot is held down through the margins).
- :func:`paper_objective` (stage ``"simulated"``, the built-in result): low-frequency tracking
  against the printed CLOC, the sensitivity peak against the PID, step overshoot, reset chatter,
  base-linear-loop stability and the DF phase margin at 100 Hz, simulated at all three
  bandwidths (one batch; smoothed resets annealed to the hard reset).

Each is a :class:`cloc_jax.LoopObjective` over the loops ``{"50": Loop, "100": Loop, "200": Loop}``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._loop import open_loop_hosidf
from .._margins import phase_margin
from .._references import sine
from .._reset_timing import Smoothed, as_regularization
from .._simulate import flow_bits
from .._tune_objective import Anneal, LoopObjective, run_requests
from .._tune_sim_terms import ChatterTerm, ResetWindowTerm, StepTerm, TrackingTerm
from .._tune_terms import DFTrackingTerm, PhaseMarginTerm, PhaseSlopeTerm, StabilityTerm
from .design import BANDWIDTHS_HZ, CROSSOVER_RAD_S, OMEGA_H, OMEGA_L, PAPER, paper_example

__all__ = ["DEFAULT_WEIGHTS", "SESSION12_WEIGHTS", "DF_WEIGHTS", "DF_PM_FLOORS_DEG", "paper_objective", "paper_df_objective",
           "df_sensitivity", "pid_sensitivity", "pid_step_overshoot", "pid_tracking_ratios", "printed_tracking_ratios"]

#: The built-in result's weights (session 20): the Section V claims against the PID as constraints
#: (``tracking_pid``, ``step_pid`` with ``pid_combine="hinge"``) and the fine-step reset windows.
DEFAULT_WEIGHTS = {"tracking": 4.0, "peak": 4.0, "step": 4.0, "step_pid": 8.0, "chatter": 1.0, "stability": 1.0,
                   "phase_margin": 0.02, "chatter_depth": 0.0, "tracking_pid": 8.0, "chatter_window": 10.0}
#: The weights of the built-in results of sessions 12-19 (with ``pid_combine="softmax"``), the base of
#: the trade-off designs (:data:`cloc_jax.paper.tradeoffs.TRADEOFF_DESIGNS`).
SESSION12_WEIGHTS = {"tracking": 4.0, "peak": 4.0, "step": 4.0, "step_pid": 2.0, "chatter": 1.0, "stability": 1.0,
                     "phase_margin": 0.02, "chatter_depth": 0.0, "tracking_pid": 0.0, "chatter_window": 0.0}
DF_WEIGHTS = {"tracking_df": 10.0, "phase_margin": 1.0, "phase_margin_floor": 1.0, "phase_slope": 0.0}
DF_PM_FLOORS_DEG = {"50": 8.0, "200": 38.5}


def paper_objective(*, reference=None, peak_reference=None, step_reference=None, pid_reference=None, pm_target_deg=None, pm_margin_deg=0.8, weights=None,
                    bandwidths_hz=BANDWIDTHS_HZ, n_steps=2400, track_periods=3, step_ms_at_100hz=30.0,
                    track_hz=(1.0,), track_fractions=(0.05, 0.1), peak_fractions=(0.8, 1.0, 1.25),
                    max_resets=4.0, stability_margin_hz=2.0, temperature=0.05, anneal=None,
                    pid_combine="hinge", window_s=0.01, window_method="interp", window_fractions=()) -> LoopObjective:
    """The simulated objective of the built-in tuned CLOC (stage ``"simulated"``): every number the
    paper's Section V claims about the CLOC, simulated at the three bandwidths.

    All runs have ``n_steps`` steps and run as one batch (:class:`cloc_jax.LoopObjective`), with
    :class:`cloc_jax.Smoothed` resets annealed towards the hard reset by ``anneal`` (default
    :class:`cloc_jax.Anneal` ``(1.0, 1e-3, 0.6)``):

    - ``tracking``: ``ln(||e||/||r||)`` of sine tracking at ``track_hz`` and ``track_fractions``
      times each bandwidth (1 Hz, bw/20, bw/10), ``track_periods`` periods from the base linear
      loop's steady state, against ``reference`` (the printed CLOC's values from the same runs,
      ``{"50": (r1, r2, r3), ...}``), combined by a soft maximum: every loop and frequency has
      to improve;
    - ``peak``: the same at ``peak_fractions`` of each bandwidth (around the sensitivity peak),
      against ``peak_reference`` (the PID's ``|S|`` there), soft maximum: the simulated
      sensitivity peak below the PID's;
    - ``step``: mean step overshoot, ``step_ms_at_100hz * 100/bw`` ms;
    - ``step_pid``: the same runs, each loop's overshoot divided by ``step_reference`` (the PID's,
      :func:`pid_step_overshoot`), combined by ``pid_combine`` (default the hinge: a constraint): every
      bandwidth's overshoot below the PID's
      (the mean alone let the 50 Hz loop overshoot more than the PID while the others fell);
      left out when ``step_reference`` is None;
    - ``tracking_pid``: the ``tracking`` term's runs against ``pid_reference`` (the PID's
      ``||e||/||r||`` there, :func:`pid_tracking_ratios`), combined by ``pid_combine``: the Section V claim
      "lower low-frequency tracking error than the PID" at every loop and frequency (the
      ``tracking`` term's soft maximum against the printed CLOC is ruled by the loops where the
      printed CLOC is far below the PID, 100 and 200 Hz, and does not see the 50 Hz loop's ratio
      to the PID); left out when ``pid_reference`` is None or its weight is 0;
    - ``chatter``: resets per period above ``max_resets`` and unresolved crossings in those runs,
      plus ``weights["chatter_depth"]`` times the depth of the extra crossing pairs
      (:func:`cloc_jax._tune_sim_terms.excess_lobes`: the part with a gradient; 0 by default, as
      the built-in result was tuned);
    - ``chatter_window``: the resets of the ``track_hz`` runs (1 Hz; and ``window_fractions`` of each
      bandwidth) in a window of ``window_s``
      seconds around the first reset of their last period, simulated again at ``window_s / n_steps``
      (:class:`cloc_jax.ResetWindowTerm`: at 1 Hz the runs' 1.25 ms steps hide the bursts of resets
      a few ms after the main crossing that the hard-reset simulator sees at 1e-5 s), above
      ``max_resets / 2`` per window, plus the depth of the extra lobes;
    - ``stability``: the base linear loops' poles left of ``-2 pi stability_margin_hz``;
    - ``phase_margin``: ``relu(target - PM_100)^2``, target the PID's DF phase margin at 100 Hz plus
      ``pm_margin_deg``.

    Parameters
    ----------
    reference, peak_reference : mapping, optional
        Loop name -> tuple of ratios, one per tracking (peak) frequency, > 0; default None:
        plain ``ln`` ratios.
    step_reference : mapping, optional
        Loop name -> overshoot fraction to beat, > 0 (:func:`pid_step_overshoot`); default None:
        no ``step_pid`` term.
    pid_reference : mapping, optional
        Loop name -> tuple of the PID's ratios at the tracking frequencies, > 0
        (:func:`pid_tracking_ratios`); default None: no ``tracking_pid`` term.
    pm_target_deg : float, optional
        Phase-margin target at 100 Hz, degrees; default the PID's plus ``pm_margin_deg``.
    pm_margin_deg : float
        Added to the PID's margin for the default target; default 0.8.
    weights : mapping, optional
        Overrides of :data:`DEFAULT_WEIGHTS` (keys ``tracking, peak, step, step_pid, chatter,
        stability, phase_margin, tracking_pid, chatter_window``, and ``chatter_depth``, a factor inside
        the chatter term).
    bandwidths_hz : tuple
        The loops' bandwidths (default 50, 100, 200).
    n_steps : int
        Steps of every run (static); a multiple of ``track_periods``. Default 2400.
    track_periods : int
        Periods per tracking run, the last one measured; default 3.
    step_ms_at_100hz : float
        Step horizon at 100 Hz, ms, scaled by 100/bw; default 30.
    track_hz, track_fractions, peak_fractions : tuple
        The tracking frequencies (above).
    max_resets : float
        Resets per period in steady tracking that cost nothing; default 4.
    stability_margin_hz : float
        Required distance of the base linear loops' poles from the imaginary axis, Hz; default 2.
    temperature : float
        Soft-maximum temperature of the tracking terms (in ``ln`` ratio); default 0.05.
    anneal : Anneal, optional
        The reset-smoothing schedule (above).
    pid_combine : str
        How the terms against the PID (``step_pid``, ``tracking_pid``) combine their runs:
        ``"hinge"`` (default: constraints, each run costs what it exceeds the PID's value by,
        nothing once below it) or ``"softmax"`` (the worst run leads, and every improvement pays;
        the built-in results of sessions 12-19 and the trade-off designs).
    window_s : float
        Length of the ``chatter_window`` term's windows, s, > 0; default 0.01.
    window_method : ResetTiming or str
        Reset timing of those windows; default ``"interp"`` (the hard reset, as the measurements:
        a cold :class:`cloc_jax.Smoothed` fades the near-tangent re-crossings these loops make,
        :class:`cloc_jax.ResetWindowTerm`); ``None``: the annealed timing of the other runs.
    window_fractions : tuple
        Fractions of each bandwidth (each one of ``track_fractions``) where the ``chatter_window``
        term zooms in too, beside ``track_hz``; default ``()``: the 1 Hz runs only. ``(0.05, 0.1)``
        also windows the bw/20 and bw/10 runs, whose re-crossing pairs 2-3 ms after the main reset
        the tracking runs resolve but the ``chatter`` term (no gradient in its count) did not hold back.

    Returns
    -------
    LoopObjective
    """
    if pid_combine not in ("softmax", "hinge"):
        raise ValueError(f"pid_combine must be 'softmax' or 'hinge', got {pid_combine!r}")
    unknown = set(weights or {}) - set(DEFAULT_WEIGHTS)
    if unknown:
        raise ValueError(f"weights: unknown term(s) {sorted(unknown)}; allowed {sorted(DEFAULT_WEIGHTS)}")
    w = dict(DEFAULT_WEIGHTS, **(weights or {}))
    if pm_target_deg is None:
        pm_target_deg = phase_margin(paper_example("pid", 100.0)).pm_deg + pm_margin_deg
    keys = [f"{b:g}" for b in bandwidths_hz]
    if n_steps % track_periods:
        raise ValueError(f"n_steps={n_steps} must be a multiple of track_periods={track_periods}")
    spp = n_steps // track_periods
    smooth = Smoothed(1.0)
    t_end = {k: step_ms_at_100hz * 1e-3 * 100.0 / float(b) for k, b in zip(keys, bandwidths_hz)}
    unmatched = {float(fr) for fr in window_fractions} - {float(fr) for fr in track_fractions}
    if unmatched:
        raise ValueError(f"window_fractions: {sorted(unmatched)} not among track_fractions={tuple(track_fractions)} "
                         "(a window zooms into a tracking run of the tracking term)")

    def at(hz, fractions):
        """Loop name -> ``hz`` followed by ``fractions`` of its bandwidth, Hz (one expression for every term, so
        the window term's frequencies are the tracking term's bit for bit and their runs are shared)."""
        return {k: tuple(float(f) for f in hz) + tuple(float(fr) * float(b) for fr in fractions)
                for k, b in zip(keys, bandwidths_hz)}

    low, peak, windows = at(track_hz, track_fractions), at((), peak_fractions), at(track_hz, window_fractions)
    both = {k: low[k] + peak[k] for k in keys}
    terms = [
        TrackingTerm(low, loops=tuple(keys), weight=w["tracking"], steps_per_period=spp, n_periods=track_periods,
                     method=smooth, reference=reference, combine="softmax", temperature=temperature),
        TrackingTerm(peak, loops=tuple(keys), weight=w["peak"], steps_per_period=spp, n_periods=track_periods,
                     method=smooth, reference=peak_reference, combine="softmax", temperature=temperature,
                     name="peak"),
        StepTerm(t_end, weight=w["step"], n_steps=n_steps, method=smooth),
        *([] if pid_reference is None or w["tracking_pid"] == 0 else [
            TrackingTerm(low, loops=tuple(keys), weight=w["tracking_pid"], steps_per_period=spp,
                         n_periods=track_periods, method=smooth, reference=dict(pid_reference), combine=pid_combine,
                         temperature=temperature, name="tracking_pid")]),
        *([] if step_reference is None else [
            StepTerm(t_end, weight=w["step_pid"], n_steps=n_steps, method=smooth, reference=dict(step_reference),
                     combine=pid_combine, temperature=temperature, name="step_pid")]),
        ChatterTerm(both, loops=tuple(keys), weight=w["chatter"], steps_per_period=spp, n_periods=track_periods,
                    method=smooth, max_resets=max_resets, depth=w["chatter_depth"]),
        *([] if w["chatter_window"] == 0 else [
            ResetWindowTerm(windows, loops=tuple(keys),
                            weight=w["chatter_window"], steps_per_period=spp, n_periods=track_periods, method=smooth,
                            window=float(window_s), n_steps=n_steps, max_resets=max_resets / 2, depth=1.0,
                            window_method=window_method)]),
        StabilityTerm(margin=2 * np.pi * float(stability_margin_hz), scale=2 * np.pi, weight=w["stability"]),
        PhaseMarginTerm(float(pm_target_deg), "100", CROSSOVER_RAD_S, weight=w["phase_margin"]),
    ]
    return LoopObjective(tuple(terms), anneal=Anneal(1.0, 1e-3, 0.6) if anneal is None else anneal)


def paper_df_objective(*, reference, track_fractions=(0.05,), pm_target_deg=None, pm_margin_deg=0.8,
                       pm_floors_deg=None, weights=None, bandwidths_hz=BANDWIDTHS_HZ,
                       temperature=0.02) -> LoopObjective:
    """The describing-function objective of the demonstration's default stage (no simulation).

    ``tracking_df``: soft maximum (``temperature``) over the three loops and the frequencies
    ``track_fractions * bw`` of ``ln(|S_1| / reference)``, ``S_1 = 1/(1 + L_1)``, the DF estimate
    of ``||e||_2/||r||_2`` (:class:`cloc_jax.DFTrackingTerm`), against the printed
    CLOC's values ``reference`` (``{"50": (s_a, s_b), ...}``), so every loop has to improve;
    ``phase_margin``: ``relu(target - PM_100)^2`` with target the PID's DF phase margin at 100 Hz
    plus ``pm_margin_deg``; ``phase_margin_<bw>``: ``relu(floor - PM_bw)^2`` for the floors
    ``pm_floors_deg`` (default :data:`DF_PM_FLOORS_DEG`: 8 deg at 50 Hz, where the printed CLOC
    has 3 deg and 87 % overshoot, and the printed CLOC's 38.5 deg at 200 Hz), weight
    ``weights["phase_margin_floor"]`` each: the DF has no step response, so the overshoot is held
    down through the margins; ``phase_slope``: the CgLp's ``s^(0.3j)`` loss (weight 0 by default:
    the CgLp's shaping, zeta, eta, omega_r, omega_l, is held in the default stage).
    """
    w = dict(DF_WEIGHTS, **(weights or {}))
    unknown = set(w) - set(DF_WEIGHTS)
    if unknown:
        raise ValueError(f"weights: unknown term(s) {sorted(unknown)}; allowed {sorted(DF_WEIGHTS)}")
    if pm_target_deg is None:
        pm_target_deg = phase_margin(paper_example("pid", 100.0)).pm_deg + pm_margin_deg
    keys = [f"{b:g}" for b in bandwidths_hz]
    freqs = {k: tuple(float(fr) * float(b) for fr in track_fractions) for k, b in zip(keys, bandwidths_hz)}
    terms = [
        DFTrackingTerm(freqs, loops=tuple(keys), weight=w["tracking_df"], reference=reference, combine="softmax",
                       temperature=temperature),
        PhaseMarginTerm(float(pm_target_deg), "100", CROSSOVER_RAD_S, weight=w["phase_margin"]),
    ]
    floors = DF_PM_FLOORS_DEG if pm_floors_deg is None else pm_floors_deg
    for k, v in floors.items():
        if str(k) not in keys:
            raise ValueError(f"pm_floors_deg: no loop at {k} Hz (bandwidths {keys})")
        if w["phase_margin_floor"] > 0:
            terms.append(PhaseMarginTerm(float(v), str(k), 2 * np.pi * float(k), weight=w["phase_margin_floor"],
                                         name=f"phase_margin_{k}"))
    if w["phase_slope"] > 0:
        terms.append(PhaseSlopeTerm(OMEGA_L, OMEGA_H, PAPER["beta"], PAPER["M"], PAPER["N"], weight=w["phase_slope"]))
    return LoopObjective(tuple(terms))


def printed_tracking_ratios(loops, *, track_hz=(1.0,), track_fractions=(0.05, 0.1), n_steps=2400, track_periods=3):
    """``{"50": (ratio at track_hz..., at track_fractions * bw...), ...}``: ``||e||/||r||`` of ``loops`` from
    the very runs of :func:`paper_objective`'s ``tracking`` term (same steps, start, timing at the
    end of its anneal), the reference that term divides by."""
    spp = n_steps // track_periods
    freqs = {k: tuple(float(f) for f in track_hz) + tuple(fr * float(k) for fr in track_fractions) for k in loops}
    term = TrackingTerm(freqs, loops=tuple(loops), steps_per_period=spp, n_periods=track_periods,
                        method=Smoothed(1e-3)).prepared(loops)
    reqs = term.requests(loops)
    bits = 3 + max(int(flow_bits(loops[r.loop], sine(r.omega / (2 * np.pi)), r.dt)) for r in reqs)
    loops_b = {k: jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], v) for k, v in loops.items()}
    sims = run_requests(loops_b, reqs, bits, None, as_regularization(None))
    out, i = {}, 0
    for k, fs in term.freqs(loops):
        vals = []
        for _ in fs:
            e = np.asarray(sims[i]["e"][0, 1:]).reshape(-1, spp)[-1]
            r = np.asarray(sims[i]["r"][0, 1:]).reshape(-1, spp)[-1]
            vals.append(float(np.sqrt(np.sum(e * e) / np.sum(r * r))))
            i += 1
        out[k] = tuple(vals)
    return out


def _abs_sensitivity(loop, w) -> tuple:
    """``(|S_1(j w_i)|, ...)``, ``S_1 = 1/(1 + L_1)`` of ``loop`` at ``w`` rad/s (exact for a linear loop)."""
    return tuple(float(v) for v in np.abs(1.0 / (1.0 + np.asarray(open_loop_hosidf(loop, w)))))


def pid_sensitivity(peak_fractions=(0.8, 1.0, 1.25), bandwidths_hz=BANDWIDTHS_HZ):
    """``{"50": (|S(j 2 pi f)|, ...)}`` of the paper's PID at ``peak_fractions * bw`` (linear: exact)."""
    return {f"{b:g}": _abs_sensitivity(paper_example("pid", float(b)),
                                       2 * np.pi * float(b) * np.asarray(peak_fractions, float))
            for b in bandwidths_hz}


def pid_tracking_ratios(track_hz=(1.0,), track_fractions=(0.05, 0.1), bandwidths_hz=BANDWIDTHS_HZ):
    """``{"50": (ratio at track_hz..., at track_fractions * bw...), ...}``: the paper's PID's
    steady-state ``||e||_2/||r||_2`` at the frequencies of :func:`paper_objective`'s ``tracking``
    term, the reference of its ``tracking_pid`` term. The PID is linear, so the ratio over a
    period of steady sine tracking is ``|S(j 2 pi f)| = |1/(1 + L(j 2 pi f))|`` exactly."""
    out = {}
    for b in bandwidths_hz:
        f = np.asarray(tuple(float(x) for x in track_hz) + tuple(fr * float(b) for fr in track_fractions))
        out[f"{b:g}"] = _abs_sensitivity(paper_example("pid", float(b)), 2 * np.pi * f)
    return out


def pid_step_overshoot(bandwidths_hz=BANDWIDTHS_HZ, step_ms_at_100hz=30.0, n_grid=20000) -> dict:
    """``{"50": overshoot, ...}``: the paper's PID's unit-step overshoot (a fraction) at each
    bandwidth, over ``step_ms_at_100hz * 100/bw`` ms, from the exact linear step response
    ``x(t) = A^-1 (e^{A t} - I) B`` of :func:`cloc_jax.closed_loop` on ``n_grid`` intervals, the
    peak refined by :func:`cloc_jax._metrics.peak_value` with the exact ``dy/dt = C_y (A x + B)``
    (the PID has no reset: its step is exact)."""
    import scipy.linalg

    from .._closed_loop import closed_loop
    from .._metrics import peak_value

    out = {}
    for b in bandwidths_hz:
        cl = closed_loop(paper_example("pid", float(b)))
        A, B = np.asarray(cl.A), np.asarray(cl.B)
        cy, dy = cl.row("y")
        cy, dy = np.asarray(cy), float(dy)
        h = step_ms_at_100hz * 1e-3 * 100.0 / float(b) / n_grid
        phi = scipy.linalg.expm(A * h)
        gam = np.linalg.solve(A, (phi - np.eye(A.shape[0])) @ B)
        xs = np.zeros((n_grid + 1, A.shape[0]))
        for k in range(n_grid):
            xs[k + 1] = phi @ xs[k] + gam
        _, peak = peak_value(h * np.arange(n_grid + 1), xs @ cy + dy, (xs @ A.T + B) @ cy)
        out[f"{b:g}"] = float(max(float(peak) - 1.0, 0.0))
    return out


def df_sensitivity(loops, track_fractions):
    """``{"50": (|S_1(j 2 pi f)|, ...)}`` at ``f = track_fractions * bw`` (the DF reference)."""
    return {k: _abs_sensitivity(lp, 2 * np.pi * float(k) * np.asarray(track_fractions, float))
            for k, lp in loops.items()}


