"""The simulated tuning objective of the paper's CLOC: the gradient tuner against scipy Nelder-Mead.

    python -m benchmarks --only tune_sim [--budget S]             # three bandwidths, library defaults
    python -m benchmarks.bench_tune_sim [--bandwidths 100] [--steps N] [--n-starts S] [--budget S]
                                        [--maxfev N] [--smoke] [--out DIR]
    python -m benchmarks.bench_tune_sim --measure benchmarks/results/tune_sim.json   # hard-reset check

The objective is what ``cloc_jax.tune_paper_cloc(stage="simulated")`` minimises
(:func:`cloc_jax.paper.tuning.paper_tuning_problem`: simulated tracking against the printed CLOC,
the sensitivity peak against the PID, step overshoot, chatter, base-linear-loop stability, the DF
phase margin at 100 Hz), as a function of the tuner's unconstrained coordinates ``u``
(:func:`cloc_jax.loop_objective_function`; free: zeta, eta, gamma, omega_r, kappa, omega_d,
omega_t, omega_i within the trust bounds). Both sides start from the printed CLOC (``u0``).

- **Adam** (the project): :func:`cloc_jax.tune_loop` with the stage's defaults (Adam on a warm-up +
  cosine schedule, learning rate 0.05, 4 starts batched, spread 0.15, 150 steps, the smoothed reset
  annealed from temperature 1 to 1e-3 over the first 60 % of the steps); one compiled
  value-and-grad program for all starts. ``chunk=1`` (progress after every step; the trajectory
  does not depend on the chunk). Its loss is comparable with Nelder-Mead's only in the cold part of
  the schedule (temperature 1e-3), where the tuner takes its best point: "Adam's loss at time t"
  is the best cold loss so far (none before the cold part begins).
- **Nelder-Mead** (the peer): ``scipy.optimize.minimize(method="Nelder-Mead", adaptive=True)`` on
  the free coordinates of ``u``, the loss at the schedule's final temperature (1e-3: what the tuner's
  best point is judged by), one jitted value program of one start; initial simplex ``u0 +
  0.15 e_i`` (the tuner's start spread; scipy's default 5 % steps are 0.06 in these coordinates).

Each side runs in a fresh Python process (nothing compiled yet; the persistent compilation cache is
off). Both first build the same objective (the printed CLOC's reference ratios and the PID's
sensitivity: ``setup_s``, reported apart); the clock of "time to reach a loss" starts after it, so
compilation of the tuner's or Nelder-Mead's program is included. Compile time is measured apart
with ``jax.monitoring`` (XLA backend compilation plus tracing and lowering, summed over every
compiled program). ``--budget S`` caps each side's wall time (compile included): Adam stops after
the step that passes it (status ``budget``), Nelder-Mead at the evaluation that passes it.

``--smoke``: a stand-in objective (a quadratic in ln kappa and ln omega_d, minimum 0; the 100 Hz
loop is built but not evaluated) through the same code, in this process: what
``tests/test_benchmarks_smoke.py`` runs in seconds. It says nothing about speed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import _harness as H

HERE = Path(__file__).resolve().parent
BUDGET_ENV = "CLOC_JAX_BENCH_BUDGET_S"  # set by ``python -m benchmarks --budget S``

_COMPILE_EVENTS = ("backend_compile", "jaxpr_trace", "jaxpr_to_mlir", "compile")


class _CompileClock:
    """Seconds JAX spends compiling, summed from ``jax.monitoring`` duration events."""

    def __init__(self):
        import jax.monitoring

        self.by_event: dict = {}
        jax.monitoring.register_event_duration_secs_listener(self._on)

    def _on(self, event, duration, **_):
        if any(k in event for k in _COMPILE_EVENTS):
            self.by_event[event] = self.by_event.get(event, 0.0) + float(duration)

    @property
    def total(self) -> float:
        return float(sum(self.by_event.values()))

    def snapshot(self) -> dict:
        return {k: float(v) for k, v in sorted(self.by_event.items())}


class _SmokeTerm:
    """The smoke objective: ``(ln kappa - ln 1.2)^2 + (ln omega_d - ln 300)^2`` (minimum 0), a term in
    the objective's interface that compiles in a second (the library's terms take tens of seconds)."""

    name = "smoke"
    weight = 1.0

    def prepared(self, loops):
        return self

    def __call__(self, p, loops):
        import jax.numpy as jnp

        return (jnp.log(p["kappa"] / 1.2)) ** 2 + (jnp.log(p["omega_d"] / 300.0)) ** 2

    def __repr__(self):
        return "_SmokeTerm()"


def _problem(cfg):
    """``(builder, objective, specs, fixed, steps, learning_rate, tune_kw)`` of the configuration."""
    from cloc_jax.paper.tuning import paper_tuning_problem

    if cfg["setting"] == "smoke":
        import cloc_jax as cj

        prob = paper_tuning_problem("simulated", free=("kappa", "omega_d"), steps=cfg["steps"], relative=False,
                                    bandwidths_hz=(100.0,))
        obj = cj.LoopObjective((_SmokeTerm(),))
        return (prob["builder"], obj, prob["specs"], prob["fixed"], prob["steps"], 0.05,
                dict(n_starts=cfg["n_starts"], spread=0.15))
    prob = paper_tuning_problem("simulated", steps=cfg["steps"], bandwidths_hz=tuple(cfg["bandwidths"]))
    kw = dict(prob["tune_kw"])
    if cfg.get("n_starts"):
        kw["n_starts"] = cfg["n_starts"]
    return prob["builder"], prob["objective"], prob["specs"], prob["fixed"], prob["steps"], prob["learning_rate"], kw


def _adam(cfg, clock, t_setup0):
    import cloc_jax as cj

    builder, obj, specs, fixed, steps, lr, kw = _problem(cfg)
    kw["chunk"] = 1
    setup_s = time.perf_counter() - t_setup0
    compile_setup = clock.total
    budget = cfg.get("budget_s")
    marks = []
    t0 = time.perf_counter()

    def cb(step, n, best):
        t = time.perf_counter() - t0
        marks.append((int(step), t, float(best) if math.isfinite(best) else None, clock.total - compile_setup))
        if budget is not None and t > budget and step < n:
            raise KeyboardInterrupt  # tune_loop hands back the best result so far

    try:
        r = cj.tune_loop(builder, obj, specs, fixed=fixed, steps=steps, learning_rate=lr, callback=cb, **kw)
        status = r.status
    except cj.TuneInterrupted as exc:
        r, status = exc.result, "budget"
    wall = time.perf_counter() - t0
    temps = [None if obj.anneal is None else float(obj.anneal.temperature(s, steps)) for s in range(len(r.history))]
    best_from = 0 if obj.anneal is None else obj.anneal.best_from(steps)
    return dict(side="adam", setup_s=setup_s, wall_s=wall, compile_s=clock.total - compile_setup,
                compile_events=clock.snapshot(), marks=marks, history=list(r.history), temperatures=temps,
                best_from=best_from, loss=float(r.loss), start_loss=float(r.start_loss), terms=r.terms,
                start_terms=r.start_terms, params=r.params, status=status, steps_done=int(r.steps),
                steps=int(steps), n_starts=int(kw.get("n_starts", 1)), learning_rate=float(lr),
                evaluations=int(r.steps), free=list(r.free))


def _nelder_mead(cfg, clock, t_setup0):
    import jax
    import jax.numpy as jnp
    import scipy.optimize

    import cloc_jax as cj

    builder, obj, specs, fixed, steps, _, kw = _problem(cfg)
    setup_s = time.perf_counter() - t_setup0
    compile_setup = clock.total
    budget = cfg.get("budget_s")
    t0 = time.perf_counter()
    fn = cj.loop_objective_function(builder, obj, specs, steps=steps)
    temperature = fn.temperature(fn.steps)  # the schedule's end: the temperature of the tuner's best point
    value = jax.jit(lambda u: fn.objective.total(fn.values(u, temperature)))
    free = np.array([n not in fixed for n in fn.names])
    u0 = np.asarray(fn.u0, np.float64)
    marks, best = [], [np.inf, None]

    class _Stop(Exception):
        pass

    def f(x):
        u = u0.copy()
        u[free] = x
        v = float(value(jnp.asarray(u)))
        v = v if math.isfinite(v) else 1e300
        if v < best[0]:
            best[0], best[1] = v, u.copy()
        t = time.perf_counter() - t0
        marks.append((len(marks) + 1, t, best[0], clock.total - compile_setup))
        if budget is not None and t > budget:
            raise _Stop
        return v

    x0 = u0[free]
    spread = float(kw.get("spread", 0.15))
    simplex = np.vstack([x0] + [x0 + spread * e for e in np.eye(len(x0))])
    try:
        res = scipy.optimize.minimize(f, x0, method="Nelder-Mead",
                                      options=dict(maxfev=int(cfg["maxfev"]), xatol=1e-8, fatol=1e-10, adaptive=True,
                                                   initial_simplex=simplex))
        status = "converged" if res.success else str(res.message)
    except _Stop:
        status = "budget"
    wall = time.perf_counter() - t0
    p = {k: float(v) for k, v in fn.to_p(jnp.asarray(best[1])).items()}
    return dict(side="nelder_mead", setup_s=setup_s, wall_s=wall, compile_s=clock.total - compile_setup,
                compile_events=clock.snapshot(), marks=marks, loss=float(best[0]), start_loss=float(marks[0][2]),
                params=p, status=status, evaluations=len(marks), temperature=None if temperature is None else float(temperature),
                free=[n for n in fn.names if n not in fixed])


def _side(side: str, cfg: dict) -> dict:
    """One side, in this process (float64 on, the compile clock started before anything compiles)."""
    t_setup0 = time.perf_counter()
    H.setup()
    clock = _CompileClock()
    return (_adam if side == "adam" else _nelder_mead)(cfg, clock, t_setup0)


def _child(side: str, cfg: dict) -> dict:
    env = dict(os.environ, CLOC_JAX_CACHE_DIR="off", JAX_ENABLE_COMPILATION_CACHE="false")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "benchmarks.bench_tune_sim", "--child", side, json.dumps(cfg)],
                         cwd=HERE.parent, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{side} process failed (exit {out.returncode}): {out.stderr[-2000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - t0
    return res


def _time_to(marks, target):
    """``(time, evaluations)`` at which the running best (cold) loss first is <= target; None if never."""
    for m in marks:
        if m[2] is not None and m[2] <= target * (1 + 1e-12) + 1e-15:
            return m[1], m[0]
    return None


def _tdict(name, seconds, first=None):
    s = max(float(seconds), 1e-9)
    return dict(name=name, median_s=s, min_s=s, times_s=[s], number=1, first_s=None if first is None else float(first))


def _plot(adam, nm, path, title, adam_c0, nm_c0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), constrained_layout=True)
    hist, marks = adam.get("history") or [], adam["marks"]
    n = min(len(hist), len(marks))
    if n:
        ax.plot([m[1] for m in marks[:n]], hist[:n], color="C3", lw=0.8, ls="--", alpha=0.6,
                label="Adam, current loss at the annealed temperature")
    am = [m for m in marks if m[2] is not None]
    if am:
        ax.step([m[1] for m in am], [m[2] for m in am], where="post", color="C3", marker="o", ms=3,
                label=f"Adam x{adam['n_starts']} starts, best cold loss (from step {adam.get('best_from', 0)})")
    ax.step([m[1] for m in nm["marks"]], [m[2] for m in nm["marks"]], where="post", color="C0",
            label=f"Nelder-Mead, best so far ({nm['evaluations']} evaluations)")
    ax.axvline(adam_c0, color="C3", ls=":", lw=1, label=f"Adam: compiled at {adam_c0:.0f} s")
    ax.axvline(nm_c0, color="C0", ls=":", lw=1, label=f"Nelder-Mead: compiled at {nm_c0:.0f} s")
    vals = [m[2] for m in am + nm["marks"]] + list(hist[:n])
    log = bool(vals) and min(vals) > 0  # the loss holds ln ratios: it may go below 0 (then a linear axis)
    ax.set(xlabel="wall time from the optimizer's start [s] (compile included)", ylabel="loss",
           yscale="log" if log else "linear", title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _budget_from_env():
    v = os.environ.get(BUDGET_ENV)
    return None if not v else float(v)


def run(quick: bool = False, *, budget_s: float | None = None, bandwidths=None, steps: int | None = None,
        n_starts: int | None = None, maxfev: int | None = None, smoke: bool = False, isolate: bool | None = None,
        plot: bool = True) -> dict:
    """The benchmark (module docstring). Default: three bandwidths, the library's 150 steps and 4
    starts, Nelder-Mead capped at Adam's wall time. ``quick``: 100 Hz only, 12 steps, each side
    capped at 300 s. ``budget_s`` (or ``$CLOC_JAX_BENCH_BUDGET_S``) caps each side's wall time.
    ``smoke``: the cheap frequency-domain objective, in this process (``isolate`` default False)."""
    H.setup()
    budget_s = _budget_from_env() if budget_s is None else budget_s
    if smoke:
        cfg = dict(setting="smoke", bandwidths=[100.0], steps=steps or 6, n_starts=n_starts or 2,
                   maxfev=maxfev or 25, budget_s=budget_s)
    else:
        bws = [100.0] if (quick and bandwidths is None) else [float(b) for b in (bandwidths or (50.0, 100.0, 200.0))]
        cfg = dict(setting="sim", bandwidths=bws, steps=steps or (12 if quick else 150), n_starts=n_starts,
                   maxfev=maxfev or 2000, budget_s=budget_s if budget_s is not None else (300.0 if quick else None))
    isolate = (not smoke) if isolate is None else isolate
    side = _child if isolate else _side
    adam = side("adam", cfg)
    nm_cfg = dict(cfg)
    if nm_cfg["budget_s"] is None:  # the same wall time as the tuner had
        nm_cfg["budget_s"] = adam["wall_s"]
    nm = side("nelder_mead", nm_cfg)

    return summarize(adam, nm, cfg, nm_cfg, quick=bool(quick or smoke), plot=plot)


def _after(t, compile_s):
    return "not reached" if t is None else max(t[0] - compile_s, 0.0)


def summarize(adam: dict, nm: dict, cfg: dict, nm_cfg: dict, *, quick: bool, plot: bool = True) -> dict:
    """The harness result from the two sides' records (``python -m benchmarks.bench_tune_sim
    --resummarize FILE`` rebuilds it from a written result's ``sides``, ``curves`` and ``config``)."""
    t_nm_to_adam = _time_to(nm["marks"], adam["loss"])
    t_adam_to_nm = _time_to(adam["marks"], nm["loss"])
    worse = max(adam["loss"], nm["loss"])
    ta, tn = _time_to(adam["marks"], worse), _time_to(nm["marks"], worse)
    # compile before the first step (the chunk); the rest of Adam's compile is tune_loop's final
    # evaluation program, after its last step
    adam_c0 = adam["marks"][0][3] if adam["marks"] else adam["compile_s"]
    nm_c0 = nm["marks"][0][3] if nm["marks"] else nm["compile_s"]
    desc = "simulated objective" if cfg["setting"] == "sim" else "smoke stand-in objective"
    bw_txt = "/".join(f"{b:g}" for b in cfg["bandwidths"]) + " Hz"
    params = dict(setting=cfg["setting"], bandwidths_hz=cfg["bandwidths"], adam_steps=adam["steps"],
                  adam_n_starts=adam["n_starts"], adam_learning_rate=adam["learning_rate"], nm_maxfev=cfg["maxfev"],
                  budget_s_adam=cfg["budget_s"], budget_s_nm=nm_cfg["budget_s"], free=adam["free"])
    acc = dict(adam_final_loss=adam["loss"], nm_final_loss=nm["loss"], start_loss=adam["start_loss"],
               adam_status=adam["status"], nm_status=nm["status"], adam_steps_done=adam["steps_done"],
               adam_value_and_grad_calls=adam["evaluations"], nm_evaluations=nm["evaluations"],
               adam_compile_before_first_step_s=adam_c0, adam_compile_total_s=adam["compile_s"],
               nm_compile_s=nm_c0, adam_setup_s=adam["setup_s"], nm_setup_s=nm["setup_s"],
               adam_wall_s=adam["wall_s"], nm_wall_s=nm["wall_s"],
               adam_s_per_step_after_compile=((adam["marks"][-1][1] - adam["marks"][0][1]) / max(len(adam["marks"]) - 1, 1))
               if adam["marks"] else "n/a",
               nm_s_per_evaluation_after_compile=((nm["marks"][-1][1] - nm["marks"][0][1]) / max(len(nm["marks"]) - 1, 1))
               if nm["marks"] else "n/a",
               nm_time_to_adam_final_s=t_nm_to_adam[0] if t_nm_to_adam else "not reached",
               nm_evaluations_to_adam_final=t_nm_to_adam[1] if t_nm_to_adam else "not reached",
               adam_time_to_nm_final_s=t_adam_to_nm[0] if t_adam_to_nm else "not reached",
               common_target_loss=worse, adam_time_to_common_s=ta[0] if ta else "not reached",
               nm_time_to_common_s=tn[0] if tn else "not reached",
               adam_time_to_common_after_compile_s=_after(ta, adam_c0),
               nm_time_to_common_after_compile_s=_after(tn, nm_c0), best_of_both=min(adam["loss"], nm["loss"]))
    cases = [H.case(
        f"{desc}, {bw_txt}: time to the same loss (the larger of the two final losses), compile included",
        params=params,
        project=_tdict(f"tune_loop (Adam x{adam['n_starts']}, value-and-grad) to loss {worse:.5g}",
                       ta[0] if ta else adam["wall_s"], first=adam_c0),
        peer=_tdict(f"scipy Nelder-Mead (jitted value) to loss {worse:.5g}", tn[0] if tn else nm["wall_s"],
                    first=nm_c0),
        ratio=(tn[0] / ta[0]) if (ta and tn) else None, accuracy=acc,
        notes="" if (ta and tn) else "one side did not reach the common loss: times are its total wall")]
    plots = []
    if plot:
        name = "tune_sim.png" if cfg["setting"] == "sim" else "tune_sim_smoke.png"
        _plot(adam, nm, H.output_dir() / name, f"paper CLOC, {desc}, {bw_txt}", adam_c0, nm_c0)
        plots.append(name)
    notes = (f"Loss against wall time from each optimizer's start (after the shared setup: Adam {adam['setup_s']:.0f} s, "
             f"Nelder-Mead {nm['setup_s']:.0f} s), compilation included; 'first call' is the compile time before "
             "the first step / evaluation (jax.monitoring: tracing, lowering, XLA); Adam's total also holds the "
             "value program tune_loop compiles after its last step. Adam's loss counts from the cold part of its "
             "anneal only. Fresh process per side; the machine is a shared 2-core box, times move with its load.")
    res = H.result("tune_sim", "Simulated tuning objective of the paper's CLOC: Adam vs Nelder-Mead (issue 11)",
                   cases, quick=quick, notes=notes, plots=plots)
    res["curves"] = dict(adam=dict(marks=adam["marks"], history=adam["history"], temperatures=adam["temperatures"],
                                   best_from=adam["best_from"]), nelder_mead=dict(marks=nm["marks"]))
    res["sides"] = {k: {x: y for x, y in d.items() if x not in ("marks", "history", "temperatures")}
                    for k, d in (("adam", adam), ("nelder_mead", nm))}
    res["config"] = dict(adam=cfg, nelder_mead=nm_cfg)
    return res


def resummarize(path) -> dict:
    """:func:`summarize` again from a written result (no optimizer is run)."""
    old = json.loads(Path(path).read_text())
    adam = dict(old["sides"]["adam"], **{k: old["curves"]["adam"][k] for k in ("marks", "history", "temperatures")})
    nm = dict(old["sides"]["nelder_mead"], marks=old["curves"]["nelder_mead"]["marks"])
    if "config" in old:
        cfg, nm_cfg = old["config"]["adam"], old["config"]["nelder_mead"]
    else:  # written before the configuration was stored: rebuilt from the row's parameters
        p = old["cases"][0]["params"]
        cfg = dict(setting=p["setting"], bandwidths=p["bandwidths_hz"], steps=p["adam_steps"],
                   n_starts=p["adam_n_starts"], maxfev=p["nm_maxfev"], budget_s=p["budget_s_adam"])
        nm_cfg = dict(cfg, budget_s=p["budget_s_nm"])
    res = summarize(adam, nm, cfg, nm_cfg, quick=bool(old["quick"]))
    for k in ("wall_s", "machine", "command"):
        if k in old:
            res[k] = old[k]
    return res


def measure(path) -> dict:
    """The start (printed), Adam's and Nelder-Mead's designs of a written result, with the PID, measured
    apart from the loss with the hard-reset simulator (:func:`cloc_jax.paper.tuning.measure_paper_loops`
    at the result's bandwidths: DF phase margin, step overshoot, resets, ``||e||/||r||`` at 1 Hz,
    bw/20, bw/10 and resets per period)."""
    import jax.numpy as jnp

    from cloc_jax import paper_example
    from cloc_jax.paper.design import paper_start
    from cloc_jax.paper.tuning import measure_paper_loops, paper_cloc_builder

    H.setup()
    res = json.loads(Path(path).read_text())
    bws = tuple(float(b) for b in res["cases"][0]["params"]["bandwidths_hz"])
    build = paper_cloc_builder(bws)
    designs = {"printed": paper_start(), "adam": res["sides"]["adam"]["params"],
               "nelder_mead": res["sides"]["nelder_mead"]["params"]}
    out = {"source": str(path), "designs": designs,
           "pid": measure_paper_loops({f"{b:g}": paper_example("pid", b) for b in bws})}
    for k, p in designs.items():
        out[k] = measure_paper_loops(build({n: jnp.asarray(v) for n, v in p.items()}))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_tune_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=2, metavar=("SIDE", "CONFIG"), help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="100 Hz only, 12 steps, 300 s per side")
    ap.add_argument("--smoke", action="store_true", help="a cheap frequency-domain objective, seconds")
    ap.add_argument("--budget", type=float, default=None, help="wall-time cap per side, s (compile included)")
    ap.add_argument("--bandwidths", type=float, nargs="+", default=None, help="loops, Hz (must include 100)")
    ap.add_argument("--steps", type=int, default=None, help="Adam steps (default 150, the stage's; the anneal follows them)")
    ap.add_argument("--n-starts", type=int, default=None, help="Adam starts (default 4)")
    ap.add_argument("--maxfev", type=int, default=None, help="Nelder-Mead evaluations at most (default 2000)")
    ap.add_argument("--out", type=Path, default=None, help="folder of tune_sim.json (default benchmarks/results)")
    ap.add_argument("--measure", type=Path, metavar="FILE",
                    help="measure the designs of a written tune_sim.json with the hard-reset simulator "
                         "(writes tune_sim_measured.json beside it)")
    ap.add_argument("--resummarize", type=Path, metavar="FILE",
                    help="rebuild the table and plot of a written tune_sim.json (no optimizer runs)")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_side(args.child[0], json.loads(args.child[1]))))
        return 0
    if args.out is not None:
        H.set_output_dir(args.out)
    if args.measure:
        from cloc_jax._checkpoint import atomic_write_json

        m = measure(args.measure)
        dest = args.measure.with_name("tune_sim_measured.json")
        atomic_write_json(dest, m)
        for k in ("pid", "printed", "adam", "nelder_mead"):
            for bw, r in m[k].items():
                trk = "  ".join(f"{f} Hz: {t['ratio']:.4g} ({t['resets_per_period']} resets)"
                                for f, t in r["tracking"].items())
                print(f"{k:>11} {bw:>4} Hz  PM {r['phase_margin_deg']:5.1f} deg  overshoot {100 * r['overshoot']:5.1f} %"
                      f"  multiple-crossing steps {r['multiple_crossing_steps']}  {trk}")
        print(f"wrote {dest}", file=sys.stderr)
        return 0
    if args.resummarize:
        res = H.validate(resummarize(args.resummarize))
        print(f"wrote {H.write_json(res)}", file=sys.stderr)
        return 0
    t0 = time.perf_counter()
    res = H.validate(run(args.quick, budget_s=args.budget, bandwidths=args.bandwidths, steps=args.steps,
                         n_starts=args.n_starts, maxfev=args.maxfev, smoke=args.smoke))
    res["wall_s"] = time.perf_counter() - t0
    res["machine"] = H.machine_info()
    res["command"] = "python -m benchmarks.bench_tune_sim " + " ".join(sys.argv[1:] if argv is None else argv)
    path = H.write_json(res)
    acc = res["cases"][0]["accuracy"]
    print(json.dumps(acc, indent=1))
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
