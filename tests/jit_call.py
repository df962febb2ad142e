"""``jit_call(fn, *args, **kw)``: ``fn(*args, **kw)`` as one compiled program, its arguments
constants of it. For the tests' one-off simulations: called eagerly, ``simulate_batch`` or
``simulate_arrays`` runs its setup as hundreds of small kernels, and an eager gradient compiles
its forward and backward parts apart (``test_sim_block``'s gradient test: 51 s eager, 26 s jitted;
``test_sim_batch`` 101 -> 57 s). Stacked or listed loops are traced inside: give ``delay=0.0``."""

from __future__ import annotations

import jax


def jit_call(fn, *args, **kw):
    return jax.jit(lambda: fn(*args, **kw))()
