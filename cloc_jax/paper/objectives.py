"""The loss functions of the paper-example tuner: what "better than the printed CLOC" means.

Two objectives, one per stage of :func:`cloc_jax.tune_paper_cloc`:

- :func:`paper_df_objective` (stage ``"df"``, the default): describing-function terms only,
  no simulation: the DF sensitivity ``|1/(1 + L_1)|`` at bw/20 of each loop against the
  printed CLOC's (soft maximum of the log ratios), the DF phase margin at 100 Hz above the
  PID's + 0.8 deg, floors on the margins at 50 and 200 Hz (the DF has no step response; the
  overshoot is held down through the margins).
- :func:`paper_objective` (stage ``"simulated"``): ``tracking``, ``ln(||e||_2/||r||_2)`` of
  each loop at 1/20 of its bandwidth, simulated with the hard-reset simulator (gradients
  through it); ``step``, mean overshoot over the three loops; ``phase_margin``,
  ``relu(target - PM_100)^2`` (deg^2); ``phase_slope``, the CgLp's ``s^(0.3j)`` loss on
  [omega_l, omega_h].

Each is a :class:`cloc_jax.LoopObjective` over the loops ``{"50": Loop, "100": Loop, "200": Loop}``.
"""

from __future__ import annotations

import numpy as np

from .._loop import open_loop_hosidf
from .._margins import phase_margin
from .._tune_loop import DFTrackingTerm, LoopObjective, PhaseMarginTerm, PhaseSlopeTerm, StepTerm, TrackingTerm
from .design import BANDWIDTHS_HZ, CROSSOVER_RAD_S, OMEGA_H, OMEGA_L, PAPER, paper_example

__all__ = ["DEFAULT_WEIGHTS", "DF_WEIGHTS", "DF_PM_FLOORS_DEG", "paper_objective", "paper_df_objective",
           "df_sensitivity"]

DEFAULT_WEIGHTS = {"tracking": 10.0, "step": 2.0, "phase_margin": 0.1, "phase_slope": 0.01}
DF_WEIGHTS = {"tracking_df": 10.0, "phase_margin": 1.0, "phase_margin_floor": 1.0, "phase_slope": 0.0}
DF_PM_FLOORS_DEG = {"50": 8.0, "200": 38.5}


def paper_objective(*, track_fraction=0.05, reference=None, pm_target_deg=None, pm_margin_deg=0.8, weights=None,
                    bandwidths_hz=BANDWIDTHS_HZ, n_steps=2400, track_periods=3, step_ms_at_100hz=30.0,
                    temperature=0.02, method="interp") -> LoopObjective:
    """The demonstration's objective (module docstring).

    Tracking: ``r = sin(2 pi f t)`` at ``f = track_fraction * bw`` for each bandwidth ``bw``
    (2.5, 5 and 10 Hz by default), ``track_periods`` periods in ``n_steps`` steps, so
    ``dt = 1/(40 bw)`` by default (the reset signal's crossings must be resolved, one per
    step, for the reset instants -- and their gradients -- to be right); with ``reference``
    (``{"50": ratio, ...}``, the printed CLOC's) the values are ``ln(ratio/reference)`` combined
    by a soft maximum (``temperature``), so the loop that improves least leads.
    Steps: ``step_ms_at_100hz * 100/bw`` ms in ``n_steps`` steps. All runs have ``n_steps``
    steps and share one compiled simulator. ``pm_target_deg`` default: the PID's DF phase
    margin at 100 Hz (computed) plus ``pm_margin_deg``.
    """
    unknown = set(weights or {}) - set(DEFAULT_WEIGHTS)
    if unknown:
        raise ValueError(f"weights: unknown term(s) {sorted(unknown)}; allowed {sorted(DEFAULT_WEIGHTS)}")
    w = dict(DEFAULT_WEIGHTS, **(weights or {}))
    if pm_target_deg is None:
        pm_target_deg = phase_margin(paper_example("pid", 100.0)).pm_deg + pm_margin_deg
    keys = [f"{b:g}" for b in bandwidths_hz]
    if n_steps % track_periods:
        raise ValueError(f"n_steps={n_steps} must be a multiple of track_periods={track_periods}")
    t_end = {k: step_ms_at_100hz * 1e-3 * 100.0 / float(b) for k, b in zip(keys, bandwidths_hz)}
    freqs = {k: (track_fraction * float(b),) for k, b in zip(keys, bandwidths_hz)}
    terms = [
        TrackingTerm(freqs, loops=tuple(keys), weight=w["tracking"], steps_per_period=n_steps // track_periods,
                     n_periods=track_periods, method=method, reference=reference,
                     combine="mean" if reference is None else "softmax", temperature=temperature),
        StepTerm(t_end, weight=w["step"], n_steps=n_steps, method=method),
        PhaseMarginTerm(float(pm_target_deg), "100", CROSSOVER_RAD_S, weight=w["phase_margin"]),
    ]
    if w["phase_slope"] > 0:
        terms.append(PhaseSlopeTerm(OMEGA_L, OMEGA_H, PAPER["beta"], PAPER["M"], PAPER["N"], weight=w["phase_slope"]))
    return LoopObjective(tuple(terms))


def paper_df_objective(*, reference, track_fractions=(0.05,), pm_target_deg=None, pm_margin_deg=0.8,
                       pm_floors_deg=None, weights=None, bandwidths_hz=BANDWIDTHS_HZ,
                       temperature=0.02) -> LoopObjective:
    """The describing-function objective of the demonstration's default stage (no simulation).

    ``tracking_df``: soft maximum (``temperature``) over the three loops and the frequencies
    ``track_fractions * bw`` of ``ln(|S_1| / reference)``, ``S_1 = 1/(1 + L_1)``, the DF estimate
    of ``||e||_2/||r||_2`` (:class:`cloc_jax._tune_loop.DFTrackingTerm`), against the printed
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


def df_sensitivity(loops, track_fractions):
    """``{"50": (|S_1(j 2 pi f)|, ...)}`` at ``f = track_fractions * bw`` (the DF reference)."""
    out = {}
    for k, lp in loops.items():
        w = 2 * np.pi * float(k) * np.asarray(track_fractions, float)
        out[k] = tuple(float(v) for v in np.abs(1.0 / (1.0 + np.asarray(open_loop_hosidf(lp, w)))))
    return out


