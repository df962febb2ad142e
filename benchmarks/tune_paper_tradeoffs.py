"""The trade-off designs of the paper's CLOC (issue 11): the built-in run with one target weighted up.

    python -m benchmarks.tune_paper_tradeoffs [--only NAME ...] [--steps N] [--seed S] [--out FILE.json]

For each design of :data:`cloc_jax.paper.tradeoffs.TRADEOFF_DESIGNS`: :func:`cloc_jax.tune_paper_cloc`
(stage ``"simulated"``, the built-in result's steps and learning rate, the design's weights and seed),
then its three loops measured with the hard-reset simulator (:func:`measure_paper_loops`, dt <= 1e-5 s).
The file is written atomically after every design (a stopped run keeps the finished ones; a rerun
with ``--only`` replaces those designs and keeps the others). Default output: the package's
:data:`cloc_jax.paper.tradeoffs.BUILTIN_TRADEOFFS`, which ``cloc-jax reproduce`` reads.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import optax

    import cloc_jax
    from cloc_jax._checkpoint import atomic_write_json, read_json
    from cloc_jax.paper.tradeoffs import BUILTIN_TRADEOFFS, TRADEOFF_DESIGNS, tradeoff_run_kw
    from cloc_jax.paper.tuning import measure_paper_loops, paper_cloc_builder

    from ._harness import machine_info

    ap = argparse.ArgumentParser(prog="python -m benchmarks.tune_paper_tradeoffs", description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(TRADEOFF_DESIGNS), default=None)
    ap.add_argument("--steps", type=int, default=None, help="Adam steps (default: the simulated stage's, 150)")
    ap.add_argument("--seed", type=int, default=None, help="override every design's seed")
    ap.add_argument("--out", type=Path, default=Path(BUILTIN_TRADEOFFS))
    args = ap.parse_args(argv)
    command = "python -m benchmarks.tune_paper_tradeoffs " + " ".join(argv if argv is not None else sys.argv[1:])
    doc = read_json(args.out) if args.out.exists() else {}
    designs = dict(doc.get("designs", {})) if isinstance(doc, dict) else {}
    for name in args.only or list(TRADEOFF_DESIGNS):
        favours, weights, seed = TRADEOFF_DESIGNS[name]
        seed = seed if args.seed is None else args.seed
        t0 = time.perf_counter()

        def progress(step, steps, loss, name=name, t0=t0):
            print(f"[tune_paper_tradeoffs] {name}: step {step}/{steps} loss {loss:.6g} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

        res = cloc_jax.tune_paper_cloc(args.steps, stage="simulated", measure=False, callback=progress, seed=seed,
                                       **tradeoff_run_kw(name))
        t1 = time.perf_counter()
        measured = measure_paper_loops(paper_cloc_builder()(res["params"]))
        keep = ("params", "start", "loss", "start_loss", "terms", "start_terms", "history", "steps", "status", "free",
                "bounds", "objective", "anneal", "wall_tune_s")
        designs[name] = dict(favours=favours, weights=weights, seed=seed, **{k: res[k] for k in keep},
                             measured=measured, wall_measure_s=time.perf_counter() - t1,
                             wall_s=time.perf_counter() - t0, command=command,
                             load_avg_at_end=list(os.getloadavg()))
        doc = dict(designs=designs, machine=dict(machine_info(), optax=optax.__version__, cloc_jax=cloc_jax.__version__),
                   note="each design: the built-in simulated tuning run (steps, learning rate) with the seed and "
                        "weights shown; 'measured': measure_paper_loops at dt <= 1e-5 s (hard reset)")
        atomic_write_json(args.out, doc)
        m = measured
        print(f"[tune_paper_tradeoffs] {name}: loss {res['loss']:.6g}, overshoot "
              + "/".join(f"{100 * m[k]['overshoot']:.1f}" for k in ("50", "100", "200")) + " %, resets per period "
              + "/".join(str(max(v['resets_per_period'] for v in m[k]['tracking'].values())) for k in ("50", "100", "200"))
              + f"; wrote {args.out}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
