"""The loop tuner on the paper's Section V example: the CLOC at 50, 100 and 200 Hz bandwidth.

Starting from the printed CLOC (zeta = 3.314, eta = 7.714, gamma = 0, omega_r = omega_l,
omega_f = 10 omega_h, M = N = 8, kappa not printed: :func:`cloc_jax.default_kappa`), the
controller's parameters are tuned (:func:`cloc_jax.tune_loop`) so that, at the three bandwidths
of the paper's step figure, the low-frequency tracking error and the step overshoot fall
while the DF phase margin at 100 Hz stays at least the PID's. As in the paper, the bandwidth
is changed by kp alone: for every parameter value kp is set by :func:`cloc_jax.set_bandwidth`
(``|L_1(j 2 pi bw)| = 1``), so the three loops always cross over at exactly 50, 100 and 200 Hz
and kp is not a free parameter here (tuning it would move the bandwidths).

Two stages (``tune_paper_cloc(stage=...)``), their objectives in :mod:`cloc_jax.paper.objectives`:

- ``"df"`` (default, :func:`~cloc_jax.paper.objectives.paper_df_objective`): describing-function
  terms only, no simulation. Free: gamma, kappa and the linear corners omega_d, omega_t,
  omega_i, each within a factor e^1.2 of the printed value (the shaping filter is held: the DF
  stops predicting the simulated loop when it moves, measured below).
- ``"simulated"`` (:func:`~cloc_jax.paper.objectives.paper_objective`): tracking and step
  overshoot simulated with the hard-reset simulator, gradients through it. Minutes of
  compilation and seconds per step on a 2-core CPU: a refinement, not the default.

The before/after numbers of :func:`measure_paper_loops` are computed apart from the loss,
with the hard-reset simulator (``cloc_jax.simulate``, ``method="interp"`` by default), the
library's step metrics, ``cloc_jax.sensitivity_sweep`` (settle time from the loop's slowest
pole) and the grid + Newton :func:`cloc_jax.phase_margin`.
"""


from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .._bandwidth import set_bandwidths
from .._lti import named_lti
from .._margins import phase_margin
from .._tune_loop import tune_loop
from .._tune_params import Param
from .._tune_terms import StabilityTerm
from .._validate import check_int, check_positive, check_range
from .design import BANDWIDTHS_HZ, PAPER, paper_cloc, paper_example, paper_start
from .objectives import (
    df_sensitivity,
    paper_df_objective,
    paper_objective,
    pid_sensitivity,
    pid_step_overshoot,
    pid_tracking_ratios,
    printed_tracking_ratios,
)

__all__ = ["DEFAULT_FREE_DF", "DEFAULT_FREE_LOOP", "measure_paper_loops", "paper_cloc_builder", "paper_tuning_problem",
           "tune_paper_cloc"]

DEFAULT_FREE_LOOP = ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_d", "omega_t", "omega_i")
DEFAULT_FREE_DF = ("gamma", "kappa", "omega_d", "omega_t", "omega_i")


def paper_cloc_builder(bandwidths_hz=BANDWIDTHS_HZ, M: int = PAPER["M"], N: int = PAPER["N"], *,
                       plant=None) -> Callable:
    """The paper's CLOC structure as a loop builder ``p -> {"50": Loop, "100": Loop, "200": Loop}``.

    :func:`cloc_jax.paper_cloc` with the parameters ``p`` (any of ``zeta, eta, gamma, omega_r,
    kappa, omega_f, omega_l, omega_d, omega_t, omega_i``; rad/s; the others printed), on
    ``plant`` (default the paper's ``1/s^2``), kp set for each bandwidth by
    :func:`cloc_jax.set_bandwidth`. Pure jnp in ``p``; two builders of the same settings and plant
    compare equal, so repeated tuning runs share their compiled programs.

    Parameters
    ----------
    bandwidths_hz : sequence of float or None
        Crossovers in Hz (each > 0), one loop per bandwidth keyed ``f"{bw:g}"``; default 50, 100
        and 200. ``None``: the builder returns the single loop at kp = 1.
    M, N : int
        Numbers of zeros / poles of the shaping filter (static), >= 1; default 8.
    plant : LTI or anything :func:`cloc_jax.as_lti` accepts, optional
        The plant (SISO, continuous; python-control systems included); default None: the
        paper's :func:`~cloc_jax.paper.design.mass_plant`. An input delay is kept (the
        frequency-domain terms model it; the simulated terms refuse it).

    Returns
    -------
    callable
        ``builder(p) -> dict[str, Loop]`` (or a ``Loop`` when ``bandwidths_hz`` is None).

    Raises
    ------
    ValueError
        A bandwidth that is not > 0, an empty list of bandwidths, ``M`` or ``N`` < 1.
    TypeError
        A plant that is not a SISO system, a non-integer ``M`` or ``N``.

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> from cloc_jax.paper.tuning import paper_cloc_builder
    >>> build = paper_cloc_builder(plant=cloc_jax.tf([1.0], [1.0, 10.0, 0.0]))
    >>> sorted(build({"zeta": 3.5}), key=float)
    ['50', '100', '200']
    """
    M = check_int("M", M, minimum=1)
    N = check_int("N", N, minimum=1)
    if bandwidths_hz is None:
        bws = None
    else:
        bws = tuple(float(b) for b in bandwidths_hz)
        check_positive("bandwidths_hz", np.asarray(bws))
        if not bws:
            raise ValueError("bandwidths_hz must name at least one bandwidth (or be None)")
    return _PaperCLOCBuilder(bws, M, N, None if plant is None else named_lti("plant", plant))


@dataclasses.dataclass(frozen=True, eq=False)
class _PaperCLOCBuilder:
    """:func:`paper_cloc_builder`'s builder; equal (and hashed) by value, the plant by its matrices."""

    bandwidths: tuple | None
    M: int
    N: int
    plant: object = None

    def _key(self):
        pl = None
        if self.plant is not None:
            pl = tuple((np.asarray(a).shape, np.asarray(a, np.float64).tobytes())
                       for a in jax.tree_util.tree_leaves(self.plant))
            pl = (jax.tree_util.tree_structure(self.plant), pl)
        return (self.bandwidths, self.M, self.N, pl)

    def __eq__(self, other):
        return isinstance(other, _PaperCLOCBuilder) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def __call__(self, p):
        loop = paper_cloc(None, M=self.M, N=self.N, **p)  # built once, kp scaled per bandwidth
        if self.plant is not None:
            loop = loop.replace(plant=self.plant)
        if self.bandwidths is None:
            return loop
        # one frequency-vectorised DF evaluation for every bandwidth (one copy in a traced gradient)
        return dict(zip((f"{b:g}" for b in self.bandwidths), set_bandwidths(loop, self.bandwidths)))


def measure_paper_loops(loops: Mapping, *, track_fractions=(0.05, 0.1), track_hz=(1.0,), step_ms_at_100hz=30.0,
                        step_n_steps=6000, dt_track_per_bw=1 / 40, dt_max=1e-5, method="interp") -> dict:
    """Hard-reset measurements of ``{"50": Loop, ...}`` (keys: bandwidth in Hz): DF phase margin
    (:func:`cloc_jax.phase_margin`), step overshoot / ITAE / settling time / resets
    (``cloc_jax.simulate`` + ``step_metrics``, ``step_n_steps`` steps over ``step_ms_at_100hz *
    100/bw`` ms: dt = 1e-5 s at 50 Hz with the defaults), and ``||e||_2/||r||_2``, resets per
    period and multiple-crossing steps (``cloc_jax.sensitivity_sweep``, settle time from the
    loop's slowest pole) at ``track_fractions * bw`` and at ``track_hz``, with
    ``dt <= min(dt_track_per_bw / bw, dt_max)`` (default ``dt_max`` 1e-5 s: a reset pair that
    grazes zero lasts tens of microseconds in these loops, and coarser steps do not see it).
    ``bls_stable``: every pole of the base linear closed loop in the open left half-plane."""
    from .._closed_loop import closed_loop
    from .._metrics import step_metrics
    from .._references import step
    from .._simulate import simulate
    from .._sweep import sensitivity_sweep

    out = {}
    for key, loop in loops.items():
        bw = float(key)
        pm = phase_margin(loop)
        t_end = step_ms_at_100hz * 1e-3 * 100.0 / bw
        freqs = sorted({float(f) for f in track_hz} | {float(fr * bw) for fr in track_fractions})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = simulate(loop, step(), t_end, t_end / step_n_steps, method=method)
            sm = step_metrics(res)
            trk = {}
            for f in freqs:  # one sweep per frequency: each gets dt <= min(dt_track_per_bw / bw, dt_max)
                spp = int(math.ceil(1.0 / (f * min(dt_track_per_bw / bw, dt_max)) / 8.0 - 1e-9)) * 8
                sw = sensitivity_sweep(loop, [f], steps_per_period=spp, method=method)
                trk[f"{f:g}"] = dict(ratio=float(sw.ratio[0]), converged=bool(sw.converged[0]),
                                     n_periods=int(sw.n_periods), steps_per_period=spp, dt_s=1.0 / (f * spp),
                                     resets_per_period=int(sw.resets_per_period[0]),
                                     multiple_crossings=int(sw.n_multiple_crossings[0]))
        bls = bool(np.all(np.linalg.eigvals(np.asarray(closed_loop(loop).A)).real < 0))
        out[key] = dict(
            bls_stable=bls, dt_step_s=t_end / step_n_steps,
            phase_margin_deg=float(pm.pm_deg), crossover_hz=float(pm.crossover_hz), overshoot=float(sm.overshoot),
            itae=float(sm.itae), settling_time_s=float(sm.settling_time), rise_time_s=float(sm.rise_time),
            n_resets_step=int(res.n_resets), multiple_crossing_steps=int(res.n_multiple_crossings),
            tracking=trk, warnings=sorted({str(c.message)[:200] for c in caught}),
        )
    return out


def paper_tuning_problem(stage: str = "df", *, steps: int | None = None, learning_rate: float | None = None,
                         free=None, kappa=None, weights=None, pm_target_deg=None,
                         trust_factor: float | None = math.exp(1.2), relative: bool = True,
                         objective_kw: Mapping | None = None, bandwidths_hz=BANDWIDTHS_HZ,
                         measure_printed: bool = False, start="printed") -> dict:
    """What :func:`tune_paper_cloc` minimises, without running it (benchmarks, custom optimisers).

    Parameters
    ----------
    stage : str
        ``"df"`` (default) or ``"simulated"``, as :func:`tune_paper_cloc`.
    steps, learning_rate, free, kappa, weights, pm_target_deg, trust_factor, relative, objective_kw
        As :func:`tune_paper_cloc` (same defaults and ranges).
    bandwidths_hz : sequence of float
        The loops of the simulated stage, Hz; default 50, 100, 200. It must contain 100 (the
        phase-margin term's loop); one bandwidth makes a cheaper objective of the same terms.
        The DF stage needs the default three (its phase-margin floors).
    measure_printed : bool
        Also measure the printed loops (:func:`measure_paper_loops`, minutes); default False.
    start : str or mapping
        As :func:`tune_paper_cloc`.

    Returns
    -------
    dict
        ``builder`` (:func:`paper_cloc_builder`), ``objective`` (a :class:`cloc_jax.LoopObjective`),
        ``specs`` (name -> :class:`cloc_jax.Param`, every parameter; its start values those of
        ``start``, its bounds those of the printed CLOC), ``fixed`` (the held names),
        ``steps``, ``learning_rate``, ``tune_kw`` (the stage's defaults of ``chunk``, ``n_starts``,
        ``spread``), ``track_fraction``, ``printed_loops``, ``out`` (``reference_df`` in the DF
        stage, ``wall_measure_printed_s``) and ``measured`` (``{"printed": ...}`` with
        ``measure_printed``). ``cloc_jax.loop_objective_function(builder, objective, specs,
        steps=steps)`` is then the function of the tuner's unconstrained coordinates.

    Raises
    ------
    ValueError
        As :func:`tune_paper_cloc`; ``bandwidths_hz`` without 100 Hz, or not the default three in
        the DF stage.
    """
    if stage not in ("df", "simulated"):
        raise ValueError(f"stage must be 'df' or 'simulated', got {stage!r}")
    steps = (2000 if stage == "df" else 150) if steps is None else steps
    learning_rate = 0.05 if learning_rate is None else learning_rate
    free = (DEFAULT_FREE_DF if stage == "df" else DEFAULT_FREE_LOOP) if free is None else tuple(free)
    if trust_factor is not None:
        check_range("trust_factor", trust_factor, 1.0, float("inf"), lo_open=True, hi_open=True)
    steps = check_int("steps", steps, minimum=1)  # checked here: measuring the printed loops takes minutes
    check_positive("learning_rate", learning_rate)
    bws = tuple(float(b) for b in bandwidths_hz)
    if 100.0 not in bws:
        raise ValueError(f"bandwidths_hz must contain 100 (the phase-margin term's loop), got {list(bws)}")
    if stage == "df" and bws != tuple(BANDWIDTHS_HZ):
        raise ValueError(f"the DF stage needs bandwidths_hz={BANDWIDTHS_HZ} (its phase-margin floors), got {list(bws)}")
    printed = paper_start(kappa)
    qmax = 1e7 ** (1 / 7)  # every corner of Q below 1e6 omega_h (as tune_cglp's max_corner)
    specs = {"gamma": Param(printed["gamma"], -1.0, 1.0)}
    for n in ("zeta", "eta"):
        lo, hi = (1.0, qmax) if trust_factor is None else (max(1.0, printed[n] / trust_factor),
                                                          min(qmax, printed[n] * trust_factor))
        specs[n] = Param(printed[n], lo, hi)
    for n in ("omega_r", "kappa", "omega_f", "omega_l", "omega_d", "omega_t", "omega_i"):
        specs[n] = Param(printed[n], 0.0, None) if trust_factor is None else \
            Param(printed[n], printed[n] / trust_factor, printed[n] * trust_factor)
    specs = {n: specs[n] for n in printed}
    unknown = [n for n in free if n not in specs]
    if unknown:
        raise ValueError(f"free: unknown parameter(s) {unknown}; allowed {list(specs)}")
    fixed = tuple(n for n in specs if n not in free)
    _check_start(start, stage, specs, free)  # before the minutes of reference runs
    builder = paper_cloc_builder(bws)
    okw = dict(objective_kw or {})
    out, measured, tune_kw = {}, {}, {}
    frac = okw.get("track_fraction", 0.05)
    printed_loops = builder({k: jnp.asarray(v) for k, v in printed.items()})
    if measure_printed:  # (the simulated stage's references are computed by its own objective's runs)
        t1 = time.perf_counter()
        measured["printed"] = measure_paper_loops(printed_loops, track_fractions=(frac, 2 * frac))
        out["wall_measure_printed_s"] = time.perf_counter() - t1
    if stage == "df":
        fr = tuple(okw.pop("track_fractions", (frac,)))
        okw.pop("track_fraction", None)
        ref = df_sensitivity(printed_loops, fr)
        out["reference_df"] = {k: list(v) for k, v in ref.items()}
        obj = paper_df_objective(reference=ref, track_fractions=fr, weights=weights, pm_target_deg=pm_target_deg,
                                 **okw)
        tune_kw.update(chunk=100, n_starts=8)
    else:
        okw.setdefault("bandwidths_hz", bws)
        if relative:
            okw.setdefault("reference", printed_tracking_ratios(printed_loops, **{
                k: okw[k] for k in ("track_hz", "track_fractions", "n_steps", "track_periods") if k in okw}))
            okw.setdefault("peak_reference", pid_sensitivity(okw.get("peak_fractions", (0.8, 1.0, 1.25)), bws))
            okw.setdefault("step_reference", pid_step_overshoot(bws, okw.get("step_ms_at_100hz", 30.0)))
            okw.setdefault("pid_reference", pid_tracking_ratios(okw.get("track_hz", (1.0,)),
                                                                okw.get("track_fractions", (0.05, 0.1)), bws))
        obj = paper_objective(weights=weights, pm_target_deg=pm_target_deg, **okw)
        tune_kw.update(chunk=10, n_starts=4, spread=0.15)
    point = _start_values(start, builder, obj, specs, free)
    out["start_from"] = start if isinstance(start, str) else "given"
    specs = {n: Param(point[n], sp.lower, sp.upper) for n, sp in specs.items()}
    return dict(builder=builder, objective=obj, specs=specs, fixed=fixed, steps=steps, learning_rate=learning_rate,
                tune_kw=tune_kw, track_fraction=frac, printed_loops=printed_loops, out=out, measured=measured)


def tune_paper_cloc(steps: int | None = None, *, stage: str = "df", learning_rate: float | None = None, free=None,
                    kappa=None, weights=None, pm_target_deg=None, trust_factor: float | None = math.exp(1.2),
                    measure: bool = True, relative: bool = True, callback: Callable | None = None,
                    objective_kw: Mapping | None = None, start="printed", **tune_kw) -> dict:
    """Tune the printed CLOC on the paper's example (module docstring); returns a JSON-able dict.

    ``stage="df"`` (default): Adam on :func:`paper_df_objective` (describing-function tracking
    estimate at bw/20 against the printed CLOC's, DF phase margin at 100 Hz, floors at 50 and 200 Hz),
    free parameters :data:`DEFAULT_FREE_DF` (gamma, kappa and the linear corners omega_d,
    omega_t, omega_i; the shaping filter held), ``steps`` default 2000, ``learning_rate`` 0.05,
    ``n_starts`` 8, ``chunk`` 100; about a minute of compilation, then seconds. ``stage="simulated"``: Adam on
    :func:`paper_objective` (tracking and step overshoot simulated with the hard-reset
    simulator, gradients through it), free :data:`DEFAULT_FREE_LOOP`, ``steps`` default 150,
    ``learning_rate`` 0.05, ``n_starts`` 4; about 1.5 minutes of compilation, then about 1.6 s
    per step on a 2-core CPU (the built-in result: ``wall_tune_s`` in its JSON).
    The start point is :func:`paper_start` (the printed CLOC; M = N = 8) or what ``start`` says;
    the loops are built by :func:`paper_cloc_builder` (kp set for 50, 100 and 200 Hz bandwidth).

    Parameters
    ----------
    steps : int, optional
        Adam steps, >= 1; default 2000 (``"df"``) or 150 (``"simulated"``).
    stage : str
        ``"df"`` (default) or ``"simulated"`` (above).
    learning_rate : float, optional
        Peak Adam learning rate in the unconstrained coordinates, > 0; default 0.05 (both
        stages; the simulated stage used 0.02 before its ``step_pid`` term, and stopped short).
    free : sequence of str, optional
        Names to tune, among ``zeta, eta, gamma, omega_r, kappa, omega_f, omega_l, omega_d,
        omega_t, omega_i``; the others are held at the printed values. Default
        :data:`DEFAULT_FREE_DF` or :data:`DEFAULT_FREE_LOOP` by stage.
    kappa : float, optional
        Start (printed) value of kappa, > 0; default :func:`cloc_jax.default_kappa` (0),
        about 1.62 (the paper does not print it).
    weights : mapping, optional
        Term weights overriding the stage's defaults: :data:`DF_WEIGHTS` (keys
        ``tracking_df, phase_margin, phase_margin_floor, phase_slope``; other keys are a
        ValueError) or :data:`DEFAULT_WEIGHTS` (``tracking, peak, step, step_pid, chatter,
        stability, phase_margin, tracking_pid, chatter_window`` and the chatter term's factor
        ``chatter_depth``); ``objective_kw={"pid_combine": "softmax"}`` with
        :data:`cloc_jax.paper.objectives.SESSION12_WEIGHTS` is the objective of sessions 12-19.
    pm_target_deg : float, optional
        Target DF phase margin at 100 Hz, degrees; default the PID's DF phase margin at
        100 Hz (:func:`cloc_jax.phase_margin`) plus 0.8 deg.
    trust_factor : float or None
        > 1; default ``e^1.2`` (about 3.32). Every frequency and ``kappa`` stays within
        ``[start/trust_factor, start*trust_factor]`` (zeta, eta likewise, inside ``(1,
        10)``; gamma always in (-1, 1)), by the bounded reparametrization of
        :class:`cloc_jax.Param`: the DF neglects the reset's higher harmonics, and far from
        the printed design it stops predicting the simulated loop (measured: designs the
        unbounded DF objective prefers chatter and overshoot 150-800 %). ``None``: the wide
        bounds (frequencies and kappa > 0, zeta and eta in (1, 10): every corner of Q below
        ``1e6 omega_h``).
    measure : bool
        Default True: measure the PID, the printed and the tuned loops with the hard-reset
        simulator (:func:`measure_paper_loops` at ``track_fraction`` and twice it; minutes).
    relative : bool
        Simulated stage only (default True): normalise the tracking term by the printed
        CLOC's measured ratios (measured even when ``measure`` is False) and take their soft
        maximum. The DF stage always does so, against the printed CLOC's DF values.
    callback : callable, optional
        ``callback(step, steps, best_loss)`` after every chunk (as in :func:`cloc_jax.tune_loop`).
    start : str or mapping
        Where the descent starts (the trust bounds and the relative terms' references stay those
        of the printed CLOC): ``"printed"`` (default), the printed CLOC; ``"stable"`` (simulated
        stage), the printed CLOC with kappa lowered by :func:`cloc_jax.paper.starts.stable_start`
        until every bandwidth's base linear loop has its poles left of the stability term's
        margin (the printed 50 Hz loop is unstable and chatters, and the simulated objective is
        not smooth there); a mapping, start values for some free parameters (the others
        printed), each inside its trust bounds; held parameters may be named at their held
        value only, so a whole result's ``params`` (e.g. the DF stage's) can be passed.
    objective_kw : mapping, optional
        Keyword arguments of :func:`paper_df_objective` (``"df"``) or :func:`paper_objective`
        (``"simulated"``). ``track_fraction`` (default 0.05, the tracking frequency as a
        fraction of the bandwidth) also sets the measured frequencies; in the DF stage
        ``track_fractions`` (default ``(track_fraction,)``) sets the DF tracking frequencies.
    **tune_kw
        Further keyword arguments of :func:`cloc_jax.tune_loop` (``n_starts``, ``chunk``,
        ``seed``, ``tol``, ``patience``, ``spread``, ``checkpoint``, ...; not ``fixed``,
        which follows from ``free``).

    Returns
    -------
    dict
        JSON-able: ``stage``, ``trust_factor``; the :class:`cloc_jax.LoopTuneResult` fields
        ``params``, ``start``, ``loss``, ``start_loss``, ``terms``, ``start_terms``,
        ``history``, ``steps``, ``status``, ``free``, ``start_best_losses`` (None for a start that
        reached none), ``alive``, ``best_start``; ``anneal`` (the :class:`cloc_jax.Anneal`
        schedule's fields, or None); ``bounds`` (free name -> ``[lower,
        upper]``), ``objective`` (each term's name, weight and settings), ``M``, ``N``;
        ``reference_df`` (DF stage: the printed CLOC's ``|S_1|`` per loop); wall times in s
        (``wall_tune_s``, ``wall_s``, and with ``measure`` ``wall_measure_s``,
        ``wall_measure_printed_s``); with ``measure``, ``measured["pid" | "printed" |
        "tuned"]``, each :func:`measure_paper_loops` of the three loops.

    Raises
    ------
    ValueError
        Unknown ``stage``, ``trust_factor <= 1``, unknown names in ``free`` or (DF stage)
        ``weights``, and the errors of :func:`cloc_jax.tune_loop`.
    cloc_jax.LoopTuneInterrupted
        On Ctrl-C during the tuning (from :func:`cloc_jax.tune_loop`).
    """
    t0 = time.perf_counter()
    prob = paper_tuning_problem(stage, steps=steps, learning_rate=learning_rate, free=free, kappa=kappa,
                                weights=weights, pm_target_deg=pm_target_deg, trust_factor=trust_factor,
                                relative=relative, objective_kw=objective_kw, measure_printed=measure, start=start)
    builder, obj, specs, fixed = prob["builder"], prob["objective"], prob["specs"], prob["fixed"]
    steps, learning_rate = prob["steps"], prob["learning_rate"]
    for k, v in prob["tune_kw"].items():
        tune_kw.setdefault(k, v)
    out = {"stage": stage, "trust_factor": trust_factor, **prob["out"]}
    measured = dict(prob["measured"])
    frac = prob["track_fraction"]
    t2 = time.perf_counter()
    r = tune_loop(builder, obj, specs, fixed=fixed, steps=steps, learning_rate=learning_rate, callback=callback,
                  **tune_kw)
    out.update(r.to_dict())  # params, start, loss, terms, history, ..., each start's best loss
    out.update(bounds={n: [specs[n].lower, specs[n].upper] for n in r.free},
               objective=[dict(name=t.name, weight=t.weight, **_term_settings(t)) for t in obj.terms],
               anneal=None if obj.anneal is None else dataclasses.asdict(obj.anneal),
               wall_tune_s=time.perf_counter() - t2, M=PAPER["M"], N=PAPER["N"])
    if measure:
        t3 = time.perf_counter()
        pid = {f"{b:g}": paper_example("pid", b) for b in BANDWIDTHS_HZ}
        measured["pid"] = measure_paper_loops(pid, track_fractions=(frac, 2 * frac))
        measured["tuned"] = measure_paper_loops(r.loops(), track_fractions=(frac, 2 * frac))
        out["measured"] = measured
        out["wall_measure_s"] = time.perf_counter() - t3 + out.get("wall_measure_printed_s", 0.0)
    out["wall_s"] = time.perf_counter() - t0
    return out


def _check_start(start, stage, specs, free) -> None:
    """:func:`paper_tuning_problem`'s ``start`` argument: a clear error before anything runs."""
    if isinstance(start, str):
        if start not in ("printed", "stable"):
            raise ValueError(f"start must be 'printed', 'stable' or a mapping of start values, got {start!r}")
        if start == "stable" and stage != "simulated":
            raise ValueError(f"start='stable' applies to the simulated stage (its stability margin), got stage={stage!r}")
        if start == "stable" and "kappa" not in free:
            raise ValueError("start='stable' lowers kappa, which must then be free: add 'kappa' to free")
        return
    if not isinstance(start, Mapping):
        raise TypeError(f"start must be 'printed', 'stable' or a mapping of start values, got {type(start).__name__}")
    for n, v in start.items():
        if n not in specs:
            raise ValueError(f"start: unknown parameter {n!r}; allowed {list(specs)}")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"start[{n!r}] must be a number, got {v!r}") from None
        if n not in free:  # a held parameter may be named (a whole result's params) at its held value only
            if not math.isclose(x, float(specs[n].start), rel_tol=1e-12, abs_tol=0.0):
                raise ValueError(f"start[{n!r}] = {v!r}, but {n} is held at {specs[n].start!r} in this stage: "
                                 f"add {n!r} to free to start it elsewhere")
            continue
        lo, hi = specs[n].lower, specs[n].upper
        if not math.isfinite(x) or (lo is not None and x <= lo) or (hi is not None and x >= hi):
            raise ValueError(f"start[{n!r}] must lie inside its trust bounds ({lo}, {hi}), got {v!r}")


def _start_values(start, builder, obj, specs, free) -> dict:
    """The start point of :func:`paper_tuning_problem` (its checked ``start`` argument), name -> float."""
    from .starts import stable_start

    printed = {n: float(sp.start) for n, sp in specs.items()}
    if isinstance(start, str):
        if start == "printed":
            return printed
        # the strictest stability margin of the objective (none, or a negative one: stable only)
        margin = max([0.0, *(float(t.margin) for t in obj.terms if isinstance(t, StabilityTerm))])
        k = specs["kappa"]
        lower = k.start / 2 if k.lower is None or k.lower <= 0 else k.lower
        return stable_start(builder, printed, margin=margin, lower=float(lower))
    return {**printed, **{n: float(v) for n, v in start.items() if n in free}}


def _term_settings(t) -> dict:
    """The JSON-able settings of a term (a reset timing object as its repr, e.g. ``Smoothed(temperature=1)``)."""
    from .._reset_timing import ResetTiming

    d = {}
    for k in ("target_deg", "freqs_hz", "t_end", "n_steps", "steps_per_period", "n_periods", "method", "kind",
              "omega_l", "omega_h", "beta", "reference", "combine", "temperature", "max_resets", "depth", "window",
              "window_method", "settle"):
        if hasattr(t, k):
            v = getattr(t, k)
            if isinstance(v, ResetTiming):
                v = repr(v)
            d[k] = ({str(a): (list(b) if isinstance(b, tuple) else b) for a, b in v.items()} if isinstance(v, Mapping)
                    else (list(v) if isinstance(v, tuple) else v))
    return d
