"""Stages on the elements (Sections III-IV): the complex-order approximations, the CgLp concept,
and checks of the statements on the FORE with shaped reset and on Q(s)."""

from __future__ import annotations

import numpy as np

from ..._cglp import cglp, default_kappa
from ..._complex_order import complex_order_response
from ..._reset_element import base_linear_system, fore
from ..._shaping_filter import phase_slope, recursive_filter, shaping_filter
from ..context import Context, Stage, new_figure
from ..design import PAPER
from .measure import band_metrics, db

__all__ = ["APPROXIMATIONS", "CGLP_CONCEPT", "SECTION3"]


def stage_approximations(ctx: Context) -> dict:
    """Figs. s0.4j and s-1+0.2j: DF of the shaped CgLp against the ideal complex-order operator."""
    from ...plotting import plot_bode

    res = {}
    for key, spec in (("s04j", PAPER["s04j"]), ("s_1_02j", PAPER["s_1_02j"])):
        wl, wh, beta = spec["omega_l"], spec["omega_h"], spec["beta"]
        alpha = spec.get("alpha", 0.0)  # alpha = -1: the integrator 1/s in series with the CgLp
        # design steps 6-7: omega_r = omega_l, omega_f = 10 omega_h; gamma = 0, default kappa (not printed)
        sf = shaping_filter(wl, spec["zeta"], spec["eta"], spec["M"], spec["N"], wl)
        c = cglp(wl, 0.0, 10 * wh, shaping=sf)
        w = np.logspace(np.log10(wl) - 1, np.log10(wh) + 1, ctx.settings.n_bode)
        wb = np.logspace(np.log10(wl), np.log10(wh), ctx.settings.n_band)
        def integ(x, alpha=alpha):  # s^alpha for the integer alpha (the integrator 1/s when -1)
            return (1j * x) ** alpha if alpha else np.ones_like(x)

        hs = ctx.cg(c, np.concatenate([w, wb]), ns=(1, 3))
        h, hb = hs[1][: w.size] * integ(w), hs[1][w.size:] * integ(wb)
        h3 = np.abs(hs[3][: w.size] * integ(3 * w))  # the integrator acts on the 3rd harmonic at 3 omega
        ideal = np.asarray(complex_order_response(w, alpha, beta))  # eqs. (complex)-(complex_phase)
        ib = np.asarray(complex_order_response(wb, alpha, beta))
        m = band_metrics(hb, wb)
        gi = db(hb / ib)  # gain against the ideal (for alpha = -1 the ideal falls 20 dB/decade)
        m["gain_spread_db"] = float(gi.max() - gi.min())
        target = beta * np.log(10.0)  # eq. (complex_phase): phase slope beta ln 10 rad/decade
        K = np.exp(np.mean(np.log(hb / ib)))  # best constant complex factor on the band (least squares in log)
        m.update(target_slope=float(target), slope_ratio=m["slope"] / target, fit_gain_db=float(db(K)),
                 fit_phase_deg=float(np.degrees(np.angle(K))),
                 h3_over_h1_max_in_band=float(np.max(np.abs(hs[3][w.size:]) / np.abs(hs[1][w.size:]))),
                 zeta=spec["zeta"], eta=spec["eta"], M=spec["M"], N=spec["N"], kappa=float(c.kappa), gamma=0.0,
                 omega_r=float(c.omega_r), omega_f=float(c.omega_f),
                 ideal_gain_db=float(-20 * np.log10(np.e) * beta * np.pi / 2))
        res[key] = m
        fig, axs = new_figure()
        ax2 = (axs[0, 0], axs[1, 0])
        name = "s^{%gj}" % beta if not alpha else "s^{%g+%gj}" % (alpha, beta)
        plot_bode(w, h, ax=ax2, label="DF of shaped CgLp" + (r" $\times$ 1/s" if alpha else ""), color="C3", lw=2)
        plot_bode(w, ideal * K, ax=ax2, label=rf"ideal ${name}$ $\times$ K", color="k", linestyle="--")
        axs[0, 0].semilogx(w, 20 * np.log10(np.maximum(h3, 1e-15)), color="C3", linestyle=":",
                           label=r"$|H_3|$" + (r" $\times$ 1/(3ω)" if alpha else ""))
        for a in ax2:
            a.axvspan(wl, wh, color="0.92", zorder=0)
        axs[0, 0].set_title(rf"${name}$ on [{wl:g}, {wh:g}] rad/s: N = M = {spec['N']}, ζ = {spec['zeta']}, "
                            rf"η = {spec['eta']}, γ = 0, κ = {float(c.kappa):.2f}, $ω_r$ = {wl:g}, $ω_f$ = {10 * wh:g}"
                            + (f"\nthe CgLp approximates $s^{{{beta:g}j}}$; the $s^{{-1}}$ part is an integrator"
                               if alpha else ""), fontsize=9)
        axs[0, 0].legend(fontsize=8, loc="lower left")
        axs[1, 0].text(0.02, 0.95, f"phase slope on the band {np.degrees(m['slope']):.1f} deg/dec (target "
                       f"{np.degrees(target):.1f}); K = {m['fit_gain_db']:.1f} dB, {m['fit_phase_deg']:.1f} deg",
                       transform=axs[1, 0].transAxes, fontsize=8, va="top")
        if not alpha:
            axs[0, 0].set_ylim(-30, 6)
        ctx.save(fig, key)
    return res


def stage_cglp_concept(ctx: Context) -> dict:
    """Fig. cglp: FORE DF (reset lag), its BLS, the lead, and the CgLp DF (conventional reset)."""
    from ...plotting import plot_bode

    wr, wf = 1.0, 100.0
    c = cglp(wr, 0.0, wf)
    c1 = cglp(wr, 0.0, wf, kappa=1.0)
    w = np.logspace(-2, 4, ctx.settings.n_bode)
    el = fore(wr, 0.0)
    h_lag = ctx.el(el, w, 0.0, ns=(1,))[1]
    bls = ctx.fr(base_linear_system(el), w)
    lead = ctx.fr(c.lead, w)
    h = h_lag * lead  # CgLp DF = FORE DF x lead (conventional reset: phi = 0)
    fig, axs = new_figure()
    ax2 = (axs[0, 0], axs[1, 0])
    plot_bode(w, bls, ax=ax2, label="linear lag 1/(s/ω_r+1) (the FORE's BLS)", color="0.55", linestyle=":")
    plot_bode(w, h_lag, ax=ax2, label="reset lag (FORE, γ = 0): DF", color="C0")
    plot_bode(w, lead, ax=ax2, label=f"linear lead (s/(κω_r)+1)/(s/ω_f+1), κ = {float(c.kappa):.2f}", color="C2",
              linestyle="--")
    plot_bode(w, h, ax=ax2, label="CgLp = reset lag × lead: DF", color="C3", lw=2)
    for a in ax2:
        for x in (wr, wf):
            a.axvline(x, color="0.5", lw=0.8, ls=":")
    axs[0, 0].set_title("The CgLp: ω_r = 1 rad/s, ω_f = 100 rad/s, conventional reset", fontsize=9)
    axs[0, 0].legend(fontsize=8, loc="lower left")
    axs[1, 0].set_xlabel("ω/ω_r")
    ctx.save(fig, "cglp")
    band = (w >= 3 * wr) & (w <= wf / 3)
    g, ph = db(h[band]), np.degrees(np.angle(h[band]))
    g1 = db(h_lag[band] * ctx.fr(c1.lead, w[band]))
    return dict(kappa=float(c.kappa), band_rad_s=[3 * wr, wf / 3], gain_db_min=float(g.min()),
                gain_db_max=float(g.max()), phase_lead_max_deg=float(ph.max()), phase_lead_min_deg=float(ph.min()),
                gain_db_kappa1=[float(g1.min()), float(g1.max())])


def stage_section3(ctx: Context) -> dict:
    """Checks of the Section III/IV statements on the FORE with shaped reset and on Q(s)."""
    r = {}
    ws = np.array([10.0, 30.0, 100.0, 1000.0])  # omega / omega_r >= 10
    els = {g: fore(1.0, g) for g in (-0.5, 0.0, 0.3, 0.6, 0.9)}

    def advantage(psi_deg, w, gamma=0.0):
        """Phase advantage of the FORE's DF over its BLS at reset phase psi (omega_r = 1)."""
        phi = -np.radians(psi_deg) - np.arctan(w)  # eq. (psi): psi = -phi - atan(omega/omega_r)
        h = ctx.el(els[gamma], w, phi, ns=(1,))[1]
        return np.degrees(np.angle(h * (1j * w + 1)))

    # psi = 0: the reset happens when the BLS output is zero
    wg = np.logspace(-1, 3, 41)
    hh = ctx.el(els[0.0], wg, -np.arctan(wg), ns=(1, 3))
    bls = 1.0 / (1j * wg + 1)
    k0 = float(default_kappa(0.0))
    h10 = ctx.el(els[0.0], np.array([10.0]), -np.arctan(10.0), ns=(1,))[1][0]
    ph = {name: float(np.degrees(np.angle(h10 * (1j * 10 / kap + 1) / (1j * 10 / 1e6 + 1))))
          for name, kap in (("kappa_default", k0), ("kappa_1", 1.0))}
    e3, e1 = float(np.max(np.abs(hh[3]))), float(np.max(np.abs(hh[1] - bls)))
    r["psi0_linear"] = dict(
        h3_max=e3, h1_minus_bls_max=e1, cglp_phase_deg_at_10wr=ph,
        holds=bool(e3 < 1e-9 and e1 < 1e-9 and abs(ph["kappa_1"]) < 0.01), depends_on_kappa=True,
        measured=(f"max |H_3| = {e3:.1e}, max |H_1 - BLS| = {e1:.1e}; CgLp phase at 10 ω_r: {ph['kappa_1']:.2f} deg "
                  f"with kappa = 1, {ph['kappa_default']:.2f} deg with kappa = {k0:.2f}"),
        note="with psi = 0 the CgLp is linear, (s/(kappa w_r)+1)/((s/w_r+1)(s/w_f+1)); its phase is zero only for "
             "kappa = 1 (with the default kappa it is a lag).")
    psis = np.linspace(0, -90, 19)
    leads = np.array([advantage(p, ws) for p in psis])  # (psi, omega)
    mono = bool(np.all(np.diff(leads, axis=0) > 0))
    r["psi_monotone"] = dict(psi_deg=psis, advantage_deg_at_10wr=leads[:, 0], holds=mono,
                             measured=f"phase advantage at 10 ω_r: {leads[0, 0]:.1f} deg (psi = 0) rising "
                                      f"{'monotonically' if mono else 'NOT monotonically'} to {leads[-1, 0]:.1f} deg "
                                      f"(psi = -90)")
    spread = float(np.max(np.ptp(leads, axis=1)))
    adv_g = {g: advantage(-90.0, ws, g) for g in els}
    spread = max(spread, max(float(np.ptp(v)) for v in adv_g.values()))
    r["lead_gamma_psi_only"] = dict(omega_over_omega_r=ws, max_spread_deg=spread, holds=spread < 2.0,
                                    measured=f"largest change of the phase advantage over ω/ω_r in [10, 1000] at "
                                             f"fixed (gamma, psi): {spread:.2f} deg (criterion < 2 deg)")
    lg = np.array([adv_g[g][2] for g in els])
    r["gamma_monotone"] = dict(gamma=list(els), advantage_deg=lg, holds=bool(np.all(np.diff(lg) < 0)),
                               measured="phase advantage at 100 ω_r, psi = -90 deg: " +
                                        ", ".join(f"γ = {g:g}: {x:.1f} deg" for g, x in zip(els, lg)))
    # eq. (calG): the mean phase slope of the recursion. Independent check: the phase of an unbounded
    # recursion, sum of corner phases (numpy, 401 zeros and poles each way), over one decade; and the
    # mean slope of the printed (finite) filters between omega_l and the last zero.
    rows = []
    for key, zeta, eta, M, N in (("tamed", PAPER["zeta"], PAPER["eta"], PAPER["M"], PAPER["N"]),
                                 ("s04j", PAPER["s04j"]["zeta"], PAPER["s04j"]["eta"], 4, 4),
                                 ("s_1_02j", PAPER["s_1_02j"]["zeta"], PAPER["s_1_02j"]["eta"], 7, 7)):
        k = np.arange(-200, 201)

        def ph_inf(x):
            return np.sum(np.arctan(x / zeta ** k)) - np.sum(np.arctan(x / eta ** k))

        unbounded = float(ph_inf(1e10) - ph_inf(1e-10)) / 20.0  # mean over 20 decades (many periods)
        Q = recursive_filter(1.0, zeta, eta, M, N)
        wq = np.logspace(0.0, np.log10(zeta ** (M - 1)), 81)  # omega_l .. last zero
        finite = float(np.polyfit(np.log10(wq), np.unwrap(np.angle(ctx.fr(Q, wq))), 1)[0])
        pred = float(phase_slope(zeta, eta))  # eq. (calG)
        rows.append(dict(filter=key, zeta=zeta, eta=eta, M=M, N=N, formula_rad_per_dec=pred,
                         unbounded_rad_per_dec=unbounded, printed_filter_rad_per_dec=finite,
                         rel_error_unbounded=abs(unbounded - pred) / abs(pred),
                         rel_error_printed_filter=abs(finite - pred) / abs(pred)))
    worst = max(x["rel_error_unbounded"] for x in rows)
    r["calG"] = dict(rows=rows, holds=worst < 0.01,
                     measured="; ".join(f"{x['filter']}: formula {x['formula_rad_per_dec']:.3f}, unbounded recursion "
                                        f"{x['unbounded_rad_per_dec']:.3f}, printed filter {x['printed_filter_rad_per_dec']:.3f}"
                                        " rad/decade" for x in rows) + " (criterion: unbounded within 1 %)",
                     note="eq. (calG) is the slope of an unbounded recursion; the printed filters (M = N = 4..8) "
                          "reach 80-91 % of it between omega_l and their last zero.")
    ap = ctx.results.get("approximations") or {}
    for key in ("s04j", "s_1_02j"):
        m = ap.get(key)
        if m:
            ok = abs(m["slope_ratio"] - 1) <= 0.1 and m["gain_spread_db"] <= 1.0
            r[key] = dict(holds=ok, note=None if key == "s04j" else
                          "the paper prints only N, M, zeta, eta for this example; gamma = 0, omega_r = omega_l, "
                          "omega_f = 10 omega_h and the default kappa are our reading (design steps 6-7)",
                          measured=(f"phase slope {np.degrees(m['slope']):.1f} deg/dec vs target "
                                              f"{np.degrees(m['target_slope']):.1f} (ratio {m['slope_ratio']:.2f}), "
                                              f"residual {m['phase_residual_deg']:.1f} deg, gain spread "
                                              f"{m['gain_spread_db']:.2f} dB (criterion: ratio within 10 %, spread <= 1 dB)"))
    cc = ctx.results.get("cglp_concept")
    if cc:
        ok = max(abs(cc["gain_db_min"]), abs(cc["gain_db_max"])) <= 1.5 and cc["phase_lead_min_deg"] > 0
        ok1 = max(abs(x) for x in cc["gain_db_kappa1"]) <= 1.5
        r["cglp_unity_gain"] = dict(
            holds=ok, depends_on_kappa=ok != ok1,
            measured=(f"on [3 ω_r, ω_f/3]: gain {cc['gain_db_min']:.2f} to {cc['gain_db_max']:.2f} dB with kappa = "
                      f"{cc['kappa']:.2f} ({cc['gain_db_kappa1'][0]:.2f} to {cc['gain_db_kappa1'][1]:.2f} dB with "
                      f"kappa = 1), phase lead {cc['phase_lead_min_deg']:.1f} to {cc['phase_lead_max_deg']:.1f} deg "
                      "(criterion: |gain| <= 1.5 dB)"),
            note="unity gain needs the kappa rule: with kappa = 1 the CgLp keeps the FORE's DF gain excess.")
    return r


APPROXIMATIONS = Stage("approximations", stage_approximations, figures={
    "s04j": "s^(0.4j) and the DF of the shaped CgLp on [1, 10] rad/s (N = M = 4, zeta = 3.72, eta = 21.37)",
    "s_1_02j": "s^(-1+0.2j) on [0.1, 10] rad/s: the shaped CgLp approximates s^(0.2j) (N = M = 7, zeta = 2.93, "
               "eta = 4.30); the s^-1 part is the integrator 1/s in series",
})
CGLP_CONCEPT = Stage("cglp_concept", stage_cglp_concept, figures={
    "cglp": "The CgLp concept: reset lag (FORE, gamma = 0), linear lead, and their combination (DF)",
})
SECTION3 = Stage("section3", stage_section3)  # shown through the claims table
