"""Cost of calling ``simulate_batch`` and ``simulate_arrays`` outside ``jit`` (the way a user first
calls them): the dispatch to one shared compiled program against the inline path run eagerly (the
behaviour before it), in one process.

    python -m benchmarks.eager_dispatch

Every call simulates the paper's CLOC (100 Hz) with another kp: a batch of 4 sine references
(5-300 Hz, 256 steps per period, 2048 steps) and one step response (2048 steps of 10 us). The
first call of each path is reported apart (it compiles); then the medians of three interleaved
calls, their ratio and the largest difference between the two paths' tracking errors.
"""

from __future__ import annotations

import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import cloc_jax as cj  # noqa: E402
from cloc_jax import _simulate as sim  # noqa: E402
from cloc_jax._reset_timing import as_regularization, as_timing  # noqa: E402


def _inline(loops, refs, n, dts):
    """``simulate_batch``'s path before the dispatch: ``_core`` run op by op."""
    lp = sim._stack(list(loops), "loops")
    rf = sim._stack(list(refs), "references")
    return sim._core(lp, rf, n, dts, loop_batched=True, ref_batched=True, B=len(loops), timing=as_timing("interp"),
                     reg=as_regularization(None), n_bits=None, chunk=None, checkpoint=None, return_states=False,
                     delay=None, delay_capacity=None, divergence_bound=1e6, x0=None, n_active=None, slots=None,
                     axis_name=None, block=None)


def main() -> None:
    base = cj.paper_example("cloc", 100.0)
    f = np.array([5.0, 20.0, 80.0, 300.0])
    refs = [cj.sine(float(fi)) for fi in f]
    dts = 1.0 / (256 * f)
    n = 2048
    kps = float(base.kp) * np.linspace(0.8, 1.2, 8)

    def loops(i):
        return [base.replace(kp=float(kps[i]))] * f.size

    paths = {"dispatch (simulate_batch)": lambda i: cj.simulate_batch(loops(i), refs, n, dts),
             "inline, eager (before)": lambda i: _inline(loops(i), refs, n, dts)}
    times = {k: [] for k in paths}
    outs = {}
    for k, fn in paths.items():
        t0 = time.perf_counter()
        outs[k] = np.asarray(fn(0).e)
        print(f"{k:28s} first call {time.perf_counter() - t0:7.2f} s")
    for i in range(1, 4):
        for k, fn in paths.items():
            t0 = time.perf_counter()
            np.asarray(fn(i).e)
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    a, b = med.values()
    for k, v in med.items():
        print(f"{k:28s} later calls {1e3 * v:9.1f} ms (median of 3)")
    print(f"ratio {b / a:.0f}x; largest difference of e between the paths: "
          f"{float(np.max(np.abs(outs[list(paths)[0]] - outs[list(paths)[1]]))):.1e}")
    step = {"dispatch (simulate_arrays)": [], "simulate (its own program)": []}
    cj.simulate_arrays(base, cj.step(), n, 1e-5)
    cj.simulate(base, cj.step(), n * 1e-5, 1e-5)
    for i in range(1, 4):
        lp = base.replace(kp=float(kps[i]))
        for k, fn in (("dispatch (simulate_arrays)", lambda: np.asarray(cj.simulate_arrays(lp, cj.step(), n, 1e-5).e)),
                      ("simulate (its own program)", lambda: cj.simulate(lp, cj.step(), n * 1e-5, 1e-5).e)):
            t0 = time.perf_counter()
            fn()
            step[k].append(time.perf_counter() - t0)
    for k, v in step.items():
        print(f"{k:28s} later calls {1e3 * float(np.median(v)):9.1f} ms (median of 3; step response)")


if __name__ == "__main__":
    main()
