"""The batched simulator (issue 10): a batch against the same members one at a time, batch scaling,
steps scaling of the settled CLOC, all in one process.

Cases (the paper's CLOC, kappa = default, 100 Hz bandwidth):

1. The 64-frequency sensitivity sweep (1-1000 Hz, 2048 steps per period, 6 periods from the base
   linear steady state): ``sensitivity_sweep`` as one batch (the default) against
   ``batch_size=1, block=1`` (one frequency at a time, every step on its own: the simulator
   before the block path), with ``batch_size=1`` at the default block beside them; median of
   repeats, and the largest difference of the ratios (they must agree to rounding).
2. Batch scaling: ``simulate_batch`` of the step response (2000 steps of 10 us) for B kp values,
   B = 1 .. 64, at the default block, at ``block=1`` and at ``block=16`` (the default switches from
   the first to the second at 100,000 member-steps, so its curve mixes two paths: each path's own
   exponent is reported, and the largest batch against that many one-member runs on the faster
   path); the exponent p of time ~ B^p, and the
   cost per member-step beside a FLOP estimate
   of the linear part of a step (the exact step ``Phi z``, ``2 N^2`` flops, plus the quarter-step
   samples ``3 x 2N`` and the outputs ``5 x 2N``).
3. Steps scaling of the settled step response (default ``Regularization``): 10k .. 1M steps of
   10 us; exponent of time ~ steps^p, resets and suppressed sign changes.

Run: ``python -m benchmarks --only batch`` (``--quick``: 16 frequencies at 256 steps per period,
B up to 16, steps up to 100k).
"""

from __future__ import annotations

import numpy as np

from . import _harness as H


def _slope(x, t):
    lx, lt = np.log(np.asarray(x, float)), np.log(np.asarray(t, float))
    return float(np.polyfit(lx, lt, 1)[0])


def _sweep_case(quick, rep):
    import cloc_jax as cj

    loop = cj.paper_example("cloc", 100.0)
    n_f = 16 if quick else 64
    freqs = np.logspace(0, 3, n_f)
    spp, n_per = (256, 3) if quick else (2048, 6)
    bits = cj.flow_bits(loop, cj.sine(1.0), 1 / (freqs.min() * spp))

    def sweep(batch_size, block=None):
        return cj.sensitivity_sweep(loop, freqs, steps_per_period=spp, n_periods=n_per, tol=1.0, n_bits=bits,
                                    batch_size=batch_size, block=block)

    # the peer: one frequency at a time, every step on its own (block=1: the simulator before the
    # block path); beside it the new default one at a time, so both gains show
    t_batch, t_one, t_step = H.compare_many([lambda: sweep(None), lambda: sweep(1), lambda: sweep(1, 1)],
                                            names=("one batch", "one at a time", "one at a time, block=1"),
                                            **rep)
    a, b, c = sweep(None), sweep(1), sweep(1, 1)
    diff = float(max(np.max(np.abs(np.asarray(a.ratio) / np.asarray(x.ratio) - 1)) for x in (b, c)))
    ratio = t_step.median_s / t_batch.median_s
    p = dict(loop="paper CLOC 100 Hz", n_freqs=n_f, steps_per_period=spp, n_periods=n_per,
             total_steps=int(n_f * spp * n_per), resets_per_period=np.asarray(a.resets_per_period).tolist(),
             one_at_a_time_default_block=H.timing_dict(t_one),
             batch_vs_one_at_a_time_default_block=t_one.median_s / t_batch.median_s)
    return H.case(f"sensitivity sweep, {n_f} frequencies: one batch vs one frequency at a time step by step",
                  params=p, project=t_batch, peer=t_step, accuracy={"ratio_max_rel_diff": diff},
                  target=None if quick else {"description": ">= 8x one frequency at a time (block=1)",
                                             "met": bool(ratio >= 8)},
                  notes="peer: batch_size=1, block=1 (each step on its own, as before the block path); "
                        "params hold the new default one at a time")


def _batch_case(quick, rep):
    import jax
    import jax.numpy as jnp

    import cloc_jax as cj

    loop = cj.paper_example("cloc", 100.0)
    dt, n = 1e-5, 2000
    bits = cj.flow_bits(loop, cj.step(), dt)
    Bs = [1, 4, 16] if quick else [1, 4, 16, 64]

    def program(B, block):
        def f(kps):
            loops = jax.vmap(lambda kp: loop.replace(kp=kp))(kps)
            refs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), cj.step())
            return cj.simulate_batch(loops, refs, n, dt, n_bits=bits, delay=0.0, stacked=True, block=block).y
        return jax.jit(f)

    ts, ts1, ts16 = [], [], []
    for B in Bs:
        kps = loop.kp * jnp.linspace(0.9, 1.1, B)
        f, f1, f16 = program(B, None), program(B, 1), program(B, 16)
        t, t1, t16 = H.compare_many([lambda f=f, k=kps: f(k), lambda f=f1, k=kps: f(k), lambda f=f16, k=kps: f(k)],
                                    names=(f"simulate_batch B={B}", f"simulate_batch B={B} block=1",
                                           f"simulate_batch B={B} block=16"), **rep)
        ts.append(t)
        ts1.append(t1)
        ts16.append(t16)
    mins, mins1, mins16 = [t.min_s for t in ts], [t.min_s for t in ts1], [t.min_s for t in ts16]
    # the default picks block=1 below 100,000 member-steps (B <= 16 here) and the block path above: its
    # curve mixes the two paths. Beside it each path's own curve, and what a batch of the largest B
    # gains against the same members run one at a time on the faster path for one member
    single = min(mins1[0], mins16[0]) if Bs[0] == 1 else None
    N = int(np.asarray(cj.closed_loop(loop).A).shape[0]) + 2  # loop states + the reference generator
    flops = 2 * N * N + 8 * 2 * N
    per = [m / (B * n) for m, B in zip(mins, Bs)]
    p = dict(x_name="batch", x=Bs, min_s=mins, median_s=[t.median_s for t in ts], steps=n, dt=dt,
             block1_min_s=mins1, block1_exponent=round(_slope(Bs, mins1), 3),
             block16_min_s=mins16, block16_exponent=round(_slope(Bs, mins16), 3),
             batch_gain_vs_best_single=None if single is None else Bs[-1] * single / mins[-1],
             per_member_step_s=per, state_dim=N, linear_step_flops=flops,
             gflops_linear_part=[flops / x / 1e9 for x in per])
    return H.case(f"simulate_batch, paper CLOC step, {n} steps: batch {Bs[0]}..{Bs[-1]}", params=p, project=ts[-1],
                  peer=ts1[-1], accuracy={"exponent": round(_slope(Bs, mins), 3)},
                  target=None if quick else {"description": "batch exponent <= 0.5 from 1 to 64",
                                             "met": bool(_slope(Bs, mins) <= 0.5)},
                  notes="per member-step cost and the linear step's FLOP estimate in params; peer and "
                        "block1_*: the same batches with block=1 (each step on its own); block16_*: the block "
                        "path at every B (the default takes it from 100,000 member-steps only, B = 64 here); "
                        "batch_gain_vs_best_single: B_max one-member runs on the faster path over the batch")


def _steps_case(quick, rep):
    import cloc_jax as cj

    loop = cj.paper_example("cloc", 100.0)
    dt = 1e-5
    steps = [10_000, 30_000, 100_000] if quick else [10_000, 30_000, 100_000, 300_000, 1_000_000]
    bits = cj.flow_bits(loop, cj.step(), dt)
    ts, resets, supp = [], [], []
    for n in steps:
        out = cj.simulate(loop, cj.step(), n * dt, dt, n_bits=bits)
        resets.append(out.n_resets)
        supp.append(out.n_suppressed)
        ts.append(H.measure(lambda n=n: cj.simulate(loop, cj.step(), n * dt, dt, n_bits=bits).y,
                            name=f"simulate {n} steps", **{**rep, "repeat": 2}))
    mins = [t.min_s for t in ts]
    p = dict(x_name="steps", x=steps, min_s=mins, median_s=[t.median_s for t in ts], dt=dt, n_resets=resets,
             n_suppressed=supp)
    return H.case(f"simulate, settled paper CLOC step: steps {steps[0]}..{steps[-1]}", params=p, project=ts[-1],
                  accuracy={"exponent": round(_slope(steps, mins), 3)},
                  target=None if quick else {"description": "steps exponent <= 1.1 from 10k to 1M",
                                             "met": bool(_slope(steps, mins) <= 1.1)})


def run(quick: bool = False) -> dict:
    H.setup()
    rep = dict(warmup=1, repeat=3 if quick else 5, max_time=10.0 if quick else 30.0)
    cases = [_sweep_case(quick, rep), _batch_case(quick, rep), _steps_case(quick, rep)]
    notes = ("Ratios are project/peer in one process (peer = the same members one at a time); exponents p of "
             "time ~ size^p fitted to the best-of-repetitions times over the whole curve.")
    return H.result("batch", "Batched simulator (issue 10)", cases, quick=quick, notes=notes)
