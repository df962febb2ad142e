"""Loop tuning on the paper's example: the printed CLOC retuned at 50/100/200 Hz (issue 4, part 2).

    python -m benchmarks.tune_paper_loop [--stage df|simulated] [--steps N] [--out FILE.json] [--figure FILE.png]
    python -m benchmarks.tune_paper_loop --stage simulated --builtin   # the package's built-in result

Runs :func:`cloc_jax.tune_paper_cloc` (default stage ``"df"``: Adam on describing-function
tracking at bw/20 and DF phase margins; ``"simulated"``: gradients through the hard-reset
simulator on tracking, step overshoot, the DF phase margin and the CgLp's phase slope)
and measures PID, printed CLOC and tuned CLOC apart from the loss: DF phase margin
(``cloc_jax.phase_margin``), step overshoot/ITAE/settling (``cloc_jax.simulate``,
``method="interp"``, 6000 steps, + ``step_metrics``) and ``||e||_2/||r||_2`` at 1 Hz, bw/20 and
bw/10 (``cloc_jax.sensitivity_sweep``, dt <= 1/(40 bw)). Writes the JSON atomically (the
reproduce command reads it) and a before/after figure (``tune_paper_loop.png``: step responses,
simulated with ``method="interp"``, and ||e||/||r|| against frequency, PID vs printed vs tuned).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "tune_paper_loop.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_paper_loop", description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=("df", "simulated"), default="df",
                    help="objective: describing-function terms (default) or simulated terms")
    ap.add_argument("--steps", type=int, default=None, help="Adam steps (default 2000 for df, 40 for simulated)")
    ap.add_argument("--learning-rate", type=float, default=None)
    ap.add_argument("--figure", type=Path, default=None,
                    help="before/after PNG (default: next to --out, tune_paper_loop.png)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--no-measure", action="store_true", help="skip the hard-reset before/after measurements")
    ap.add_argument("--builtin", action="store_true",
                    help="write the package's built-in result (cloc_jax/data/tuned_paper_cloc.json, which "
                         "`cloc-jax reproduce` reads) instead of --out, with the tuned loops measured again "
                         "at a quarter of every dt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", choices=("printed", "stable"), default="printed",
                    help="start point: the printed CLOC (default) or the printed CLOC with kappa lowered until "
                         "every base linear loop is stable (simulated stage; cloc_jax.paper.starts.stable_start)")
    args = ap.parse_args(argv)
    if args.builtin and args.no_measure:
        ap.error("--builtin needs the measurements (drop --no-measure)")

    import jax

    jax.config.update("jax_enable_x64", True)
    import cloc_jax
    from cloc_jax._checkpoint import atomic_write_json

    t0 = time.perf_counter()
    marks = []

    def progress(step, steps, loss):
        marks.append((step, time.perf_counter() - t0, loss))
        print(f"[tune_paper_loop] step {step}/{steps} loss {loss:.6g} ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr, flush=True)

    res = cloc_jax.tune_paper_cloc(steps=args.steps, stage=args.stage, learning_rate=args.learning_rate,
                                   measure=not args.no_measure, callback=progress, seed=args.seed, start=args.start)
    res["progress"] = marks
    res["seed"] = args.seed
    if args.builtin:
        from cloc_jax.paper.tuned import BUILTIN_TUNED
        from cloc_jax.paper.tuning import measure_paper_loops, paper_cloc_builder

        t1 = time.perf_counter()
        loops = paper_cloc_builder()(res["params"])
        res["measured_check_dt_quarter"] = {
            "tuned": measure_paper_loops(loops, step_n_steps=24000, dt_max=2.5e-6, dt_track_per_bw=1 / 160),
            "note": "the tuned loops measured again with every dt divided by 4 (step: 24000 steps; "
                    "tracking dt <= min(1/(160 bw), 2.5e-6 s))"}
        res["wall_measure_check_s"] = time.perf_counter() - t1
        if args.figure is None:  # the figure stays with the benchmark results, not in the package
            args.figure = DEFAULT_OUT.with_suffix(".png")
        args.out = Path(BUILTIN_TUNED)
    res["command"] = "python -m benchmarks.tune_paper_loop " + " ".join(argv if argv is not None else sys.argv[1:])
    import optax

    from ._harness import machine_info

    res["machine"] = dict(machine_info(), optax=optax.__version__, cloc_jax=cloc_jax.__version__,
                          load_avg_at_end=list(os.getloadavg()))
    res["wall_total_s"] = time.perf_counter() - t0
    atomic_write_json(args.out, res)
    print(f"[tune_paper_loop] wrote {args.out}", file=sys.stderr)
    if "measured" in res:
        _print_table(res)
        fig = args.figure if args.figure is not None else args.out.with_suffix(".png")
        _figure(res, fig)
        print(f"[tune_paper_loop] wrote {fig}", file=sys.stderr)
    return 0


def _figure(res, path):
    """Step responses (hard-reset simulator) and measured ||e||/||r||, PID vs printed vs tuned."""
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import cloc_jax
    from cloc_jax.paper.design import paper_start
    from cloc_jax.paper.tuning import paper_cloc_builder

    build = paper_cloc_builder()
    loops = {"pid": {f"{b:g}": cloc_jax.paper_example("pid", b) for b in (50.0, 100.0, 200.0)},
             "printed": build({k: jnp.asarray(v) for k, v in paper_start().items()}),
             "tuned": build({k: jnp.asarray(v) for k, v in res["params"].items()})}
    style = {"pid": dict(color="0.45", ls="--", label="PID"), "printed": dict(color="C0", ls="-", label="CLOC, printed"),
             "tuned": dict(color="C3", ls="-", label="CLOC, tuned")}
    m = res["measured"]
    fig, axs = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for j, bw in enumerate(("50", "100", "200")):
        t_end = 0.03 * 100.0 / float(bw)
        ax = axs[0, j]
        for v in ("pid", "printed", "tuned"):
            sim = cloc_jax.simulate(loops[v][bw], cloc_jax.step(), t_end, t_end / 6000, method="interp",
                                    warn_multiple=False)
            ax.plot(1e3 * sim.t, sim.y, lw=1.3, **{**style[v], "label": f"{style[v]['label']}: overshoot "
                                                                       f"{100 * m[v][bw]['overshoot']:.0f} %, PM "
                                                                       f"{m[v][bw]['phase_margin_deg']:.1f} deg"})
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set(title=f"step response, bandwidth {bw} Hz", xlabel="t [ms]", ylabel="y")
        ax.legend(fontsize=7)
        ax = axs[1, j]
        for v in ("pid", "printed", "tuned"):
            trk = m[v][bw]["tracking"]
            f = sorted(trk, key=float)
            ax.loglog([float(x) for x in f], [trk[x]["ratio"] for x in f], marker="o", **style[v])
        ax.set(title=f"tracking error, bandwidth {bw} Hz", xlabel="f [Hz] (sine reference)",
               ylabel=r"$\|e\|_2/\|r\|_2$ (hard-reset, steady state)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Printed vs tuned CLOC (cloc_jax.tune_paper_cloc) vs PID, measured with the hard-reset simulator")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _print_table(res):
    m = res["measured"]
    print(f"{'bw':>5} {'variant':>8} {'PM deg':>7} {'overshoot':>9} {'ITAE':>10}  ||e||/||r|| at f [Hz]")
    for bw in ("50", "100", "200"):
        for v in ("pid", "printed", "tuned"):
            d = m[v][bw]
            trk = "  ".join(f"{f}: {t['ratio']:.4g}" for f, t in d["tracking"].items())
            print(f"{bw:>5} {v:>8} {d['phase_margin_deg']:7.1f} {100 * d['overshoot']:8.1f}% {d['itae']:10.3g}  {trk}")


if __name__ == "__main__":
    sys.exit(main())
