"""Cost of one optimizer step of the paper's simulated tuning objective: value and value-and-gradient.

    python -m benchmarks.tune_step_cost [BANDWIDTHS_HZ] [STARTS] [--peer] [--forward] [--windows]   # e.g. 50,100,200 1,4

The objective is ``tune_paper_cloc(stage="simulated")``'s (:func:`cloc_jax.paper.tuning.paper_tuning_problem`)
as a function of the tuner's unconstrained coordinates (:func:`cloc_jax.loop_objective_function`),
at the anneal's final temperature; ``S`` starts near the printed CLOC (rows of ``U``). Prints, per
``S``: the first call (compile included) and the best of three later calls, of the jitted value
and of :meth:`~cloc_jax.LoopObjectiveFunction.value_and_grad` (what ``tune_loop`` runs each step).

``--peer``: also the value-and-gradient of session 7's reset derivative
(``_reset_fn(K, kind, "precomputed")``: linearized at the precomputed table's values, the reset
rematerialized with nothing saved, so the table was a residual of the reset pass's ``lax.cond``),
compiled in the same process and timed interleaved with the current one (five calls each), with
the largest difference of the results.

``--forward``: also the value and gradient by forward mode (one ``jax.jvp`` per parameter, the tangent
of that parameter at every start at once, vmapped: ``P`` tangents for ``S`` starts), compiled in
the same process and timed interleaved with reverse mode (five calls each), with the two gradients'
largest difference per start relative to its largest component.

``--windows``: the value-and-gradient of the objective with its reset windows
(:class:`cloc_jax.ResetWindowTerm`) as shipped (at 1 Hz), without them (``chatter_window`` weight 0)
and with windows at bw/20 and bw/10 too (``window_fractions=(0.05, 0.1)``), compiled in the same
process (the shipped one is the program timed above, its first call the one printed there) and timed
interleaved (five calls each).
"""

from __future__ import annotations

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import cloc_jax as cj  # noqa: E402
from cloc_jax.paper.tuning import paper_tuning_problem  # noqa: E402


def _timed(f, *a, rep=3):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(rep):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        best = min(best, time.perf_counter() - t0)
    return first, best


def _interleaved(calls, rep=5):
    """``rep`` calls of each zero-argument function in ``calls`` (name -> function), interleaved:
    name -> list of seconds."""
    times = {k: [] for k in calls}
    for _ in range(rep):
        for k, call in calls.items():
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            times[k].append(time.perf_counter() - t0)
    return times


def _peer(fn, U, last):
    """Current and earlier reset derivative, one process, interleaved calls."""
    from cloc_jax import _sim_core as sc
    cur_fn, cur_pol = sc._reset_fn, sc._RESET_POLICY

    def earlier(K, kind):
        return cur_fn(K, kind, "precomputed")

    progs = {}
    for name, (f, pol) in (("earlier", (earlier, None)), ("current", (cur_fn, cur_pol))):
        sc._reset_fn, sc._RESET_POLICY = f, pol  # read when the program is traced
        try:
            prog = jax.jit(lambda U, s: fn.value_and_grad(U, s))
            t0 = time.perf_counter()
            res = jax.block_until_ready(prog(U, last))
            progs[name] = (prog, res, time.perf_counter() - t0)
        finally:
            sc._reset_fn, sc._RESET_POLICY = cur_fn, cur_pol
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(progs["earlier"][1]),
                                                               jax.tree_util.tree_leaves(progs["current"][1])))
    times = _interleaved({k: (lambda prog=prog: prog(U, last)) for k, (prog, _, _) in progs.items()})
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    for k in progs:
        print(f"  {k:8s} value_and_grad: first call {progs[k][2]:6.1f} s, then median {med[k]:.3f} s "
              f"(best {min(times[k]):.3f})", flush=True)
    print(f"  earlier / current (medians): {med['earlier'] / med['current']:.2f}x; largest |difference| of "
          f"value and gradient {diff:.1e}", flush=True)


def _forward(fn, U, last):
    """Reverse against forward mode, one process, interleaved calls."""
    T = fn.temperature(last)

    def total(U):
        vals = fn.batched_values(U, T)
        return fn.objective.total(vals), vals

    def fwd(U):
        P = U.shape[1]
        basis = jnp.broadcast_to(jnp.eye(P)[:, None, :], (P,) + U.shape)  # parameter i of every start

        def one(dU):
            (tot, _), (dtot, _) = jax.jvp(total, (U,), (dU,))
            return tot, dtot

        tot, dtot = jax.vmap(one, out_axes=(None, 0))(basis)
        return tot, dtot.T

    progs = {"reverse": jax.jit(lambda U: fn.value_and_grad(U, last)[:2]), "forward": jax.jit(fwd)}
    res = {}
    for k, prog in progs.items():
        t0 = time.perf_counter()
        res[k] = jax.block_until_ready(prog(U))
        print(f"  {k:8s} value_and_grad: first call {time.perf_counter() - t0:6.1f} s", flush=True)
    times = _interleaved({k: (lambda prog=prog: prog(U)) for k, prog in progs.items()})
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    g_r, g_f = np.asarray(res["reverse"][1]), np.asarray(res["forward"][1])
    rel = np.max(np.abs(g_r - g_f), axis=1) / np.max(np.abs(g_r), axis=1)
    print(f"  medians: reverse {med['reverse']:.3f} s, forward {med['forward']:.3f} s "
          f"(forward / reverse {med['forward'] / med['reverse']:.2f}x); loss difference "
          f"{float(np.max(np.abs(np.asarray(res['reverse'][0]) - np.asarray(res['forward'][0])))):.1e}; gradients "
          f"apart per start (relative to the largest component) {np.array2string(rel, precision=1)}", flush=True)


def _starts(fn, S):
    """``S`` starts 0.01 around the printed CLOC in the tuner's coordinates (the same for every objective
    of the same parameters)."""
    return jnp.asarray(np.tile(fn.u0, (S, 1)) + 0.01 * np.random.RandomState(0).randn(S, fn.u0.size))


def _windows(bws, S, last, shipped):
    """The objective with its 1 Hz reset windows (``shipped``: main's program, its starts and its first
    call), without them and with windows at bw/20 and bw/10 too: first call and median of five
    interleaved calls each, one process."""
    variants = {"no windows": {"weights": {"chatter_window": 0.0}},
                "windows at 1 Hz, bw/20, bw/10": {"objective_kw": {"window_fractions": (0.05, 0.1)}}}
    progs = {"1 Hz windows (shipped)": shipped}
    for name, kw in variants.items():
        pr = paper_tuning_problem("simulated", bandwidths_hz=bws, **kw)
        fn = cj.loop_objective_function(pr["builder"], pr["objective"], pr["specs"], steps=pr["steps"])
        prog, U = jax.jit(lambda U, s, fn=fn: fn.value_and_grad(U, s)), _starts(fn, S)
        t0 = time.perf_counter()
        jax.block_until_ready(prog(U, last))
        progs[name] = (prog, U, time.perf_counter() - t0)
    times = _interleaved({k: (lambda prog=prog, U=U: prog(U, last)) for k, (prog, U, _) in progs.items()})
    for k, (_, _, first) in progs.items():
        v = sorted(times[k])
        print(f"  {k:30s} value_and_grad: first call {first:6.1f} s, then median {v[len(v) // 2]:.3f} s "
              f"(best {v[0]:.3f})", flush=True)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    peer, forward, windows = "--peer" in argv, "--forward" in argv, "--windows" in argv
    argv = [a for a in argv if a not in ("--peer", "--forward", "--windows")]
    bws = tuple(float(b) for b in (argv[0] if argv else "50,100,200").split(","))
    starts = tuple(int(s) for s in (argv[1] if len(argv) > 1 else "1,4").split(","))
    t0 = time.perf_counter()
    pr = paper_tuning_problem("simulated", bandwidths_hz=bws)
    fn = cj.loop_objective_function(pr["builder"], pr["objective"], pr["specs"], steps=pr["steps"])
    print(f"bandwidths {bws} Hz; setup {time.perf_counter() - t0:.1f} s; terms {[t.name for t in pr['objective'].terms]}")
    T = pr["objective"].anneal.t_end if pr["objective"].anneal is not None else None
    last = jnp.asarray(pr["steps"] - 1)
    val = jax.jit(lambda U: fn.objective.total(fn.batched_values(U, T)))
    vg = jax.jit(lambda U, s: fn.value_and_grad(U, s))
    for S in starts:
        U = _starts(fn, S)
        c, t = _timed(val, U)
        print(f"S={S} value:          first call {c:6.1f} s, then {t:.3f} s", flush=True)
        c, t = _timed(vg, U, last)
        print(f"S={S} value_and_grad: first call {c:6.1f} s, then {t:.3f} s", flush=True)
        if peer:
            _peer(fn, U, last)
        if forward:
            _forward(fn, U, last)
        if windows:
            _windows(bws, S, last, (vg, U, c))


if __name__ == "__main__":
    main()
