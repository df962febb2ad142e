"""Moving a loop's crossover by its gain alone.

A design made at one bandwidth is used at another by scaling kp so that the first-harmonic
open loop crosses 0 dB at the new frequency; every corner of the controller stays where it
was. The paper's Section V changes its example's bandwidth this way.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._loop import Loop, open_loop_hosidf_compiled
from ._validate import check_positive, check_scalar, check_type, is_concrete

# |L_1| below this (at kp = 1) would need kp > 1e150: a zero on the imaginary axis up to rounding.
_MAG_MIN = 1e-150
_NOTCH = 1e-6

__all__ = ["set_bandwidth", "set_bandwidths"]


def set_bandwidth(loop: Loop, bandwidth_hz) -> Loop:
    """Return ``loop`` with kp alone changed so that ``|L_1(j 2 pi bandwidth_hz)| = 1``.

    Pure jnp in the loop's parameters (a tuner can trace it).

    Parameters
    ----------
    loop : Loop
    bandwidth_hz : float
        The crossover frequency in Hz, > 0.

    Returns
    -------
    Loop

    Raises
    ------
    TypeError
        ``loop`` is not a :class:`cloc_jax.Loop`.
    ValueError
        ``bandwidth_hz`` not a finite scalar > 0, or ``|L_1(j 2 pi bandwidth_hz)|`` at kp = 1 is 0
        or a million times below its values 1 % either side (a zero of the loop on the imaginary
        axis there), below 1e-150 or not finite: no finite kp puts the crossover there.
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    check_scalar("bandwidth_hz", bandwidth_hz)
    check_positive("bandwidth_hz", bandwidth_hz, unit="Hz")
    return _with_crossovers(loop, (bandwidth_hz,), "set_bandwidth", "bandwidth_hz")[0]


def set_bandwidths(loop: Loop, bandwidths_hz) -> tuple:
    """``tuple(set_bandwidth(loop, b) for b in bandwidths_hz)``, with ``|L_1|`` at kp = 1 evaluated at
    all the crossovers in ONE frequency-vectorised call.

    The loops differ in kp alone, so one describing-function evaluation serves them all: traced
    (inside a tuner's ``jax.grad``), the compiled program holds one copy of the HOSIDF and its
    derivative instead of one per bandwidth.

    Parameters
    ----------
    loop : Loop
    bandwidths_hz : sequence of float
        Crossover frequencies in Hz, each finite and > 0; at least one.

    Returns
    -------
    tuple of Loop
        One loop per bandwidth, in order.

    Raises
    ------
    TypeError
        ``loop`` is not a :class:`cloc_jax.Loop`.
    ValueError
        An empty ``bandwidths_hz``, a bandwidth that is not a finite number > 0, or one where no
        finite kp puts the crossover (as :func:`set_bandwidth`).

    Examples
    --------
    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import cloc_jax
    >>> lp = cloc_jax.paper_example("pid", 100.0)
    >>> a, b = cloc_jax.set_bandwidths(lp, [50.0, 200.0])
    >>> round(float(abs(a.hosidf(2 * 3.141592653589793 * 50.0))), 12)
    1.0
    """
    check_type("loop", loop, Loop, "build it with cloc_jax.make_loop")
    bws = tuple(bandwidths_hz) if np.ndim(bandwidths_hz) else (bandwidths_hz,)
    if not bws:
        raise ValueError("set_bandwidths: bandwidths_hz must hold at least one bandwidth (Hz, > 0)")
    for b in bws:
        check_scalar("bandwidths_hz", b)
        check_positive("bandwidths_hz", b, unit="Hz")
    return _with_crossovers(loop, bws, "set_bandwidths", "bandwidths_hz")


def _with_crossovers(loop, bws, who, what):
    """The loops with kp = 1/|L_1(j 2 pi b)| at kp = 1, one vectorised evaluation for all ``bws``."""
    w = 2 * jnp.pi * jnp.stack([jnp.asarray(b, jnp.float64) for b in bws])
    unit = loop.replace(kp=jnp.asarray(1.0))
    mags = jnp.abs(open_loop_hosidf_compiled(unit, w, 1))
    if is_concrete(mags):
        ms, wc = np.asarray(mags), np.asarray(w)
        # a zero on the imaginary axis up to rounding: |L_1| a million times below its values 1 % away
        near = np.abs(np.asarray(open_loop_hosidf_compiled(unit, np.concatenate([0.99 * wc, 1.01 * wc]), 1)))
        near = np.minimum(near[: wc.size], near[wc.size:])
        for m, lo, b in zip(ms, near, bws):
            if not (np.isfinite(m) and m > _MAG_MIN and m > _NOTCH * lo):
                raise ValueError(
                    f"{who}: |L_1| at kp = 1 is {m:.3g} at {float(b):g} Hz (a zero of the loop on the "
                    "imaginary axis, or a pole, there): no finite kp > 0 puts the gain crossover at that bandwidth; "
                    f"choose another {what}")
    return tuple(loop.replace(kp=1.0 / mags[i]) for i in range(len(bws)))
