"""Stages on the tuned CLOC: the tuned variant (the shipped loop-tuned CLOC, a file, or the CgLp
tuner's result of this run) with the CgLp tuner on the example's own target beside it, and the
figure that sets the tuned design beside the printed one."""

from __future__ import annotations

import functools
import os
import time

import numpy as np

from ..._checkpoint import read_json
from ..._complex_order import complex_order_response
from ..context import Context, MissingDependency, Stage, Variant, new_figure
from ..design import BAND_HZ, BANDWIDTHS_HZ, CLOC_PARAMS, OMEGA_H, OMEGA_L, PAPER, paper_cloc, printed_cloc_params
from ..markdown import escape, fmt, get
from ..tuned import BUILTIN_TUNED, tuned_params

__all__ = ["TUNED", "TUNED_FIGURE"]


def _tune_cglp_tamed(ctx: Context) -> dict:
    """cloc_jax.tune_cglp on the paper's own target s^(0.3j) on [omega_l, omega_h], from the printed zeta, eta."""
    from ..._tune_cglp import tune_cglp

    wl, wh = OMEGA_L, OMEGA_H
    t0 = time.perf_counter()
    r = tune_cglp(wl, wh, PAPER["beta"], M=PAPER["M"], N=PAPER["N"], zeta=PAPER["zeta"], eta=PAPER["eta"],
                  steps=ctx.settings.tune_steps, n_starts=ctx.settings.tune_starts, seed=0)
    params = {k: float(getattr(r, k)) for k in ("zeta", "eta", "gamma", "kappa", "omega_r", "omega_f")}
    params.update(omega_l=wl, M=int(r.M), N=int(r.N))
    return dict(params=params, history=np.asarray(r.history, float), wall_s=time.perf_counter() - t0,
                source=f"cloc_jax.tune_cglp(omega_l, omega_h, beta=0.3, M=N=8, start at the printed zeta/eta, "
                       f"steps={ctx.settings.tune_steps}, n_starts={ctx.settings.tune_starts}, seed=0)",
                steps=int(r.steps), status=r.status, loss_start=float(r.start_loss), loss=float(r.loss),
                metrics=r.metrics.as_dict(), start_metrics=r.start_metrics.as_dict())


def stage_tuned(ctx: Context) -> dict:
    """The tuned CLOC: the loop tuner's result (built in, or --tuned FILE); the CgLp tuner on s^(0.3j) beside it."""
    printed = printed_cloc_params()
    try:
        cg = _tune_cglp_tamed(ctx)  # issue-4 section 1 on the example's own target: reported, always
    except ImportError as exc:
        raise MissingDependency(f"tuner not available: {exc}") from None
    hist_cg = cg.pop("history")
    choice = BUILTIN_TUNED if ctx.tuned_file in (None, "builtin") else ctx.tuned_file
    if choice == "cglp":  # the CgLp tuner's parameters as the tuned variant (frequency-domain target only)
        params, source, hist, extra = cg["params"], cg["source"], hist_cg, {}
    else:
        d = read_json(choice)
        params = tuned_params(d, choice)
        hist = d.get("history") if isinstance(d, dict) else None
        source = d.get("command") or os.fspath(choice)
        extra = {k: d[k] for k in ("measured", "objective", "free", "steps", "loss", "start_loss", "status")
                 if isinstance(d, dict) and k in d}
        if choice == BUILTIN_TUNED:
            source = f"built in ({os.path.basename(BUILTIN_TUNED)}, written by `{source}`)"
    ctx.variants["tuned"] = Variant("tuned", "CLOC, tuned", functools.partial(_tuned_loop, params=params), params,
                                    "C2", "-.")
    history = None
    if hist is not None and len(hist):
        if choice == "cglp":
            record, tuner = {"history": list(np.asarray(hist, float))}, "cloc_jax.tune_cglp"
        else:
            record = {k: d[k] for k in ("history", "terms", "start_terms", "loss_terms", "start_loss_terms",
                                        "objective", "weights", "config", "stage", "anneal", "steps", "loss",
                                        "start_loss", "command") if k in d}
            tuner = f"cloc_jax.tune_paper_cloc(stage={d['stage']!r})" if "stage" in d else "the tuner that wrote it"
        ctx.private["tuned_history"] = (record, tuner)
        history = _history_summary(record, tuner, choice)
    return dict(params=params, printed=printed, source=source, tuner_record=extra, cglp_tuner=cg, history=history)


def _cold_from(record) -> int | None:
    """First step of an annealed run's cold part (where the loss is that of the final temperature)."""
    from ..._tune_objective import Anneal

    steps = record.get("steps") or len(record["history"])
    a = record.get("anneal")
    if isinstance(a, dict):
        return Anneal(**a).best_from(int(steps))
    if record.get("stage") == "simulated":  # written before the schedule was recorded: the stage's default
        return Anneal(1.0, 1e-3, 0.6).best_from(int(steps))
    return None


def _history_summary(record, tuner, choice) -> dict:
    """What the report says about the tuned design's tuning history."""
    h = np.asarray(record["history"], float)
    where = f"the `history` of {os.path.basename(os.fspath(choice))}" if choice != "cglp" else "this run's tune_cglp"
    if record.get("command"):
        where += f" (written by `{record['command']}`)"
    out = dict(tuner=tuner, steps=int(h.size), first=float(h[0]), last=float(h[-1]), best=float(np.nanmin(h)),
               source=where, cold_from=_cold_from(record), anneal_recorded=isinstance(record.get("anneal"), dict))
    if out["cold_from"] is not None:
        out["t_end"] = float(record["anneal"]["t_end"]) if out["anneal_recorded"] else 1e-3
    weights = {t["name"]: float(t["weight"]) for t in record.get("objective") or () if isinstance(t, dict)}
    st, en = record.get("start_terms"), record.get("terms")
    if isinstance(st, dict) and isinstance(en, dict) and weights:
        out["terms"] = {k: dict(weight=weights[k], start=float(st[k]), end=float(en[k])) for k in en
                        if k in st and k in weights}
        out["start_loss"], out["loss"] = record.get("start_loss"), record.get("loss")
    return out


def _tuned_loop(bw, params):
    return paper_cloc(bw, **{k: v for k, v in params.items() if k in CLOC_PARAMS})


def stage_tuned_figure(ctx: Context) -> dict:
    """Fig. tuned: the tuned CLOC beside the printed one (CgLp DF, open loop, tuner history, overshoots)."""
    if "tuned" not in ctx.variants:
        raise MissingDependency("no tuned variant (stage 'tuned' did not run)")
    from ...plotting import plot_bode, plot_tuner_history

    fig, axs = new_figure(2, 2, figsize=(11.0, 7.2), sharex=False)
    wb = np.logspace(np.log10(OMEGA_L / 10), np.log10(OMEGA_H * 10), ctx.settings.n_bode)
    for name in ("cloc", "cloc_k1", "tuned"):
        v = ctx.variants[name]
        plot_bode(wb, ctx.cg(v.cglp(), wb, ns=(1,))[1], ax=(axs[0, 0], axs[1, 0]), Hz=True, label=v.label,
                  color=v.color, linestyle=v.linestyle)
    wbb = np.logspace(np.log10(OMEGA_L), np.log10(OMEGA_H), 3)
    ideal = np.asarray(complex_order_response(wbb, 0.0, PAPER["beta"]))
    tb = ctx.cg(ctx.variants["tuned"].cglp(), wbb, ns=(1,))[1]
    k = np.angle(tb[1]) - np.angle(ideal[1])
    axs[1, 0].semilogx(wbb / (2 * np.pi), np.degrees(np.angle(ideal) + k), "k:", label="slope β ln10 (target)")
    for a in (axs[0, 0], axs[1, 0]):
        a.axvspan(*BAND_HZ, color="0.93", zorder=0)
    axs[0, 0].set_title("CgLp describing function (band [ω_l, ω_h] shaded)", fontsize=9)
    axs[0, 0].legend(fontsize=7)
    axs[1, 0].legend(fontsize=7)
    hist = ctx.private.get("tuned_history")
    if hist is not None:
        record, tuner = hist
        ax = axs[0, 1]
        plot_tuner_history(record, ax=ax, label="loss: best over the starts, per step")
        cold = _cold_from(record)
        a = record.get("anneal")
        t_end = a.get("t_end") if isinstance(a, dict) else (1e-3 if cold is not None else None)
        at = "" if t_end is None else f" at T = {t_end:g}"
        if record.get("start_loss") is not None and record.get("loss") is not None:
            n = len(record["history"]) - 1
            ax.plot([0, n], [record["start_loss"], record["loss"]], "k*", ms=8,
                    label=f"loss{at} (sum of the terms): {record['start_loss']:.3g} → {record['loss']:.3g}")
        if cold is not None and cold > 0:
            ax.axvspan(0, cold, color="0.93", zorder=0,
                       label=f"steps < {cold}: smoothed reset annealed to T = {t_end:g}")
        if "terms" in record:
            ax.set_ylabel(f"loss; weighted terms at start → tuned{at}", fontsize=8)
        ax.legend(fontsize=6, loc="upper right")
        ax.set_title(f"Tuning history of the tuned CLOC ({tuner})", fontsize=9)
    st = ctx.results.get("step") or {}
    mg = ctx.results.get("margins") or {}
    names = [n for n in ("pid", "cloc", "cloc_k1", "tuned") if n in st]
    x = np.arange(len(BANDWIDTHS_HZ))
    width = 0.8 / max(len(names), 1)
    for i, n in enumerate(names):
        vals = [100 * st[n][str(int(b))]["overshoot"] for b in BANDWIDTHS_HZ]
        bars = axs[1, 1].bar(x + (i - (len(names) - 1) / 2) * width, vals, width=width, color=ctx.variants[n].color,
                             label=ctx.variants[n].label)
        if n in mg:
            labels = [f"{mg[n][str(int(b))]['pm_deg']:.0f}°" for b in BANDWIDTHS_HZ]
            axs[1, 1].bar_label(bars, labels=labels, fontsize=6, padding=1)
    axs[1, 1].set_xticks(x, [f"{b:g} Hz" for b in BANDWIDTHS_HZ])
    axs[1, 1].set_ylabel("step overshoot [%]")
    axs[1, 1].legend(fontsize=7)
    axs[1, 1].set_title("Simulated step overshoot (labels: DF phase margin)", fontsize=9)
    axs[1, 1].grid(True, axis="y", alpha=0.3)
    ctx.save(fig, "tuned")
    return {}


def tuned_section(report: dict) -> list:
    """The tuned-CLOC tables of ``report.md``."""
    L = []
    tu = report.get("tuned")
    if tu and tu.get("params"):
        L.append("## Tuned CLOC\n")
        L.append("| parameter | printed | tuned |")
        L.append("|---|---|---|")
        for k, val in tu["params"].items():
            L.append(f"| {k} | {fmt(get(tu, 'printed', k), 4)} | {fmt(val, 4)} |")
        L.append("")
        L += _history_lines(tu.get("history"))
        cg = tu.get("cglp_tuner")
        if isinstance(cg, dict) and cg.get("metrics"):
            L.append("The CgLp tuner on the example's own target, s^(0.3j) on [omega_l, omega_h] "
                     f"(`{escape(cg.get('source', ''))}`), describing-function metrics on 41 log-spaced points:\n")
            L.append("| CgLp | slope ratio | phase residual [deg] | gain spread [dB] |")
            L.append("|---|---|---|---|")
            for lab, m in (("printed zeta, eta (start)", cg.get("start_metrics") or {}), ("tuned", cg["metrics"])):
                L.append(f"| {lab} | {fmt(m.get('slope_ratio'), 3)} | {fmt(m.get('phase_residual_deg'), 2)} | "
                         f"{fmt(m.get('gain_spread_db'), 2)} |")
            L.append("")
    return L


def _history_lines(h) -> list:
    if not isinstance(h, dict):
        return ["The tuned design's file holds no tuning history (figure `tuned` leaves the panel empty).\n"]
    text = (f"Tuning history (figure `tuned`, top right, log scale): {h['steps']} steps of {escape(h['tuner'])}, "
            f"from {escape(h['source'])}; best loss over the starts {fmt(h['first'], 4)} at step 0 -> "
            f"{fmt(h['last'], 4)} at the last step.")
    if h.get("cold_from") is not None:
        how = "as recorded" if h.get("anneal_recorded") else "the stage's default schedule; the file does not record it"
        text += (f" Before step {h['cold_from']} the reset is smoothed at a temperature annealed to "
                 f"{h.get('t_end', 1e-3):g} ({how}): "
                 "those losses are not comparable with the later ones nor with the start loss below, which is "
                 "evaluated at the final temperature.")
    L = [text + "\n"]
    if h.get("terms"):
        L.append(f"Loss terms (weighted, at the final temperature): loss {fmt(h.get('start_loss'), 4)} at the "
                 f"printed start -> {fmt(h.get('loss'), 4)} tuned.\n")
        L.append("| term | weight | start | tuned |")
        L.append("|---|---|---|---|")
        for k, t in h["terms"].items():
            L.append(f"| {escape(k)} | {fmt(t['weight'], 3)} | {fmt(t['weight'] * t['start'], 3)} | "
                     f"{fmt(t['weight'] * t['end'], 3)} |")
        L.append("")
    return L


TUNED = Stage("tuned", stage_tuned, section=tuned_section)
TUNED_FIGURE = Stage("tuned_figure", stage_tuned_figure, figures={"tuned": "The tuned CLOC beside the printed one"})
