"""Stages on the loop in the frequency domain (Section V): the controllers' Bode diagrams, the
open-loop HOSIDFs with psi = -angle Q, the DF phase margins, and the H_beta stability test."""

from __future__ import annotations

import numpy as np

from ..._closed_loop import closed_loop
from ..._hbeta import hbeta_test
from ..._margins import phase_margin
from ..context import Context, Stage, new_figure
from ..design import BAND_HZ, BANDWIDTHS_HZ, CROSSOVER_RAD_S, OMEGA_H, OMEGA_L, PAPER
from ..markdown import escape, fmt, get, variant_label
from .measure import band_metrics, crossings, db, local_minima

__all__ = ["CONTROLLERS", "OPENLOOP", "MARGINS", "HBETA"]


def stage_controllers(ctx: Context) -> dict:
    """Fig. controllers: Bode of the PID controller and DF of the CLOC controller (kp included)."""
    from ...plotting import mark_frequency, plot_bode

    w = ctx.grid_hz(1, 1e5)
    wc = CROSSOVER_RAD_S
    wp = wc * np.array([10 ** -0.01, 10 ** 0.01, 0.1, 10.0])  # slope at the crossover, 10 Hz, 1 kHz
    fig, axs = new_figure()
    ax2 = (axs[0, 0], axs[1, 0])
    res = {}
    for name, v in ctx.variants.items():
        loop = v.loop(100.0)
        ww = np.concatenate([w, wp])
        C = ctx.ol(loop, ww, ns=(1,))[1] / ctx.fr(loop.plant, ww)  # controller DF = L_1 / P
        plot_bode(w, C[: w.size], ax=ax2, Hz=True, label=v.label + ("" if name == "pid" else ": DF"), color=v.color,
                  linestyle=v.linestyle)
        g = db(C[w.size:])
        res[name] = dict(gain_slope_db_per_dec=float((g[1] - g[0]) / 0.02), gain_db_10hz=float(g[2]),
                         gain_db_1khz=float(g[3]))
    for name, d in res.items():
        if name != "pid":
            d["gain_vs_pid_db_low"] = d["gain_db_10hz"] - res["pid"]["gain_db_10hz"]
            d["gain_vs_pid_db_high"] = d["gain_db_1khz"] - res["pid"]["gain_db_1khz"]
    mark_frequency(ax2, wc, Hz=True)
    axs[0, 0].legend(fontsize=8)
    axs[0, 0].set_title("Controllers at 100 Hz bandwidth (PID: linear; CLOC: describing function)", fontsize=9)
    ctx.save(fig, "controllers")
    return res


def stage_openloop(ctx: Context) -> dict:
    """Fig. openloop: L of the PID, HOSIDFs L_n of the CLOC (plant included), psi = -angle Q."""
    from ...plotting import mark_frequency, plot_bode, plot_hosidf

    w = ctx.grid_hz(1, 1e5)
    f = w / (2 * np.pi)
    fig, axs = new_figure(3, 1, figsize=(7.0, 7.6), gridspec_kw=dict(height_ratios=[3, 2, 1.5]))
    ax2 = (axs[0, 0], axs[1, 0])
    plot_bode(w, ctx.ol(ctx.variants["pid"].loop(100.0), w, ns=(1,))[1], ax=ax2, Hz=True, label="PID", color="C0")
    res = {}
    w12 = 2 * np.pi * 12.0
    for name, v in ctx.variants.items():
        if not v.is_reset:
            continue
        loop = v.loop(100.0)
        hs = ctx.ol(loop, np.append(w, w12))
        h12 = {n: x[-1] for n, x in hs.items()}
        hs = {n: x[:-1] for n, x in hs.items()}
        if name == "cloc":
            plot_hosidf(hs, w, harmonics=ctx.settings.harmonics, ax=ax2, Hz=True, label="CLOC", color=v.color)
        else:
            plot_bode(w, hs[1], ax=ax2, Hz=True, label=v.label, color=v.color, linestyle=v.linestyle, lw=1)
        # psi = -angle Q (Sec. IV); the FORE's harmonics vanish where psi = 0 mod 180 deg, i.e. where the reset
        # instant is a zero crossing of the BLS output (hosidf module: z0 ~ Im(P1 e^{-j phi}) = 0).
        # from SF = Q K (eq. (psi): psi = -angle SF - atan(omega/omega_r)); the loop's SF realisation is
        # well conditioned, Q's alone (high-frequency gain ~1e10) loses ~6 digits at low frequency
        ww = np.append(w, w12)
        wr = float(loop.reset.B[0, 0])  # the FORE's B is omega_r
        sfw = ctx.fr(loop.shaping, ww)
        psi = -np.degrees(np.unwrap(np.angle(sfw[:-1])) + np.arctan(w / wr))
        psi12 = float(-np.degrees(np.angle(sfw[-1]) + np.arctan(w12 / wr)))
        if name == "cloc":
            axs[2, 0].semilogx(f, psi, color="k", label=r"$\psi = -\angle Q$ (printed ζ, η)")
        elif name == "tuned":
            axs[2, 0].semilogx(f, psi, color=v.color, linestyle=v.linestyle, label=r"$\psi$, tuned")
        ks = range(int(np.floor(psi.min() / 180)), int(np.ceil(psi.max() / 180)) + 1)
        mod180 = sorted(x for k in ks for x in crossings(f, psi, 180.0 * k))
        r3 = np.abs(hs[3]) / np.abs(hs[1])
        notches = []
        for fn in local_minima(f, r3):  # refine each notch on a fine grid
            wf_ = 2 * np.pi * np.logspace(np.log10(fn) - 0.02, np.log10(fn) + 0.02, ctx.settings.n_bode)
            hh = ctx.ol(loop, wf_, ns=(1, 3))
            rr = np.abs(hh[3]) / np.abs(hh[1])
            k = int(np.argmin(rr))
            notches.append((float(wf_[k] / (2 * np.pi)), float(rr[k])))
        wb = np.logspace(np.log10(OMEGA_L), np.log10(OMEGA_H), ctx.settings.n_band)
        bm = band_metrics(ctx.cg(v.cglp(), wb, ns=(1,))[1], wb)
        res[name] = dict(
            psi_zero_crossings_hz=crossings(f, psi), psi_mod180_crossings_hz=mod180, psi_min_deg=float(psi.min()),
            psi_at_12hz_deg=psi12, l3_over_l1_at_12hz=float(abs(h12[3]) / abs(h12[1])),
            harmonic_notches_hz=[x for x, _ in notches], notch_depth_l3_over_l1=[y for _, y in notches],
            l3_over_l1_max=float(r3.max()), l3_over_l1_max_hz=float(f[np.argmax(r3)]),
            cglp_phase_slope_deg_per_dec=float(np.degrees(bm["slope"])),
            target_phase_slope_deg_per_dec=float(np.degrees(PAPER["beta"] * np.log(10))), cglp_band_metrics=bm)
        if name == "cloc":
            for fn, _ in notches:
                mark_frequency([axs[0, 0], axs[2, 0]], 2 * np.pi * fn, Hz=True, color="C3",
                               label=f"notch of the harmonics, {fn:.3g} Hz")
    mark_frequency([axs[0, 0], axs[2, 0]], w12, Hz=True, color="0.3", linestyle="--", label="12 Hz (paper's notch)")
    for a in axs[:, 0]:
        a.axvspan(*BAND_HZ, color="0.93", zorder=0)
    for y, ls in ((0, "-"), (-180, ":")):
        axs[2, 0].axhline(y, color="0.5", lw=0.8, ls=ls)
    axs[2, 0].set_ylabel(r"$\psi$ [deg]")
    axs[2, 0].set_xlabel("frequency [Hz]")
    axs[2, 0].grid(True, which="both", alpha=0.3)
    axs[2, 0].legend(fontsize=7, loc="lower left")
    axs[1, 0].set_xlabel("")
    axs[0, 0].set_ylim(-200, 140)
    axs[0, 0].legend(fontsize=7, ncol=2, loc="lower left")
    axs[0, 0].set_title(r"Open loop at 100 Hz bandwidth: PID and the CLOC's HOSIDFs ($[\omega_l, \omega_h]$ shaded)",
                        fontsize=9)
    ctx.save(fig, "openloop")
    return res


def stage_margins(ctx: Context) -> dict:
    """Phase margins and crossovers from the DF (cloc_jax.phase_margin) at 50/100/200 Hz, and kp."""
    res = {}
    for name, v in ctx.variants.items():
        res[name] = {}
        for bw in BANDWIDTHS_HZ:
            loop = v.loop(bw)
            pm = phase_margin(loop)
            res[name][str(int(bw))] = dict(pm_deg=float(pm.pm_deg), crossover_hz=float(pm.crossover_hz),
                                           kp=float(loop.kp))
    return res


def stage_hbeta(ctx: Context) -> dict:
    """H_beta test (cloc_jax.hbeta_test) of each CLOC, closed-loop eigenvalues of the PID, at 50/100/200 Hz."""
    res = {}
    for name, v in ctx.variants.items():
        res[name] = {}
        for bw in BANDWIDTHS_HZ:
            loop = v.loop(bw)
            if not loop.is_reset:
                eig = np.linalg.eigvals(np.asarray(closed_loop(loop).A))
                ok = bool(np.all(eig.real < 0))
                res[name][str(int(bw))] = dict(passed=ok, bls_stable=ok, reason="linear loop: closed-loop eigenvalues "
                                               + ("in the open left half-plane" if ok else "not all stable"))
                continue
            h = hbeta_test(loop)
            res[name][str(int(bw))] = dict(passed=bool(h.passed), bls_stable=bool(h.bls_stable), reason=h.reason,
                                           worst_omega=float(h.worst_omega), beta=h.beta)
    return res


def margins_section(report: dict) -> list:
    """The phase-margin table of ``report.md``."""
    L = []
    variants = report.get("variants", {})
    m = report.get("margins")
    if m:
        L.append("## Phase margins (describing function) and crossovers\n")
        L.append("| controller | " + " | ".join(f"{bw} Hz: PM [deg] / crossover [Hz]" for bw in (50, 100, 200)) + " |")
        L.append("|---|" + "---|" * 3)
        for v, by in m.items():
            cells = [f"{fmt(get(by, str(bw), 'pm_deg'))} / {fmt(get(by, str(bw), 'crossover_hz'))}" for bw in (50, 100, 200)]
            L.append(f"| {variant_label(variants, v)} | " + " | ".join(cells) + " |")
        L.append("")
    return L


def hbeta_section(report: dict) -> list:
    """The H_beta table of ``report.md``."""
    L = []
    variants = report.get("variants", {})
    hb = report.get("hbeta")
    if hb:
        L.append("## H_beta stability test\n")
        L.append("| controller | bandwidth [Hz] | BLS stable | H_beta | reason |")
        L.append("|---|---|---|---|---|")
        for v, by in hb.items():
            if not isinstance(by, dict):
                continue
            for bw, d in by.items():
                if isinstance(d, dict) and "passed" in d:
                    L.append(f"| {variant_label(variants, v)} | {bw} | {d['bls_stable']} | "
                             f"{'passes' if d['passed'] else 'fails'} | {escape(d['reason'])} |")
        L.append("")
    return L


CONTROLLERS = Stage("controllers", stage_controllers, figures={
    "controllers": "Bode diagram of the PID and DF of the CLOC at 100 Hz bandwidth",
})
OPENLOOP = Stage("openloop", stage_openloop, figures={
    "openloop": "Open-loop Bode of the PID and HOSIDFs of the CLOC including the plant, with psi = -angle Q",
})
MARGINS = Stage("margins", stage_margins, section=margins_section)
HBETA = Stage("hbeta", stage_hbeta, section=hbeta_section)
