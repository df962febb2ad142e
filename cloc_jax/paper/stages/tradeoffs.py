"""Stage ``tradeoffs``: the tuning targets of the paper's CLOC, per design, and what each trade-off costs.

The targets (:data:`TARGETS`) are those the tuned CLOC is asked to meet at 50, 100 and 200 Hz: against
the printed CLOC (lower overshoot, lower ``||e||/||r||`` at 1 Hz and bw/20, lower simulated
sensitivity peak), against the PID (the paper's Section V: lower overshoot, DF phase margin at 100 Hz
at least the PID's, lower low-frequency tracking error, lower peak, base linear loop stable), at most
4 resets per period in steady sine tracking, and the shaping filter really tuned (zeta, eta and
omega_r each moved at least 5 %).

Designs: the PID, the printed CLOC, the tuned variant and the trade-off designs
(:mod:`cloc_jax.paper.tradeoffs`: the tuning run with one target's term weighted up, or another seed). Their
hard-reset measurements (:func:`cloc_jax.paper.tuning.measure_paper_loops`: DF phase margin, step
overshoot, tracking ratios and resets per period at dt <= 1e-5 s) are read from the files that ship
them, after a check that the stored phase margins are those of the stored parameters (a stale record
is measured again, as is a design without one, at the report's settings); the sensitivity peak at each
bandwidth is simulated here (:func:`cloc_jax.sensitivity_sweep` on ``[bw/2, 2 bw]``, refined as in the
``sensitivity`` stage). For each target the tuned design misses, the section names the design that
does best on it and the targets that design misses in turn: the trade-off.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..context import Context, MissingDependency, Stage
from ..design import BANDWIDTHS_HZ, paper_example, printed_cloc_params
from ..markdown import escape, fmt, get

__all__ = ["TRADEOFFS", "TARGETS", "MOVE_MIN", "MAX_RESETS", "evaluate_targets", "best_designs"]

#: The shaping filter counts as tuned when zeta, eta and omega_r each moved at least this (relative).
MOVE_MIN = 0.05
#: Resets per period in steady sine tracking that the describing-function design may have.
MAX_RESETS = 4
_BWS = tuple(f"{b:g}" for b in BANDWIDTHS_HZ)
_MOVED = ("zeta", "eta", "omega_r")
_REF_LABEL = {"pid": "PID's", "printed": "printed CLOC's"}


def _low_freqs(m, bw):
    """The 1 Hz and bw/20 tracking keys of one bandwidth's measurement."""
    keys = sorted(m[bw]["tracking"], key=float)
    want = (1.0, float(bw) / 20.0)
    return [k for k in keys if any(math.isclose(float(k), w, rel_tol=1e-9) for w in want)]


def _ratio_vs(d, ref, keys_fn):
    """Largest ``tracking ratio / reference ratio`` over the bandwidths and the chosen frequencies."""
    vals = []
    for bw in _BWS:
        for k in keys_fn(d["measured"], bw):
            vals.append(d["measured"][bw]["tracking"][k]["ratio"] / ref["measured"][bw]["tracking"][k]["ratio"])
    return max(vals)


def _t_moved(d, D):
    if not d.get("params"):
        return None
    pr = D["printed"]["params"]
    moves = {k: abs(d["params"][k] / pr[k] - 1.0) for k in _MOVED}
    worst = min(moves.values())
    return (worst >= MOVE_MIN, -worst,
            ", ".join(f"{k} {100 * (d['params'][k] / pr[k] - 1):+.1f} %" for k in _MOVED))


def _os_vs(name):
    def fn(d, D):
        ref = D[name]
        r = max(d["measured"][bw]["overshoot"] / max(ref["measured"][bw]["overshoot"], 1e-12) for bw in _BWS)
        return (r < 1.0, r, "/".join(f"{100 * d['measured'][bw]['overshoot']:.1f}" for bw in _BWS) + " %")
    return fn


def _track_vs(name):
    def fn(d, D):
        r = _ratio_vs(d, D[name], _low_freqs)
        return r < 1.0, r, f"worst ratio to the {_REF_LABEL[name]}: {r:.4g}"
    return fn


def _peak_vs(name):
    def fn(d, D):
        if any(get(d, "peak", bw, "peak") is None or get(D[name], "peak", bw, "peak") is None for bw in _BWS):
            return None
        r = max(d["peak"][bw]["peak"] / D[name]["peak"][bw]["peak"] for bw in _BWS)
        return r < 1.0, r, "/".join(f"{d['peak'][bw]['peak']:.3g}" for bw in _BWS)
    return fn


def _t_pm100(d, D):
    a, b = d["measured"]["100"]["phase_margin_deg"], D["pid"]["measured"]["100"]["phase_margin_deg"]
    return a >= b, b - a, f"{a:.1f} deg (PID {b:.1f})"


def _t_bls(d, D):
    bad = [bw for bw in _BWS if not d["measured"][bw].get("bls_stable", False)]
    return not bad, float(len(bad)), "stable at all three" if not bad else f"unstable at {', '.join(bad)} Hz"


def _t_resets(d, D):
    n = {bw: max(v["resets_per_period"] for v in d["measured"][bw]["tracking"].values()) for bw in _BWS}
    worst = max(n.values())
    return worst <= MAX_RESETS, float(worst), "/".join(str(n[bw]) for bw in _BWS)


#: ``(id, target, fn)``; ``fn(design, designs) -> (holds, score, text)`` or None (not applicable):
#: ``score`` is lower-is-better, the number the trade-off ranks designs by.
TARGETS = (
    ("moved-5pct", "zeta, eta and omega_r each moved >= 5 % from the printed values", _t_moved),
    ("os-below-printed", "overshoot below the printed CLOC's at 50/100/200 Hz", _os_vs("printed")),
    ("track-below-printed", "||e||/||r|| at 1 Hz and bw/20 below the printed CLOC's at every bandwidth",
     _track_vs("printed")),
    ("peak-below-printed", "simulated sensitivity peak below the printed CLOC's at every bandwidth",
     _peak_vs("printed")),
    ("os-below-pid", "overshoot below the PID's at 50/100/200 Hz (Section V)", _os_vs("pid")),
    ("pm100-pid", "DF phase margin at 100 Hz at least the PID's", _t_pm100),
    ("track-below-pid", "||e||/||r|| at 1 Hz and bw/20 below the PID's at every bandwidth (Section V)",
     _track_vs("pid")),
    ("peak-below-pid", "simulated sensitivity peak below the PID's at every bandwidth (Section V)", _peak_vs("pid")),
    ("bls-stable", "base linear loop stable at 50/100/200 Hz", _t_bls),
    ("resets-le-4", f"at most {MAX_RESETS} resets per period in steady sine tracking (1 Hz, bw/20, bw/10)",
     _t_resets),
)


def evaluate_targets(designs: dict) -> dict:
    """``{target id: {design: {"holds", "score", "measured"}}}`` for the designs (the PID and the
    printed CLOC are the references; a target that does not apply to a design is left out)."""
    out = {}
    for tid, _, fn in TARGETS:
        row = {}
        for name, d in designs.items():
            if name == "pid" or (name == "printed" and (tid.endswith("printed") or tid == "moved-5pct")):
                continue
            v = fn(d, designs)
            if v is not None:
                row[name] = dict(holds=bool(v[0]), score=float(v[1]), measured=v[2])
        out[tid] = row
    return out


def best_designs(targets: dict, candidates, of="tuned") -> dict:
    """For each target ``of`` misses: the best candidate for it and the targets that candidate misses.

    The best is, among the candidates that meet the target, the one that misses the fewest other
    targets (then the lowest score); when none meets it, the one with the lowest score."""
    def misses(c):
        return [t for t, r in targets.items() if c in r and not r[c]["holds"]]

    out = {}
    for tid, row in targets.items():
        if of not in row or row[of]["holds"]:
            continue
        have = [c for c in candidates if c in row]
        if not have:
            continue
        meet = [c for c in have if row[c]["holds"]]
        best = (min(meet, key=lambda c: (len(misses(c)), row[c]["score"])) if meet
                else min(have, key=lambda c: row[c]["score"]))
        out[tid] = dict(best=best, holds=row[best]["holds"], score=row[best]["score"], misses=misses(best))
    return out


def _builtin_record() -> dict:
    """The built-in tuned CLOC's file (its ``measured`` holds the PID's and the printed CLOC's too)."""
    from ..._checkpoint import read_json
    from ..tuned import BUILTIN_TUNED

    try:
        return read_json(BUILTIN_TUNED)
    except (OSError, ValueError):
        return {}


def _pm_matches(loops, measured) -> bool:
    from ..._margins import phase_margin

    for bw, lp in loops.items():
        pm = float(phase_margin(lp).pm_deg)
        if not math.isclose(pm, measured[bw]["phase_margin_deg"], rel_tol=1e-6, abs_tol=1e-6):
            return False
    return True


def _peak_bits(loops, ctx, n_bits):
    """``n_bits`` for the peak sweeps: the sensitivity stage's (its compiled sweep is reused) unless a
    loop needs more at the sweeps' largest step."""
    from ..._references import sine
    from ..._simulate import flow_bits

    s = ctx.settings
    need = max(int(flow_bits(lp, sine(0.5 * float(bw)), 1.0 / (0.5 * float(bw) * s.sweep_steps_per_period)))
               for bw, lp in loops.items())
    return need if n_bits is None else max(int(n_bits), need)


def _peak(loop, bw, ctx, n_bits):
    from ..._sweep import sensitivity_sweep
    from .time_domain import refine_peak

    s = ctx.settings
    freqs = np.geomspace(0.5 * bw, 2.0 * bw, int(s.sweep_hz[2]))  # the sensitivity stage's batch shape
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sw = sensitivity_sweep(loop, freqs, n_periods=s.sweep_periods, steps_per_period=s.sweep_steps_per_period,
                               n_bits=n_bits)
        r = refine_peak(loop, s, freqs, np.asarray(sw.ratio, float), n_bits=n_bits)
    return dict(peak=float(r["peak"]), peak_hz=float(r["peak_hz"]), peak_rel_accuracy=float(r["peak_rel_accuracy"]))


def stage_tradeoffs(ctx: Context) -> dict:
    """Tuning targets per design (PID, printed, tuned, trade-off designs) and the trade-offs between them."""
    from ..tradeoffs import BUILTIN_TRADEOFFS, load_tradeoffs
    from ..tuning import measure_paper_loops, paper_cloc_builder

    if "tuned" not in ctx.variants:
        raise MissingDependency("no tuned variant (stage 'tuned' did not run)")
    s = ctx.settings
    stored = dict(get(ctx.results, "tuned", "tuner_record", "measured") or {})
    missing = [ref for ref in ("pid", "printed") if ref not in stored]
    if missing:  # the references do not depend on the tuned variant: the shipped file's records serve
        shipped = get(_builtin_record(), "measured") or {}
        stored.update({ref: shipped.get(ref) for ref in missing})
    build = paper_cloc_builder()
    designs = {
        "pid": dict(label="PID", params={}, loops={b: paper_example("pid", float(b)) for b in _BWS},
                    measured=stored.get("pid")),
        "printed": dict(label=ctx.variants["cloc"].label, params=printed_cloc_params(), loops=build({}),
                        measured=stored.get("printed")),
        "tuned": dict(label=ctx.variants["tuned"].label, params=dict(ctx.variants["tuned"].params),
                      loops={b: ctx.variants["tuned"].loop(float(b)) for b in _BWS}, measured=stored.get("tuned")),
    }
    for name, rec in load_tradeoffs(BUILTIN_TRADEOFFS).items():
        p = {k: v for k, v in rec["params"].items() if k not in ("M", "N")}
        designs[name] = dict(label=f"trade-off: {name}", favours=rec.get("favours"), weights=rec.get("weights"),
                             seed=rec.get("seed"),
                             params=rec["params"], loops=build(p), measured=rec.get("measured"),
                             command=rec.get("command"))
    kw = {} if not s.quick else dict(step_n_steps=s.step_n_steps, dt_max=1e-4)
    bits = get(ctx.results, "sensitivity", "n_bits") or {}
    for name, d in designs.items():
        m = d["measured"]
        if m is not None and all(b in m for b in _BWS) and _pm_matches(d["loops"], m):
            d["source"] = "stored (hard reset, dt <= 1e-5 s)"
        else:
            d["measured"] = measure_paper_loops(d["loops"], **kw)
            d["source"] = "measured in this run" + (" (quick settings: dt <= 1e-4 s)" if s.quick else "")
        nb = _peak_bits(d["loops"], ctx, bits.get("pid" if name == "pid" else "cloc"))
        d["peak"] = {bw: _peak(lp, float(bw), ctx, nb) for bw, lp in d["loops"].items()}
    targets = evaluate_targets(designs)
    candidates = [n for n in designs if n not in ("pid", "printed")]
    out = {n: {k: v for k, v in d.items() if k != "loops"} for n, d in designs.items()}
    return dict(designs=out, targets=targets, tradeoffs=best_designs(targets, candidates),
                target_text={tid: text for tid, text, _ in TARGETS})


def tradeoffs_section(report: dict) -> list:
    """The targets table and the trade-offs of ``report.md``."""
    tr = report.get("tradeoffs")
    if not isinstance(tr, dict) or not tr.get("targets"):
        return []
    designs, targets, text = tr["designs"], tr["targets"], tr.get("target_text", {})
    names = [n for n in designs if n != "pid"]
    L = ["## Tuning targets and trade-offs\n",
         "Each design measured with the hard-reset simulator at 50/100/200 Hz (sources below); a cell is "
         "'yes'/'no' and the measured value. Trade-off designs: the built-in tuning run of sessions 12-19 (its "
         "objective, `cloc_jax.paper.tradeoffs.TRADEOFF_BASE`) with one term weighted up, or with another seed "
         "(`cloc_jax.paper.tradeoffs`).\n",
         "| target | " + " | ".join(escape(designs[n]["label"]) for n in names) + " |",
         "|---|" + "---|" * len(names)]
    for tid, row in targets.items():
        cells = []
        for n in names:
            c = row.get(n)
            cells.append("" if c is None else f"{'yes' if c['holds'] else '**no**'}: {escape(c['measured'])}")
        L.append(f"| {escape(text.get(tid, tid))} | " + " | ".join(cells) + " |")
    L.append("")
    if tr.get("tradeoffs"):
        L.append("Targets the tuned design misses, the design that does best on each, and what that design "
                 "misses in turn:\n")
        for tid, b in tr["tradeoffs"].items():
            lost = [escape(text.get(t, t)) for t in b["misses"] if t != tid]
            L.append(f"- {escape(text.get(tid, tid))}: best **{escape(designs[b['best']]['label'])}** "
                     f"({'meets it' if b['holds'] else 'closest, still misses it'}; score {fmt(b['score'], 3)})"
                     + (f"; it misses {'; '.join(lost)}" if lost else "; it misses nothing else") + ".")
        L.append("")
    L.append("Sources: " + "; ".join(f"{escape(d['label'])}: {escape(d.get('source', ''))}"
                                      + (f" (`{escape(d['command'].strip())}`, weights {escape(d.get('weights'))}, "
                                         f"seed {d.get('seed')})"
                                         if d.get("command") else "") for d in designs.values()) + ".\n")
    return L


TRADEOFFS = Stage("tradeoffs", stage_tradeoffs, section=tradeoffs_section)
