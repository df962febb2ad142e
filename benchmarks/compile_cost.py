"""Compile cost of the simulator's programs: the setup's matrix exponentials as one batched ``expm``
against four separate calls (the design before it), in one process.

    python -m benchmarks.compile_cost [--rounds R] [--no-paper]

Programs (the paper's CLOC at 100 Hz, a unit step, 3000 steps of 10 us, objective
``sum(y^2) + max(y)`` of the loop gain scaled by ``g``): its value, ``jax.grad``, ``jax.jacfwd``;
and, unless ``--no-paper``, the value and gradient of the paper's three-bandwidth simulated tuning
objective (``tune_paper_cloc(stage="simulated")``, one start: what ``tune_loop`` runs each step).

The peer is the same library with ``cloc_jax._sim_core.expm`` replaced by a wrapper that splits
the stacked ``(4B, N, N)`` operand into its four ``(B, N, N)`` parts and calls ``cloc_jax.expm`` on
each: the program the four separate calls gave. Each program is lowered and compiled ahead of
time (``jax.jit(f).lower(...).compile()``) after ``jax.clear_caches()``, current and peer
alternating for ``R`` rounds (default 2); reported: the median seconds to lower and to compile
(wall, and CPU of all the process's threads: XLA compiles kernels on a thread pool, so on a
busy machine, e.g. the test suite's two workers on two cores, the CPU seconds are what it costs),
the kernels (``fusion`` instructions) of the compiled program, the median of seven interleaved calls, and
whether both give the same result bit for bit.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import cloc_jax as cj  # noqa: E402
from cloc_jax import _sim_core  # noqa: E402

_CURRENT = _sim_core.expm


def _separate(a):
    """The peer: four ``expm`` calls on the four stacked parts (the design before one batched call)."""
    return jnp.concatenate([_CURRENT(x) for x in jnp.split(a, 4)])


def _programs(paper: bool):
    loop = cj.paper_example("cloc", 100.0)

    def value(g):
        s = cj.simulate_arrays(loop.replace(kp=loop.kp * g), cj.step(), 3000, 1e-5)
        return jnp.sum(s.y * s.y) + jnp.max(s.y)

    g = (jnp.asarray(1.0),)
    progs = {"step value": (value, g), "step grad": (jax.grad(value), g), "step jacfwd": (jax.jacfwd(value), g)}
    if paper:
        from cloc_jax.paper.tuning import paper_tuning_problem

        pr = paper_tuning_problem("simulated", bandwidths_hz=(50.0, 100.0, 200.0))
        fn = cj.loop_objective_function(pr["builder"], pr["objective"], pr["specs"], steps=pr["steps"])
        U = jnp.asarray(fn.u0[None] + 0.01 * np.random.RandomState(0).randn(1, fn.u0.size))
        progs["paper 3-bandwidth value_and_grad"] = (lambda U, s: fn.value_and_grad(U, s),
                                                     (U, jnp.asarray(pr["steps"] - 1)))
    return progs


def _compile(f, args, variant):
    _sim_core.expm = _CURRENT if variant == "current" else _separate  # read when the program is traced
    try:
        jax.clear_caches()
        t0 = time.perf_counter()
        lowered = jax.jit(f).lower(*args)
        t1, c1 = time.perf_counter(), time.process_time()
        compiled = lowered.compile()
        t2, c2 = time.perf_counter(), time.process_time()
    finally:
        _sim_core.expm = _CURRENT
    return compiled, t1 - t0, t2 - t1, c2 - c1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.compile_cost", description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--no-paper", action="store_true", help="leave out the paper's tuning objective (~1 min a compile)")
    a = p.parse_args(argv)
    if a.rounds < 1:
        p.error(f"--rounds must be >= 1, got {a.rounds}")
    for name, (f, args) in _programs(not a.no_paper).items():
        rec = {v: {"lower": [], "compile": [], "cpu": []} for v in ("current", "peer")}
        for _ in range(a.rounds):
            for v, r in rec.items():
                r["exe"], tl, tc, cpu = _compile(f, args, v)
                r["lower"].append(tl)
                r["compile"].append(tc)
                r["cpu"].append(cpu)
        out = {v: jax.block_until_ready(r["exe"](*args)) for v, r in rec.items()}
        calls = {v: [] for v in rec}
        for _ in range(7):  # interleaved
            for v, r in rec.items():
                t0 = time.perf_counter()
                jax.block_until_ready(r["exe"](*args))
                calls[v].append(time.perf_counter() - t0)
        for v, r in rec.items():
            print(f"{name:34s} {v:7s}: lower {np.median(r['lower']):5.1f} s, compile {np.median(r['compile']):5.1f} s "
                  f"wall / {np.median(r['cpu']):5.1f} s CPU (rounds {', '.join(f'{x:.1f}' for x in r['cpu'])} s CPU), "
                  f"{r['exe'].as_text().count(' fusion(')} kernels, call {np.median(calls[v]) * 1e3:7.1f} ms (median of 7)",
                  flush=True)
        same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
                   zip(jax.tree_util.tree_leaves(out["current"]), jax.tree_util.tree_leaves(out["peer"])))
        print(f"{'':34s} peer / current compile (medians): "
              f"{np.median(rec['peer']['compile']) / np.median(rec['current']['compile']):.2f}x wall, "
              f"{np.median(rec['peer']['cpu']) / np.median(rec['current']['cpu']):.2f}x CPU; "
              f"results {'bit for bit equal' if same else 'DIFFER'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
