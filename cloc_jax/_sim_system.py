"""The simulator's augmented system: the closed loop, the reference generator and the delayed input in one ``z' = M z``.

``build(loop, reference, delayed)`` assembles (pure jnp, one member; vmapped over a batch):

- without a plant input delay: ``z = [x, w]`` with ``x`` the states of
  :func:`cloc_jax.closed_loop` (its order) and ``w`` the reference generator ``[r, r']``
  (:mod:`cloc_jax._references`); ``M = [[A, B e_r], [0, S]]``, the reset map ``J`` acts on ``x``;
- with a delay ``tau``: the controller (closed loop without the plant) driven by ``e = r - y``,
  the plant driven by a two-state first-order-hold generator ``[u_d, u_d']`` that the step
  re-initializes from a ring buffer of past ``u`` samples (:mod:`cloc_jax._sim_core`).

``M`` is balanced by a power-of-two diagonal similarity ``z = T z_b`` (exact in floating point),
so every array here is in the balanced coordinates except ``T`` itself. The output rows are those
of ``OUTPUTS``; ``crlM = c_rl M`` and ``crlMM = c_rl M^2`` give the reset signal's derivatives.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._closed_loop import closed_loop
from ._frd import require_state_space
from ._loop import Loop
from ._lti import gain
from ._references import Reference, as_reference
from ._sim_flow import balance, bits_for
from ._validate import is_concrete

__all__ = ["OUTPUTS", "Layout", "System", "build", "delay_setup", "flow_bits", "layout", "samples"]

#: The output rows of :class:`System` (``System.rows``), in order.
OUTPUTS = ("r", "e", "u", "y", "rl", "dy")


class System(NamedTuple):
    """One member's augmented system, balanced coordinates (a pytree; batched leaves under vmap)."""

    M: jax.Array  # (N, N)
    J: jax.Array  # (N, N) reset map
    rows: jax.Array  # (6, N) output rows, OUTPUTS order
    crl: jax.Array  # (N,) reset signal row
    crlM: jax.Array  # (N,) its derivative row, c_rl M
    crlMM: jax.Array  # (N,) second derivative row, c_rl M^2
    cu: jax.Array  # (N,) control signal row (feeds the delay buffer)
    T: jax.Array  # (N,) z_original = T * z_balanced
    z0: jax.Array  # (N,) initial state (zero loop state, the reference generator's start)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static layout of the augmented state: size ``N``, index ``iw`` of the reference generator
    ``[r, r']``, index ``iu`` of the delayed-input generator (-1 without a delay), and whether the
    loop resets at all."""

    N: int
    iw: int
    iu: int
    is_reset: bool


def layout(loop: Loop, delayed: bool) -> Layout:
    """The :class:`Layout` of ``loop`` (from its static structure; no tracing)."""
    require_state_space(loop.plant, "the simulator")
    n_reset = loop.reset.n_states if loop.is_reset else 0
    n_sf = loop.shaping.n_states if (loop.is_reset and loop.shaping is not None) else 0
    n_par = loop.parallel.n_states if loop.parallel is not None else 0  # closed_loop's order: after the reset states
    n = loop.pre.n_states + n_reset + n_par + loop.post.n_states + loop.plant.n_states + n_sf
    if not delayed:
        return Layout(n + 2, n, -1, loop.is_reset)
    return Layout(n + 4, n, n + 2, loop.is_reset)


def build(loop: Loop, reference: Reference, delayed: bool) -> System:
    """The balanced augmented :class:`System` of ``loop`` tracking ``reference`` (module docstring)."""
    require_state_space(loop.plant, "the simulator")
    S, w0 = reference.generator()
    if not delayed:
        cl = closed_loop(loop)
        n = cl.n_states
        N = n + 2
        iw = n
        M = jnp.zeros((N, N)).at[:n, :n].set(cl.A).at[:n, iw].set(cl.B).at[iw:, iw:].set(S)
        J = jnp.eye(N).at[:n, :n].set(cl.J)

        def row(name):
            c, d = cl.row(name)
            return jnp.concatenate([c, jnp.stack([d, jnp.zeros(())])])

        re, ru, ry, rrl = row("e"), row("u"), row("y"), row("rl")
    else:
        # controller driven by e (plant removed), plant driven by the delayed-input generator
        clc = closed_loop(loop.replace(plant=gain(0.0)))
        P = loop.plant
        nc, npl = clc.n_states, P.n_states
        ip = nc
        iw = nc + npl
        iu = iw + 2
        N = iu + 2
        E = jnp.zeros(N).at[iw].set(1.0).at[ip:iw].set(-P.C[0]).at[iu].set(-P.D[0, 0])  # e = r - y
        M = jnp.zeros((N, N)).at[:nc, :nc].set(clc.A).at[:nc, :].add(jnp.outer(clc.B, E))
        M = M.at[ip:iw, ip:iw].set(P.A).at[ip:iw, iu].set(P.B[:, 0])
        M = M.at[iw:iw + 2, iw:iw + 2].set(S).at[iu, iu + 1].set(1.0)
        J = jnp.eye(N).at[:nc, :nc].set(clc.J)

        def row(name):
            c, d = clc.row(name)
            return jnp.zeros(N).at[:nc].set(c) + d * E

        re, ru, rrl = E, row("u"), row("rl")
        ry = jnp.zeros(N).at[ip:iw].set(P.C[0]).at[iu].set(P.D[0, 0])
    rr = jnp.zeros(N).at[iw].set(1.0)
    rows = jnp.stack([rr, re, ru, ry, rrl, ry @ M])
    z0 = jnp.zeros(N).at[iw:iw + 2].set(w0)
    T = balance(M)
    Mb = M * T[None, :] / T[:, None]
    Jb = J * T[None, :] / T[:, None]
    rows_b = rows * T[None, :]
    crl = rows_b[4]
    crlM = crl @ Mb
    return System(Mb, Jb, rows_b, crl, crlM, crlM @ Mb, rows_b[2], T, z0 / T)


def _norm(loop, reference, delayed):
    return jnp.max(jnp.sum(jnp.abs(build(loop, reference, delayed).M), axis=0))


_norm_jit = jax.jit(_norm, static_argnames=("delayed",))


def flow_bits(loop: Loop, reference, dt, *, delayed: bool | None = None) -> int:
    """The static ``n_bits`` for :func:`cloc_jax.simulate_arrays` (from concrete ``loop``, ``reference``, ``dt``).

    ``dt`` may be an array: the largest value decides. Add a few bits of margin if the loop's
    poles will move (e.g. while tuning). Call it outside ``jit`` (it converts to Python floats).

    Parameters
    ----------
    loop : Loop
        The loop, with concrete (not traced) leaves.
    reference : Reference or array_like
        As for :func:`cloc_jax.simulate_arrays` (its generator enters the augmented matrix ``M``).
    dt : float or array_like
        The step(s) in s, > 0; the largest decides.
    delayed : bool or None, optional
        Whether the plant input delay is simulated (the delayed-input generator is part of
        ``M``); None (default): ``loop.plant.delay > 0``.

    Returns
    -------
    int
        ``max(0, ceil(log2(||M||_1 dt / (1/16))))`` with ``M`` the balanced augmented matrix:
        the binary sub-steps that bring the Taylor remainder's ``||M|| dt 2^-k`` to 1/16.
    """
    reference = as_reference(reference, float(np.max(dt)))
    if delayed is None:
        delayed = float(loop.plant.delay) > 0
    return bits_for(float(_norm_jit(loop, reference, delayed)) * float(np.max(dt)))


def delay_setup(loop: Loop, dt, delay, delay_capacity):
    """``None`` (no delay) or ``(tau, capacity)`` of the ring buffer of past ``u`` samples (static)."""
    if delay is None:
        d = loop.plant.delay
        if not is_concrete(d):
            raise ValueError(
                "the plant's delay is traced (e.g. jax.grad over the whole Loop): pass delay= as a "
                "Python float (seconds; 0.0 for none) to simulate_arrays"
            )
        delay = float(d)
    delay = float(delay)
    if not math.isfinite(delay) or delay < 0:
        raise ValueError(f"delay must be a finite number >= 0 seconds, got {delay}")
    if delay == 0.0:
        return None
    if is_concrete(dt):
        dmin = float(np.min(np.asarray(dt)))
        if delay < dmin * (1 - 1e-9):
            raise ValueError(
                f"dt must be <= the plant's input delay ({delay:g} s) to simulate the delay, got dt={dmin:g} s"
            )
        cap_needed = math.floor(delay / dmin + 1e-9) + 3
    else:
        cap_needed = None
    cap = delay_capacity if delay_capacity is not None else cap_needed
    if cap is None:
        raise ValueError("with a traced dt and a plant delay, pass delay_capacity= (>= delay/dt_min + 3)")
    return delay, int(cap)


def samples(reference: Reference, n_steps: int, dt):
    """``(r(t_k), r at the step's end for the hold)`` on the grid, or None (generator references)."""
    if reference.kind != "sampled":
        return None
    rg = reference.grid_values(n_steps, dt)
    r_next = rg if reference.hold == "zoh" else jnp.concatenate([rg[1:], rg[-1:]])
    return rg, r_next
