"""The paper's example end to end: every figure of Sections III-V and a report that checks each claim.

:func:`reproduce` runs the stages of :data:`STAGES` in order (:mod:`cloc_jax.paper.stages`);
each stage computes with the library, draws its figure(s) and returns a JSON-able dict stored
in the report under the stage's name. After each stage its figures and a partial
``report.json`` / ``report.md`` are on disk, so a stopped run keeps what it finished. A stage
that raises is recorded in ``report["stages"]`` and the others still run.

Controller variants (``report["variants"]``): ``pid``; ``cloc``, the printed CLOC with the
default kappa rule (:func:`cloc_jax.default_kappa`, 1.62 at gamma = 0); ``cloc_k1``, printed
with kappa = 1; ``tuned``, the CLOC retuned by the project's loop tuner (:func:`cloc_jax.tune_paper_cloc`,
stage ``"simulated"``: gradient descent through the simulator on tracking, sensitivity peak,
overshoot, chatter, stability and phase margin at the three bandwidths, checked with the
hard-reset simulator; its result ships with the package, :data:`BUILTIN_TUNED`). The stage
``tradeoffs`` sets it beside the trade-off designs (:mod:`cloc_jax.paper.tradeoffs`: the same run
with one target weighted up) on every tuning target. The CgLp tuner
(:func:`cloc_jax.tune_cglp`) is also run on the example's own target, s^(0.3j) on
[omega_l, omega_h], and its approximation metrics are reported. The paper omits kappa; the
two printed choices show what depends on it.

This module is also the runner's namespace: the names a caller of :func:`reproduce` works
with (settings, the stages, the single-run helpers, the tuned file) are importable from here.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time
import traceback
from typing import Callable

import jax

from .._cglp import default_kappa
from .._version import __version__
from .claims import evaluate_claims, findings
from .context import Context, MissingDependency, Settings, Stage, Variant
from .._checkpoint import read_json, to_jsonable
from .design import BANDWIDTHS_HZ, CLOC_PARAMS, PAPER, paper_example, printed_cloc_params
from .design import paper_cloc as cloc_loop
from .report import write_report
from .stages import FIGURES, STAGES
from .stages.measure import band_metrics
from .stages.time_domain import sin_run, step_run, sweep_run
from .tuned import BUILTIN_TUNED, load_tuned

__all__ = ["reproduce", "Settings", "Context", "Variant", "Stage", "STAGES", "FIGURES", "BANDWIDTHS_HZ", "cloc_loop",
           "band_metrics", "load_tuned", "BUILTIN_TUNED", "MissingDependency", "step_run", "sweep_run", "sin_run"]


def _printed_variants():
    k0 = float(default_kappa(0.0))
    return {
        "pid": Variant("pid", "PID", lambda bw: paper_example("pid", bw), {}, "C0"),
        "cloc": Variant("cloc", f"CLOC, printed, κ={k0:.2f}", lambda bw: paper_example("cloc", bw),
                        printed_cloc_params(k0), "C3"),
        "cloc_k1": Variant("cloc_k1", "CLOC, printed, κ=1", lambda bw: paper_example("cloc", bw, kappa=1.0),
                           printed_cloc_params(1.0), "C1", "--"),
    }


def _stages() -> tuple:
    """:data:`STAGES` as :class:`Stage` objects (a ``(name, run)`` pair stands for a stage without
    figure captions or report section)."""
    return tuple(s if isinstance(s, Stage) else Stage(*s) for s in STAGES)


def _check_tuned(path) -> None:
    """A ``--tuned`` file must parse and give a CLOC loop at every bandwidth of the example (the tuned
    stages run long after the start: a file that cannot work is refused before any stage runs)."""
    params = load_tuned(path)
    try:
        for bw in BANDWIDTHS_HZ:
            cloc_loop(bw, **{k: v for k, v in params.items() if k in CLOC_PARAMS})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{os.fspath(path)}: these tuned parameters do not give a CLOC loop ({exc})") from None


def _merge_previous(report: dict, ctx: Context, todo: list, names: list, log) -> dict:
    """Put the results of the stages not rerun from ``out/report.json`` into ``report`` (a partial rerun
    must not drop them), when that report was written with the same settings; else say what is dropped.
    Returns the earlier ``variants`` and ``figures`` to merge."""
    path = os.path.join(ctx.out, "report.json")
    if not os.path.exists(path):
        return {}
    try:
        old = read_json(path)
    except (OSError, ValueError) as exc:
        log(f"        {path} is not readable ({exc}): the results of the stages not rerun are not kept")
        report["meta"]["previous_report"] = f"unreadable, not merged: {exc}"
        return {}
    others = [n for n in names if n not in todo and isinstance(old, dict) and n in old.get("stages", {})]
    same = json.loads(json.dumps(to_jsonable(report["settings"])))  # as report.json holds them (tuples -> lists)
    if not isinstance(old, dict) or old.get("settings") != same:
        if others:
            log(f"        {path} was written with other settings: the earlier results of {others} are dropped")
            report["meta"]["previous_report"] = f"other settings, not merged (dropped: {others})"
        return {}
    for n in others:
        report["stages"][n] = dict(old["stages"][n], from_previous_run=True)
        if n in old:
            report[n] = old[n]
    report["meta"]["merged_from_previous"] = others
    redrawn = {stem for stage in _stages() if stage.name in todo for stem in stage.figures}
    figures = {k: v for k, v in old.get("figures", {}).items() if k not in redrawn}
    return dict(variants=old.get("variants", {}), figures=figures)


def reproduce(out, *, quick: bool = False, pdf: bool = False, settings: Settings | None = None, stages=None,
              progress: bool = True, log: Callable | None = None, keep_figures: bool = False, tuned=None) -> dict:
    """Run the paper's example end to end; write the figures, ``report.json`` and ``report.md`` to ``out``.

    Parameters
    ----------
    out : path
        Output folder (created).
    quick : bool
        Coarser grids and shorter runs (:meth:`Settings.quick_settings`), for tests.
    pdf : bool
        Also write each figure as PDF.
    settings : Settings, optional
        Overrides ``quick``.
    stages : sequence of str, optional
        Run only these stages (names from :data:`STAGES`, at least one); default all. When ``out``
        holds a ``report.json`` written with the same settings, the other stages' results are
        kept from it (``report["stages"][name]["from_previous_run"]``); with other settings they
        are dropped and ``report["meta"]["previous_report"]`` says so.
    progress : bool
        Stage names and timings on stderr.
    log : callable, optional
        ``log(message)`` receives the progress lines instead of stderr.
    keep_figures : bool
        Return the matplotlib figures in ``report["_figures"]`` (not written to JSON).
    tuned : path or {"builtin", "cglp"}, optional
        The ``tuned`` variant: ``None``/``"builtin"`` the loop-tuned CLOC shipped with the package
        (:data:`BUILTIN_TUNED`); ``"cglp"`` the parameters :func:`cloc_jax.tune_cglp` finds in
        this run; or a JSON file of parameters (:func:`load_tuned`: ``cloc-jax tune``'s
        ``tuned.json`` or :func:`cloc_jax.tune_paper_cloc`'s output).

    Returns
    -------
    dict
        What ``report.json`` holds. ``report["stages"][name]["status"]`` is ``"ok"``,
        ``"missing dependency"`` or ``"error"``; ``report["meta"]["complete"]`` is True when every
        stage of :data:`STAGES` is ``"ok"`` in the report (this run's or kept from the previous one).

    Raises
    ------
    ValueError
        An unknown or empty ``stages``; a ``tuned`` file that does not parse or whose parameters
        do not give a CLOC loop at the example's bandwidths (checked before any stage runs).
    """
    import matplotlib

    if settings is None:
        settings = Settings.quick_settings() if quick else Settings()
    if log is None:
        log = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    if not jax.config.jax_enable_x64:
        raise RuntimeError("reproduce needs float64: call jax.config.update('jax_enable_x64', True) first")
    all_stages = _stages()
    names = [s.name for s in all_stages]
    if stages is not None:
        if isinstance(stages, str):
            raise TypeError(f"stages must be a sequence of stage names, got the string {stages!r}")
        stages = list(stages)
        unknown = [s for s in stages if s not in names]
        if unknown:
            raise ValueError(f"unknown stage(s) {unknown}; stages are {names}")
        if not stages:
            raise ValueError(f"stages names no stage (an empty selection runs nothing); stages are {names}")
    if tuned not in (None, "builtin", "cglp"):
        _check_tuned(tuned)  # fail early on a file that cannot work, before any stage runs
    ctx = Context(out, settings, pdf=pdf, log=log, tuned_file=tuned, captions=FIGURES)
    ctx.variants.update(_printed_variants())
    os.makedirs(ctx.out, exist_ok=True)
    t_start = time.perf_counter()
    report = dict(meta=dict(version=__version__, quick=settings.quick,
                            command="cloc-jax reproduce" + (" --quick" if settings.quick else ""),
                            python=platform.python_version(), jax=jax.__version__, matplotlib=matplotlib.__version__,
                            complete=False, kappa_default=float(default_kappa(0.0))),
                  settings=dataclasses.asdict(settings), stages={}, paper=PAPER)
    todo = [s for s in all_stages if stages is None or s.name in stages]
    kept = _merge_previous(report, ctx, [s.name for s in todo], names, log) if stages is not None else {}
    for i, stage in enumerate(todo, 1):
        name = stage.name
        log(f"[{i:2d}/{len(todo)}] {name}: {stage.title}")
        t0 = time.perf_counter()
        try:
            ctx.results[name] = stage.run(ctx)
            status = dict(status="ok")
        except MissingDependency as exc:
            status = dict(status="missing dependency", error=str(exc))
        except Exception as exc:  # record and go on: the other stages must still run
            status = dict(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
        status["wall_s"] = time.perf_counter() - t0
        report["stages"][name] = status
        log(f"        {status['status']} in {status['wall_s']:.1f} s"
            + (f" ({status['error']})" if "error" in status else ""))
        for k, val in ctx.results.items():
            report[k] = val
        report["variants"] = {**kept.get("variants", {}),
                              **{n: dict(label=v.label, params=v.params) for n, v in ctx.variants.items()}}
        report["figures"] = {**kept.get("figures", {}), **ctx.figures}
        report["meta"]["wall_s"] = time.perf_counter() - t_start
        report["claims"] = evaluate_claims(report)
        report["findings"] = findings(report)
        write_report(report, ctx.out)
    # complete: every stage of the pipeline ok in this report (a partial rerun merges the others' earlier results)
    report["meta"]["complete"] = all(report["stages"].get(n, {}).get("status") == "ok" for n in names)
    report["stages"] = {n: report["stages"][n] for n in names if n in report["stages"]}  # pipeline order
    report["meta"]["wall_s"] = time.perf_counter() - t_start
    write_report(report, ctx.out)
    log(f"done in {report['meta']['wall_s']:.1f} s: {os.path.join(ctx.out, 'report.md')}")
    if keep_figures:
        report["_figures"] = ctx.private.get("figure_objects", {})
    return report
