"""Cost of a sweep's attracting-orbit (Floquet) check: the matrix exponentials of all frequencies
as one stack against one call per matrix (the computation before the stack), in one process.

    python -m benchmarks.floquet_stack

The reset instants are those of ``sensitivity_sweep`` on the paper's CLOC at 100 Hz (64 frequencies,
1-1000 Hz, 2048 steps per period, 6 periods), captured from its own call. Prints the medians of
seven interleaved repetitions of ``orbit_multipliers`` (one stack), the same stack with session 10's
squarings (every matrix squared as often as the stack's largest count, masked), ``orbit_multiplier``
per frequency (one stack each) and the per-matrix peer, their ratios and the largest difference.
"""

from __future__ import annotations

import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import cloc_jax as cj  # noqa: E402
import cloc_jax._sweep as sweep_mod  # noqa: E402
from cloc_jax._floquet import _expm, _orbit, _setup, orbit_multiplier, orbit_multipliers  # noqa: E402


def main() -> None:
    loop = cj.paper_example("cloc", 100.0)
    freqs = np.logspace(0, 3, 64)
    got = {}

    def capture(mats, omegas, amplitude, taus):
        got.update(mats=mats, omegas=np.asarray(omegas), amplitude=amplitude, taus=taus)
        return orbit_multipliers(mats, omegas, amplitude, taus)

    sweep_mod.orbit_multipliers = capture
    try:
        cj.sensitivity_sweep(loop, freqs, steps_per_period=2048, n_periods=6, tol=1.0)
    finally:
        sweep_mod.orbit_multipliers = orbit_multipliers
    m, om, amp, taus = got["mats"], got["omegas"], got["amplitude"], got["taus"]

    def stacked():
        return orbit_multipliers(m, om, amp, taus)

    def per_frequency():
        return np.array([orbit_multiplier(m, w, amp, t) for w, t in zip(om, taus)])

    def masked(a):  # session 10's squarings: every matrix of the stack squared max(s) times, masked
        import cloc_jax._floquet as F
        a = np.asarray(a, np.float64)
        norm = np.max(np.sum(np.abs(a), axis=-2), axis=-1)
        ok = np.isfinite(norm) & (norm > 0)
        s = np.maximum(np.where(ok, np.ceil(np.log2(np.where(ok, norm, 1.0) / F._THETA13)), 0.0), 0.0).astype(np.int64)
        r = F._expm(a / (2.0 ** s)[..., None, None])  # no squarings left: the norms are now <= theta
        for i in range(int(s.max(initial=0))):
            r = np.where((i < s)[..., None, None], r @ r, r)
        return r

    def stacked_masked():
        setups = [_setup(m, float(w), t) for w, t in zip(om, taus)]
        with np.errstate(all="ignore"):
            flows = masked(np.concatenate([su[0][0][None] * su[1][:, None, None] for su in setups]))
        out, i = [], 0
        for data, times in setups:
            out.append(_orbit(m[0].shape[0], data, flows[i:i + times.size], amp)[0])
            i += times.size
        return np.array(out)

    def per_matrix():  # before the stack: every exponential its own call
        out = []
        for w, t in zip(om, taus):
            data, times = _setup(m, float(w), t)
            with np.errstate(all="ignore"):
                exps = np.stack([_expm(data[0] * h) for h in times])
            out.append(_orbit(m[0].shape[0], data, exps, amp)[0])
        return np.array(out)

    fns = {"one stack": stacked, "one stack, masked squarings": stacked_masked,
           "a stack per frequency": per_frequency, "one call per matrix": per_matrix}
    ref = stacked()
    diff = max(float(np.max(np.abs(f() / ref - 1))) for f in fns.values())
    times = {k: [] for k in fns}
    for _ in range(7):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    for k, v in med.items():
        print(f"{k:28s} {1e3 * v:8.1f} ms  ({v / med['one stack']:.2f}x the stack)")
    print(f"largest relative difference of the multipliers: {diff:.1e}")


if __name__ == "__main__":
    main()
