"""The claims of the paper's Sections III-V, checked one by one against the measured numbers.

:func:`evaluate_claims` gives each claim a verdict per controller variant (the printed CLOC
with the default kappa rule, with kappa = 1, and the tuned CLOC): ``True`` (holds), ``False``
(does not hold) or ``None`` (not measured). A claim *depends on kappa* when the two printed
variants disagree. The element-level statements (Sections III-IV) are measured by the stage
``section3`` and carry one verdict, ``"all"``.
"""

from __future__ import annotations

import numpy as np

from .markdown import escape, fmt, get

__all__ = ["CLAIMS", "VARIANT_LABELS", "SAME_PM_TOL_DEG", "LOW_FREQ_MAX_HZ", "NEAR_FACTOR", "evaluate_claims",
           "findings", "claims_section", "findings_section"]

#: Controller variants of the CLOC that claims are checked for, in table order.
VARIANT_LABELS = {
    "cloc": "printed, kappa=1.62 (default rule)",
    "cloc_k1": "printed, kappa=1",
    "tuned": "tuned (cloc_jax tuner)",
}
#: "The same phase margin" is read as |PM_CLOC - PM_PID| <= this (degrees).
SAME_PM_TOL_DEG = 2.0
#: "Low frequencies" of the tracking claim: sweep points at or below this (Hz), a decade below 100 Hz.
LOW_FREQ_MAX_HZ = 10.0
#: "psi crosses zero near 12 Hz": accepted when the crossing/notch is within a factor of this of 12 Hz.
NEAR_FACTOR = 1.5


def _verdict(ok, text):
    return {"holds": None if ok is None else bool(ok), "measured": text}


def _pm(r, v, bw):
    return get(r, "margins", v, str(int(bw)), "pm_deg")


def _os(r, v, bw):
    x = get(r, "step", v, str(int(bw)), "overshoot")
    return None if x is None else 100.0 * x


def _claim_same_pm(r, v):
    a, b = _pm(r, v, 100), _pm(r, "pid", 100)
    if a is None or b is None:
        return _verdict(None, "not measured")
    return _verdict(abs(a - b) <= SAME_PM_TOL_DEG, f"PM at 100 Hz: CLOC {fmt(a)} deg vs PID {fmt(b)} deg")


def _claim_lower_slope(r, v):
    a, b = get(r, "controllers", v, "gain_slope_db_per_dec"), get(r, "controllers", "pid", "gain_slope_db_per_dec")
    if a is None or b is None:
        return _verdict(None, "not measured")
    return _verdict(a < b, f"controller gain slope at 100 Hz: CLOC {fmt(a)} vs PID {fmt(b)} dB/decade")


def _claim_gain_low_high(r, v):
    lo = get(r, "controllers", v, "gain_vs_pid_db_low")
    hi = get(r, "controllers", v, "gain_vs_pid_db_high")
    if lo is None or hi is None:
        return _verdict(None, "not measured")
    return _verdict(lo > 0 and hi < 0, f"|C_CLOC|/|C_PID| at 10 Hz {fmt(lo)} dB, at 1 kHz {fmt(hi)} dB")


def _claim_overshoot_all(r, v):
    bws = (50, 100, 200)
    a = [_os(r, v, bw) for bw in bws]
    b = [_os(r, "pid", bw) for bw in bws]
    if any(x is None for x in a + b):
        return _verdict(None, "not measured")
    ok = all(x < y for x, y in zip(a, b))
    txt = ", ".join(f"{bw} Hz: {fmt(x)} % vs {fmt(y)} %" for bw, x, y in zip(bws, a, b))
    return _verdict(ok, "overshoot CLOC vs PID " + txt)


def _claim_pid_pm_falls(r, v):
    a, b = _pm(r, "pid", 100), _pm(r, "pid", 200)
    oa, ob = _os(r, "pid", 100), _os(r, "pid", 200)
    if a is None or b is None:
        return _verdict(None, "not measured")
    ok = b < a and (oa is None or ob is None or ob > oa)
    txt = f"PID PM {fmt(a)} -> {fmt(b)} deg"
    if oa is not None and ob is not None:
        txt += f", overshoot {fmt(oa)} -> {fmt(ob)} %"
    return _verdict(ok, txt + " (100 -> 200 Hz)")


def _claim_cloc_pm_rises(r, v):
    a, b = _pm(r, v, 100), _pm(r, v, 200)
    oa, ob = _os(r, v, 100), _os(r, v, 200)
    if a is None or b is None:
        return _verdict(None, "not measured")
    ok = b > a and (oa is None or ob is None or ob < oa)
    txt = f"CLOC PM {fmt(a)} -> {fmt(b)} deg"
    if oa is not None and ob is not None:
        txt += f", overshoot {fmt(oa)} -> {fmt(ob)} %"
    return _verdict(ok, txt + " (100 -> 200 Hz)")


def _claim_both_lose_50(r, v):
    vals = {c: (_pm(r, c, 50), _pm(r, c, 100), _os(r, c, 50), _os(r, c, 100)) for c in ("pid", v)}
    if any(x[0] is None or x[1] is None for x in vals.values()):
        return _verdict(None, "not measured")
    ok = all(p50 < p100 for p50, p100, _, _ in vals.values())
    have_os = all(o50 is not None and o100 is not None for _, _, o50, o100 in vals.values())
    if have_os:
        ok = ok and all(o50 > o100 for _, _, o50, o100 in vals.values())
    parts = []
    for c, (p50, p100, o50, o100) in vals.items():
        s = f"{'PID' if c == 'pid' else 'CLOC'} PM {fmt(p100)} -> {fmt(p50)} deg"
        if have_os:
            s += f", overshoot {fmt(o100)} -> {fmt(o50)} %"
        parts.append(s)
    return _verdict(ok, "; ".join(parts) + " (100 -> 50 Hz)")


def _claim_lower_os_lower_pm_50(r, v):
    pa, pb, oa, ob = _pm(r, v, 50), _pm(r, "pid", 50), _os(r, v, 50), _os(r, "pid", 50)
    if None in (pa, pb, oa, ob):
        return _verdict(None, "not measured")
    return _verdict(oa < ob and pa < pb,
                    f"50 Hz: CLOC PM {fmt(pa)} deg, overshoot {fmt(oa)} %; PID PM {fmt(pb)} deg, overshoot {fmt(ob)} %")


def _claim_lower_os_same_pm(r, v):
    # "lower overshoot ... even when two controllers have the same phase margin": at the bandwidth
    # where the phase margins are closest.
    best = None
    for bw in (50, 100, 200):
        pa, pb, oa, ob = _pm(r, v, bw), _pm(r, "pid", bw), _os(r, v, bw), _os(r, "pid", bw)
        if None in (pa, pb):
            continue
        if best is None or abs(pa - pb) < abs(best[1] - best[2]):
            best = (bw, pa, pb, oa, ob)
    if best is None:
        return _verdict(None, "not measured")
    bw, pa, pb, oa, ob = best
    if oa is None or ob is None:
        return _verdict(None, f"closest PMs at {bw} Hz ({fmt(pa)} vs {fmt(pb)} deg); overshoot not measured")
    same = abs(pa - pb) <= SAME_PM_TOL_DEG
    txt = (f"closest PMs at {bw} Hz: CLOC {fmt(pa)} vs PID {fmt(pb)} deg; overshoot {fmt(oa)} % vs {fmt(ob)} %"
           + ("" if same else f" (no bandwidth has PMs within {SAME_PM_TOL_DEG:g} deg)"))
    return _verdict(same and oa < ob, txt)


def _claim_low_freq_error(r, v):
    a = get(r, "sensitivity", v, "low_freq_ratio_mean")
    b = get(r, "sensitivity", "pid", "low_freq_ratio_mean")
    sa, sb = get(r, "sin", v, "e_rms"), get(r, "sin", "pid", "e_rms")
    if a is None or b is None:
        return _verdict(None, "not measured")
    ok = a < b and (sa is None or sb is None or sa < sb)
    txt = f"mean ||e||/||r|| for f <= {LOW_FREQ_MAX_HZ:g} Hz: CLOC {fmt(a, 3)} vs PID {fmt(b, 3)}"
    if sa is not None and sb is not None:
        txt += f"; r = sin(2 pi t): e_rms CLOC {fmt(sa, 3)} vs PID {fmt(sb, 3)}"
    return _verdict(ok, txt)


def _claim_lower_peak(r, v):
    a, b = get(r, "sensitivity", v, "peak"), get(r, "sensitivity", "pid", "peak")
    fa, fb = get(r, "sensitivity", v, "peak_hz"), get(r, "sensitivity", "pid", "peak_hz")
    if a is None or b is None:
        return _verdict(None, "not measured")
    return _verdict(a < b, f"peak ||e||/||r||: CLOC {fmt(a, 2)} at {fmt(fa, 0)} Hz vs PID {fmt(b, 2)} at {fmt(fb, 0)} Hz")


def _claim_psi_12hz(r, v):
    o = get(r, "openloop", v)
    if o is None:
        return _verdict(None, "not measured")
    zc = o.get("psi_zero_crossings_hz") or []
    notch = o.get("harmonic_notches_hz") or []
    psi12 = o.get("psi_at_12hz_deg")
    near = [f for f in zc if 12 / NEAR_FACTOR <= f <= 12 * NEAR_FACTOR]
    near_notch = [f for f in notch if 12 / NEAR_FACTOR <= f <= 12 * NEAR_FACTOR]
    txt = (f"psi(12 Hz) = {fmt(psi12)} deg; psi = 0 (mod 180 deg) at "
           f"{', '.join(fmt(f, 0) + ' Hz' for f in o.get('psi_mod180_crossings_hz') or []) or 'no frequency'}"
           f"; psi = 0 at {', '.join(fmt(f, 1) + ' Hz' for f in zc) or 'no frequency'}"
           f"; notches of |L_3| at {', '.join(fmt(f, 0) + ' Hz' for f in notch) or 'no frequency'}")
    return _verdict(bool(near) and bool(near_notch), txt)


def _claim_notch_where_psi0(r, v):
    o = get(r, "openloop", v)
    if o is None:
        return _verdict(None, "not measured")
    notch = o.get("harmonic_notches_hz") or []
    cross = o.get("psi_mod180_crossings_hz") or []
    if not cross:
        return _verdict(None, "psi does not reach 0 (mod 180 deg) between 1 Hz and 100 kHz: nothing to check"
                        + (f" (shallow minima of |L_3|/|L_1| at {', '.join(fmt(f, 0) for f in notch)} Hz)" if notch else ""))
    if not notch:
        return _verdict(False, f"psi = 0 (mod 180 deg) at {', '.join(fmt(c, 0) for c in cross)} Hz but no notch")
    err = max(min(abs(np.log10(c / f)) for f in notch) for c in cross)
    return _verdict(err < 0.02, f"notches {', '.join(fmt(f, 0) for f in notch)} Hz; psi = 0 mod 180 deg at "
                    f"{', '.join(fmt(c, 0) for c in cross)} Hz (largest distance {fmt(err, 3)} decade)")


def _claim_phase_slope(r, v):
    o = get(r, "openloop", v)
    if o is None or o.get("cglp_phase_slope_deg_per_dec") is None:
        return _verdict(None, "not measured")
    s, t = o["cglp_phase_slope_deg_per_dec"], o["target_phase_slope_deg_per_dec"]
    return _verdict(s > 0, f"CgLp DF phase slope on [omega_l, omega_h]: {fmt(s)} deg/decade "
                    f"(target beta ln10 = {fmt(t)} deg/decade, ratio {fmt(s / t, 2)})")


def _claim_hbeta(r, v):
    hs = {bw: get(r, "hbeta", v, bw) for bw in ("50", "100", "200")}
    if any(h is None for h in hs.values()):
        return _verdict(None, "not measured")
    bls = {bw: bool(h["bls_stable"]) for bw, h in hs.items()}
    txt = ("BLS stable at 50/100/200 Hz: " + "/".join("yes" if bls[b] else "NO" for b in ("50", "100", "200"))
           + "; H_beta " + "/".join("passes" if hs[b]["passed"] else "fails" for b in ("50", "100", "200"))
           + f" ({hs['100']['reason']} at 100 Hz)")
    return _verdict(all(bls.values()), txt)


def _claim_pm_rule(r, v):
    # step 8 / Fig. controllers: "the same phase margin as PID is achieved" -- and the PM that is
    # reached at all three bandwidths.
    vals = [_pm(r, v, bw) for bw in (50, 100, 200)]
    if None in vals:
        return _verdict(None, "not measured")
    return _verdict(min(vals) > 0, "PM at 50/100/200 Hz: " + "/".join(fmt(x) for x in vals) + " deg")


def _global(r, key):
    return get(r, "section3", key)


# (id, section, claim as printed, evaluator(report, variant) or None, global key for Section III/IV checks)
CLAIMS = [
    ("approx-s04j", "IV, Fig. s0.4j", "the shaped CgLp approximates s^(0.4j) on [1, 10] rad/s (N=M=4, zeta=3.72, eta=21.37)",
     None, "s04j"),
    ("approx-s-1+0.2j", "IV, Fig. s-1+0.2j", "the shaped CgLp (times 1/s) approximates s^(-1+0.2j) on [0.1, 10] rad/s",
     None, "s_1_02j"),
    ("cglp-unity-gain", "III, Fig. cglp", "CgLp shows unity gain and phase lead within a range of frequencies",
     None, "cglp_unity_gain"),
    ("psi0-linear", "III", "psi = 0: the reset does not act, higher harmonics vanish and the CgLp's phase stays at zero",
     None, "psi0_linear"),
    ("psi-90-more-lead", "III", "as psi -> -90 deg the reset element provides more phase advantage", None, "psi_monotone"),
    ("lead-gamma-psi", "III", "for omega > 10 omega_r the phase advantage depends only on gamma and psi", None,
     "lead_gamma_psi_only"),
    ("gamma-lead", "III", "decreasing gamma increases the phase lead", None, "gamma_monotone"),
    ("calG-slope", "IV, eq. (calG)", "mean phase slope of Q(s) is (pi/2)/log10(zeta) - (pi/2)/log10(eta) rad/decade", None,
     "calG"),
    ("same-pm", "V, Fig. controllers", "CLOC achieves the same phase margin as PID (at 100 Hz)", _claim_same_pm, None),
    ("lower-slope", "V, Fig. controllers", "CLOC has a lower positive gain slope around the crossover", _claim_lower_slope,
     None),
    ("gain-low-high", "V, Fig. controllers", "higher gain below the bandwidth and lower gain above it than PID",
     _claim_gain_low_high, None),
    ("psi-12hz", "V, Fig. openloop", "at 12 Hz, where psi crosses zero, the higher harmonics notch to zero",
     _claim_psi_12hz, None),
    ("notch-psi0", "V, Fig. openloop (corrected)", "the higher harmonics vanish where psi = 0 (mod 180 deg)",
     _claim_notch_where_psi0, None),
    ("psi-phase-slope", "V, Fig. openloop", "psi creates a positive phase slope for the CgLp", _claim_phase_slope, None),
    ("lower-os-all", "V, Fig. step", "CLOC shows a lower overshoot than PID in all cases (50/100/200 Hz)",
     _claim_overshoot_all, None),
    ("lower-os-same-pm", "V, Fig. step", "... even when the two controllers have the same phase margin",
     _claim_lower_os_same_pm, None),
    ("pid-pm-falls", "V, Fig. step", "100 -> 200 Hz: PID's phase margin falls and its overshoot rises",
     _claim_pid_pm_falls, None),
    ("cloc-pm-rises", "V, Fig. step", "100 -> 200 Hz: CLOC's phase margin rises and its overshoot falls",
     _claim_cloc_pm_rises, None),
    ("both-lose-50", "V, Fig. step", "at 50 Hz both controllers lose phase margin and overshoot more",
     _claim_both_lose_50, None),
    ("lower-os-lower-pm-50", "V, Fig. step", "at 50 Hz CLOC still overshoots less than PID although its phase margin is lower",
     _claim_lower_os_lower_pm_50, None),
    ("lower-low-freq-error", "V, Figs. sensitivity, sin", "CLOC has a lower tracking error at low frequencies",
     _claim_low_freq_error, None),
    ("lower-peak", "V, Fig. sensitivity", "CLOC has a lower peak of sensitivity", _claim_lower_peak, None),
    ("bls-stable", "V, design step 2", "omega_d = omega_c/1.5, omega_t = 1.5 omega_c make the BLS stable (needed for H_beta), "
     "at every bandwidth of the example",
     _claim_hbeta, None),
    ("positive-pm", "V, design step 8", "gamma = 0 gives a positive phase margin at each bandwidth", _claim_pm_rule, None),
]


def evaluate_claims(report: dict) -> list:
    """The claims table: one entry per claim with a verdict per variant (see module docstring)."""
    rows = []
    for cid, section, text, fn, gkey in CLAIMS:
        row = {"id": cid, "section": section, "claim": text, "results": {}}
        if fn is None:
            g = _global(report, gkey)
            if g is None:
                row["results"]["all"] = _verdict(None, "not measured")
            else:
                row["results"]["all"] = _verdict(g.get("holds"), g.get("measured", ""))
            row["depends_on_kappa"] = bool(g.get("depends_on_kappa", False)) if g else False
            if g and g.get("note"):
                row["note"] = g["note"]
        else:
            for v in VARIANT_LABELS:
                if v in (report.get("variants") or {}):
                    row["results"][v] = fn(report, v)
            a = get(row, "results", "cloc", "holds")
            b = get(row, "results", "cloc_k1", "holds")
            row["depends_on_kappa"] = a is not None and b is not None and a != b
        rows.append(row)
    return rows


def findings(report: dict) -> list:
    """Plain sentences: claims the printed example does not support, and claims that depend on kappa."""
    out = []
    for c in report.get("claims", []):
        res = c["results"]
        keys = [k for k in ("all", "cloc", "cloc_k1") if k in res]
        verdicts = [res[k].get("holds") for k in keys]
        if keys and all(h is False for h in verdicts):
            detail = "; ".join(f"{VARIANT_LABELS.get(k, 'measured')}: {res[k]['measured']}" for k in keys)
            out.append(f"Not supported by the printed example: \"{c['claim']}\" ({c['section']}). {detail}.")
        elif c.get("depends_on_kappa"):
            ok = [VARIANT_LABELS[k] for k in ("cloc", "cloc_k1") if res.get(k, {}).get("holds")]
            if "all" in res:
                out.append(f"Depends on kappa: \"{c['claim']}\" ({c['section']}): {res['all']['measured']}.")
            elif ok:
                out.append(f"Depends on kappa: \"{c['claim']}\" ({c['section']}) holds only for {' and '.join(ok)}.")
    return out


def _cell(res):
    if res is None:
        return "-"
    h = res.get("holds")
    word = "**holds**" if h else ("**does not hold**" if h is False else "not measured")
    return f"{word}: {res.get('measured', '')}" if res.get("measured") else word


def claims_section(report: dict) -> list:
    """The claims table of ``report.md`` (lines; none before the claims are evaluated)."""
    L = []
    variants = report.get("variants", {})
    claims = report.get("claims")
    if claims:
        L.append("## Claims of the paper (Sections III-V) against the measurements\n")
        L.append(f"\"The same phase margin\" means within {SAME_PM_TOL_DEG:g} deg; \"low frequencies\" means "
                 f"f <= {LOW_FREQ_MAX_HZ:g} Hz. A claim depends on kappa when the verdict changes between the default "
                 "kappa rule and kappa = 1.\n")
        elem = [c for c in claims if "all" in c["results"]]
        loop = [c for c in claims if "all" not in c["results"]]
        if elem:
            L.append("### Element-level statements (Sections III-IV)\n")
            L.append("| # | section | claim | verdict | depends on kappa |")
            L.append("|---|---|---|---|---|")
            for i, c in enumerate(elem, 1):
                L.append(f"| {i} | {escape(c['section'])} | {escape(c['claim'])} | "
                         f"{escape(_cell(c['results']['all']))} | {'yes' if c.get('depends_on_kappa') else 'no'} |")
            L.append("")
        if loop:
            cols = [v for v in VARIANT_LABELS if v in variants]
            L.append("### The example (Section V), per CLOC variant\n")
            L.append("| # | section | claim | " + " | ".join(escape(VARIANT_LABELS[v]) for v in cols)
                     + " | depends on kappa |")
            L.append("|---|---|---|" + "---|" * len(cols) + "---|")
            for i, c in enumerate(loop, len(elem) + 1):
                cells = [_cell(c["results"].get(v)) for v in cols]
                L.append(f"| {i} | {escape(c['section'])} | {escape(c['claim'])} | "
                         + " | ".join(escape(x) for x in cells) + f" | {'yes' if c.get('depends_on_kappa') else 'no'} |")
            L.append("")
        notes = [c for c in claims if c.get("note")]
        for c in notes:
            L.append(f"- **{c['id']}**: {c['note']}")
        if notes:
            L.append("")
    return L


def findings_section(report: dict) -> list:
    """The findings of ``report.md`` as a bulleted list (lines; none when there are none)."""
    L = []
    found = report.get("findings")
    if found:
        L.append("## Where the printed example does not support the paper\n")
        for f in found:
            L.append(f"- {f}")
        L.append("")
    return L
