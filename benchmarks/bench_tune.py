"""The CgLp tuner on the paper's two examples: metrics vs the printed parameters, wall time, and
the optimizer against scipy's Nelder-Mead on the same loss.

Examples (:func:`cloc_jax.paper.design.paper_designs`):

- ``s04j``: s^(0.4j) on [1, 10] rad/s, N = M = 4; printed zeta = 3.72, eta = 21.37 (gamma,
  omega_r, omega_f, kappa not printed: 0, omega_l, 10 omega_h, default kappa);
- ``tamed``: s^(0.3j) on [omega_c/sqrt(10), sqrt(10) omega_c], omega_c = 2 pi 100, N = M = 8;
  printed zeta = 3.314, eta = 7.714, gamma = 0 (kappa not printed: default).

Acceptance (issue 4): ``|slope_ratio - 1| <= 0.01``, ``phase_residual_deg`` at most half the
printed design's, ``gain_spread_db <= 1``, wall time of ``tune_cglp`` including compilation
under 30 s. The wall time is measured in a fresh Python process (so that nothing is compiled
yet): ``first_s`` is the call including compilation; the process also reports the import time.

Peer: ``scipy.optimize.minimize(method="Nelder-Mead")`` on exactly the tuner's loss (the same
unconstrained coordinates, the same free parameters, jitted loss, from the tuner's start 0).
"Time to reach" a loss value is measured from the first call (compilation included for both);
the target value is the loss the tuner ends with, and the other way round the loss
Nelder-Mead ends with. The tuner's progress is seen between chunks (every 50 steps), so its
times to a target are upper bounds. The child process also times a second, warm call (compiled
chunk reused: ``tuner_warm_*``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from . import _harness as H

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import cloc_jax
from cloc_jax.paper.design import paper_designs
t_import = time.perf_counter() - t0
d = paper_designs()[sys.argv[1]]
steps, starts = int(sys.argv[2]), int(sys.argv[3])
marks = []
t1 = time.perf_counter()
r = cloc_jax.tune_cglp(d["omega_l"], d["omega_h"], d["beta"], d["M"], d["N"], steps=steps, n_starts=starts, seed=0,
                       callback=lambda s, n, v: marks.append((s, time.perf_counter() - t1, v)))
wall = time.perf_counter() - t1
warm_marks = []
t2 = time.perf_counter()
cloc_jax.tune_cglp(d["omega_l"], d["omega_h"], d["beta"], d["M"], d["N"], steps=steps, n_starts=starts, seed=0,
                   callback=lambda s, n, v: warm_marks.append((s, time.perf_counter() - t2, v)))
warm = time.perf_counter() - t2
print(json.dumps(dict(wall_s=wall, warm_s=warm, import_s=t_import, marks=marks, warm_marks=warm_marks,
                      result=r.to_dict())))
"""


def _child(name: str, steps: int, starts: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, name, str(steps), str(starts)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _tdict(name, seconds):
    return dict(name=name, median_s=float(seconds), min_s=float(seconds), times_s=[float(seconds)], number=1,
                first_s=float(seconds))


def _time_to(marks, target):
    """First time (s) at which the running best loss is <= target; None if never."""
    for _, t, loss in marks:
        if loss <= target * (1 + 1e-12):
            return t
    return None


def nelder_mead(name: str, maxfev: int, start: dict, free_names):
    """Nelder-Mead on the tuner's loss from the tuner's start 0 (``start``: the start point the
    tuner reports, i.e. after it moved an out-of-range default inside the feasible box);
    returns (marks, best, nfev)."""
    import jax
    import jax.numpy as jnp
    import scipy.optimize

    from cloc_jax._tune_cglp import PARAM_NAMES, _make_problem
    from cloc_jax.paper.design import paper_designs

    d = paper_designs()[name]
    wl, wh, beta, M, N = d["omega_l"], d["omega_h"], d["beta"], d["M"], d["N"]
    prob = _make_problem(wl, wh, beta, M, N, None, 0.0, 41, 11, 1e6 * wh)
    u0 = prob.to_u(start)
    free = np.array([n in free_names for n in PARAM_NAMES])
    f = jax.jit(prob.loss)
    marks, best = [], [np.inf]
    t0 = time.perf_counter()

    def fun(x):
        u = u0.copy()
        u[free] = x
        v = float(f(jnp.asarray(u)))
        best[0] = min(best[0], v)
        marks.append((len(marks), time.perf_counter() - t0, best[0]))
        return v

    res = scipy.optimize.minimize(fun, u0[free], method="Nelder-Mead",
                                  options=dict(maxfev=maxfev, xatol=1e-10, fatol=1e-12, adaptive=True))
    return marks, best[0], int(res.nfev)


def run(quick: bool = False) -> dict:
    H.setup()
    import cloc_jax
    from cloc_jax.paper.design import paper_designs

    steps, starts = (300, 4) if quick else (2000, 16)
    maxfev = 1500 if quick else 20000
    cases, notes = [], []
    for name in ("s04j", "tamed"):
        d = paper_designs()[name]
        printed = cloc_jax.cglp_metrics(d["omega_l"], d["omega_h"], d["beta"],
                                        **{k: d[k] for k in ("zeta", "eta", "gamma", "omega_r", "omega_f", "kappa",
                                                             "M", "N")})
        child = _child(name, steps, starts)
        r = child["result"]
        m = r["metrics"]
        met = (abs(m["slope_ratio"] - 1) <= 0.01 and m["phase_residual_deg"] <= 0.5 * printed.phase_residual_deg
               and m["gain_spread_db"] <= 1.0)
        acc = {f"printed_{k}": v for k, v in printed.as_dict().items()}
        acc.update({f"tuned_{k}": v for k, v in m.items()})
        acc.update({f"tuned_{k}": r["params"][k] for k in ("zeta", "eta", "gamma", "omega_r", "kappa", "omega_f")})
        acc.update(loss_start=r["start_loss"], loss_tuned=r["loss"], import_s=child["import_s"],
                   harmonics_pct2_start=r["start_loss_terms"]["harmonics"],
                   harmonics_pct2_tuned=r["loss_terms"]["harmonics"])
        cases.append(H.case(
            f"{name}: tune_cglp, fresh process (compile included)",
            params=dict(example=name, steps=steps, n_starts=starts, M=d["M"], N=d["N"], beta=d["beta"],
                        omega_l=d["omega_l"], omega_h=d["omega_h"]),
            project=_tdict("tune_cglp wall (incl. compile)", child["wall_s"]), accuracy=acc,
            target={"description": "slope_ratio within 1 %, residual <= half the printed, gain spread <= 1 dB, "
                                   "wall < 30 s incl. compile", "met": bool(met and child["wall_s"] < 30.0)}))
        # the optimizer against Nelder-Mead on the same loss
        marks = [tuple(x) for x in child["marks"]]
        nm_marks, nm_best, nfev = nelder_mead(name, maxfev, r["start"], r["free"])
        tuned_loss = r["loss"]
        t_adam = _time_to(marks, tuned_loss)
        t_nm = _time_to(nm_marks, tuned_loss)
        t_adam_nm = _time_to(marks, nm_best)
        warm_marks = [tuple(x) for x in child["warm_marks"]]
        t_warm = _time_to(warm_marks, tuned_loss)
        t_warm_nm = _time_to(warm_marks, nm_best)
        acc2 = dict(target_loss=tuned_loss, nelder_mead_best=nm_best, nelder_mead_nfev=nfev,
                    tuner_warm_total_s=child["warm_s"],
                    tuner_warm_time_to_target_s=t_warm if t_warm is not None else "never",
                    tuner_warm_time_to_nm_best_s=t_warm_nm if t_warm_nm is not None else "never",
                    tuner_time_to_nm_best_s=t_adam_nm if t_adam_nm is not None else "never",
                    nelder_mead_time_to_target_s=t_nm if t_nm is not None else "not reached",
                    nelder_mead_total_s=nm_marks[-1][1])
        peer = _tdict("Nelder-Mead (scipy), time to target", t_nm) if t_nm is not None else None
        cases.append(H.case(
            f"{name}: time to reach the tuner's final loss, Adam x{starts} starts vs Nelder-Mead",
            params=dict(example=name, steps=steps, n_starts=starts, nm_maxfev=maxfev),
            project=_tdict("tune_cglp (Adam, vmapped starts), time to target", t_adam),
            peer=peer, ratio=None if t_nm is None else t_nm / t_adam, accuracy=acc2,
            notes="" if t_nm is not None else f"Nelder-Mead did not reach {tuned_loss:.4g} in {nfev} evaluations "
                                              f"(best {nm_best:.4g})"))
    notes = ("Fresh-process wall times include JIT compilation; the machine is a shared 2-core box, so times vary "
             "with its load. Nelder-Mead runs the same jitted loss from the tuner's start 0 (adaptive simplex).")
    return H.result("tune", "CgLp tuner on the paper's examples (issue 4)", cases, quick=quick, notes=notes)


if __name__ == "__main__":  # pragma: no cover
    res = run(quick="--quick" in sys.argv)
    print(json.dumps(res, indent=1))
