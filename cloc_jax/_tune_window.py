"""Windows of a tracking run at a finer step (:class:`cloc_jax.ResetWindowTerm`, ``SimRequest.zoom``).

A window restarts a tracking run from its exact state at the beginning of the step before its first
reset in the last period, the reference generator continued, and runs it again at its own step
(:func:`cloc_jax._tune_objective.run_requests` runs the windows after their parents). Optionally the
start is first carried towards the reset orbit by the half-period map: the window, the exact base
linear flow over the rest of the half period, the sign flipped (a sine-tracking orbit of a reset
loop is half-wave symmetric, ``z(t + T/2) = -z(t)``).

States here are the simulator's augmented states in the original coordinates, without a plant
delay: the loop's ``n`` states (:func:`cloc_jax.closed_loop`'s order) and the sine generator
``[r, r'/omega]`` (:class:`cloc_jax.SimArrays` ``states``).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from ._expm import expm
from ._references import Reference
from ._sim_system import build

__all__ = ["flow", "next_half_period", "split_state", "zoom_start"]


def zoom_start(parent: Mapping, req):
    """``(x0 (S, n), amplitude (S,), phase (S,))`` of the window ``req.zoom`` of one parent run:
    its state at the beginning of the step before its first reset in its last ``period_steps``
    steps. The augmented state (no delay) is the loop's ``n`` states, then the sine generator
    ``[r, r'/omega] = a [sin, cos](phase)``: the window's reference continues the parent's own
    generator (its rounding included; a phase recomputed as ``omega k dt`` differs by ~1e-8 after
    thousands of steps, and at 1 Hz that is a tenth of the paper loops' tracking error)."""
    parent_req = req.zoom[0]
    period = int(req.zoom[1])
    N = int(parent_req.n_steps)
    first = jnp.argmax(parent["reset"][:, N - period:], axis=1)  # 0 when none: the stretch's start
    k = N - period + jnp.maximum(first - 1, 0)
    return split_state(jnp.take_along_axis(parent["states"], k[:, None, None], axis=1)[:, 0, :])


def split_state(z):
    """``(x (B, n), amplitude (B,), phase (B,))`` of augmented states ``z (B, n + 2)`` (original
    coordinates, no delay): the loop's states and the sine generator ``a [sin, cos](phase)``."""
    n = z.shape[-1] - 2
    r, w = z[:, n], z[:, n + 1]
    return z[:, :n], jnp.sqrt(r * r + w * w), jnp.arctan2(r, w)


def flow(loop, omega, tau, z):
    """``z(tau)`` of the augmented state ``z`` (original coordinates) under the base linear loop and
    the sine generator of ``omega``: the exact flow ``e^{M tau} z``, no reset. ``M`` balanced
    (:func:`cloc_jax._sim_system.build`) before the exponential (:func:`cloc_jax._expm.expm`:
    64 squarings at most, a norm of ~1e7 x 0.5 s needs ~20)."""
    sys_ = build(loop, Reference(jnp.ones(()), omega, jnp.zeros(()), None, kind="sine"), False)
    return sys_.T * (expm(sys_.M * tau) @ (z / sys_.T))


def next_half_period(stacked, omega, window_s, z_end):
    """The start of the next half period's window from the end of this one (``z_end (B, n + 2)``):
    the exact linear flow over the rest of the half period, ``pi / omega - window``, then the sign
    flipped. A sine-tracking orbit of a reset loop (odd reset law, odd reference) is half-wave
    symmetric, ``z(t + T/2) = -z(t)``, so this map's fixed point is the orbit's state at the window's
    start, provided the reset signal does not change sign between the window's end and the next
    window's start."""
    tau = jnp.pi / omega - window_s
    return -jax.vmap(flow)(stacked, omega, tau, z_end)
