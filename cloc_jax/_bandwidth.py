"""Moving a loop's crossover by its gain alone.

A design made at one bandwidth is used at another by scaling kp so that the first-harmonic
open loop crosses 0 dB at the new frequency; every corner of the controller stays where it
was. The paper's Section V changes its example's bandwidth this way.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._loop import Loop, open_loop_hosidf_compiled
from ._validate import check_positive

__all__ = ["set_bandwidth"]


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
    """
    check_positive("bandwidth_hz", bandwidth_hz, unit="Hz")
    w = 2 * jnp.pi * jnp.asarray(bandwidth_hz, jnp.float64)
    unit = loop.replace(kp=jnp.asarray(1.0))
    mag = jnp.abs(open_loop_hosidf_compiled(unit, w, 1))
    return loop.replace(kp=1.0 / mag)
