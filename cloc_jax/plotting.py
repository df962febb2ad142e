"""Plots on matplotlib: Bode diagrams of HOSIDFs, time responses, sensitivity curves, tuner history.

Every function takes ``ax=`` (where to draw; ``None`` makes a new figure with
:func:`matplotlib.pyplot.subplots`) and returns the :class:`~matplotlib.figure.Figure`, which
is what pandas and seaborn return too; python-control 0.10's ``bode_plot`` returns a
``ControlPlot`` instead, whose ``.figure`` is that Figure. Frequencies go in as rad/s (as
everywhere in cloc_jax); ``Hz=True`` only changes the axis (python-control's keyword).
Magnitudes are drawn in dB unless ``dB=False`` (python-control's keyword; its default is
absolute); phases in degrees, unwrapped (``initial_phase=`` as python-control's).

Bode functions take ``ax`` as a pair ``(magnitude_axes, phase_axes)``, or a single axes for
the magnitude alone.

Import as ``from cloc_jax import plotting`` (matplotlib is imported only here, not by
``import cloc_jax``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "plot_bode",
    "plot_hosidf",
    "plot_time_response",
    "plot_step",
    "plot_tracking",
    "plot_sensitivity",
    "plot_tuner_history",
    "mark_frequency",
]


def _mag_db(h):
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(h))  # dB = 20 log10 |H|


def _phase_deg(h, initial_phase=None):
    """Unwrapped phase in degrees, on the branch whose first value is closest to ``initial_phase``
    (default: the branch with the first value in (-270, 90], so loop phases read -180 - ...)."""
    ph = np.degrees(np.unwrap(np.angle(h)))
    if ph.size:
        if initial_phase is None:
            k = np.ceil((ph[0] - 90.0) / 360.0)  # first value into (-270, 90]
        else:
            k = np.round((ph[0] - float(initial_phase)) / 360.0)
        ph = ph - 360.0 * k
    return ph


def _bode_axes(ax, phase=True):
    """Return ``(fig, ax_mag, ax_phase_or_None)`` from the ``ax=`` argument."""
    if ax is None:
        import matplotlib.pyplot as plt

        if phase:
            fig, (am, ap) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.6))
            return fig, am, ap
        fig, am = plt.subplots(figsize=(6.4, 3.6))
        return fig, am, None
    if isinstance(ax, Sequence) or isinstance(ax, np.ndarray):
        axs = list(np.ravel(ax))
        if len(axs) == 1:
            return axs[0].figure, axs[0], None
        if len(axs) != 2:
            raise ValueError(f"ax must be one axes or a pair (magnitude, phase), got {len(axs)} axes")
        return axs[0].figure, axs[0], axs[1]
    return ax.figure, ax, None


def _single_axes(ax, figsize=(6.4, 3.6)):
    if ax is None:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=figsize)
        return fig, ax
    return ax.figure, ax


def _freq_axis(omega, Hz):
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 1 or omega.size < 2:
        raise ValueError(f"omega must be a 1-D array of at least 2 frequencies (rad/s), got shape {omega.shape}")
    if not np.all(np.isfinite(omega)) or np.any(omega <= 0):
        raise ValueError("omega must be finite and > 0 (rad/s)")
    return omega / (2 * np.pi) if Hz else omega


def _label_freq(ax, Hz):
    ax.set_xlabel("frequency [Hz]" if Hz else "frequency [rad/s]")


def _system_response(system, omega):
    """``(omega, values, name)`` of a system at ``omega`` (rad/s), or None when ``system`` is not one."""
    from ._lti import LTI, FrequencyResponse

    if isinstance(system, FrequencyResponse):
        if omega is not None:
            raise ValueError("omega must not be given with a FrequencyResponse (it has its own)")
        return np.asarray(system.omega, float), np.asarray(system.complex), system.name
    if type(system).__module__.startswith("control"):
        import control

        if isinstance(system, control.FrequencyResponseData):
            w = np.asarray(system.omega, float) if omega is None else np.asarray(omega, float)
            vals = system.complex if omega is None else system.eval(w)
            return w, np.asarray(vals).reshape(w.shape), system.name
        if isinstance(system, control.LTI):
            if omega is None:
                raise ValueError("omega (rad/s) is required with a python-control system")
            if not system.issiso():
                raise ValueError("plot_bode draws SISO systems only")
            w = np.asarray(omega, float)
            return w, np.asarray(system(1j * w)).reshape(w.shape), system.name
    is_lti = isinstance(system, LTI)
    if not (is_lti or callable(getattr(system, "hosidf", None))):
        return None
    if omega is None:
        raise ValueError(f"omega (rad/s) is required with a {type(system).__name__}")
    w = np.asarray(omega, float)
    _freq_axis(w, False)
    vals = system(1j * w) if is_lti else system.hosidf(w, 1)  # a loop: its open loop L_1 (the DF of a reset loop)
    return w, np.asarray(vals), None


def plot_bode(system, omega=None, *, ax=None, Hz=False, dB=True, label=None, phase=True, initial_phase=None,
              **line_kw):
    """Bode diagram of a system, or of a frequency response given as arrays.

    ``plot_bode(sys, omega)`` takes what python-control's ``bode_plot(sys, omega)`` takes: a
    system and its frequencies in rad/s, with ``Hz=``, ``dB=`` and ``initial_phase=`` as
    python-control's keywords. Systems: an :class:`~cloc_jax.LTI`, a
    :class:`~cloc_jax.Loop` (its open loop ``L_1``: the loop transfer function of a linear
    loop, the describing function of a reset loop), a :class:`~cloc_jax.CgLp` or
    :class:`~cloc_jax.ResetElement` (the describing function), a python-control
    ``StateSpace``/``TransferFunction``/``FrequencyResponseData`` (an FRD at its own
    frequencies when ``omega`` is None), or a :class:`~cloc_jax.FrequencyResponse` (no
    ``omega``). ``plot_bode(omega, values)`` draws complex values computed elsewhere. Unlike
    python-control (which returns a ``ControlPlot``) it returns the Figure.

    Parameters
    ----------
    system : system or array_like
        A system (above), or the frequencies in rad/s (1-D, > 0) of ``omega``'s values.
    omega : array_like, optional
        Frequencies in rad/s (1-D, > 0) for a system; the complex values at ``system`` when
        ``system`` is the frequency array.
    ax : Axes or (Axes, Axes), optional
        Magnitude axes, or ``(magnitude, phase)``; default: a new two-panel figure.
    Hz : bool
        Frequency axis in Hz (the data stay in rad/s).
    dB : bool
        Magnitude in dB (else absolute, log axis).
    label : str, optional
        Legend label; default the python-control system's or the response's name, if any.
    phase : bool
        Draw the phase (when a phase axes exists).
    initial_phase : float, optional
        Degrees: the unwrapped phase is drawn on the branch whose first value is closest to
        this (python-control's keyword). Default: first value in (-270, 90].
    **line_kw
        Passed to :meth:`matplotlib.axes.Axes.semilogx`.

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import matplotlib; matplotlib.use("Agg")
    >>> import numpy as np, cloc_jax as cj
    >>> from cloc_jax import plotting
    >>> fig = plotting.plot_bode(cj.tf([1.0], [1.0, 1.0]), np.logspace(-1, 1, 50), label="1/(s+1)")
    >>> [a.get_ylabel() for a in fig.axes]
    ['magnitude [dB]', 'phase [deg]']
    """
    got = _system_response(system, omega)
    if got is None:
        if omega is None:
            raise TypeError(f"plot_bode takes a system and omega, or omega and complex values; got a "
                            f"{type(system).__name__} alone")
        w, h = system, omega
    else:
        w, h, name = got
        label = name if label is None else label
    x = _freq_axis(w, Hz)
    h = np.asarray(h)
    if h.shape != x.shape:
        raise ValueError(f"response must have the shape of omega {x.shape}, got {h.shape}")
    fig, am, ap = _bode_axes(ax, phase)
    if dB:
        am.semilogx(x, _mag_db(h), label=label, **line_kw)
        am.set_ylabel("magnitude [dB]")
    else:
        am.loglog(x, np.abs(h), label=label, **line_kw)
        am.set_ylabel("magnitude")
    if ap is not None and phase:
        ap.semilogx(x, _phase_deg(h, initial_phase), label=label, **line_kw)
        ap.set_ylabel("phase [deg]")
        _label_freq(ap, Hz)
        for a in (am, ap):
            a.grid(True, which="both", alpha=0.3)
    else:
        _label_freq(am, Hz)
        am.grid(True, which="both", alpha=0.3)
    return fig


def _harmonic_responses(system, omega, harmonics, phi):
    """Complex HOSIDFs ``{n: H_n(omega)}`` from the system's own ``hosidf`` method, or a given mapping."""
    if isinstance(system, Mapping):
        return {int(n): np.asarray(system[n]) for n in harmonics}
    if not callable(getattr(system, "hosidf", None)):
        raise TypeError("system must be a Loop, CgLp, ResetElement or a mapping {n: H_n}, "
                        f"got {type(system).__name__}")
    phase = {} if np.all(np.asarray(phi) == 0) else {"phi": phi}  # a reset phase: bare reset elements only
    return {n: np.asarray(system.hosidf(omega, n, **phase)) for n in harmonics}


def plot_hosidf(system, omega, *, harmonics=(1, 3, 5, 7), ax=None, Hz=False, dB=True, label=None,
                phase_harmonics=(1,), phi=0.0, color=None, floor_db=-300.0, initial_phase=None, **line_kw):
    """HOSIDFs ``H_1, H_3, ...`` of a reset system in one Bode diagram.

    Parameters
    ----------
    system : Loop, CgLp, ResetElement or mapping
        Anything with a ``hosidf(omega, n)`` method: a :class:`~cloc_jax.Loop` (open-loop
        HOSIDFs including the plant), a :class:`~cloc_jax.CgLp`, a :class:`~cloc_jax.ResetElement`
        (with reset phase ``phi``); or precomputed ``{n: H_n(omega)}``.
    omega : array_like
        Input frequencies in rad/s. Harmonic ``n`` is drawn at the input frequency ``omega``
        (the HOSIDF convention), not at ``n omega``.
    harmonics : sequence of int
        Harmonics drawn on the magnitude axes (even ones are zero for these elements).
    phase_harmonics : sequence of int
        Harmonics whose phase is drawn (default: the describing function only).
    phi : float
        Reset phase in rad for a bare :class:`~cloc_jax.ResetElement` (a CgLp or a loop takes
        its own from its shaping filter; a non-zero ``phi`` is an error there).
    label : str, optional
        Prefix of the legend labels (``"label n=3"``); the first harmonic gets ``label``.
    color : optional
        One colour for all harmonics of this system (harmonics then differ by line style);
        default: one colour per harmonic.
    floor_db : float
        Magnitudes below this (exact zeros) are clipped so the curve stays finite.
    initial_phase : float, optional
        Branch of the unwrapped phases, as in :func:`plot_bode`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    harmonics = [int(n) for n in harmonics]
    if not harmonics or min(harmonics) < 1:
        raise ValueError(f"harmonics must be integers >= 1, got {harmonics}")
    phase_harmonics = [int(n) for n in phase_harmonics]
    x = _freq_axis(omega, Hz)
    hs = _harmonic_responses(system, np.asarray(omega, float), sorted(set(harmonics) | set(phase_harmonics)), phi)
    fig, am, ap = _bode_axes(ax, True)
    styles = ["-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (1, 1))]
    for i, n in enumerate(harmonics):
        h = hs[n]
        name = (label or "") if n == 1 else f"{label + ' ' if label else ''}n={n}"
        kw = dict(line_kw)
        if color is not None:
            kw.setdefault("color", color)
            kw.setdefault("linestyle", styles[i % len(styles)])
        if dB:
            am.semilogx(x, np.maximum(_mag_db(h), floor_db), label=name or None, **kw)
        else:
            am.loglog(x, np.maximum(np.abs(h), 10 ** (floor_db / 20)), label=name or None, **kw)
    am.set_ylabel("magnitude [dB]" if dB else "magnitude")
    am.grid(True, which="both", alpha=0.3)
    if ap is not None:
        for i, n in enumerate(phase_harmonics):
            kw = dict(line_kw)
            if color is not None:
                kw.setdefault("color", color)
                kw.setdefault("linestyle", styles[harmonics.index(n) % len(styles)] if n in harmonics else "-")
            name = (label or "") if n == 1 else f"{label + ' ' if label else ''}n={n}"
            ap.semilogx(x, _phase_deg(hs[n], initial_phase), label=name or None, **kw)
        ap.set_ylabel("phase [deg]")
        ap.grid(True, which="both", alpha=0.3)
        _label_freq(ap, Hz)
    else:
        _label_freq(am, Hz)
    return fig


def mark_frequency(ax, omega, *, Hz=False, label=None, **kw):
    """Vertical line at ``omega`` (rad/s) on one axes or several; returns the figure."""
    axs = list(np.ravel(ax)) if isinstance(ax, (Sequence, np.ndarray)) else [ax]
    x = float(omega) / (2 * np.pi) if Hz else float(omega)
    kw.setdefault("color", "0.4")
    kw.setdefault("linestyle", ":")
    kw.setdefault("linewidth", 1.0)
    for i, a in enumerate(axs):
        a.axvline(x, label=label if i == 0 else None, **kw)
    return axs[0].figure


def _time_signal(result, signal):
    """``(t, values)`` from a simulation result (attributes ``t`` and ``signal``) or a pair."""
    if isinstance(result, tuple) and len(result) == 2:
        t, v = result
    else:
        t = getattr(result, "t", None)
        if t is None:
            t = getattr(result, "time", None)
        v = getattr(result, signal, None)
        if t is None or v is None:
            raise TypeError(f"result must have attributes 't' and {signal!r}, or be a pair (t, values)")
    t, v = np.asarray(t, float), np.asarray(v, float)
    v = np.squeeze(v)
    if t.shape != v.shape:
        raise ValueError(f"time {t.shape} and signal {v.shape} shapes differ")
    return t, v


_TIME_SCALE = {"s": 1.0, "ms": 1e3, "us": 1e6}


def plot_time_response(result, signal="y", *, ax=None, label=None, time_unit="s", scale=1.0, ylabel=None,
                       **line_kw):
    """One signal of a simulation against time.

    Parameters
    ----------
    result : simulation result or (t, values)
        Anything with attributes ``t`` and ``signal`` (e.g. :func:`cloc_jax.simulate`'s result).
    signal : str
        Attribute to draw: ``"y"``, ``"e"``, ``"u"``, ``"r"``, ...
    time_unit : {"s", "ms", "us"}
    scale : float
        Multiplies the values (e.g. 1e3 for a milli-unit axis).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if time_unit not in _TIME_SCALE:
        raise ValueError(f"time_unit must be one of {sorted(_TIME_SCALE)}, got {time_unit!r}")
    t, v = _time_signal(result, signal)
    fig, ax = _single_axes(ax)
    ax.plot(t * _TIME_SCALE[time_unit], v * scale, label=label, **line_kw)
    ax.set_xlabel(f"time [{time_unit}]")
    ax.set_ylabel(ylabel or signal)
    ax.grid(True, alpha=0.3)
    return fig


def plot_step(result, *, ax=None, label=None, time_unit="ms", reference=False, **line_kw):
    """Step response ``y(t)`` (and the reference when ``reference=True``); returns the figure."""
    fig = plot_time_response(result, "y", ax=ax, label=label, time_unit=time_unit, ylabel="output y", **line_kw)
    ax = fig.axes[0] if ax is None else ax
    if reference:
        t, r = _time_signal(result, "r")
        ax.plot(t * _TIME_SCALE[time_unit], r, color="0.5", linestyle="--", linewidth=0.8, label="reference")
    return fig


def plot_tracking(result, *, ax=None, label=None, time_unit="s", signal="e", scale=1.0, **line_kw):
    """Tracking error ``e(t) = r(t) - y(t)`` (or another ``signal``); returns the figure."""
    return plot_time_response(result, signal, ax=ax, label=label, time_unit=time_unit, scale=scale,
                              ylabel="tracking error e" if signal == "e" else signal, **line_kw)


def plot_sensitivity(freqs_hz, ratio, *, ax=None, dB=True, label=None, Hz=True, **line_kw):
    """Sensitivity-like curve ``||e||_2 / ||r||_2`` (or ``|S(j omega)|``) against frequency.

    Parameters
    ----------
    freqs_hz : array_like
        Frequencies in Hz (the unit the sweeps use).
    ratio : array_like
        Non-negative gains at those frequencies.
    Hz : bool
        Axis in Hz (default) or rad/s.

    Returns
    -------
    matplotlib.figure.Figure
    """
    f = np.asarray(freqs_hz, float)
    g = np.asarray(ratio, float)
    if f.shape != g.shape or f.ndim != 1:
        raise ValueError(f"freqs_hz and ratio must be 1-D of equal shape, got {f.shape} and {g.shape}")
    if np.any(f <= 0):
        raise ValueError("freqs_hz must be > 0")
    fig, ax = _single_axes(ax)
    x = f if Hz else 2 * np.pi * f
    if dB:
        ax.semilogx(x, _mag_db(g), label=label, **line_kw)
        ax.set_ylabel(r"$\|e\|_2/\|r\|_2$ [dB]")
    else:
        ax.loglog(x, g, label=label, **line_kw)
        ax.set_ylabel(r"$\|e\|_2/\|r\|_2$")
    _label_freq(ax, Hz)
    ax.grid(True, which="both", alpha=0.3)
    return fig


_TERM_UNITS = {"phase": "deg²", "gain": "dB²", "harmonics": "%²", "level": "dB²"}


def _saved_run(history):
    """A tuning run read back from disk as a mapping: a result file (``tune_paper_cloc``'s dict, the
    ``result.json`` of ``cloc-jax tune-loop``, the ``tuned.json`` of ``cloc-jax tune``), a checkpoint
    (``{"state": {"history": ...}}``), or a path to one of them or to the folder that holds it."""
    import json
    import os
    from pathlib import Path

    if isinstance(history, (str, os.PathLike)):
        path = Path(history)
        if path.is_dir():
            found = [path / n for n in ("result.json", "tuned.json", "checkpoint.json") if (path / n).is_file()]
            if not found:
                raise ValueError(f"history: folder {path} holds no result.json, tuned.json or checkpoint.json")
            path = found[0]
        try:
            history = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"history: cannot read the tuning run {path}: {exc}") from None
        if not isinstance(history, Mapping):
            raise ValueError(f"history: {path} is not a JSON object of a tuning run")
    if isinstance(history.get("state"), Mapping) and "history" in history["state"]:
        return {"history": history["state"]["history"]}  # a checkpoint: the total per step only
    return history


def _saved_parts(d: Mapping):
    """``_history_parts`` of a saved run (a mapping with ``"history"``)."""
    total = np.asarray(d["history"], float).ravel()
    weights = None
    if isinstance(d.get("objective"), Sequence):  # tune_paper_cloc: [{"name", "weight", ...}]
        weights = {str(t["name"]): float(t["weight"]) for t in d["objective"]
                   if isinstance(t, Mapping) and "name" in t and "weight" in t}
    elif isinstance(d.get("weights"), Mapping):
        weights = {str(k): float(v) for k, v in d["weights"].items()}
    elif isinstance(d.get("config"), Mapping) and isinstance(d["config"].get("problem"), Mapping) \
            and isinstance(d["config"]["problem"].get("weights"), Mapping):  # cloc-jax tune's tuned.json
        weights = {str(k): float(v) for k, v in d["config"]["problem"]["weights"].items()}
    ends = {}
    terms = d.get("terms")
    if isinstance(terms, Mapping) and terms and all(isinstance(v, Mapping) for v in terms.values()):
        # cloc-jax tune-loop: {"name": {"start", "end", "weight", ...}}
        ends = {str(k): (float(v["start"]), float(v["end"])) for k, v in terms.items() if "start" in v and "end" in v}
        weights = {str(k): float(v["weight"]) for k, v in terms.items() if "weight" in v} or weights
    else:
        for final_name, start_name in (("loss_terms", "start_loss_terms"), ("terms", "start_terms")):
            final, first = d.get(final_name), d.get(start_name)
            if isinstance(final, Mapping) and isinstance(first, Mapping):
                ends = {str(k): (float(first[k]), float(final[k])) for k in final if k in first}
                break
    if weights is not None and ends and all(k in weights for k in ends):
        ends = {k: (weights[k] * a, weights[k] * b) for k, (a, b) in ends.items() if weights[k] != 0.0}
        return total, {}, ends, True
    return total, {}, ends, False


def _history_parts(history):
    """``(total, {term: per-step array}, {term: (start, final)}, weighted)`` from the accepted inputs."""
    import os

    if isinstance(history, (str, os.PathLike)) or (isinstance(history, Mapping) and (
            "history" in history or isinstance(history.get("state"), Mapping))):
        history = _saved_run(history)
        if "history" not in history:
            raise ValueError("history: the tuning run holds no 'history' (per-step losses)")
        return _saved_parts(history)
    if isinstance(history, Mapping):
        curves = {str(k): np.asarray(v, float).ravel() for k, v in history.items()}
        total = curves.pop("loss", None)
        return total, curves, {}, False
    if isinstance(history, (np.ndarray, list, tuple)):
        return np.asarray(history, float).ravel(), {}, {}, False
    total = None
    for name in ("loss_history", "history", "losses"):
        if hasattr(history, name):
            total = np.asarray(getattr(history, name), float).ravel()
            break
    curves = {str(k): np.asarray(v, float).ravel() for k, v in (getattr(history, "term_history", None) or {}).items()}
    ends = {}
    for final_name, start_name in (("loss_terms", "start_loss_terms"), ("terms", "start_terms")):
        final, first = getattr(history, final_name, None), getattr(history, start_name, None)
        if isinstance(final, Mapping) and isinstance(first, Mapping):
            ends = {str(k): (float(first[k]), float(final[k])) for k in final if k in first and k not in curves}
            break
    if total is None and not curves:
        raise TypeError("history must be an array of losses, a mapping {term: losses}, a tuner result "
                        "(history / loss_history / losses) or a saved tuning run (a result or checkpoint file, "
                        f"or its folder), got {type(history).__name__}")
    weights = _term_weights(history)
    if weights is not None and ends:
        # weighted contributions (they add up to the loss); a term of weight 0 is off and not drawn
        ends = {k: (weights[k] * a, weights[k] * b) for k, (a, b) in ends.items() if weights.get(k, 0.0) != 0.0}
    return total, curves, ends, weights is not None


def _term_weights(result):
    """The loss weights of a tuner result (``weights``, or ``config["problem"]["weights"]`` of a
    :class:`cloc_jax.TuneResult`), or None."""
    w = getattr(result, "weights", None)
    if not isinstance(w, Mapping):
        w = ((getattr(result, "config", None) or {}).get("problem") or {}).get("weights")
    if not isinstance(w, Mapping):
        return None
    return {str(k): float(v) for k, v in w.items()}


def plot_tuner_history(history, *, ax=None, label=None, log=True, terms=True, **line_kw):
    """Loss against optimisation step, on a log axis, with each loss term.

    Parameters
    ----------
    history : array_like, mapping, tuner result or path
        A 1-D array of losses; a mapping ``{name: per-step values}`` (``"loss"`` is the total,
        drawn first, every other entry a term); a tuner result
        (:class:`cloc_jax.TuneResult`, :class:`cloc_jax.LoopTuneResult`: ``history`` is the
        total per step); or a saved run: a mapping with ``"history"`` (the dict of
        :func:`cloc_jax.tune_paper_cloc` and the shipped ``tuned_paper_cloc.json``, whose
        ``objective`` gives the weights; ``result.json`` of ``cloc-jax tune-loop``;
        ``tuned.json`` of ``cloc-jax tune``), a checkpoint (``{"state": {"history": ...}}``: the
        total only), or the path of such a file or of the run folder that holds it. The
        tuners record the terms at the start and at the tuned design only
        (``start_loss_terms``/``loss_terms``, ``start_terms``/``terms``): each term is drawn
        as its two values at step 0 and at the last step, joined by a dotted line; weighted
        (so that they add up to the loss, terms of weight 0 left out) when the result knows
        its weights (a :class:`cloc_jax.TuneResult` does), unweighted otherwise. A result with
        a per-step ``term_history`` mapping draws those curves instead.
    ax : Axes, optional
        Where to draw; default a new figure.
    label : str, optional
        Legend label of the total loss (default ``"loss"`` when terms are drawn).
    log : bool
        Log scale of the loss axis (default; a linear axis when the total loss is not > 0
        throughout). Term values <= 0 cannot be drawn on it and are left out (a term with none
        above 0 is listed in the legend only).
    terms : bool
        Draw the loss terms (default True).
    **line_kw
        Passed to the total loss's line.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        An empty history; a path that is not a readable JSON tuning run (or a folder without
        one); a saved run without ``"history"``.
    TypeError
        An object that is none of the accepted inputs.
    """
    total, curves, ends, weighted = _history_parts(history)
    if not terms:
        curves, ends = {}, {}
    sizes = [a.size for a in ([total] if total is not None else []) + list(curves.values())]
    if not sizes or max(sizes) == 0:
        raise ValueError("history is empty")
    fig, ax = _single_axes(ax)
    if total is not None and total.size:
        finite = total[np.isfinite(total)]
        log = log and bool(np.all(finite > 0))  # a total that reaches 0 or below: linear axis, nothing left out

    def draw(x, y, **kw):
        y = np.asarray(y, float)
        keep = np.isfinite(y) & ((y > 0) if log else True)
        return ax.plot(np.asarray(x)[keep], y[keep], **kw)

    last = max(sizes) - 1
    if total is not None and total.size:
        draw(np.arange(total.size), total, label=label if label is not None else ("loss" if curves or ends else None),
             **({"color": "k", "lw": 2} if curves or ends else {}) | line_kw)
    for i, (name, v) in enumerate(curves.items()):
        unit = _TERM_UNITS.get(name)
        draw(np.arange(v.size), v, label=f"{name} [{unit}]" if unit else name, color=f"C{i}", lw=1)
    for i, (name, (first, final)) in enumerate(ends.items(), start=len(curves)):
        unit = None if weighted else _TERM_UNITS.get(name)  # weighted terms are in the loss's units
        text = f"{name} [{unit}]" if unit else name
        if log and first <= 0 and final <= 0:
            # nothing to place on a log axis (a term of nonzero weight that is met at both ends, e.g. a
            # constraint): listed in the legend only, so that every term of the objective is shown
            ax.plot([], [], color=f"C{i}", ls=":", marker="o", ms=4,
                    label=f"{text}: {first:.3g} → {final:.3g} (not on the log axis)")
            continue
        draw([0, last], [first, final], color=f"C{i}", ls=":", marker="o", ms=4,
             label=f"{text}: {first:.3g} → {final:.3g}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel(("loss and weighted terms" if weighted else "loss and terms (unweighted)") if curves or ends
                  else "loss")
    ax.grid(True, which="both", alpha=0.3)
    if curves or ends:
        ax.legend(fontsize=7)
    return fig
